"""CelebA reader: official layout on a tiny generated fixture, the full 202,599-row files, errors, crops, cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from model.image.celeba import (
    CELEBA_ATTRIBUTES,
    CelebAConfig,
    CelebAError,
    decode_image,
    load_celeba,
    read_attributes,
    read_partition,
)


def make_layout(root: Path, n: int = 6, sizes=((80, 96), (96, 70), (178, 218))) -> np.ndarray:
    """Write n JPEGs (varied sizes) plus the two official text files; returns the attrs in {-1, 1}."""
    rng = np.random.default_rng(0)
    (root / "images").mkdir(parents=True)
    vals = rng.choice([-1, 1], size=(n, 40))
    rows = []
    for i in range(n):
        w, h = sizes[i % len(sizes)]
        arr = np.zeros((h, w, 3), np.uint8)
        arr[...] = (40 * i) % 255
        arr[h // 2 - 4 : h // 2 + 4, w // 2 - 4 : w // 2 + 4] = 255  # bright centre square
        Image.fromarray(arr).save(root / "images" / f"{i + 1:06d}.jpg", quality=95)
        rows.append(f"{i + 1:06d}.jpg " + " ".join(f"{v:2d}" for v in vals[i]))
    (root / "list_attr_celeba.txt").write_text(f"{n}\n" + " ".join(CELEBA_ATTRIBUTES) + " \n" + "\n".join(rows) + "\n")
    parts = [f"{i + 1:06d}.jpg {0 if i < n - 2 else 1}" for i in range(n)]
    (root / "list_eval_partition.txt").write_text("\n".join(parts) + "\n")
    return vals


def test_reads_official_layout_and_maps_attributes(tmp_path):
    vals = make_layout(tmp_path / "celeba")
    cfg = CelebAConfig(str(tmp_path / "celeba"), split="train", cache_dir=str(tmp_path / "cache"), workers=1)
    s = load_celeba(cfg)
    assert s.images.shape == (4, 3, 64, 64) and s.images.dtype == torch.uint8
    assert s.attribute_names == list(CELEBA_ATTRIBUTES)
    assert torch.equal(s.attrs, torch.from_numpy((vals[:4] > 0).astype(np.float32)))
    assert s.ids == [f"{i:06d}.jpg" for i in range(1, 5)]
    valid = load_celeba(CelebAConfig(str(tmp_path / "celeba"), split="valid", cache_dir=str(tmp_path / "cache")))
    assert len(valid) == 2


def test_cache_is_reused_and_workers_match_serial(tmp_path):
    make_layout(tmp_path / "celeba", n=70)
    root, cache = str(tmp_path / "celeba"), tmp_path / "cache"
    a = load_celeba(CelebAConfig(root, split="all", cache_dir=str(cache), workers=2))
    files = list(cache.iterdir())
    assert len(files) == 1
    b = load_celeba(CelebAConfig(root, split="all", cache_dir=str(cache), workers=1))
    assert torch.equal(a.images, b.images)
    assert list(cache.iterdir()) == files


def test_crop_recipes(tmp_path):
    make_layout(tmp_path / "c", n=3)
    path = str(tmp_path / "c" / "images" / "000003.jpg")  # 178 x 218
    square = decode_image(path, "square")
    c148 = decode_image(path, "center148")
    assert square.shape == c148.shape == (3, 64, 64)
    # the bright centre square covers more of the output when the crop is tighter
    assert (c148 > 200).sum() > (square > 200).sum() > 0
    with pytest.raises(CelebAError, match="crop"):
        CelebAConfig(str(tmp_path), crop="wide")


def test_missing_and_unreadable_images_are_named(tmp_path):
    make_layout(tmp_path / "c", n=3)
    (tmp_path / "c" / "images" / "000002.jpg").unlink()
    with pytest.raises(CelebAError, match="000002.jpg: image file not found"):
        load_celeba(CelebAConfig(str(tmp_path / "c"), split="all", cache_dir=str(tmp_path / "x"), workers=1))
    (tmp_path / "c" / "images" / "000002.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(CelebAError, match="000002.jpg: unreadable image"):
        load_celeba(CelebAConfig(str(tmp_path / "c"), split="all", cache_dir=str(tmp_path / "x"), workers=1))


def test_malformed_text_files_name_file_and_line(tmp_path):
    make_layout(tmp_path / "c", n=3)
    attr = tmp_path / "c" / "list_attr_celeba.txt"
    lines = attr.read_text().splitlines()
    attr.write_text("\n".join([*lines[:3], lines[3].replace(" 1", " 2", 1), *lines[4:]]) + "\n")
    with pytest.raises(CelebAError, match=r"list_attr_celeba.txt:4: attribute values must be -1 or 1"):
        read_attributes(attr)
    attr.write_text("\n".join(["5", *lines[1:]]) + "\n")
    with pytest.raises(CelebAError, match="line 1 says 5 images but the file has 3 rows"):
        read_attributes(attr)
    part = tmp_path / "c" / "list_eval_partition.txt"
    part.write_text("000001.jpg 0\n000002.jpg 7\n")
    with pytest.raises(CelebAError, match=r"list_eval_partition.txt:2"):
        read_partition(part)
    with pytest.raises(CelebAError, match="attribute file not found"):
        read_attributes(tmp_path / "nope.txt")


def test_full_release_row_count(tmp_path):
    """The official files carry 202,599 rows (162,770 / 19,867 / 19,962); both readers take them."""
    n = 202_599
    row = " ".join(["-1"] * 20 + [" 1"] * 20)
    names = [f"{i:06d}.jpg" for i in range(1, n + 1)]
    (tmp_path / "list_attr_celeba.txt").write_text(
        f"{n}\n" + " ".join(CELEBA_ATTRIBUTES) + "\n" + "".join(f"{f} {row}\n" for f in names)
    )
    bounds = (162_770, 162_770 + 19_867)
    (tmp_path / "list_eval_partition.txt").write_text(
        "".join(f"{f} {0 if i < bounds[0] else 1 if i < bounds[1] else 2}\n" for i, f in enumerate(names))
    )
    got_names, files, values = read_attributes(tmp_path / "list_attr_celeba.txt")
    part = read_partition(tmp_path / "list_eval_partition.txt")
    assert len(files) == n and values.shape == (n, 40) and values[:, 20:].all() and not values[:, :20].any()
    counts = np.bincount(list(part.values()))
    assert counts.tolist() == [162_770, 19_867, 19_962]


@pytest.mark.realdata
def test_shared_faces(celeba_root, tmp_path):
    s = load_celeba(CelebAConfig(str(celeba_root), split="valid", max_samples=32, cache_dir=str(tmp_path)))
    assert s.images.shape == (32, 3, 64, 64)
    assert s.attribute_names == list(CELEBA_ATTRIBUTES)
    assert set(s.attrs.unique().tolist()) <= {0.0, 1.0}
    assert 20 < float(s.images.float().mean()) < 235
