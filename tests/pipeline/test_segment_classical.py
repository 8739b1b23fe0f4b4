"""segment.classical on drawn scenes, synthetic-cell scenes and the real captures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scene_drawing import INTRINSICS, Prism, disc, draw_scene, iou, rect

from grasplog.errors import ConfigError, PipelineError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.config import resolve_config
from grasplog.pipeline.depthmap import depth_in_color_frame
from grasplog.pipeline.registry import StageContext
from grasplog.pipeline.stages.segment_classical import ClassicalSegmentConfig, ClassicalSegmenter
from grasplog.pipeline.tableplane import fit_table_plane, pixel_rays, plane_heights_m
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Observation,
    Segmenter,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "6dof_graspnet_demo"


def _segmenter(**overrides: object) -> ClassicalSegmenter:
    return ClassicalSegmenter(ClassicalSegmentConfig(**overrides), StageContext())  # type: ignore[arg-type]


def _real(name: str) -> tuple[Observation, np.ndarray]:
    """A real capture and the pixels its object point cloud projects to."""
    data = np.load(DATA / f"{name}.DERIVED_plain.npz", allow_pickle=False)
    K = data["intrinsics_matrix"]
    intr = CameraIntrinsics(width=640, height=480, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])
    obs = Observation(
        color=ColorImage(stamp_ns=5, pixels=data["image"]),
        depth=DepthImage(stamp_ns=5, raw=data["depth"]),
        calibration=CameraCalibration(color=intr, depth=intr),
    )
    pc = data["smoothed_object_pc"]
    u = np.round(pc[:, 0] / pc[:, 2] * K[0, 0] + K[0, 2]).astype(int)
    v = np.round(pc[:, 1] / pc[:, 2] * K[1, 1] + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    cloud = np.zeros((480, 640), dtype=bool)
    cloud[v[ok], u[ok]] = True
    return obs, cloud


def test_it_is_a_segmenter_and_registered() -> None:
    seg = _segmenter()
    assert isinstance(seg, Segmenter)
    assert seg.name == "classical"
    assert seg.model_info() == ()
    assert resolve_config([{"segment": {"impl": "classical"}}]).stage("segment").impl == "classical"


def test_two_objects_masks_boxes_ids_and_scores() -> None:
    obs, truth = draw_scene(
        [
            Prism(rect(420, 300, 140, 12, 30), 0.012, (30, 70, 180)),
            Prism(disc(200, 150, 40), 0.025, (30, 30, 32)),
        ]
    )
    dets = _segmenter().segment(obs)
    assert (dets.width, dets.height, dets.stamp_ns) == (640, 480, obs.stamp_ns)
    assert [d.instance_id for d in dets] == [1, 2]
    # Ordered by box top-left: the disc (top at y = 110) comes before the pen.
    assert iou(dets.detections[0].mask, truth[1]) > 0.85
    assert iou(dets.detections[1].mask, truth[0]) > 0.75
    for det in dets:
        assert det.mask.dtype == np.bool_
        assert det.mask.shape == (480, 640)
        ys, xs = np.nonzero(det.mask)
        assert det.bbox_px == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert 0.5 < det.score <= 1.0


def test_thin_object_found_without_plate_by_colour_contrast() -> None:
    obs, truth = draw_scene([Prism(rect(320, 240, 200, 30, 10), 0.003, (235, 235, 225))], background=False)
    dets = _segmenter().segment(obs)
    assert len(dets) == 1
    assert iou(dets.detections[0].mask, truth[0]) > 0.7


def test_stacked_object_separates_from_the_one_below() -> None:
    # A bar lying across a wide box: the bar stands 30 mm above the box's top.
    obs, truth = draw_scene(
        [
            Prism(rect(320, 240, 220, 120, 0), 0.040, (40, 150, 70)),
            Prism(rect(320, 240, 60, 300, 0), 0.070, (200, 40, 40)),
        ]
    )
    dets = _segmenter().segment(obs)
    bar = max(dets, key=lambda d: iou(d.mask, truth[1]))
    assert iou(bar.mask, truth[1]) > 0.75
    # The box is seen on both sides of the bar; each side is found and none covers the bar.
    box_parts = [
        d
        for d in dets
        if d is not bar and np.count_nonzero(d.mask & truth[0]) > 0.8 * np.count_nonzero(d.mask)
    ]
    assert box_parts
    assert sum(np.count_nonzero(d.mask & truth[0]) for d in box_parts) > 0.8 * np.count_nonzero(truth[0])


def test_touching_objects_with_a_neck_are_split() -> None:
    obs, truth = draw_scene(
        [
            Prism(disc(260, 240, 50), 0.030, (40, 80, 170)),
            Prism(disc(358, 240, 50), 0.030, (40, 80, 170)),
        ]
    )
    dets = _segmenter().segment(obs)
    assert len(dets) == 2
    assert sorted(round(max(iou(d.mask, t) for d in dets), 1) >= 0.8 for t in truth) == [True, True]


def test_enclosed_lower_piece_joins_the_rim_around_it() -> None:
    # A cup seen from above: its floor (8 mm) is ringed by a 95 mm rim.
    obs, truth = draw_scene(
        [Prism(disc(320, 240, 45), 0.095, (190, 40, 40)), Prism(disc(320, 240, 38), 0.008, (170, 35, 35))]
    )
    dets = _segmenter().segment(obs)
    assert len(dets) == 1
    assert iou(dets.detections[0].mask, truth[0] | truth[1]) > 0.9


def test_depth_holes_are_filled_by_colour() -> None:
    obs, truth = draw_scene(
        [Prism(disc(320, 240, 60), 0.05, (40, 80, 170))], hole_fraction=0.3, background=False
    )
    dets = _segmenter().segment(obs)
    assert len(dets) == 1
    assert iou(dets.detections[0].mask, truth[0]) > 0.85


def test_empty_table_gives_no_detection() -> None:
    obs, _ = draw_scene([])
    assert len(_segmenter().segment(obs)) == 0


def test_no_depth_is_skipped_with_a_reason() -> None:
    obs, _ = draw_scene([Prism(disc(320, 240, 60), 0.05, (40, 80, 170))])
    no_depth = Observation(color=obs.color, depth=None, calibration=obs.calibration)
    with pytest.raises(StageSkipped, match="needs depth"):
        _segmenter().segment(no_depth)


def test_same_input_same_masks_and_other_seeds_agree() -> None:
    obs, _ = draw_scene(
        [
            Prism(disc(300, 200, 50), 0.03, (40, 80, 170)),
            Prism(rect(450, 350, 120, 15, 60), 0.01, (200, 40, 40)),
        ]
    )
    a = _segmenter().segment(obs)
    b = _segmenter().segment(obs)
    assert [d.bbox_px for d in a] == [d.bbox_px for d in b]
    assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a, b, strict=True))
    other = ClassicalSegmenter(ClassicalSegmentConfig(), StageContext(seed=7)).segment(obs)
    assert len(other) == len(a)
    assert all(iou(x.mask, y.mask) > 0.95 for x, y in zip(a, other, strict=True))


@pytest.mark.parametrize(
    ("field", "value"),
    [("work_width_px", 4), ("height_threshold_mm", 0.0), ("core_fraction", 1.5), ("min_area_px", 0)],
)
def test_out_of_range_parameters_are_refused(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        resolve_config([{"segment": {field: value}}])


@pytest.mark.parametrize("name", ["blue_mug", "cheezit"])
def test_real_capture_object_found(name: str) -> None:
    obs, cloud = _real(name)
    dets = _segmenter().segment(obs)
    assert len(dets) == 1, [d.bbox_px for d in dets]
    det = dets.detections[0]
    # The object's own point cloud lands inside the mask, and the mask is not much larger.
    assert np.count_nonzero(cloud & det.mask) > 0.9 * np.count_nonzero(cloud)
    filled = np.zeros_like(cloud)
    ys, xs = np.nonzero(cloud)
    filled[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] = True
    assert np.count_nonzero(det.mask & ~filled) < 0.1 * np.count_nonzero(det.mask)


@pytest.mark.parametrize("preset", ["isolated", "touching"])
def test_synthetic_cell_recall(preset: str) -> None:
    from grasplog.datasets.synthetic import make_scene

    seg = _segmenter()
    found = total = 0
    for seed in range(900, 908):
        scene = make_scene(seed=seed, preset=preset)
        dets = seg.segment(scene.observation)
        for truth in scene.truth:
            total += 1
            found += any(iou(d.mask, truth.mask) >= 0.5 for d in dets)
    assert found / total >= (0.75 if preset == "isolated" else 0.35), (found, total)


# --------------------------------------------------------------------------- depth map and plane


def test_depth_in_color_frame_follows_the_affine() -> None:
    intr = CameraIntrinsics(width=8, height=6, fx=1.0, fy=1.0, cx=0.0, cy=0.0)
    raw = np.arange(48, dtype=np.uint16).reshape(6, 8)
    calib = CameraCalibration(
        color=intr, depth=intr, color_to_depth=np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 1.0]])
    )
    obs = Observation(
        color=ColorImage(0, np.zeros((6, 8, 3), np.uint8)), depth=DepthImage(0, raw), calibration=calib
    )
    out = depth_in_color_frame(obs)
    assert out.dtype == np.float32
    assert out.shape == (6, 8)
    # Colour (u, v) reads depth (u + 2, v + 1) (seed 002 eq. 2); outside the depth image is 0.
    np.testing.assert_allclose(out[0, 0], raw[1, 2] * 0.001, rtol=1e-6)
    np.testing.assert_allclose(out[3, 4], raw[4, 6] * 0.001, rtol=1e-6)
    assert np.all(out[:, 6:] == 0)
    assert np.all(out[5, :] == 0)


def test_depth_in_color_frame_identity_copies_and_zeroes_nan() -> None:
    intr = CameraIntrinsics(width=4, height=3, fx=1.0, fy=1.0, cx=0.0, cy=0.0)
    raw = np.full((3, 4), 0.5, dtype=np.float32)
    raw[1, 1] = np.nan
    obs = Observation(
        color=ColorImage(0, np.zeros((3, 4, 3), np.uint8)),
        depth=DepthImage(0, raw),
        calibration=CameraCalibration(color=intr, depth=intr),
    )
    out = depth_in_color_frame(obs)
    assert out[1, 1] == 0
    assert out[0, 0] == np.float32(0.5)
    out[0, 0] = 9.0
    assert raw[0, 0] == np.float32(0.5)


def test_depth_in_color_frame_without_depth_raises() -> None:
    obs, _ = draw_scene([])
    with pytest.raises(PipelineError, match="no depth"):
        depth_in_color_frame(Observation(color=obs.color, depth=None, calibration=obs.calibration))


@settings(max_examples=25, deadline=None)
@given(
    tilt_x=st.floats(-0.5, 0.5),
    tilt_y=st.floats(-0.5, 0.5),
    distance_m=st.floats(0.3, 1.2),
    seed=st.integers(0, 2**16),
)
def test_plane_fit_recovers_a_tilted_table(
    tilt_x: float, tilt_y: float, distance_m: float, seed: int
) -> None:
    normal = np.array([math.sin(tilt_x), math.sin(tilt_y), -1.0])
    normal /= np.linalg.norm(normal)
    ray_x, ray_y = pixel_rays(INTRINSICS, height=480, width=640, step=4)
    along = ray_x * normal[0] + ray_y * normal[1] + normal[2]
    depth = (distance_m / -along).astype(np.float32)  # n·p + d = 0 with d = distance
    depth[:30, :40] = depth[:30, :40] * 0.8  # an object closer than the table
    plane = fit_table_plane(
        depth, ray_x, ray_y, rng=np.random.default_rng(seed), iterations=64, inlier_m=0.004, max_samples=1000
    )
    assert plane is not None
    np.testing.assert_allclose(plane.normal, normal, atol=1e-4)  # towards the camera
    assert plane.offset_m == pytest.approx(distance_m, abs=1e-4)
    heights = plane_heights_m(depth, ray_x, ray_y, plane)
    assert np.nanmax(np.abs(heights[40:, 50:])) < 1e-4
    assert np.all(heights[:30, :40] > 0)


def test_depth_on_the_work_grid_equals_the_sliced_full_map() -> None:
    from grasplog.datasets.synthetic import make_scene
    from grasplog.pipeline.depthmap import depth_on_color_grid

    obs = make_scene(seed=930, preset="isolated").observation  # a non-identity colour → depth affine
    for step in (1, 2, 3):
        np.testing.assert_array_equal(
            depth_on_color_grid(obs, step=step), depth_in_color_frame(obs)[::step, ::step]
        )


def test_synthetic_scene_segmentation_is_deterministic() -> None:
    from grasplog import topics
    from grasplog.datasets.synthetic import make_scene

    obs = make_scene(seed=931, preset="touching").observation
    a, b = (_segmenter().segment(obs) for _ in range(2))
    assert bytes(topics.encode(topics.DETECTIONS, a)) == bytes(topics.encode(topics.DETECTIONS, b))


def test_bands_of_one_lying_bottle_join_but_a_bottle_beside_it_stays_apart() -> None:
    from grasplog.pipeline.crowd import join_bands

    # Work grid: bottle A along x cut by colour edges into cap | body | label | body
    # (labels 1-4), bottle B side by side below it (label 5), all level at 66 mm.
    labels = np.zeros((60, 120), dtype=np.int32)
    labels[10:30, 10:20] = 1
    labels[10:30, 20:55] = 2
    labels[10:30, 55:65] = 3
    labels[10:30, 65:100] = 4
    labels[30:50, 10:100] = 5
    heights = np.where(labels > 0, np.float32(0.066), np.float32(0.0)).astype(np.float32)
    out = join_bands(labels, heights, step_m=0.012, fill=0.72)
    assert len({int(v) for v in np.unique(out[10:30, 10:100])}) == 1
    assert int(out[40, 50]) != int(out[20, 50])
    # A piece 40 mm higher is another object, however well the rectangle fits.
    heights[10:30, 55:65] = np.float32(0.106)
    out = join_bands(labels, heights, step_m=0.012, fill=0.72)
    assert int(out[20, 60]) != int(out[20, 30])


def test_a_crumb_between_two_stacked_bottles_joins_only_one() -> None:
    from grasplog.pipeline.pieces import merge_pieces

    # A top bottle (130 mm) lying on a lower one (66 mm); a crumb of the top bottle's
    # edge (100 mm) touches both. Joining it to both chains the two bottles.
    labels = np.zeros((60, 120), dtype=np.int32)
    labels[5:25, 10:110] = 1
    labels[30:55, 10:110] = 2
    labels[25:30, 50:56] = 3
    heights = np.zeros(labels.shape, dtype=np.float32)
    heights[labels == 1] = 0.130
    heights[labels == 2] = 0.066
    heights[labels == 3] = 0.100
    lab = np.zeros((*labels.shape, 3), dtype=np.uint8)
    lab[labels == 1] = (200, 100, 180)
    lab[labels == 2] = (120, 190, 160)
    lab[labels == 3] = (60, 128, 128)
    kwargs: dict[str, float] = {
        "step_m": 0.012,
        "enclosed_fraction": 0.7,
        "fragment_fraction": 0.35,
        "color_delta": 8.0,
        "end_contact": 1.3,
    }
    fg = labels > 0
    chained = merge_pieces(labels, heights, fg, lab=lab, one_home=False, **kwargs)  # type: ignore[arg-type]
    assert chained[10, 50] == chained[40, 50]
    homed = merge_pieces(labels, heights, fg, lab=lab, one_home=True, **kwargs)  # type: ignore[arg-type]
    assert homed[10, 50] != homed[40, 50]
    assert homed[27, 52] == homed[10, 50]


def test_three_bottle_stacks_are_split_into_their_bottles() -> None:
    from grasplog.datasets.synthetic import make_scene

    def found(seed: int, **overrides: object) -> int:
        scene = make_scene(seed=seed, preset="stacked", n_objects=3)
        dets = _segmenter(**overrides).segment(scene.observation)
        return sum(max((iou(d.mask, t.mask) for d in dets), default=0.0) >= 0.5 for t in scene.truth)

    # Seed 110: all three bottles, each with IoU ≥ 0.5.
    assert found(110) == 3
    # Seeds where the crowd handling matters (the first version found 5 of these 9).
    crowd = sum(found(seed) for seed in (101, 103, 111))
    assert crowd >= 6, crowd


def test_two_touching_bottles_of_different_colours_are_two_instances() -> None:
    # Lying side by side at the same height: only the colour parts them.
    obs, truth = draw_scene(
        [
            Prism(rect(320, 207, 200, 66, 0), 0.066, (40, 150, 70)),
            Prism(rect(320, 273, 200, 66, 0), 0.066, (190, 40, 40)),
        ]
    )
    dets = _segmenter().segment(obs)
    assert len(dets) == 2
    for t in truth:
        assert max(iou(d.mask, t) for d in dets) >= 0.9


@pytest.mark.parametrize("seed", [20_000, 20_003, 20_007])
def test_the_default_plane_fit_matches_an_exhaustive_one(seed: int) -> None:
    """32 hypotheses on 600 samples and ~3000 refinement points find the plane 256 on 8000 samples and all points do."""
    from grasplog.datasets.synthetic import make_scene
    from grasplog.pipeline import frame_cache
    from grasplog.pipeline.stages.segment_classical import work_step
    from grasplog.pipeline.table import default_table_plane

    obs = make_scene(seed=seed, preset="bench-v1").observation
    cfg = ClassicalSegmentConfig()
    assert (cfg.ransac_iterations, cfg.ransac_samples, cfg.plane_refine_points) == (32, 600, 3000)
    frame_cache.clear()
    fast = default_table_plane(obs, seed=0)
    step = work_step(obs.color.width, cfg)
    grid = frame_cache.grid_depth_m(obs, step=step)
    intr = obs.calibration.color
    ray_x, ray_y = pixel_rays(intr, height=obs.color.height, width=obs.color.width, step=step)
    full = fit_table_plane(
        grid,
        ray_x,
        ray_y,
        rng=np.random.default_rng(seed),
        iterations=256,
        inlier_m=cfg.plane_inlier_mm / 1000.0,
        max_samples=8000,
        max_refine_points=grid.size,
    )
    assert fast is not None
    assert full is not None
    angle = math.acos(min(1.0, float(np.dot(fast.normal, full.normal))))
    assert angle < math.radians(0.1)  # measured: under 0.02°
    assert fast.offset_m == pytest.approx(full.offset_m, abs=3e-4)  # measured: under 0.1 mm


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(1, 6))
def test_plate_refinement_on_joined_windows_equals_one_window_each(seed: int, n: int) -> None:
    from grasplog.pipeline.masks import bbox_of_mask, merge_windows
    from grasplog.pipeline.pieces import plate_foreground

    rng = np.random.default_rng(seed)
    h, w, step = 60, 80, 2
    plate = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    color = plate.copy()
    pieces = []
    for k in range(1, n + 1):  # overlapping rectangles of another colour, some at the frame's edge
        x0, y0 = int(rng.integers(-4, w - 8)), int(rng.integers(-4, h - 8))
        x1, y1 = x0 + int(rng.integers(6, 40)), y0 + int(rng.integers(6, 30))
        color[max(0, y0) : y1, max(0, x0) : x1] = rng.integers(0, 256, size=3, dtype=np.uint8)
        ox, oy = max(0, x0 - 3), max(0, y0 - 3)
        crop = np.zeros((min(h, y1 + 3) - oy, min(w, x1 + 3) - ox), dtype=np.bool_)
        crop[max(0, y0) - oy + 1 : min(h, y1) - oy - 1, max(0, x0) - ox + 1 : min(w, x1) - ox - 1] = True
        pieces.append((k, 1.0, crop, (ox, oy)))
    seg = ClassicalSegmenter(ClassicalSegmentConfig(plate_threshold=30.0), StageContext())
    joined = seg._plate_refine_all(pieces, color_rgb=color, plate_rgb=plate, step=step)
    for (_, _, crop, origin), (_, _, got, at) in zip(pieces, joined, strict=True):
        box = bbox_of_mask(crop)
        window = seg._plate_window(box, origin, step=step, width=w, height=h)
        assert window is not None
        x0, y0, x1, y1 = window
        alone = plate_foreground(color[y0:y1, x0:x1], plate[y0:y1, x0:x1], threshold=30.0)
        want, want_at = seg._plate_refine(
            crop, origin, crop_box=box, window=window, plate_fg=alone, plate_origin=(x0, y0), step=step
        )
        assert at == want_at
        np.testing.assert_array_equal(got, want)
    windows = [seg._plate_window(bbox_of_mask(c), o, step=step, width=w, height=h) for _, _, c, o in pieces]
    groups = merge_windows([b for b in windows if b is not None])
    assert sum((b[2] - b[0]) * (b[3] - b[1]) for b in groups) <= sum(
        (b[2] - b[0]) * (b[3] - b[1]) for b in windows if b is not None
    )


def test_windows_join_only_when_no_pixels_are_added() -> None:
    from grasplog.pipeline.masks import merge_windows

    assert merge_windows([(0, 0, 10, 10), (5, 0, 15, 10)]) == [(0, 0, 15, 10)]  # 150 ≤ 200 px
    assert merge_windows([(0, 0, 10, 10), (20, 20, 30, 30)]) == [(0, 0, 10, 10), (20, 20, 30, 30)]
    assert merge_windows([(0, 0, 4, 4), (0, 0, 4, 4)]) == [(0, 0, 4, 4)]
