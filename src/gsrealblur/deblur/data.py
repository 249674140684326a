"""Training and test pairs for the deblurring model, from a packed manifest or a folder of pairs.

Training samples are random aligned crops with random flips and rot90 (the same transform for input and
target), optionally mixed with CutMix(-Dynamic), as float32 CHW sRGB in [0, 1]. A pair of our dataset
carries its render's coverage mask (``mask_path``: 255 where the render's alpha reaches ``score.hole_alpha``):
crops are drawn where the target has no hole (:meth:`PairCache.random_crop`), and where none can be, the crop's
mask travels with it so the loss skips the uncovered pixels. The decoded training
pairs stay uint8 (1 byte per channel) until a crop is cut: in memory (``cache: memory``) or as uint8
``.npy`` files read through memory maps (``cache: disk``), so host memory need not hold the split.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..io import atomic_path, file_sha256, read_image_uint8, uint8_to_float

CACHE_MODES = ("memory", "disk")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


# Tries for a hole-free crop of a pair with holes before the crop is taken with its mask (masked loss).
HOLE_FREE_TRIES = 20


@dataclass(frozen=True)
class PairRecord:
    name: str
    blurry: Path
    sharp: Path | None  # None: no ground truth (no-reference evaluation)
    mask: Path | None = None  # the sharp image's coverage (8-bit, 255 = covered); None: covered everywhere
    # the SHA-256 of the files' bytes, as the dataset manifest records them (blurry, sharp, mask); None: hashed when needed
    file_hashes: tuple[str | None, ...] | None = None

    def content_digest(self) -> str:
        """What the pair holds: its name and its files' SHA-256 (from the manifest, else hashed now)."""
        hashes = self.file_hashes
        if hashes is None:
            hashes = tuple(None if p is None else file_sha256(p) for p in (self.blurry, self.sharp, self.mask))
        return hashlib.sha256(json.dumps([self.name, *hashes]).encode()).hexdigest()


def pairs_digest(pairs: list[PairRecord]) -> str:
    """SHA-256 of a list of pairs in order (the order training samples them by): names and file contents."""
    h = hashlib.sha256()
    for p in pairs:
        h.update(p.content_digest().encode())
    return h.hexdigest()


def manifest_pairs(dataset_dir: str | Path, split: str) -> list[PairRecord]:
    """Kept full-image pairs of one split of a gs-realblur dataset folder."""
    dataset_dir = Path(dataset_dir)
    path = dataset_dir / "manifest.parquet"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: build the dataset first (snakemake --cores 2 results/dataset)")
    m = pd.read_parquet(path)
    rows = m[(m.kind == "pair") & m.kept & (m.split == split)].sort_values(["scene", "index"])
    has_mask = "mask_path" in m.columns  # datasets packed before coverage masks have none
    hashed = "sharp_sha256" in m.columns  # datasets packed before the fingerprint have no file hashes

    def hashes(r):
        return (r.blurry_sha256, r.sharp_sha256, r.mask_sha256 if isinstance(r.mask_path, str) else None) if hashed else None

    return [PairRecord(f"{r.scene}/{r.frame}", dataset_dir / r.blurry_path, dataset_dir / r.sharp_path,
                       dataset_dir / r.mask_path if has_mask and isinstance(r.mask_path, str) else None, hashes(r)) for r in rows.itertuples()]


def read_coverage(path: str | Path) -> np.ndarray:
    """A coverage mask file as bool (H, W): True where the sharp image is covered (pixel value >= 128)."""
    image = read_image_uint8(path)
    return image[..., 0] >= 128


def folder_pairs(blurry_dir: str | Path, sharp_dir: str | Path | None) -> list[PairRecord]:
    """Pairs matched by file name between two folders (``sharp_dir`` None: blurry images only)."""
    blurry_dir = Path(blurry_dir)
    if not blurry_dir.is_dir():
        raise FileNotFoundError(f"blurry folder {blurry_dir} not found")
    files = sorted(p for p in blurry_dir.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"no images in {blurry_dir}")
    if sharp_dir is None:
        return [PairRecord(str(p.relative_to(blurry_dir)), p, None) for p in files]
    sharp_dir = Path(sharp_dir)
    out, missing = [], []
    for p in files:
        q = sharp_dir / p.relative_to(blurry_dir)
        (out.append(PairRecord(str(p.relative_to(blurry_dir)), p, q)) if q.exists() else missing.append(q.name))
    if missing:
        raise FileNotFoundError(f"{len(missing)} blurry images in {blurry_dir} have no sharp counterpart in {sharp_dir} (e.g. {missing[0]})")
    return out


def to_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))


def augment(blurry: torch.Tensor, sharp: torch.Tensor, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random horizontal/vertical flips and rot90 applied identically to both (CHW; a coverage mask travels as
    an extra channel of ``sharp``)."""
    if rng.random() < 0.5:
        blurry, sharp = blurry.flip(-1), sharp.flip(-1)
    if rng.random() < 0.5:
        blurry, sharp = blurry.flip(-2), sharp.flip(-2)
    k = int(rng.integers(4))
    if k:
        blurry, sharp = torch.rot90(blurry, k, (-2, -1)), torch.rot90(sharp, k, (-2, -1))
    return blurry, sharp


def cached_image(source: str | Path, cache_dir: str | Path) -> np.ndarray:
    """``source`` decoded once to uint8 (H, W, 3) as ``cache_dir/<key>.npy``, returned as a read-only memory map.

    ``<key>`` hashes the resolved source path; ``<key>.json`` beside it records the source's size, mtime
    and the array's shape. A file whose record does not match the source (a rebuilt dataset), or does not
    load with that shape, is decoded again; both files are written to temporary names and renamed, so
    concurrent readers (training ranks) and killed jobs never see a partial one."""
    source, cache_dir = Path(source), Path(cache_dir)
    stat = source.stat()
    expected = {"source": str(source.resolve()), "bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns}
    key = hashlib.sha256(expected["source"].encode()).hexdigest()[:24]
    npy, meta = cache_dir / f"{key}.npy", cache_dir / f"{key}.json"
    try:
        info = json.loads(meta.read_text())
        if {k: info.get(k) for k in expected} == expected:
            image = np.load(npy, mmap_mode="r")
            if image.dtype == np.uint8 and list(image.shape) == info["shape"]:
                return image
    except (OSError, ValueError, KeyError, TypeError):  # missing, truncated or foreign: decode again
        pass
    image = read_image_uint8(source)
    with atomic_path(npy) as tmp:  # the temporary name ends in .npy, so np.save keeps it
        np.save(tmp, image)
    with atomic_path(meta) as tmp:
        tmp.write_text(json.dumps({**expected, "shape": list(image.shape)}))
    return np.load(npy, mmap_mode="r")


class MappedImage:
    """A uint8 (H, W, 3) image in a ``.npy`` file, sliced through a memory map opened per access.

    Holding no open map between accesses keeps no file descriptor per image: a train split of thousands of
    pairs would otherwise exhaust the process's descriptor limit (each ``np.load(mmap_mode="r")`` keeps one)."""

    def __init__(self, path: str | Path, shape: tuple[int, ...]):
        self.path, self.shape = Path(path), tuple(shape)
        self.nbytes = int(np.prod(self.shape))

    def __getitem__(self, key) -> np.ndarray:
        mapped = np.load(self.path, mmap_mode="r")
        try:
            return np.array(mapped[key])
        finally:
            del mapped


class PairCache:
    """Decoded training pairs as uint8 (H, W, 3) arrays; crops come out as float32 CHW in [0, 1].

    ``mode="memory"``: the arrays live in this process (``host_bytes()`` = their uint8 size).
    ``mode="disk"``: each image is decoded once into ``cache_dir`` (:func:`cached_image`) and read through
    a memory map: crops touch only their pages, which the OS may drop again (``host_bytes()`` = 0).
    Conversion to float happens after cropping and equals :func:`gsrealblur.io.read_image` bit for bit.
    Coverage masks (``PairRecord.mask``) are kept, as bool (H, W) in this process, only for pairs that have a
    hole; a fully covered pair keeps none."""

    def __init__(self, pairs: list[PairRecord], mode: str = "memory", cache_dir: str | Path | None = None):
        if not pairs:
            raise ValueError("no training pairs: the dataset's train split is empty (check the filter gates and pack.test_share)")
        if mode not in CACHE_MODES:
            raise ValueError(f"train_deblur.cache must be one of {', '.join(CACHE_MODES)}, not {mode!r}")
        if mode == "disk" and cache_dir is None:
            raise ValueError("train_deblur.cache is 'disk' but no cache folder was given")
        self.records = pairs
        self.mode = mode
        def mapped(path: Path) -> MappedImage:
            image = cached_image(path, cache_dir)  # decoded once, validated; its map is closed right after
            return MappedImage(image.filename, image.shape)

        load = read_image_uint8 if mode == "memory" else mapped
        self.images: list[tuple[np.ndarray, np.ndarray]] = []
        self.masks: list[np.ndarray | None] = []  # bool (H, W), True = covered; None: no hole
        for p in pairs:
            blurry, sharp = load(p.blurry), load(p.sharp)
            if blurry.shape != sharp.shape:
                raise ValueError(f"{p.blurry} {blurry.shape[:2]} and {p.sharp} {sharp.shape[:2]} differ in size: not an aligned pair")
            self.images.append((blurry, sharp))
            covered = read_coverage(p.mask) if p.mask is not None else None
            if covered is not None and covered.shape != sharp.shape[:2]:
                raise ValueError(f"{p.mask} {covered.shape} and {p.sharp} {sharp.shape[:2]} differ in size: not that image's coverage mask")
            self.masks.append(None if covered is None or covered.all() else covered)

    def __len__(self) -> int:
        return len(self.images)

    def shape(self, i: int) -> tuple[int, int]:
        """(H, W) of pair ``i``."""
        return self.images[i][0].shape[:2]

    def crop(self, i: int, y: int, x: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The aligned box (x, y, w, h) of pair ``i`` as float32 CHW tensors in [0, 1]."""
        return tuple(uint8_to_float(torch.from_numpy(np.array(img[y : y + h, x : x + w].transpose(2, 0, 1), order="C")))
                     for img in self.images[i])

    def crop_mask(self, i: int, y: int, x: int, h: int, w: int) -> torch.Tensor | None:
        """Coverage of the box as float32 (1, h, w) (1 covered, 0 hole), or None when the box has no hole."""
        mask = self.masks[i]
        if mask is None:
            return None
        box = mask[y : y + h, x : x + w]
        return None if box.all() else torch.from_numpy(box.astype(np.float32))[None]

    def random_crop(self, crop: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """A random pair, then a random aligned ``crop`` x ``crop`` box of it (smaller images: all of it), and the
        box's coverage (:meth:`crop_mask`). A pair with holes gets up to :data:`HOLE_FREE_TRIES` boxes until one
        has none; if none does, the most covered of them comes with its mask. (A pair without holes draws
        exactly as before.)"""
        i = int(rng.integers(len(self.images)))
        h, w = self.shape(i)
        ch, cw = min(crop, h), min(crop, w)
        y, x = int(rng.integers(h - ch + 1)), int(rng.integers(w - cw + 1))
        if self.masks[i] is not None:
            best, best_covered = (y, x), -1
            for k in range(HOLE_FREE_TRIES):
                if k:
                    y, x = int(rng.integers(h - ch + 1)), int(rng.integers(w - cw + 1))
                covered = int(np.count_nonzero(self.masks[i][y : y + ch, x : x + cw]))
                if covered > best_covered:
                    best, best_covered = (y, x), covered
                if covered == ch * cw:
                    break
            y, x = best
        return (*self.crop(i, y, x, ch, cw), self.crop_mask(i, y, x, ch, cw))

    def stored_bytes(self) -> int:
        """uint8 bytes of all decoded images (in memory or in the disk cache)."""
        return sum(img.nbytes for pair in self.images for img in pair)

    def host_bytes(self) -> int:
        """Bytes of decoded pixels this process holds in its own memory: the uint8 images in memory mode,
        0 in disk mode (memory-mapped pages belong to the OS page cache, which drops them under pressure),
        plus the coverage masks of pairs with holes (1 byte per pixel, both modes)."""
        masks = sum(m.nbytes for m in self.masks if m is not None)
        return (self.stored_bytes() if self.mode == "memory" else 0) + masks
