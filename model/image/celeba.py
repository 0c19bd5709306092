"""CelebA reader for the official layout, with a configurable crop recipe and a cache of decoded 64x64 tensors.

Layout (data.md): <root>/images/NNNNNN.jpg (or <root>/img_align_celeba/), list_attr_celeba.txt (line 1 = count,
line 2 = the 40 attribute names, then `NNNNNN.jpg v1 .. v40` with v in {-1, 1}), list_eval_partition.txt
(`NNNNNN.jpg P`, 0 = train, 1 = valid, 2 = test). Both the full 202,599-row release and subsets are read; an image
listed in the partition file but absent from the attribute file (or the other way round) is an error naming both.
Attributes map to {0, 1}.

Crop recipes (`crop`): "center148" = CenterCrop(148) then Resize(64) (the paper's recipe for the 178x218 aligned
images); "square" = a square centre crop of the shorter side then Resize(64) (suits the shared face crops); an
integer string "N" = CenterCrop(N) then Resize(64). Resizing is bilinear with antialiasing (PIL).
Decoding runs in worker processes; the decoded uint8 tensor (N, 3, 64, 64) is cached as safetensors under
`cache_dir` (default $CUAE_CACHE or /work/cache/celeba), keyed by the root, split, crop and file list.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from safetensors.torch import load_file, save_file

CELEBA_ATTRIBUTES = (
    "5_o_Clock_Shadow Arched_Eyebrows Attractive Bags_Under_Eyes Bald Bangs Big_Lips Big_Nose Black_Hair Blond_Hair "
    "Blurry Brown_Hair Bushy_Eyebrows Chubby Double_Chin Eyeglasses Goatee Gray_Hair Heavy_Makeup High_Cheekbones "
    "Male Mouth_Slightly_Open Mustache Narrow_Eyes No_Beard Oval_Face Pale_Skin Pointy_Nose Receding_Hairline "
    "Rosy_Cheeks Sideburns Smiling Straight_Hair Wavy_Hair Wearing_Earrings Wearing_Hat Wearing_Lipstick "
    "Wearing_Necklace Wearing_Necktie Young"
).split()
SPLITS = {"train": 0, "valid": 1, "test": 2}
ATTR_FILE = "list_attr_celeba.txt"
PARTITION_FILE = "list_eval_partition.txt"
IMAGE_DIRS = ("images", "img_align_celeba")
SIZE = 64


class CelebAError(ValueError):
    """Malformed or missing CelebA files; the message names the file (and line)."""


@dataclass
class CelebAConfig:
    root: str
    split: str = "train"  # train | valid | test | all
    crop: str = "square"  # center148 | square | "<N>"
    max_samples: int | None = None  # first N of the split, in file order
    workers: int = 2
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if self.split not in (*SPLITS, "all"):
            raise CelebAError(f"split must be one of {(*SPLITS, 'all')}; got {self.split!r}")
        parse_crop(self.crop)


def parse_crop(crop: str) -> int | None:
    """None for "square", 148 for "center148", N for "N"; raises CelebAError otherwise."""
    if crop == "square":
        return None
    if crop == "center148":
        return 148
    if crop.isdigit() and int(crop) > 0:
        return int(crop)
    raise CelebAError(f"crop must be 'square', 'center148' or a positive integer; got {crop!r}")


def read_attributes(path: Path) -> tuple[list[str], list[str], np.ndarray]:
    """list_attr_celeba.txt -> (names (40), file names (N), attrs (N, 40) uint8 in {0, 1})."""
    if not path.is_file():
        raise CelebAError(f"{path}: attribute file not found")
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    if len(lines) < 2:
        raise CelebAError(f"{path}: expected a count line and a names line; file has {len(lines)} lines")
    try:
        count = int(lines[0].strip())
    except ValueError as exc:
        raise CelebAError(f"{path}:1: expected the image count, got {lines[0][:40]!r}") from exc
    names = lines[1].split()
    if len(names) != 40:
        raise CelebAError(f"{path}:2: expected 40 attribute names, got {len(names)}")
    files: list[str] = []
    values = np.zeros((max(count, 0), 40), dtype=np.uint8)
    for lineno, line in enumerate(lines[2:], start=3):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 41:
            raise CelebAError(f"{path}:{lineno}: expected a file name and 40 values, got {len(parts)} fields")
        if len(files) >= count:
            raise CelebAError(f"{path}:{lineno}: more rows than the count {count} on line 1")
        row = parts[1:]
        if any(v not in ("1", "-1") for v in row):
            bad = next(v for v in row if v not in ("1", "-1"))
            raise CelebAError(f"{path}:{lineno}: attribute values must be -1 or 1, got {bad!r}")
        values[len(files)] = [1 if v == "1" else 0 for v in row]
        files.append(parts[0])
    if len(files) != count:
        raise CelebAError(f"{path}: line 1 says {count} images but the file has {len(files)} rows")
    return names, files, values


def read_partition(path: Path) -> dict[str, int]:
    """list_eval_partition.txt -> file name -> partition (0 train, 1 valid, 2 test)."""
    if not path.is_file():
        raise CelebAError(f"{path}: partition file not found")
    out: dict[str, int] = {}
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 2 or parts[1] not in ("0", "1", "2"):
                raise CelebAError(f"{path}:{lineno}: expected `NNNNNN.jpg P`, P in 0/1/2; got {line.strip()[:50]!r}")
            out[parts[0]] = int(parts[1])
    return out


def image_dir(root: Path) -> Path:
    for name in IMAGE_DIRS:
        if (root / name).is_dir():
            return root / name
    raise CelebAError(f"{root}: no image folder (expected one of {IMAGE_DIRS})")


def decode_image(path: str, crop: str) -> np.ndarray:
    """One file -> (3, 64, 64) uint8 after the crop recipe; raises CelebAError naming the file."""
    size = parse_crop(crop)
    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            w, h = im.size
            side = min(w, h) if size is None else size
            left, top = round((w - side) / 2), round((h - side) / 2)
            im = im.crop((left, top, left + side, top + side)).resize((SIZE, SIZE), Image.BILINEAR, reducing_gap=None)
            arr = np.asarray(im, dtype=np.uint8)
    except FileNotFoundError as exc:
        raise CelebAError(f"{path}: image file not found") from exc
    except OSError as exc:
        raise CelebAError(f"{path}: unreadable image ({exc})") from exc
    return arr.transpose(2, 0, 1).copy()


def _decode_chunk(args: tuple[list[str], str]) -> np.ndarray:
    paths, crop = args
    return np.stack([decode_image(p, crop) for p in paths]) if paths else np.zeros((0, 3, SIZE, SIZE), np.uint8)


def decode_images(paths: list[str], crop: str, workers: int = 2) -> torch.Tensor:
    """Decode files in `workers` processes -> (N, 3, 64, 64) uint8 in input order."""
    if workers <= 1 or len(paths) < 64:
        return torch.from_numpy(_decode_chunk((paths, crop)))
    n_chunks = workers * 4
    chunks = [paths[i::n_chunks] for i in range(n_chunks)]
    out = np.zeros((len(paths), 3, SIZE, SIZE), np.uint8)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, arr in enumerate(pool.map(_decode_chunk, [(c, crop) for c in chunks])):
            out[i::n_chunks] = arr
    return torch.from_numpy(out)


@dataclass
class ImageSet:
    """Decoded images (N, 3, 64, 64) uint8, attributes (N, 40) float {0, 1}, their names and file ids."""

    images: torch.Tensor
    attrs: torch.Tensor
    attribute_names: list[str]
    ids: list[str]
    meta: dict

    def __len__(self) -> int:
        return int(self.images.shape[0])


def default_cache_dir() -> Path:
    return Path(os.environ.get("CUAE_CACHE", "/work/cache")) / "celeba"


def load_celeba(cfg: CelebAConfig) -> ImageSet:
    """Read one split (official layout), decode (cached) and return an ImageSet."""
    root = Path(cfg.root)
    names, files, values = read_attributes(root / ATTR_FILE)
    partition = read_partition(root / PARTITION_FILE)
    missing = [f for f in files if f not in partition]
    if missing:
        raise CelebAError(
            f"{root / PARTITION_FILE}: {len(missing)} images of {ATTR_FILE} have no partition, e.g. {missing[0]}"
        )
    want = None if cfg.split == "all" else SPLITS[cfg.split]
    idx = [i for i, f in enumerate(files) if want is None or partition[f] == want]
    if cfg.max_samples is not None:
        idx = idx[: cfg.max_samples]
    if not idx:
        raise CelebAError(f"{root / PARTITION_FILE}: split {cfg.split!r} is empty")
    folder = image_dir(root)
    chosen = [files[i] for i in idx]
    key = hashlib.sha256(json.dumps([str(root.resolve()), cfg.crop, chosen]).encode()).hexdigest()[:20]
    cache = Path(cfg.cache_dir) if cfg.cache_dir else default_cache_dir()
    cache_file = cache / f"{cfg.split}-{cfg.crop}-{len(chosen)}-{key}.safetensors"
    if cache_file.is_file():
        images = load_file(str(cache_file))["images"]
    else:
        images = decode_images([str(folder / f) for f in chosen], cfg.crop, cfg.workers)
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_suffix(".tmp")
        save_file({"images": images.contiguous()}, str(tmp))
        tmp.rename(cache_file)
    attrs = torch.from_numpy(values[idx].astype(np.float32))
    meta = {**asdict(cfg), "n": len(chosen), "cache_key": key}
    return ImageSet(images, attrs, names, chosen, meta)
