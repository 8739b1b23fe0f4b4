"""`grasplog plan` on the real captures, its input checks, RESULT.json, overlay and determinism."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from grasplog import topics
from grasplog.cli import main
from grasplog.errors import InputError
from grasplog.pipeline.camera_file import load_camera_json, load_frame
from grasplog.pipeline.config import default_config
from grasplog.pipeline.core import Pipeline
from grasplog.pipeline.single import plan_frame
from grasplog.types import Detection

DATA = Path(__file__).resolve().parents[1] / "data" / "6dof_graspnet_demo"
CAMERA = DATA / "camera.json"
OBJECT_KEYS = {"id", "category", "subcategory", "score", "bbox_px", "mask_area_px", "depth_m", "grasp"}
GRASP_KEYS = {"center_px", "angle_rad", "width_m", "position_camera_m", "feasible"}


def _inputs(name: str) -> dict[str, str]:
    return {
        "rgb_path": str(DATA / f"{name}_color.png"),
        "depth_path": str(DATA / f"{name}_depth_mm.png"),
        "camera_path": str(CAMERA),
    }


def _object_pixels(name: str) -> np.ndarray:
    data = np.load(DATA / f"{name}.DERIVED_plain.npz", allow_pickle=False)
    K, pc = data["intrinsics_matrix"], data["smoothed_object_pc"]
    u = np.round(pc[:, 0] / pc[:, 2] * K[0, 0] + K[0, 2]).astype(int)
    v = np.round(pc[:, 1] / pc[:, 2] * K[1, 1] + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    cloud = np.zeros((480, 640), dtype=np.uint8)
    cloud[v[ok], u[ok]] = 1
    # The cloud is sparse where depth is missing: close it into a silhouette.
    return cv2.morphologyEx(cloud, cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8)) > 0


@pytest.mark.parametrize("name", ["blue_mug", "cheezit"])
def test_real_capture_object_and_grasp_on_it(name: str, tmp_path: Path) -> None:
    out = tmp_path / "result.json"
    overlay = tmp_path / "overlay.png"
    result = plan_frame(**_inputs(name), config=default_config(), out_json=str(out), overlay_png=str(overlay))
    assert json.loads(out.read_text()) == result
    silhouette = _object_pixels(name)
    assert len(result["objects"]) == 1
    obj = result["objects"][0]
    assert set(obj) == OBJECT_KEYS
    assert obj["category"] == "columnar"
    assert result["target_id"] == obj["id"]
    x0, y0, x1, y1 = obj["bbox_px"]
    ys, xs = np.nonzero(silhouette)
    # The box covers the object's own point cloud (a few px of slack for the mask edge).
    assert x0 <= xs.min() + 4
    assert y0 <= ys.min() + 4
    assert x1 >= xs.max() - 4
    assert y1 >= ys.max() - 4
    assert 0.3 < obj["depth_m"] < 0.7
    grasp = obj["grasp"]
    assert set(grasp) == GRASP_KEYS
    u, v = grasp["center_px"]
    assert silhouette[round(v), round(u)], "the grasp centre is on the object"
    assert grasp["position_camera_m"][2] == pytest.approx(obj["depth_m"], rel=0.05)


@pytest.mark.parametrize("name", ["blue_mug", "cheezit"])
def test_real_capture_grasp_is_feasible(name: str) -> None:
    # The opening is measured on the object's 3-D points: seen obliquely the cereal box is
    # ~115 mm wide in the image plane but 60 mm thick; the mug is held at its handle.
    result = plan_frame(**_inputs(name), config=default_config())
    grasp = result["objects"][0]["grasp"]
    assert grasp["feasible"] is True
    assert 0.01 < grasp["width_m"] <= 0.08


def test_without_extrinsics_locate_and_plan_are_skipped() -> None:
    result = plan_frame(**_inputs("blue_mug"), config=default_config())
    assert set(result["skipped"]) == {"locate", "plan"}
    assert "extrinsics" in result["skipped"]["locate"]


def test_with_extrinsics_locate_runs(tmp_path: Path) -> None:
    cam = json.loads(CAMERA.read_text())
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.5]
    cam["T_base_from_camera"] = T.tolist()
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(cam))
    calib = load_camera_json(path)
    assert calib.has_extrinsics
    assert np.array_equal(calib.T_base_from_camera(), T)
    result = plan_frame(**{**_inputs("blue_mug"), "camera_path": str(path)}, config=default_config())
    assert "locate" not in result["skipped"]


def test_npy_depth_in_metres_with_nan_gives_the_same_objects(tmp_path: Path) -> None:
    data = np.load(DATA / "blue_mug.DERIVED_plain.npz", allow_pickle=False)
    npy = tmp_path / "depth.npy"
    np.save(npy, data["depth"])
    from_png = plan_frame(**_inputs("blue_mug"), config=default_config())
    from_npy = plan_frame(**{**_inputs("blue_mug"), "depth_path": str(npy)}, config=default_config())
    assert len(from_npy["objects"]) == len(from_png["objects"]) == 1
    a, b = from_npy["objects"][0], from_png["objects"][0]
    assert a["category"] == b["category"]
    assert abs(a["depth_m"] - b["depth_m"]) < 0.002
    assert np.abs(np.array(a["bbox_px"]) - np.array(b["bbox_px"])).max() <= 4


def test_overlay_draws_on_the_image(tmp_path: Path) -> None:
    overlay = tmp_path / "o.png"
    plan_frame(**_inputs("blue_mug"), config=default_config(), overlay_png=str(overlay))
    drawn = cv2.imread(str(overlay))
    original = cv2.imread(str(DATA / "blue_mug_color.png"))
    assert drawn.shape == original.shape
    changed = np.any(drawn != original, axis=2)
    assert 0.02 < changed.mean() < 0.3


def test_cli_plan_prints_and_writes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["plan", "--rgb", _inputs("blue_mug")["rgb_path"], "--depth", _inputs("blue_mug")["depth_path"]]
    assert main([*args, "--camera", str(CAMERA)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["target_id"] == 1
    assert main([*args, "--camera", str(CAMERA), "--set", "segment.min_area_px=50000"]) == 0
    assert json.loads(capsys.readouterr().out)["objects"] == []


def _bad_camera(tmp_path: Path, text: str) -> str:
    path = tmp_path / "cam.json"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("camera_text", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"width": 640}', "lacks height"),
        (json.dumps({**json.loads(CAMERA.read_text()), "focal": 1}), "unknown key"),
        (json.dumps({**json.loads(CAMERA.read_text()), "width": 320}), "320×480"),
        (json.dumps({**json.loads(CAMERA.read_text()), "fx": -1}), "positive"),
        (json.dumps({**json.loads(CAMERA.read_text()), "color_to_depth": [[1, 0]]}), "2×3"),
    ],
)
def test_bad_camera_files_are_refused(tmp_path: Path, camera_text: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        plan_frame(
            **{**_inputs("blue_mug"), "camera_path": _bad_camera(tmp_path, camera_text)},
            config=default_config(),
        )


def test_missing_files_and_wrong_depth_formats_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        plan_frame(**{**_inputs("blue_mug"), "rgb_path": str(tmp_path / "none.png")}, config=default_config())
    with pytest.raises(InputError, match="does not exist"):
        plan_frame(
            **{**_inputs("blue_mug"), "depth_path": str(tmp_path / "none.png")}, config=default_config()
        )
    eight_bit = tmp_path / "d8.png"
    cv2.imwrite(str(eight_bit), np.zeros((480, 640), np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        plan_frame(**{**_inputs("blue_mug"), "depth_path": str(eight_bit)}, config=default_config())
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint16))
    with pytest.raises(InputError, match="320×240"):
        plan_frame(**{**_inputs("blue_mug"), "depth_path": str(small)}, config=default_config())


def test_cli_reports_input_errors_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.copy(CAMERA, tmp_path / "c.json")
    code = main(
        ["plan", "--rgb", str(tmp_path / "x.png"), "--depth", "d.png", "--camera", str(tmp_path / "c.json")]
    )
    assert code == 2
    assert "does not exist" in capsys.readouterr().err


def test_same_inputs_give_byte_identical_outputs() -> None:
    obs = load_frame(**_inputs("blue_mug"))
    outputs = [Pipeline(default_config()).run(obs) for _ in range(2)]
    a, b = outputs
    assert a.detections is not None
    assert a.refined is not None
    assert a.candidates is not None
    pairs = [
        (topics.DETECTIONS, a.detections, b.detections),
        (topics.INSTANCES, a.instances, b.instances),
        (topics.REFINED, a.refined, b.refined),
        (topics.OBJECT_DEPTHS, a.object_depths, b.object_depths),
        (topics.GRASP_CANDIDATES, a.candidates, b.candidates),
    ]
    for topic, x, y in pairs:
        assert bytes(topics.encode(topic, x)) == bytes(topics.encode(topic, y)), topic
    first = plan_frame(**_inputs("cheezit"), config=default_config())
    assert json.dumps(first, sort_keys=True) == json.dumps(
        plan_frame(**_inputs("cheezit"), config=default_config()), sort_keys=True
    )


def test_cli_segmenter_flag_selects_the_classical_segmenter(capsys: pytest.CaptureFixture[str]) -> None:
    inputs = _inputs("blue_mug")
    args = ["plan", "--rgb", inputs["rgb_path"], "--depth", inputs["depth_path"], "--camera", str(CAMERA)]
    assert main([*args, "--segmenter", "classical"]) == 0
    assert json.loads(capsys.readouterr().out)["objects"][0]["category"] == "columnar"


@pytest.mark.parametrize(
    ("weights", "floor"),
    [
        ("segmenter-v12", 0.85),
        ("segmenter-v11", 0.85),
        ("segmenter-v10", 0.85),
        ("segmenter-v9", 0.8),
        ("segmenter-v8", 0.85),
        ("segmenter-v7", 0.85),
        ("segmenter-v6", 0.8),
        ("segmenter-v5", 0.7),
        ("segmenter-v3", 0.5),
    ],
)
@pytest.mark.parametrize("name", ["blue_mug", "cheezit"])
def test_shipped_learned_weights_find_the_real_object(name: str, weights: str, floor: float) -> None:
    """Regression guards at the measured levels (MODELS.md): v12 0.89/0.91, v11 0.90/0.92, v10 0.90/0.89, v9 0.89/0.85, v8 0.90/0.92, v7 0.90/0.92, v6 0.86/0.83, v5 0.91/0.86, v3 0.60/0.70."""
    from grasplog.pipeline.camera_file import load_frame
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.registry import get_stage

    config = apply_overrides(segmenter="learned", assignments=[f'segment.weights="{weights}"'])
    stage = config.stage("segment")
    segmenter = get_stage("segment", "learned").factory(stage.params, config.context)
    observation = load_frame(**_inputs(name))
    truth = _object_pixels(name)
    best = max(
        (float((d.mask & truth).sum() / (d.mask | truth).sum()) for d in segmenter.segment(observation)),
        default=0.0,
    )
    assert best >= floor


@pytest.mark.parametrize(
    "weights",
    ["segmenter-v6", "segmenter-v7", "segmenter-v8", "segmenter-v10", "segmenter-v11", "segmenter-v12"],
)
def test_learned_segmenter_drops_regions_without_depth(weights: str) -> None:
    """Beyond the RealSense's range the mug capture has no depth; segmenter-v6 sees
    objects in that colour-only background (7 of them), segmenter-v7 8, and the
    depth-support filter drops them and keeps the mug, at 0.2 and at the default 0.05
    (the background's detections have 0-1 % valid depth)."""
    from grasplog.pipeline.camera_file import load_frame
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.frame_cache import color_depth_m
    from grasplog.pipeline.registry import get_stage

    observation = load_frame(**_inputs("blue_mug"))
    truth = _object_pixels("blue_mug")
    has_depth = color_depth_m(observation) > 0
    found = {}
    for support in (0.0, 0.2, None):  # None: the default (0.05)
        sets = [f'segment.weights="{weights}"'] + (
            [] if support is None else [f"segment.min_depth_support={support}"]
        )
        config = apply_overrides(segmenter="learned", assignments=sets)
        stage = config.stage("segment")
        found[support] = list(
            get_stage("segment", "learned").factory(stage.params, config.context).segment(observation)
        )

    def depth_share(d: Detection) -> float:
        return float(has_depth[d.mask].mean())

    assert any(depth_share(d) < 0.2 and not (d.mask & truth).any() for d in found[0.0])
    for support in (0.2, None):
        assert all(depth_share(d) >= 0.2 for d in found[support])
        best = max(float((d.mask & truth).sum() / (d.mask | truth).sum()) for d in found[support])
        assert best > 0.8


def test_learned_segmenter_drops_patches_of_table() -> None:
    """On the real mug frame segmenter-v7 takes a 104-pixel patch of table at the image
    corner for a ruler; nothing of it stands 2 mm above the table, and the height filter
    drops it and keeps the mug."""
    from grasplog.pipeline.camera_file import load_frame
    from grasplog.pipeline.config import apply_overrides
    from grasplog.pipeline.registry import get_stage
    from grasplog.pipeline.table import table_heights_m

    observation = load_frame(**_inputs("blue_mug"))
    truth = _object_pixels("blue_mug")
    heights_m = table_heights_m(observation, seed=0)
    assert heights_m is not None
    found = {}
    for min_height_mm in (0.0, 2.0):
        sets = ['segment.weights="segmenter-v7"', f"segment.min_height_mm={min_height_mm}"]
        config = apply_overrides(segmenter="learned", assignments=sets)
        stage = config.stage("segment")
        found[min_height_mm] = list(
            get_stage("segment", "learned").factory(stage.params, config.context).segment(observation)
        )

    def top_mm(d: Detection) -> float:
        values = heights_m[d.mask]
        return float(np.percentile(values[np.isfinite(values)], 90)) * 1000.0

    assert any(top_mm(d) < 2.0 and not (d.mask & truth).any() for d in found[0.0])
    (mug,) = found[2.0]
    assert float((mug.mask & truth).sum() / (mug.mask | truth).sum()) > 0.85
