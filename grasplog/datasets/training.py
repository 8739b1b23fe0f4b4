"""Training the learned segmenter on scenes generated on the fly (``grasplog train segmenter``).

Scenes come from the synthetic cell (:func:`grasplog.datasets.synthetic.make_scene`),
rendered at 640×480 and reduced to the network's input resolution once, in the first
epoch, then kept in memory (about 0.5 MB a scene). Every epoch draws a fresh
augmentation of every scene (seed 000 §II.A): rotation, scale, flip, brightness,
sharpening, noise, and background replacement by compositing ``I = αF + (1 - α)B``
(seed 000 eq. 1) over procedural table textures drawn from the sample's own generator,
then a random crop. :func:`toy_scene_factory` draws tiny flat scenes (bars, discs, rings)
for smoke tests that must not depend on the synthetic cell.

Determinism: scene ``i`` of a run has seed ``seed * 1_000_000 + i`` (training never uses
seeds at or above :data:`EVAL_SEED_BASE`, which the benchmarks use); every random draw
comes from ``np.random.default_rng((seed, epoch, index))``; the network is initialised
from ``torch.manual_seed(seed)`` inside ``torch.random.fork_rng`` (the caller's global
generator is left untouched); torch runs with ``threads`` intra-op threads and
deterministic algorithms. The same options on the same machine and torch build give
bit-identical weights.

A JSON-lines metrics log is written beside the weights (``W.pt`` → ``W.metrics.jsonl``).

Interruption: after every epoch but the last, the run's whole state (weights, AdamW
moments, losses so far) is written to ``W.partial.pt`` (itself a loadable weights file,
to look at the run so far). ``resume=True`` (``--resume``) continues from it at the next
epoch; since every draw is keyed by ``(seed, epoch, index)``, a resumed run ends with the
same bytes as an uninterrupted one. A run with other options refuses to resume.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.spec import Background
from grasplog.errors import DatasetError, InputError

if TYPE_CHECKING:
    from grasplog.pipeline.learned.model import ModelSpec
    from grasplog.pipeline.learned.weights import Checkpoint
    from grasplog.types import CameraMount, Matrix4

__all__ = [
    "DEFAULT_CROP_PX",
    "EVAL_SEED_BASE",
    "HELD_OUT_BACKGROUNDS",
    "NO_HEIGHT",
    "QUALITY_SEED_BASE",
    "SECOND_VALIDATION_SEED_BASE",
    "TRAIN_BACKGROUNDS",
    "TRAIN_PRESETS",
    "VALIDATION_SEED_BASE",
    "SceneFactory",
    "TrainOptions",
    "TrainReport",
    "TrainingSample",
    "augment_sample",
    "held_out_seeds",
    "init_checkpoint",
    "sample_from_scene",
    "synthetic_scene_factory",
    "toy_scene_factory",
    "train_scene_seed",
    "train_segmenter",
    "varied_T_world_from_camera",
    "varied_camera_scene_factory",
]

#: The training crop (input pixels) unless ``--crop`` says otherwise.
DEFAULT_CROP_PX: Final = (192, 160)

#: Scene seeds from here on are reserved for evaluation (never drawn in training).
EVAL_SEED_BASE: Final = 1 << 40
#: Validation seeds (tuning, fitting the fused classifier) start here: above every seed
#: the benchmarks evaluate on.
VALIDATION_SEED_BASE: Final = EVAL_SEED_BASE + 1_000_000
#: Seeds for fitting the heap pass's mask-quality model start here: above the validation
#: scenes settings are chosen on (and the fused classifier's table is fitted on), so
#: that validation figures of a rescored heap pass are not in-sample.
QUALITY_SEED_BASE: Final = VALIDATION_SEED_BASE + 500_000
#: bench-v1 seeds from here are a second validation range (``segmenter_accuracy.py
#: --second-validation``), never trained, fitted or benchmarked on: settings chosen on
#: the validation scenes are checked on it too (it holds heaps of small tools the first
#: pass sees as one blob, which the first range hardly has).
SECOND_VALIDATION_SEED_BASE: Final = VALIDATION_SEED_BASE + 250_000

#: Table finishes of the synthetic cell used in training; ``cloth`` and ``clutter`` are
#: held out, so that benchmarks can evaluate on backgrounds never seen in training.
TRAIN_BACKGROUNDS: Final[tuple[Background, ...]] = ("wood", "plain", "black", "mat")
#: Table finishes never rendered in training.
HELD_OUT_BACKGROUNDS: Final[tuple[Background, ...]] = ("cloth", "clutter")

#: Synthetic presets cycled through by training scene index.
TRAIN_PRESETS: Final[tuple[str, ...]] = ("isolated", "touching", "stacked", "tools")

#: The rescaling factors of the scale augmentation (``TrainOptions.scale_range``).
DEFAULT_SCALE_RANGE: Final[tuple[float, float]] = (0.75, 1.3)


@dataclass(frozen=True, slots=True, eq=False)
class TrainingSample:
    """One labelled frame at the network's input resolution.

    Attributes:
        rgb: h×w×3 uint8 colour.
        depth_mm: h×w uint16 depth on the colour grid in millimetres, 0 = missing.
        ids: h×w uint8 instance ids, 0 = background.
        classes: instance id → (subcategory index, kind index) in the model spec's lists.
        height_mm: h×w int16 height above the table plane in millimetres,
            :data:`NO_HEIGHT` = missing; None = not known (the network input then
            falls back to the median-depth feature).
    """

    rgb: npt.NDArray[np.uint8]
    depth_mm: npt.NDArray[np.uint16]
    ids: npt.NDArray[np.uint8]
    classes: dict[int, tuple[int, int]]
    height_mm: npt.NDArray[np.int16] | None = None


#: :attr:`TrainingSample.height_mm` of a pixel without depth.
NO_HEIGHT: Final = -32768


#: ``factory(seed, preset, spec)`` → a sample at the spec's input resolution.
SceneFactory = Callable[[int, str, "ModelSpec"], TrainingSample]


def held_out_seeds(n: int, *, first: int = EVAL_SEED_BASE) -> list[int]:
    """The first ``n`` bench-v1 seeds from ``first`` whose table finish was never trained on.

    From :data:`EVAL_SEED_BASE` they are the benchmarks' test scenes; from
    :data:`VALIDATION_SEED_BASE` the validation scenes that settings are chosen on.
    """
    from grasplog.datasets.presets import scene_spec

    seeds: list[int] = []
    seed = first
    while len(seeds) < n:
        if scene_spec("bench-v1", seed=seed).background in HELD_OUT_BACKGROUNDS:
            seeds.append(seed)
        seed += 1
    return seeds


def train_scene_seed(seed: int, index: int) -> int:
    """The synthetic scene seed of training scene ``index`` in a run seeded ``seed``."""
    return seed * 1_000_000 + index


def sample_from_scene(scene: Any, spec: ModelSpec) -> TrainingSample:
    """Reduce a synthetic :class:`~grasplog.datasets.synthetic.Scene` to a training sample."""
    from grasplog.pipeline.depthmap import depth_in_color_frame
    from grasplog.pipeline.learned.inference import input_size

    observation = scene.observation
    rgb_full = observation.color.rgb()
    height, width = rgb_full.shape[:2]
    in_w, in_h = input_size(spec, width, height)
    ids_full = np.zeros((height, width), np.uint8)
    classes: dict[int, tuple[int, int]] = {}
    for k, truth in enumerate(scene.truth, start=1):
        if k > 255:
            msg = (
                f"a training scene holds more than 255 objects ({len(scene.truth)}); use a preset with fewer"
            )
            raise DatasetError(msg)
        if truth.subcategory not in spec.subcategories or truth.kind not in spec.kinds:
            msg = f"object kind {truth.kind!r} / subcategory {truth.subcategory!r} is not in the model's class lists; add it to ModelSpec.kinds"
            raise DatasetError(msg)
        ids_full[np.asarray(truth.mask, dtype=bool)] = k
        classes[k] = (spec.subcategories.index(truth.subcategory), spec.kinds.index(truth.kind))
    depth_m = depth_in_color_frame(observation) if observation.depth is not None else None
    rgb = np.asarray(
        cv2.resize(np.ascontiguousarray(rgb_full), (in_w, in_h), interpolation=cv2.INTER_AREA), np.uint8
    )
    ids = np.asarray(cv2.resize(ids_full, (in_w, in_h), interpolation=cv2.INTER_NEAREST), np.uint8)
    height_mm = None
    if depth_m is None:
        depth_mm = np.zeros((in_h, in_w), np.uint16)
    else:
        small = cv2.resize(depth_m, (in_w, in_h), interpolation=cv2.INTER_NEAREST)
        depth_mm = np.clip(np.rint(small * 1000.0), 0, 65535).astype(np.uint16)
        if spec.depth_feature == "plane":
            from grasplog.pipeline.table import table_heights_m

            # the plane the pipeline's default segment stage would fit (pipeline seed 0)
            heights = table_heights_m(observation, seed=0)
            if heights is not None:
                h_small = cv2.resize(heights, (in_w, in_h), interpolation=cv2.INTER_NEAREST)
                mm = np.clip(np.rint(np.nan_to_num(h_small, nan=0.0) * 1000.0), -32000, 32000)
                height_mm = np.where(np.isfinite(h_small), mm, NO_HEIGHT).astype(np.int16)
    return TrainingSample(rgb=rgb, depth_mm=depth_mm, ids=ids, classes=classes, height_mm=height_mm)


def synthetic_scene_factory(
    seed: int, preset: str, spec: ModelSpec, *, vary_camera: bool = False
) -> TrainingSample:
    """The default factory: a 640×480 synthetic scene, reduced to the spec's input size.

    The table finish is one of :data:`TRAIN_BACKGROUNDS` (a preset's draw outside them is
    replaced, deterministically from the seed): the others are kept unseen for the
    benchmarks. Camera (D435 or L515) and mount (fixed, or on the arm for a quarter of
    the scenes) vary with the seed; with ``vary_camera`` the camera pose does too
    (:func:`varied_T_world_from_camera`, from a generator of its own, so every other draw
    is the default factory's).
    """
    import dataclasses

    try:
        from grasplog.datasets.presets import scene_spec
        from grasplog.datasets.synthetic import render_scene
    except ImportError as err:
        msg = f"the synthetic cell (grasplog.datasets.synthetic) is not available ({err}); give TrainOptions.scene_factory"
        raise DatasetError(msg) from err
    rng = np.random.default_rng((seed, 11))
    camera = ("d435", "l515")[int(rng.integers(2))]
    mount: CameraMount = "hand" if rng.random() < 0.25 else "fixed"
    scene_spec_ = scene_spec(preset, seed=seed, width=640, height=480, camera=camera, mount=mount)
    if scene_spec_.background not in TRAIN_BACKGROUNDS:
        background = TRAIN_BACKGROUNDS[int(rng.integers(len(TRAIN_BACKGROUNDS)))]
        scene_spec_ = dataclasses.replace(scene_spec_, background=background)
    if vary_camera:
        scene_spec_ = dataclasses.replace(
            scene_spec_,
            T_world_from_camera=varied_T_world_from_camera(np.random.default_rng((seed, 13)), mount),
        )
    return sample_from_scene(render_scene(scene_spec_), spec)


def varied_camera_scene_factory(seed: int, preset: str, spec: ModelSpec) -> TrainingSample:
    """:func:`synthetic_scene_factory` with the camera pose drawn per scene
    (:func:`varied_T_world_from_camera`): ``grasplog train segmenter --vary-camera``."""
    return synthetic_scene_factory(seed, preset, spec, vary_camera=True)


def varied_T_world_from_camera(rng: np.random.Generator, mount: CameraMount) -> Matrix4:  # noqa: N802
    """A camera pose around the mount's default, for training on views the cell's default
    never shows (a real camera beside the table sees objects' sides: the RealSense
    captures in ``tests/data`` look at the table 62° from straight down, from 0.64 m
    along the optical axis).

    A third of the draws keep the default pose. The others look at a point within 4 cm
    of the workspace centre from 0.45-0.70 m (fixed mount; 0.35-0.55 m on the hand),
    tilted 0-65° (0-20° on the hand) from straight down, from any side.
    """
    from grasplog.datasets.spec import WORKSPACE_CENTER_M, default_T_world_from_camera, look_at

    if rng.random() < 1 / 3:
        return default_T_world_from_camera(mount)
    hand = mount == "hand"
    distance_m = float(rng.uniform(0.35, 0.55) if hand else rng.uniform(0.45, 0.70))
    tilt = math.radians(float(rng.uniform(0.0, 20.0 if hand else 65.0)))
    azimuth = float(rng.uniform(0.0, 2 * math.pi))
    cx, cy = WORKSPACE_CENTER_M
    tx, ty = cx + float(rng.uniform(-0.04, 0.04)), cy + float(rng.uniform(-0.04, 0.04))
    horizontal_m = distance_m * math.sin(tilt)
    eye = (
        tx - horizontal_m * math.cos(azimuth),
        ty - horizontal_m * math.sin(azimuth),
        distance_m * math.cos(tilt),
    )
    return look_at(eye_m=eye, target_m=(tx, ty, 0.0))


def toy_scene_factory(seed: int, preset: str, spec: ModelSpec) -> TrainingSample:
    """A tiny drawn scene at the spec's input resolution (4:3): 1-4 bars ("long"/"pen"),
    discs ("solid"/"puck") and rings ("hollow"/"tape_roll") on a textured table, with
    their heights in the depth image. ``preset`` ``isolated`` keeps objects apart."""
    rng = np.random.default_rng((seed, 7))
    w = spec.input_width
    h = w * 3 // 4
    rgb = _procedural_background(rng, h, w)
    depth = np.full((h, w), 600, np.uint16)
    ids = np.zeros((h, w), np.uint8)
    classes: dict[int, tuple[int, int]] = {}
    n = int(rng.integers(1, 5))
    cells = rng.permutation(4)[:n] if preset == "isolated" else rng.integers(0, 4, size=n)
    for k, cell in enumerate(cells.tolist(), start=1):
        cx = (cell % 2 + 0.5) * w / 2 + rng.uniform(-0.1, 0.1) * w
        cy = (cell // 2 + 0.5) * h / 2 + rng.uniform(-0.1, 0.1) * h
        shape = int(rng.integers(0, 3))
        layer = np.zeros((h, w), np.uint8)
        r = rng.uniform(0.07, 0.12) * w
        if shape == 0:
            box = ((cx, cy), (2.2 * r, 0.5 * r), rng.uniform(0, 180))
            cv2.fillPoly(layer, [np.asarray(cv2.boxPoints(box), np.intp)], 1)
            sub, kind = "long", "pen"
        elif shape == 1:
            cv2.circle(layer, (int(cx), int(cy)), int(r * 0.8), 1, -1)
            sub, kind = "solid", "puck"
        else:
            cv2.circle(layer, (int(cx), int(cy)), int(r), 1, -1)
            cv2.circle(layer, (int(cx), int(cy)), int(r * 0.5), 0, -1)
            sub, kind = "hollow", "tape_roll"
        on = layer > 0
        color = rng.integers(0, 256, size=3)
        rgb[on] = np.clip(color + rng.normal(0, 6, size=(int(on.sum()), 3)), 0, 255).astype(np.uint8)
        depth[on] = np.uint16(600 - 20 * k)
        ids[on] = k
        classes[k] = (spec.subcategories.index(sub), spec.kinds.index(kind))
    present = {int(i) for i in np.unique(ids)} - {0}
    return TrainingSample(
        rgb=rgb, depth_mm=depth, ids=ids, classes={k: v for k, v in classes.items() if k in present}
    )


@dataclass(frozen=True, slots=True)
class TrainOptions:
    """What ``grasplog train segmenter`` trains, and how.

    Attributes:
        output: Weights file to write (``.pt``); the metrics log goes beside it.
        scenes: Distinct synthetic scenes (each augmented afresh every epoch).
        epochs: Passes over the scenes.
        seed: Run seed (scenes, augmentation, initialisation, order).
        threads: Torch intra-op threads (results are bit-identical only at a fixed count).
        augment: Geometric and photometric augmentation (the ablation switches it off).
        replace_background: Composite objects onto new backgrounds (seed 000 eq. 1).
        instance_weights: Weigh the loss per pixel by instance size and boundary
            (``segmenter_loss(balanced=True)``), so small objects and mask edges count.
        class_weights: With ``instance_weights``, weigh the class terms too (False keeps
            them unweighted).
        show_progress: Progress bar on stderr.
        batch_size: Samples per optimiser step.
        crop_px: (width, height) of the random training crop at input resolution.
        learning_rate: Peak AdamW learning rate (cosine decay, linear warm-up).
        presets: Synthetic presets cycled through by scene index.
        spec: Network architecture and class lists (None = the default spec).
        scene_factory: Where samples come from (None = the synthetic cell).
        log_every: Steps between metrics-log lines.
        vary_camera: Draw the camera pose per scene (:func:`varied_T_world_from_camera`)
            instead of the mount's default; only with the synthetic cell.
        scale_augment: With ``augment``, rescale images (by ``scale_range``); False keeps each
            object's size in pixels, a cue to its kind (nuts, washers and a wrench's ring
            end look alike at any one scale).
        scale_range: (low, high) of the uniform rescaling factor (above 1 zooms in).
        contact_core: Core target 0 where an object touches another, on the occluded
            side (:func:`grasplog.pipeline.learned.targets.contact_band`), so touching
            thin objects (hex keys, screws, nuts) get a seed each.
        center_weight: Weight of the centre heatmap and offset loss terms (1 = the
            default; the centre representation decodes same-colour tools far better than
            the core one when its predictions are right, see
            ``benchmarks/segmenter_ceiling.py``).
        embed_weight: Weight of the embedding loss term (networks with an embedding
            branch; 1 = the default).
        embed_push_px: Push radius of the embedding loss (output pixels): only objects
            whose masks come this near each other are pushed apart (0 = every pair, the
            default; :func:`grasplog.pipeline.learned.targets.discriminative_loss`).
        resume: Continue an interrupted run from ``output``'s ``.partial.pt`` (the same
            options, machine thread count and torch build); without one, start afresh.
        init: Start from these weights (a shipped name or a weights file) instead of a
            random initialisation: fine-tuning. The network is theirs (``spec`` must be
            None or equal to theirs); their name and sha256 are recorded.
    """

    output: Path
    scenes: int = 2000
    epochs: int = 8
    seed: int = 0
    threads: int = 2
    augment: bool = True
    replace_background: bool = True
    instance_weights: bool = False
    class_weights: bool = True
    show_progress: bool = False
    batch_size: int = 8
    crop_px: tuple[int, int] = DEFAULT_CROP_PX
    learning_rate: float = 3e-3
    presets: tuple[str, ...] = TRAIN_PRESETS
    spec: ModelSpec | None = None
    scene_factory: SceneFactory | None = None
    log_every: int = 10
    extra_meta: dict[str, Any] = field(default_factory=dict)
    resume: bool = False
    vary_camera: bool = False
    scale_augment: bool = True
    init: str | None = None
    scale_range: tuple[float, float] = DEFAULT_SCALE_RANGE
    contact_core: bool = False
    center_weight: float = 1.0
    embed_weight: float = 1.0
    embed_push_px: int = 0

    @property
    def partial_path(self) -> Path:
        """Where the run keeps its state between epochs (``W.pt`` → ``W.partial.pt``)."""
        return self.output.with_suffix(".partial.pt")

    def validate(self) -> None:
        if self.scenes < 1 or self.epochs < 1 or self.batch_size < 1 or self.threads < 1:
            msg = f"--scenes, --epochs, batch size and --threads must all be >= 1, got {self.scenes}, {self.epochs}, {self.batch_size}, {self.threads}"
            raise InputError(msg)
        if self.scenes >= 1_000_000:
            msg = f"--scenes must be below 1000000 (scene seeds are seed*1e6 + index), got {self.scenes}"
            raise InputError(msg)
        # a custom scene factory may name its own presets; the synthetic cell has these
        unknown = [name for name in self.presets if name not in TRAIN_PRESETS and self.scene_factory is None]
        if not self.presets or unknown:
            msg = f"--presets expects a comma-separated list of {', '.join(TRAIN_PRESETS)}, got {','.join(self.presets)!r}; for example isolated,touching,stacked,stacked,tools"
            raise InputError(msg)
        low, high = self.scale_range
        if not 0.1 <= low <= high <= 4.0:
            msg = f"--scale-range expects LOW,HIGH with 0.1 <= LOW <= HIGH <= 4, got {low},{high}; for example 0.75,2.2"
            raise InputError(msg)
        if not 0.0 < self.center_weight <= 100.0:
            msg = f"--center-weight expects a weight in (0, 100], got {self.center_weight}; for example 4"
            raise InputError(msg)
        if not 0.0 < self.embed_weight <= 100.0:
            msg = f"--embed-weight expects a weight in (0, 100], got {self.embed_weight}; for example 4"
            raise InputError(msg)
        cw, ch = self.crop_px
        if cw < 32 or ch < 32:
            msg = f"--crop expects a width and height of at least 32 input pixels, got {cw},{ch}; for example 320,256"
            raise InputError(msg)
        if not 0 <= self.embed_push_px <= 64:
            msg = f"--embed-push-px expects a radius in 0..64 output pixels (0 = push every pair), got {self.embed_push_px}; for example 12"
            raise InputError(msg)
        if self.vary_camera and self.scene_factory is not None:
            msg = "vary_camera draws the synthetic cell's camera pose; it cannot apply to a custom scene_factory (vary the pose in the factory instead)"
            raise InputError(msg)
        if self.output.suffix not in (".pt", ".pth"):
            msg = f"the weights file must end in .pt, got {self.output}; for example -o seg.pt"
            raise InputError(msg)


@dataclass(frozen=True, slots=True)
class TrainReport:
    """What a training run produced."""

    output: Path
    sha256: str
    metrics_path: Path
    steps: int
    epochs: int
    scenes: int
    first_loss: float
    final_loss: float
    epoch_losses: tuple[float, ...]
    elapsed_s: float
    resumed_at_epoch: int = 0  # > 0: continued an interrupted run from this epoch

    def summary(self) -> str:
        """A few lines for the terminal."""
        losses = ", ".join(f"{x:.3f}" for x in self.epoch_losses)
        resumed = f", resumed at epoch {self.resumed_at_epoch}" if self.resumed_at_epoch else ""
        return (
            f"trained {self.output} ({self.scenes} scenes x {self.epochs} epochs, {self.steps} steps, "
            f"{self.elapsed_s:.0f} s{resumed})\n"
            f"loss {self.first_loss:.3f} -> {self.final_loss:.3f}; per epoch: {losses}\n"
            f"sha256 {self.sha256}\nmetrics {self.metrics_path}"
        )


# --------------------------------------------------------------------------- augmentation


def _procedural_background(rng: np.random.Generator, h: int, w: int) -> npt.NDArray[np.uint8]:
    """A random table texture: smooth noise, stripes or checks, in random colours."""
    kind = int(rng.integers(0, 5))
    base = rng.integers(0, 256, size=3).astype(np.float32)
    other = rng.integers(0, 256, size=3).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == 0:  # smooth blotches
        cells = rng.random((int(rng.integers(2, 9)), int(rng.integers(2, 9))), dtype=np.float32)
        t = cv2.resize(cells, (w, h), interpolation=cv2.INTER_CUBIC)
    elif kind == 1:  # stripes (wood grain, cloth)
        angle = rng.uniform(0, math.pi)
        period = rng.uniform(4, 40)
        t = 0.5 + 0.5 * np.sin((xx * math.cos(angle) + yy * math.sin(angle)) * (2 * math.pi / period))
    elif kind == 2:  # checks (tiles, a cutting mat)
        size = rng.uniform(6, 40)
        t = ((np.floor(xx / size) + np.floor(yy / size)) % 2).astype(np.float32)
    else:  # flat
        t = np.zeros((h, w), np.float32)
    t = np.clip(t, 0.0, 1.0)[..., None]
    img = base * (1 - t) + other * t
    if kind == 4 or rng.random() < 0.3:  # flat distractors: papers, notes, stains
        for _ in range(int(rng.integers(1, 8))):
            color = tuple(float(c) for c in rng.integers(0, 256, size=3))
            centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
            extent = (float(rng.uniform(0.05, 0.4) * w), float(rng.uniform(0.05, 0.4) * h))
            if rng.random() < 0.7:
                corners = cv2.boxPoints((centre, extent, float(rng.uniform(0, 180))))
                cv2.fillPoly(img, [np.asarray(corners, np.intp)], color)
            else:
                axes = (int(extent[0] / 2), int(extent[1] / 2))
                cv2.ellipse(img, (int(centre[0]), int(centre[1])), axes, 0.0, 0.0, 360.0, color, -1)
    img += rng.normal(0, rng.uniform(0, 12), size=(h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def augment_sample(
    sample: TrainingSample,
    rng: np.random.Generator,
    *,
    augment: bool,
    replace_background: bool,
    crop_px: tuple[int, int],
    scale: bool = True,
    scale_range: tuple[float, float] = DEFAULT_SCALE_RANGE,
) -> TrainingSample:
    """One random augmentation + crop of a sample (labels transformed with the pixels).

    ``scale=False`` keeps the image scale (the draw is still made, so every later draw
    is the same): an object's size in pixels then stays a cue to its kind. The scale is
    drawn uniformly from ``scale_range``; factors above 1 zoom in.
    """
    rgb, depth, ids, height = sample.rgb, sample.depth_mm, sample.ids, sample.height_mm
    h, w = ids.shape
    if replace_background and rng.random() < 0.8:
        alpha = (ids > 0).astype(np.float32)
        alpha = np.asarray(cv2.GaussianBlur(alpha, (3, 3), 0.7), np.float32)[..., None]
        bg = _procedural_background(rng, h, w)
        rgb = np.clip(alpha * rgb + (1 - alpha) * bg, 0, 255).astype(np.uint8)
    if augment:
        angle_deg = rng.uniform(-180, 180)
        drawn_scale = rng.uniform(*scale_range)  # drawn either way, so later draws stay the same
        factor = drawn_scale if scale else 1.0
        M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, factor)
        if rng.random() < 0.5:  # horizontal flip folded into the affine
            M = np.array([[-1.0, 0.0, w - 1.0], [0.0, 1.0, 0.0]]) @ np.vstack([M, [0, 0, 1]])
        # Pixels that come from outside the frame become plain table (its median colour
        # and depth): reflecting the border would mirror objects without their labels.
        table = ids == 0
        table_rgb = np.median(rgb[table], axis=0) if table.any() else np.zeros(3)
        table_valid = table & (depth > 0)
        table_mm = float(np.median(depth[table_valid])) if table_valid.any() else 0.0
        const = cv2.BORDER_CONSTANT
        inside = (
            cv2.warpAffine(np.ones((h, w), np.uint8), M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const)
            > 0
        )
        rgb = np.asarray(
            cv2.warpAffine(rgb, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), np.uint8
        )
        rgb[~inside] = table_rgb.astype(np.uint8)
        depth = np.asarray(
            cv2.warpAffine(depth, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const, borderValue=0),
            np.uint16,
        )
        depth[~inside] = np.uint16(round(table_mm))
        if height is not None:  # outside the frame is table: height 0
            height = np.asarray(
                cv2.warpAffine(height, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const, borderValue=0),
                np.int16,
            )
        ids = np.asarray(
            cv2.warpAffine(ids, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const, borderValue=0), np.uint8
        )
        img = rgb.astype(np.float32)
        img = img * rng.uniform(0.6, 1.4) + rng.uniform(-30, 30)  # brightness / contrast
        img *= rng.uniform(0.85, 1.15, size=3).astype(np.float32)  # white balance
        if rng.random() < 0.3:  # sharpen (unsharp mask)
            blur = cv2.GaussianBlur(img, (0, 0), 1.0)
            img = img + rng.uniform(0.3, 1.2) * (img - blur)
        img += rng.normal(0, rng.uniform(0, 8), size=img.shape).astype(np.float32)
        rgb = np.clip(img, 0, 255).astype(np.uint8)
        if rng.random() < 0.3:  # more missing depth
            holes = rng.random((h // 8 + 1, w // 8 + 1)) < rng.uniform(0.02, 0.2)
            holes_full = cv2.resize(holes.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            depth = np.where(holes_full, np.uint16(0), depth)
            if height is not None:
                height = np.where(holes_full, np.int16(NO_HEIGHT), height)
    cw, ch = min(crop_px[0], w), min(crop_px[1], h)
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    sl = (slice(y0, y0 + ch), slice(x0, x0 + cw))
    return TrainingSample(
        rgb=np.ascontiguousarray(rgb[sl]),
        depth_mm=np.ascontiguousarray(depth[sl]),
        ids=np.ascontiguousarray(ids[sl]),
        classes=sample.classes,
        height_mm=None if height is None else np.ascontiguousarray(height[sl]),
    )


def _network_input(spec: ModelSpec, sample: TrainingSample) -> npt.NDArray[np.float32]:
    """The 5-channel input of a sample already at input resolution."""
    from grasplog.pipeline.learned.inference import prepare_input

    depth_m = sample.depth_mm.astype(np.float32) * np.float32(0.001)
    h, w = sample.ids.shape
    height_m = None
    if sample.height_mm is not None:
        height_m = np.where(
            sample.height_mm == NO_HEIGHT,
            np.float32(np.nan),
            sample.height_mm.astype(np.float32) * np.float32(0.001),
        ).astype(np.float32)
    # a crop is already at scale: the input has its size
    return prepare_input(spec, sample.rgb, depth_m, height_m=height_m, size=(w, h))


# --------------------------------------------------------------------------- training


def _batches(order: npt.NDArray[np.int64], batch_size: int) -> Iterator[npt.NDArray[np.int64]]:
    for start in range(0, len(order), batch_size):
        yield order[start : start + batch_size]


def train_segmenter(options: TrainOptions) -> TrainReport:
    """Train a segmenter and write its weights and metrics log; see the module doc."""
    options.validate()
    import torch

    from grasplog.pipeline.learned.model import ModelSpec, build_model
    from grasplog.pipeline.learned.targets import encode_targets, segmenter_loss, stack_targets
    from grasplog.pipeline.learned.weights import save_checkpoint
    from grasplog.progress import progress

    init = _load_init(options) if options.init is not None else None
    spec = options.spec if options.spec is not None else (init.spec if init is not None else ModelSpec())
    run_options = _options_dict(options, init_sha256=None if init is None else init.sha256)
    factory = options.scene_factory
    if factory is None:
        factory = varied_camera_scene_factory if options.vary_camera else synthetic_scene_factory
    torch.set_num_threads(options.threads)
    torch.use_deterministic_algorithms(True)
    started = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(options.seed)
        model = build_model(spec)
    if init is not None:
        # a grown network (a fine or embedding branch added) keeps its fresh layers; an
        # embedding branch of another shape than the init's starts afresh
        state = init.state_dict
        if init.spec.has_embed and _embed_reshaped(init.spec, spec):
            state = {k: v for k, v in state.items() if not k.startswith("embed_head.")}
        if init.spec.depth_scale_m != spec.depth_scale_m:
            state = _rescale_depth_input(state, spec.depth_scale_m / init.spec.depth_scale_m)
        missing, unexpected = model.load_state_dict(state, strict=False)
        if unexpected or any(not key.startswith(("fine_", "embed_head.")) for key in missing):
            msg = f"--init {options.init}: its weights do not fit the network (missing {missing}, unexpected {unexpected})"
            raise InputError(msg)
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    model.train()
    steps_per_epoch = math.ceil(options.scenes / options.batch_size)
    total_steps = steps_per_epoch * options.epochs
    warmup = min(100, max(1, total_steps // 20))
    optimizer = torch.optim.AdamW(model.parameters(), lr=options.learning_rate, weight_decay=1e-4)

    def lr_at(step: int) -> float:
        if step < warmup:
            return options.learning_rate * (step + 1) / warmup
        t = (step - warmup) / max(1, total_steps - warmup)
        return options.learning_rate * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))

    metrics_path = options.output.with_suffix(".metrics.jsonl")
    partial_path = options.partial_path
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    cache: list[TrainingSample | None] = [None] * options.scenes
    epoch_losses: list[float] = []
    first_loss = math.nan
    start_epoch = 0
    prior_elapsed_s = 0.0
    resumed = _load_training_state(run_options, spec, partial_path) if options.resume else None
    if resumed is not None:
        model.load_state_dict(resumed["state_dict"])
        optimizer.load_state_dict(resumed["optimizer"])
        epoch_losses = [float(x) for x in resumed["epoch_losses"]]
        first_loss = float(resumed["first_loss"])
        start_epoch = len(epoch_losses)
        prior_elapsed_s = float(resumed["elapsed_s"])
        _truncate_log(metrics_path, start_epoch)
    step = start_epoch * steps_per_epoch
    bar = progress(
        range(step, total_steps),
        total=total_steps,
        initial=step,
        desc="train segmenter",
        unit="step",
        enabled=options.show_progress,
    )
    bar_iter = iter(bar)
    with metrics_path.open("a" if resumed is not None else "w", encoding="utf-8") as log:
        if resumed is None:
            log.write(json.dumps({"event": "start", "spec": spec.to_dict(), "options": run_options}) + "\n")
        else:
            log.write(json.dumps({"event": "resume", "epoch": start_epoch, "step": step}) + "\n")
        for epoch in range(start_epoch, options.epochs):
            order = np.random.default_rng((options.seed, epoch, 1 << 20)).permutation(options.scenes)
            running = 0.0
            count = 0
            for batch_idx in _batches(order, options.batch_size):
                inputs = []
                targets = []
                for index in batch_idx.tolist():
                    base = cache[index]
                    if base is None:
                        preset = options.presets[index % len(options.presets)]
                        base = factory(train_scene_seed(options.seed, index), preset, spec)
                        cache[index] = base
                    rng = np.random.default_rng((options.seed, epoch, index))
                    sample = augment_sample(
                        base,
                        rng,
                        augment=options.augment,
                        replace_background=options.replace_background,
                        crop_px=options.crop_px,
                        scale=options.scale_augment,
                        scale_range=options.scale_range,
                    )
                    inputs.append(_network_input(spec, sample))
                    out_size = (_half(sample.ids.shape[1]), _half(sample.ids.shape[0]))
                    ids_out = np.asarray(
                        cv2.resize(sample.ids, out_size, interpolation=cv2.INTER_NEAREST), np.uint8
                    )
                    depth_out = (
                        np.asarray(
                            cv2.resize(sample.depth_mm, out_size, interpolation=cv2.INTER_NEAREST), np.uint16
                        )
                        if options.contact_core
                        else None
                    )
                    targets.append(
                        encode_targets(
                            spec,
                            ids_out,
                            sample.classes,
                            fine_ids=sample.ids if spec.has_fine else None,
                            contact_core=options.contact_core,
                            depth_mm=depth_out,
                            fine_depth_mm=sample.depth_mm if spec.fine_core else None,
                        )
                    )
                x = torch.from_numpy(np.stack(inputs)).contiguous(memory_format=torch.channels_last)
                batch = stack_targets(targets)
                for group in optimizer.param_groups:
                    group["lr"] = lr_at(step)
                raw = model(x)
                loss, parts = segmenter_loss(
                    spec,
                    raw,
                    batch,
                    balanced=options.instance_weights,
                    balance_classes=options.class_weights,
                    center_weight=options.center_weight,
                    embed_weight=options.embed_weight,
                    embed_push_px=options.embed_push_px,
                )
                if not math.isfinite(parts.total):
                    msg = f"training diverged at step {step} (loss {parts.total}); lower TrainOptions.learning_rate"
                    raise DatasetError(msg)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                optimizer.step()
                if step == 0:
                    first_loss = parts.total
                running += parts.total
                count += 1
                if step % options.log_every == 0 or step == total_steps - 1:
                    line = {"event": "step", "epoch": epoch, "step": step, "lr": lr_at(step)}
                    line.update(
                        {
                            k: round(getattr(parts, k), 6)
                            for k in parts.__slots__
                            if k != "embed" or spec.has_embed
                        }
                    )
                    line["elapsed_s"] = round(prior_elapsed_s + time.perf_counter() - started, 1)
                    log.write(json.dumps(line) + "\n")
                    log.flush()
                step += 1
                next(bar_iter, None)
            epoch_losses.append(running / max(1, count))
            log.write(
                json.dumps({"event": "epoch", "epoch": epoch, "mean_loss": round(epoch_losses[-1], 6)}) + "\n"
            )
            log.flush()
            if epoch < options.epochs - 1:  # to resume from, and a look at the run so far
                training_state = {
                    "options": run_options,
                    "torch": str(torch.__version__),
                    "optimizer": optimizer.state_dict(),
                    "epoch_losses": list(epoch_losses),
                    "first_loss": first_loss,
                    "elapsed_s": prior_elapsed_s + time.perf_counter() - started,
                }
                save_checkpoint(
                    partial_path,
                    spec=spec,
                    state_dict=model.state_dict(),
                    meta={"epoch": epoch},
                    training_state=training_state,
                )
        model.eval()
        meta = {
            "options": run_options,
            "steps": step,
            "epoch_losses": [round(x, 6) for x in epoch_losses],
            "torch": str(torch.__version__),
            "python": platform.python_version(),
        }
        state = {k: v.contiguous() for k, v in model.state_dict().items()}
        sha = save_checkpoint(options.output, spec=spec, state_dict=state, meta=meta)
        partial_path.unlink(missing_ok=True)
        elapsed = prior_elapsed_s + time.perf_counter() - started
        log.write(
            json.dumps({"event": "done", "sha256": sha, "steps": step, "elapsed_s": round(elapsed, 1)}) + "\n"
        )
    for _ in bar_iter:
        pass
    return TrainReport(
        output=options.output,
        sha256=sha,
        metrics_path=metrics_path,
        steps=step,
        epochs=options.epochs,
        scenes=options.scenes,
        first_loss=first_loss,
        final_loss=epoch_losses[-1],
        epoch_losses=tuple(epoch_losses),
        elapsed_s=elapsed,
        resumed_at_epoch=start_epoch,
    )


def _load_training_state(
    wanted: dict[str, Any], spec: ModelSpec, partial_path: Path
) -> dict[str, Any] | None:
    """The state of an interrupted run with the options ``wanted`` to resume, or None
    (nothing to resume: start afresh)."""
    import torch

    from grasplog.pipeline.learned.weights import load_training_state

    if not partial_path.is_file():
        return None
    state = load_training_state(partial_path)
    if state is None:
        msg = f"{partial_path} holds no training state (written by a grasplog before --resume existed); delete it and train without --resume"
        raise InputError(msg)
    if state["spec"] != spec.to_dict():
        msg = f"{partial_path} was trained with another network ({state['spec']}); give the same --input-width, --depth-feature and --fine-channels, or delete it to start afresh"
        raise InputError(msg)
    recorded = dict(state["options"])
    if recorded != wanted:
        differ = sorted(k for k in recorded.keys() | wanted.keys() if recorded.get(k) != wanted.get(k))
        shown = "; ".join(f"{k}: {recorded.get(k)!r} in the run, {wanted.get(k)!r} now" for k in differ)
        msg = f"cannot resume {partial_path}: its run had other options ({shown}); rerun with the run's options, or delete it to start afresh"
        raise InputError(msg)
    if state["torch"] != str(torch.__version__):
        msg = f"cannot resume {partial_path} bit for bit: it was trained with torch {state['torch']}, this is torch {torch.__version__}; delete it to start afresh"
        raise InputError(msg)
    if len(state["epoch_losses"]) >= wanted["epochs"]:
        msg = f"{partial_path} already holds {len(state['epoch_losses'])} epochs of a {wanted['epochs']}-epoch run; delete it to start afresh"
        raise InputError(msg)
    return state


def _truncate_log(metrics_path: Path, epochs_done: int) -> None:
    """Drop a metrics log's lines after its ``epochs_done``-th epoch record (the steps the
    interrupted run made past its last saved state, which the resumed run repeats)."""
    if not metrics_path.is_file():
        return
    kept: list[str] = []
    seen = 0
    for line in metrics_path.read_text(encoding="utf-8").splitlines():
        if seen >= epochs_done:
            break
        kept.append(line)
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by the interruption
            kept.pop()
            break
        if record.get("event") == "epoch":
            seen += 1
    metrics_path.write_text("".join(k + "\n" for k in kept), encoding="utf-8")


def init_checkpoint(init: str) -> Checkpoint:
    """The weights ``--init`` names (shipped name, hash-checked, or a weights file)."""
    from grasplog.pipeline.learned.weights import SHIPPED_WEIGHTS, load_checkpoint, shipped_path

    entry = next((w for w in SHIPPED_WEIGHTS if w.name == init), None)
    path = shipped_path(init) if entry is not None else Path(init)
    if not path.is_file():
        known = ", ".join(w.name for w in SHIPPED_WEIGHTS)
        msg = f"--init {init!r} is neither shipped weights ({known}) nor a weights file"
        raise InputError(msg)
    return load_checkpoint(path, expected_sha256=entry.sha256 if entry is not None else None)


def _load_init(options: TrainOptions) -> Checkpoint:
    """The weights a fine-tuning run starts from (``options.init``), checked."""
    assert options.init is not None
    checkpoint = init_checkpoint(options.init)
    if (
        options.spec is not None
        and options.spec != checkpoint.spec
        and not _grows(checkpoint.spec, options.spec)
    ):
        msg = f"--init {options.init} has its own network ({checkpoint.spec.to_dict()}); drop the network options (--input-width, --depth-feature) when fine-tuning (--fine-channels and --fine-core may add a fine branch to weights without one)"
        raise InputError(msg)
    return checkpoint


#: The input convolutions of a :class:`SegmenterNet` (channel 3 is the depth feature).
_INPUT_CONVS = ("stem.0.weight", "fine_lat.0.weight")


def _rescale_depth_input(state: dict[str, Any], factor: float) -> dict[str, Any]:
    """``state`` with the input convolutions' depth-channel weights multiplied by
    ``factor`` (the new depth scale over the old): the network computes what it did, up
    to the clipping of the depth channel, while the depth channel's weights learn at the
    new scale."""
    out = dict(state)
    for key in _INPUT_CONVS:
        if key in out:
            weight = out[key].clone()
            weight[:, 3] *= factor
            out[key] = weight
    return out


def _grows(base: ModelSpec, spec: ModelSpec) -> bool:
    """Whether ``spec`` is ``base`` with a fine branch added and/or an embedding branch
    added, reshaped or given other coordinate channels, and/or another depth scale
    (trained from ``base``'s weights; a reshaped branch starts afresh, new coordinate
    channels keep the branch's weights, a new depth scale rescales the input
    convolutions' depth weights)."""
    fine = not base.has_fine and spec.has_fine
    embed = spec.has_embed and _embed_reshaped(base, spec)
    coords = spec.has_embed and base.embed_coord_px != spec.embed_coord_px
    depth = base.depth_scale_m != spec.depth_scale_m
    if not (fine or embed or coords or depth):
        return False
    grown, start = spec, dataclasses.replace(base, depth_scale_m=spec.depth_scale_m)
    if fine:
        grown = dataclasses.replace(grown, fine_channels=0, fine_core=False)
    if embed or coords:
        grown = dataclasses.replace(grown, embed_channels=0, embed_layers=1, embed_coord_px=0.0)
        start = dataclasses.replace(start, embed_channels=0, embed_layers=1, embed_coord_px=0.0)
    return grown == start


def _embed_reshaped(base: ModelSpec, spec: ModelSpec) -> bool:
    """Whether ``spec``'s embedding branch differs in shape from ``base``'s (or is new)."""
    return (base.embed_channels, base.embed_layers) != (spec.embed_channels, spec.embed_layers)


def _half(n: int) -> int:
    """Output size of the network along one axis of ``n`` input pixels (stride 2, padded)."""
    return (n + 1) // 2


def _options_dict(options: TrainOptions, *, init_sha256: str | None) -> dict[str, Any]:
    """The options a run records (``init_sha256``: of the weights it starts from)."""
    return {
        "scenes": options.scenes,
        "epochs": options.epochs,
        "seed": options.seed,
        "threads": options.threads,
        "augment": options.augment,
        "replace_background": options.replace_background,
        "batch_size": options.batch_size,
        "crop_px": list(options.crop_px),
        "learning_rate": options.learning_rate,
        "presets": list(options.presets),
        "scene_factory": "synthetic" if options.scene_factory is None else "custom",
        # only when on, so runs without it keep the bytes of files made before it existed
        **({"instance_weights": True} if options.instance_weights else {}),
        **({"class_weights": False} if not options.class_weights else {}),
        **({"vary_camera": True} if options.vary_camera else {}),
        **({"scale_augment": False} if not options.scale_augment else {}),
        **({"scale_range": list(options.scale_range)} if options.scale_range != DEFAULT_SCALE_RANGE else {}),
        **({"contact_core": True} if options.contact_core else {}),
        **({"center_weight": options.center_weight} if options.center_weight != 1.0 else {}),
        **({"embed_weight": options.embed_weight} if options.embed_weight != 1.0 else {}),
        **({"embed_push_px": options.embed_push_px} if options.embed_push_px else {}),
        **({"init": options.init, "init_sha256": init_sha256} if options.init else {}),
        **options.extra_meta,
    }
