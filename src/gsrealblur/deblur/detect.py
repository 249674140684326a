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
    """OpenCV's bundled HOG + linear SVM pedestrian detector (Dalal-Triggs, 64x128 window; no download).

    It finds upright, mostly whole people, and nothing else: of the nine dynamic classes only ``person``
    (``classes``). Measured on the tests' Lund street photos: the walker of ``people/01.jpg`` (1024x768, a
    73x146 px person) scores 2.64 sharp and 2.30 under a 5 px motion blur, the group of ``images/24.jpg``
    (800x600) 1.4-1.6 under 0-13 px of blur; a person barely above the 64x128 window is lost under blur, a
    head-and-shoulder portrait (scikit-image's astronaut) is not found, and a car wheel in ``images/28.jpg``
    scored 1.15 (a false positive the default ``min_score`` 0.5 keeps)."""

    name = "opencv-hog-people"
    classes = (0,)  # COCO ids it can report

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


YOLO_ARCHITECTURE = "yolov8n.yaml"  # dynamic_bank.architecture's default: ultralytics' bundled YOLOv8-n model yaml
YOLO_CONVERT = ("on a machine where you trust the official checkpoint (ultralytics' yolov8n.pt / yolov8s.pt / ...): python -c "
                "\"import torch; from ultralytics import YOLO; torch.save(YOLO('yolov8n.pt').model.float().state_dict(), "
                "'models/yolov8n.state_dict.pt')\" and set dynamic_bank.architecture to the matching yaml (yolov8n.yaml, ...)")


class YoloDetector:
    """YOLOv8 through ultralytics: the network from a model yaml (``architecture``: ultralytics' bundled
    ``yolov8n.yaml``, ``yolov8s.yaml``, ... or a local yaml file), its weights from a local state-dict file.

    An ultralytics ``.pt`` is a full pickle of the model object (loading it runs code) and is refused
    with a message naming the file and the one-time conversion (:data:`YOLO_CONVERT`); the state dict is
    read with ``torch.load(weights_only=True)`` (:func:`gsrealblur.metrics.load_state_dict_file`).
    Ultralytics runs offline (``YOLO_OFFLINE=1`` is set before it is imported: no online check, no
    telemetry, no download); it still writes its settings file to its config folder (``YOLO_CONFIG_DIR``).
    """

    classes = tuple(sorted(DYNAMIC_CLASSES))  # COCO ids it can report (it is asked for these only)

    def __init__(self, weights: str | Path, min_score: float = 0.5, architecture: str = YOLO_ARCHITECTURE):
        from ..metrics import load_weights_into

        weights = Path(weights)
        if not weights.is_file():
            raise FileNotFoundError(f"YOLOv8 weights {weights} not found (dynamic_bank.weights): make the state-dict file once, "
                                    f"{YOLO_CONVERT}; or leave dynamic_bank.weights unset for the HOG detector")
        if "://" in str(architecture):
            raise ValueError(f"dynamic_bank.architecture {architecture!r}: a bundled model yaml name or a local file, never a URL")
        import os

        os.environ["YOLO_OFFLINE"] = "true"  # read once, when ultralytics is first imported
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise ImportError("dynamic_bank.weights needs ultralytics: pip install -e '.[detect]'") from exc
        try:
            self.model = YOLO(str(architecture), task="detect")  # built from the yaml, randomly initialised
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"dynamic_bank.architecture {architecture!r}: no such model yaml in ultralytics or on disk ({exc})") from exc
        load_weights_into(self.model.model, weights, "dynamic_bank.weights", YOLO_CONVERT, f"the {architecture} network")
        self.model.model.eval()
        self.name = f"yolov8:{weights.name}"
        self.min_score = min_score

    def __call__(self, image: np.ndarray) -> list[Detection]:
        img8 = np.ascontiguousarray((np.clip(image, 0, 1) * 255).astype(np.uint8)[..., ::-1])  # ultralytics takes BGR arrays
        result = self.model.predict(img8, classes=list(self.classes), conf=self.min_score, verbose=False)[0]
        out = []
        for (x0, y0, x1, y1), cls, conf in zip(result.boxes.xyxy.tolist(), result.boxes.cls.tolist(), result.boxes.conf.tolist()):
            out.append(Detection(int(cls), float(conf), (int(x0), int(y0), int(x1 - x0), int(y1 - y0))))
        return out


def make_detector(weights: str | None, min_score: float, architecture: str = YOLO_ARCHITECTURE):
    """YOLOv8 (``architecture`` + the state-dict file ``weights``) when weights are configured, else the HOG people detector."""
    return YoloDetector(weights, min_score, architecture) if weights else HogPeopleDetector(min_score)
