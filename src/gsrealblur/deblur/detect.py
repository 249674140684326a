"""Object detectors for the CutMix-Dynamic bank: boxes of the nine dynamic COCO classes in an image.

``YoloDetector``: YOLOv8 through ultralytics, weights from a local file only. ``HogPeopleDetector``: OpenCV's
bundled HOG pedestrian detector, no weights and no download; it finds people only. Images are float32 RGB
in [0, 1], (H, W, 3); boxes are (x, y, w, h) in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

# COCO ids of the classes CutMix-Dynamic banks (GS-RealBlur).
DYNAMIC_CLASSES = {0: "person", 1: "bicycle", 2: "car", 3: "motorcycle", 5: "bus", 7: "truck", 15: "cat", 16: "dog", 32: "sports ball"}


@dataclass(frozen=True)
class Detection:
    class_id: int
    score: float
    box: tuple[int, int, int, int]  # x, y, w, h in pixels


class HogPeopleDetector:
    """OpenCV's bundled HOG + linear SVM pedestrian detector (no download; person only)."""

    name = "opencv-hog-people"

    def __init__(self, min_score: float = 0.5):
        self.hog = cv2.HOGDescriptor()
        self.hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
        self.min_score = min_score

    def __call__(self, image: np.ndarray) -> list[Detection]:
        if image.shape[0] < 128 or image.shape[1] < 64:
            return []
        img8 = (np.clip(image, 0, 1) * 255).astype(np.uint8)
        rects, weights = self.hog.detectMultiScale(cv2.cvtColor(img8, cv2.COLOR_RGB2BGR), winStride=(8, 8), padding=(8, 8), scale=1.05)
        return [Detection(0, float(w), tuple(int(v) for v in r)) for r, w in zip(rects, np.ravel(weights)) if float(w) >= self.min_score]


class YoloDetector:
    """YOLOv8 through ultralytics, weights from a local file only."""

    def __init__(self, weights: str | Path, min_score: float = 0.5):
        weights = Path(weights)
        if not weights.is_file():
            raise FileNotFoundError(f"YOLOv8 weights {weights} not found: put the .pt file there, or leave dynamic_bank.weights unset for the HOG detector")
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise ImportError("dynamic_bank.weights needs ultralytics: pip install -e '.[detect]'") from exc
        self.model = YOLO(str(weights))
        self.name = f"yolov8:{weights.name}"
        self.min_score = min_score

    def __call__(self, image: np.ndarray) -> list[Detection]:
        img8 = (np.clip(image, 0, 1) * 255).astype(np.uint8)
        result = self.model.predict(img8[..., ::-1], classes=sorted(DYNAMIC_CLASSES), conf=self.min_score, verbose=False)[0]
        out = []
        for (x0, y0, x1, y1), cls, conf in zip(result.boxes.xyxy.tolist(), result.boxes.cls.tolist(), result.boxes.conf.tolist()):
            out.append(Detection(int(cls), float(conf), (int(x0), int(y0), int(x1 - x0), int(y1 - y0))))
        return out


def make_detector(weights: str | None, min_score: float):
    return YoloDetector(weights, min_score) if weights else HogPeopleDetector(min_score)
