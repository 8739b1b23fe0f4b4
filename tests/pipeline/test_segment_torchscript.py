"""The TorchScript adapter, with small scripted models made here (torchvision Mask R-CNN convention)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.segment_torchscript import (
    TorchScriptSegmentConfig,
    TorchScriptSegmenter,
    parse_class_map,
)
from grasplog.types import CameraCalibration, CameraIntrinsics, ColorImage, DepthImage, Observation


class ChannelSegmenter(torch.nn.Module):
    """Instance c = the pixels where colour channel c is bright; label c + 1, score 0.9 - 0.3 c."""

    def forward(self, images: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        image = images[0]
        masks: list[torch.Tensor] = []
        boxes: list[torch.Tensor] = []
        labels: list[int] = []
        scores: list[float] = []
        for c in range(3):
            m = image[c] > 0.5
            if bool(m.any()):
                yx = torch.nonzero(m)
                lo = yx.min(dim=0).values
                hi = yx.max(dim=0).values + 1
                boxes.append(torch.stack([lo[1], lo[0], hi[1], hi[0]]).float())
                masks.append(m.float()[None])
                labels.append(c + 1)
                scores.append(0.9 - 0.3 * c)
        if len(masks) == 0:
            h, w = image.shape[1], image.shape[2]
            return [
                {
                    "boxes": torch.zeros((0, 4)),
                    "labels": torch.zeros((0,), dtype=torch.long),
                    "scores": torch.zeros((0,)),
                    "masks": torch.zeros((0, 1, h, w)),
                }
            ]
        return [
            {
                "boxes": torch.stack(boxes),
                "labels": torch.tensor(labels, dtype=torch.long),
                "scores": torch.tensor(scores),
                "masks": torch.stack(masks),
            }
        ]


class TupleOutput(torch.nn.Module):
    """Returns what a scripted torchvision detector returns: (losses, detections)."""

    def __init__(self) -> None:
        super().__init__()
        self.inner = ChannelSegmenter()

    def forward(
        self, images: list[torch.Tensor]
    ) -> tuple[dict[str, torch.Tensor], list[dict[str, torch.Tensor]]]:
        return {}, self.inner(images)


class BatchHalfRes(torch.nn.Module):
    """Takes a 1×4×H×W batch (RGB + depth) and returns half-resolution masks of near pixels."""

    def forward(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        depth = batch[0, 3]
        near = ((depth > 0) & (depth < 0.55)).float()
        small = torch.nn.functional.avg_pool2d(near[None, None], 2)[0]
        return {
            "boxes": torch.zeros((1, 4)),
            "labels": torch.tensor([1]),
            "scores": torch.tensor([0.8]),
            "masks": small[None],
        }


def _save(module: torch.nn.Module, path: Path) -> Path:
    torch.jit.script(module).save(str(path))
    return path


def _observation() -> Observation:
    h, w = 48, 64
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[5:15, 5:25, 0] = 255  # red bar
    rgb[20:40, 30:50, 1] = 255  # green square
    rgb[30:46, 2:12, 2] = 200  # blue block
    depth = np.full((h, w), 600, np.uint16)
    depth[20:40, 30:50] = 500
    intr = CameraIntrinsics(width=w, height=h, fx=60.0, fy=60.0, cx=31.5, cy=23.5)
    return Observation(
        color=ColorImage(stamp_ns=7, pixels=rgb),
        depth=DepthImage(stamp_ns=7, raw=depth),
        calibration=CameraCalibration(color=intr, depth=intr),
    )


pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")

CLASS_MAP = ("__background__", "pen:long", "puck:solid", "bottle:plain")


def test_adapter_maps_boxes_labels_scores_masks(tmp_path: Path) -> None:
    path = _save(ChannelSegmenter(), tmp_path / "chan.pt")
    seg = TorchScriptSegmenter(
        TorchScriptSegmentConfig(path=str(path), class_map=CLASS_MAP, score_threshold=0.1), StageContext()
    )
    obs = _observation()
    dets = seg.segment(obs)
    assert (dets.width, dets.height, dets.stamp_ns) == (64, 48, 7)
    assert [d.class_name for d in dets] == ["pen", "puck", "bottle"]
    assert [d.subcategory for d in dets] == ["long", "solid", "plain"]
    assert [d.category for d in dets] == ["long", "circle", "columnar"]
    assert [d.instance_id for d in dets] == [1, 2, 3]
    assert dets.detections[0].bbox_px == (5, 5, 25, 15)
    assert int(dets.detections[1].mask.sum()) == 400
    assert dets.detections[1].mask[20:40, 30:50].all()
    name, sha = seg.model_info()[0]
    assert name == "segment.torchscript/chan"
    assert len(sha) == 64


def test_score_threshold_drops_low_scores(tmp_path: Path) -> None:
    path = _save(ChannelSegmenter(), tmp_path / "chan.pt")
    seg = TorchScriptSegmenter(
        TorchScriptSegmentConfig(path=str(path), class_map=CLASS_MAP, score_threshold=0.5), StageContext()
    )
    assert [d.score for d in seg.segment(_observation())] == pytest.approx([0.9, 0.6])


def test_tuple_output_and_json_sidecar(tmp_path: Path) -> None:
    path = _save(TupleOutput(), tmp_path / "maskrcnn.pt")
    (tmp_path / "maskrcnn.json").write_text(json.dumps({"class_map": list(CLASS_MAP)}))
    seg = TorchScriptSegmenter(TorchScriptSegmentConfig(path=str(path), score_threshold=0.1), StageContext())
    assert len(seg.segment(_observation())) == 3


def test_batch_input_with_depth_and_mask_resize(tmp_path: Path) -> None:
    path = _save(BatchHalfRes(), tmp_path / "near.pt")
    config = TorchScriptSegmentConfig(
        path=str(path), class_map=("__background__", "bottle:plain"), input_format="batch", with_depth=True
    )
    dets = TorchScriptSegmenter(config, StageContext()).segment(_observation())
    assert len(dets) == 1
    det = dets.detections[0]
    assert det.mask.shape == (48, 64)
    assert det.bbox_px == (30, 20, 50, 40)


def test_unmapped_label_is_an_error(tmp_path: Path) -> None:
    path = _save(ChannelSegmenter(), tmp_path / "chan.pt")
    seg = TorchScriptSegmenter(
        TorchScriptSegmentConfig(path=str(path), class_map=CLASS_MAP[:2], score_threshold=0.1), StageContext()
    )
    with pytest.raises(ModelError, match="label 2"):
        seg.segment(_observation())


def test_missing_path_file_or_class_map(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"segment\.path"):
        TorchScriptSegmenter(TorchScriptSegmentConfig(), StageContext())
    with pytest.raises(ModelError, match="does not exist"):
        TorchScriptSegmenter(TorchScriptSegmentConfig(path=str(tmp_path / "none.pt")), StageContext())
    path = _save(ChannelSegmenter(), tmp_path / "chan.pt")
    with pytest.raises(ConfigError, match="sidecar"):
        TorchScriptSegmenter(TorchScriptSegmentConfig(path=str(path)), StageContext())
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ModelError, match="TorchScript"):
        TorchScriptSegmenter(
            TorchScriptSegmentConfig(path=str(tmp_path / "junk.pt"), class_map=CLASS_MAP), StageContext()
        )


def test_parse_class_map() -> None:
    assert parse_class_map(["__background__", "hollow", "mug:with_handle"]) == (
        ("__background__", None),
        ("hollow", "hollow"),
        ("mug", "with_handle"),
    )
    with pytest.raises(ConfigError, match="subcategory"):
        parse_class_map(["bottle"])


def test_selected_by_the_segmenter_flag(tmp_path: Path) -> None:
    path = _save(ChannelSegmenter(), tmp_path / "chan.pt")
    config = apply_overrides(
        segmenter=f"torchscript:{path}",
        assignments=['segment.class_map=["__background__", "pen:long", "puck:solid", "bottle:plain"]'],
    )
    stage = config.stage("segment")
    assert stage.impl == "torchscript"
    assert stage.params.path == str(path)
    assert stage.params.class_map == CLASS_MAP
    seg = get_stage("segment", "torchscript").factory(stage.params, config.context)
    assert len(seg.segment(_observation())) == 2
