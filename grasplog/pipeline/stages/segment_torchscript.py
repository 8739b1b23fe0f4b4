"""segment.torchscript: a user's scripted instance segmenter behind the Segmenter protocol.

The model follows torchvision's Mask R-CNN output convention: called with a list of one
3×H×W float RGB image in [0, 1] (``input_format = "list"``, optionally with depth in
metres as a 4th channel) or a 1×C×H×W batch (``"batch"``), it returns, for the image,
a dict with ``boxes`` [N, 4] (x0, y0, x1, y1 px), ``labels`` [N] (int), ``scores`` [N]
and ``masks`` [N, 1, H, W] (probabilities). A list of such dicts, or the
``(losses, detections)`` tuple a scripted torchvision detector returns, is accepted too.

``class_map`` names the labels: entry ``i`` is label ``i`` (torchvision's label 0 is the
background, so entry 0 is usually ``"__background__"``). An entry is either a grasplog
subcategory (``"hollow"``) or ``"name:subcategory"`` (``"bottle:plain"``): the name goes to
``Detection.class_name``. When ``class_map`` is empty, it is read from a JSON sidecar
``MODEL.json`` beside the model (``{"class_map": [...]}``). Export a torchvision model with
``torch.jit.script(model.eval()).save("model.pt")``.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.registry import StageContext, register
from grasplog.types import (
    SUBCATEGORIES,
    SUBCATEGORY_TO_CATEGORY,
    Detection,
    DetectionArray,
    Observation,
    Subcategory,
)

__all__ = ["TorchScriptSegmentConfig", "TorchScriptSegmenter", "parse_class_map"]


@dataclass(frozen=True, slots=True)
class TorchScriptSegmentConfig:
    """Parameters of the TorchScript adapter."""

    path: str = ""
    """The scripted model file (torch.jit.save); --segmenter torchscript:PATH sets it."""
    class_map: tuple[str, ...] = ()
    """Label i's name: a subcategory or "name:subcategory"; empty = read MODEL.json beside the model."""
    score_threshold: float = 0.5
    """Detections scoring below this are dropped."""
    mask_threshold: float = 0.5
    """Mask probability above which a pixel belongs to the instance."""
    input_format: Literal["list", "batch"] = "list"
    """Call the model with a list of C×H×W images (torchvision) or a 1×C×H×W batch."""
    with_depth: bool = False
    """Append depth on the colour grid (m, 0 = missing) as a 4th input channel."""

    def validate(self) -> None:
        for name in ("score_threshold", "mask_threshold"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                msg = f"segment.{name} must be in [0, 1), got {value}"
                raise ConfigError(msg)


def parse_class_map(entries: tuple[str, ...] | list[str]) -> tuple[tuple[str, Subcategory | None], ...]:
    """(class name, subcategory) per label; label 0's ``__background__`` maps to None."""
    parsed: list[tuple[str, Subcategory | None]] = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, str):
            msg = f"class_map[{i}] must be a string like 'bottle:plain', got {entry!r}"
            raise ConfigError(msg)
        name, sep, sub = entry.partition(":")
        sub = sub if sep else name
        if entry in ("__background__", "background", ""):
            parsed.append((entry, None))
            continue
        if sub not in SUBCATEGORIES:
            msg = f"class_map[{i}] = {entry!r} names no grasplog subcategory; write 'name:subcategory' with one of {', '.join(SUBCATEGORIES)}"
            raise ConfigError(msg)
        parsed.append((name, sub))
    return tuple(parsed)


def _sidecar_class_map(model_path: Path) -> tuple[str, ...]:
    sidecar = model_path.with_suffix(".json")
    if not sidecar.is_file():
        msg = f'segment.class_map is empty and {sidecar} does not exist; give class_map = ["__background__", "bottle:plain", ...] or write that JSON sidecar'
        raise ConfigError(msg)
    try:
        data = json.loads(sidecar.read_text(encoding="utf-8"))
        entries = data["class_map"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        msg = f'{sidecar} must be JSON like {{"class_map": ["__background__", "bottle:plain"]}} ({err})'
        raise ConfigError(msg) from err
    if not isinstance(entries, list):
        msg = f"{sidecar}: class_map must be a list of strings, got {type(entries).__name__}"
        raise ConfigError(msg)
    return tuple(entries)


def _detections_dict(output: Any) -> dict[str, Any]:
    """The per-image dict of a Mask R-CNN-style output (dict, [dict], or (losses, [dict]))."""
    if isinstance(output, tuple) and len(output) == 2 and isinstance(output[1], list):
        output = output[1]
    if isinstance(output, list):
        if len(output) != 1:
            msg = f"the scripted model returned {len(output)} results for one image; expected one dict"
            raise ModelError(msg)
        output = output[0]
    if not isinstance(output, dict):
        msg = f"the scripted model returned {type(output).__name__}; expected a dict with boxes, labels, scores, masks (torchvision Mask R-CNN convention)"
        raise ModelError(msg)
    missing = [k for k in ("boxes", "labels", "scores", "masks") if k not in output]
    if missing:
        msg = f"the scripted model's output lacks {', '.join(missing)}; expected boxes [N,4], labels [N], scores [N], masks [N,1,H,W]"
        raise ModelError(msg)
    return output


@register("segment", "torchscript", TorchScriptSegmentConfig)
class TorchScriptSegmenter:
    """A user's TorchScript instance segmenter (torchvision Mask R-CNN convention)."""

    name = "torchscript"

    def __init__(self, config: TorchScriptSegmentConfig, context: StageContext) -> None:
        import torch

        from grasplog.pipeline.learned.weights import sha256_file
        from grasplog.pipeline.stages.segment_learned import configure_torch

        if not config.path:
            msg = "segment.impl = 'torchscript' needs segment.path; use --segmenter torchscript:MODEL.pt"
            raise ConfigError(msg)
        path = Path(config.path).expanduser()
        if not path.is_file():
            msg = f"the scripted model {path} does not exist; check --segmenter torchscript:PATH"
            raise ModelError(msg)
        configure_torch(context)
        self.config = config
        self._path = path
        self._sha256 = sha256_file(path)
        entries = config.class_map or _sidecar_class_map(path)
        self.class_map = parse_class_map(entries)
        try:
            with warnings.catch_warnings():  # TorchScript is the format users' models come in
                warnings.filterwarnings(
                    "ignore", message=r".*torch\.jit\.load.*deprecated", category=DeprecationWarning
                )
                self._model = torch.jit.load(str(path), map_location="cpu")  # type: ignore[no-untyped-call]
        except (RuntimeError, ValueError) as err:
            msg = f"{path} is not a loadable TorchScript model ({err}); save it with torch.jit.script(model).save(path)"
            raise ModelError(msg) from err
        self._model.eval()

    def model_info(self) -> tuple[tuple[str, str], ...]:
        """(model name, sha256 of the scripted file)."""
        return ((f"segment.torchscript/{self._path.stem}", self._sha256),)

    def _input(self, observation: Observation) -> Any:
        import torch

        rgb = np.ascontiguousarray(observation.color.rgb())
        image = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)
        if self.config.with_depth:
            from grasplog.pipeline.depthmap import depth_in_color_frame

            depth = torch.from_numpy(depth_in_color_frame(observation))[None]
            image = torch.cat([image, depth], dim=0)
        return [image] if self.config.input_format == "list" else image[None]

    def segment(self, observation: Observation) -> DetectionArray:
        """Detections of the scripted model above the score threshold, highest score first."""
        import cv2
        import torch

        color = observation.color
        with torch.inference_mode():
            try:
                output = self._model(self._input(observation))
            except RuntimeError as err:
                msg = f"the scripted model {self._path.name} failed on a {color.width}×{color.height} frame: {err}"
                raise ModelError(msg) from err
        result = _detections_dict(output)
        scores = result["scores"].detach().float().reshape(-1).numpy()
        labels = result["labels"].detach().reshape(-1).numpy().astype(np.int64)
        masks = result["masks"].detach().float()
        if masks.ndim == 4:
            masks = masks[:, 0]
        n = scores.shape[0]
        if labels.shape[0] != n or masks.shape[0] != n:
            msg = f"the scripted model returned {n} scores, {labels.shape[0]} labels and {masks.shape[0]} masks; they must agree"
            raise ModelError(msg)
        order = np.argsort(-scores, kind="stable")
        detections: list[Detection] = []
        for i in order.tolist():
            score = float(scores[i])
            if score < self.config.score_threshold:
                continue
            label = int(labels[i])
            if not 0 <= label < len(self.class_map) or self.class_map[label][1] is None:
                msg = f"the scripted model predicted label {label}, which segment.class_map ({len(self.class_map)} entries) does not map to a subcategory; extend class_map"
                raise ModelError(msg)
            name, sub = self.class_map[label]
            assert sub is not None
            prob = masks[i].numpy()
            if prob.shape != (color.height, color.width):
                prob = cv2.resize(prob, (color.width, color.height), interpolation=cv2.INTER_LINEAR)
            mask = prob > self.config.mask_threshold
            if not mask.any():
                continue
            rows = np.nonzero(mask.any(axis=1))[0]
            cols = np.nonzero(mask.any(axis=0))[0]
            detections.append(
                Detection(
                    instance_id=len(detections) + 1,
                    bbox_px=(int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1),
                    category=SUBCATEGORY_TO_CATEGORY[sub],
                    subcategory=sub,
                    score=score,
                    mask=mask,
                    class_name=name,
                )
            )
        return DetectionArray(
            stamp_ns=observation.stamp_ns,
            width=color.width,
            height=color.height,
            detections=tuple(detections),
            frame_id=color.frame_id,
        )
