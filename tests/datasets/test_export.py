"""Dataset export: folder layout, labels, and COCO JSON that decodes to the truth masks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from grasplog.datasets import make_scene
from grasplog.datasets.export import COCO_CATEGORIES, decode_rle, encode_rle, export_dataset
from grasplog.errors import DatasetError
from grasplog.types import SUBCATEGORIES


def _reference_decode(rle: dict[str, Any]) -> np.ndarray:
    """An independent reading of the COCO API's string RLE (rleFrString + rleDecode)."""
    h, w = rle["size"]
    s = rle["counts"]
    counts: list[int] = []
    p = 0
    while p < len(s):
        x = k = 0
        while True:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << 5 * k
            p += 1
            k += 1
            if not c & 0x20:
                if c & 0x10:
                    x |= -1 << 5 * k
                break
        counts.append(x + (counts[-2] if len(counts) > 2 else 0))
    flat = []
    value = 0
    for n in counts:
        flat += [value] * n
        value ^= 1
    return np.array(flat, bool).reshape(w, h).T


@settings(max_examples=40, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_rle_round_trip(mask: np.ndarray) -> None:
    rle = encode_rle(mask)
    assert np.array_equal(decode_rle(rle), mask)
    assert np.array_equal(_reference_decode(rle), mask)


def test_rle_known_value() -> None:
    # Column-major runs of a 3×3 mask with the centre set: 4 zeros, 1 one, 4 zeros.
    mask = np.zeros((3, 3), bool)
    mask[1, 1] = True
    rle = encode_rle(mask)
    assert rle == {"size": [3, 3], "counts": "414"}
    assert np.array_equal(decode_rle({"size": [3, 3], "counts": [4, 1, 4]}), mask)
    with pytest.raises(DatasetError):
        decode_rle({"size": [3, 3], "counts": [4, 1]})


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    scenes = [make_scene(seed=s, preset=p) for s, p in ((0, "stacked"), (1, "isolated"), (2, "tools"))]
    root = export_dataset(scenes, tmp_path_factory.mktemp("export") / "ds")
    return root, scenes


def test_layout_and_manifest(exported: tuple[Path, list[Any]]) -> None:
    root, scenes = exported
    manifest = json.loads((root / "dataset.json").read_text())
    assert manifest["format"] == "grasplog-synthetic"
    assert len(manifest["scenes"]) == len(scenes)
    for folder in ("images", "depth", "depth_clean", "backgrounds", "masks", "labels"):
        assert len(list((root / folder).iterdir())) == len(scenes), folder
    rgb = cv2.imread(str(root / "images" / "000000.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    assert np.array_equal(rgb, scenes[0].observation.color.pixels)
    depth = cv2.imread(str(root / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    assert np.array_equal(depth, scenes[0].observation.depth.raw)
    masks = cv2.imread(str(root / "masks" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(masks, scenes[0].instance_ids)
    labels = json.loads((root / "labels" / "000000.json").read_text())
    assert [o["kind"] for o in labels["objects"]] == [t.kind for t in scenes[0].truth]
    first = labels["objects"][0]["grasps"][0]
    assert first["angle_rad"] == scenes[0].truth[0].grasps[0].angle_rad
    clean = (
        cv2.imread(str(root / "depth_clean" / "000000.png"), cv2.IMREAD_UNCHANGED)
        * labels["clean_depth_unit_m"]
    )
    assert np.allclose(clean, scenes[0].clean_depth_m, atol=6e-5)


def test_coco_masks_decode_to_truth(exported: tuple[Path, list[Any]]) -> None:
    root, scenes = exported
    coco = json.loads((root / "annotations" / "instances.json").read_text())
    assert [c["name"] for c in coco["categories"]] == list(SUBCATEGORIES)
    names = {c["id"]: c for c in coco["categories"]}
    by_image: dict[int, list[dict[str, Any]]] = {}
    for ann in coco["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    for image, scene in zip(coco["images"], scenes, strict=True):
        anns = by_image[image["id"]]
        visible = [t for t in scene.truth if t.mask.any()]
        assert len(anns) == len(visible)
        for ann, truth in zip(anns, visible, strict=True):
            mask = _reference_decode(ann["segmentation"])
            assert np.array_equal(mask, truth.mask)
            assert ann["area"] == int(truth.mask.sum())
            assert names[ann["category_id"]]["name"] == truth.subcategory
            assert names[ann["category_id"]]["supercategory"] == truth.category
            x, y, w, h = ann["bbox"]
            assert mask[y : y + h, x : x + w].sum() == mask.sum()
    assert len(COCO_CATEGORIES) == 7


def test_export_is_byte_reproducible(tmp_path: Path) -> None:
    scenes = [make_scene(seed=9, preset="isolated")]
    a = export_dataset(scenes, tmp_path / "a")
    b = export_dataset(scenes, tmp_path / "b")
    for path in sorted(p for p in a.rglob("*") if p.is_file()):
        assert path.read_bytes() == (b / path.relative_to(a)).read_bytes(), path


def test_refuses_a_folder_with_other_files(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError):
        export_dataset([], tmp_path)
