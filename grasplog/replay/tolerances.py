"""Tolerance policies: which difference between a golden and a candidate is acceptable.

A policy is one TOML file with a table per topic and a rule per field (DESIGN.md §6)::

    [topic."/grasp/target"]
    position_m = {abs = 0.002}       # metres, Euclidean
    angle_rad = {abs_deg = 2}        # closing axis, modulo 180°

The documented defaults ship as ``grasplog/replay/default_tolerances.toml`` (printed by
:func:`default_policy_text`); a user's file is laid over them field by field. Unknown
topics tables, fields and rule keys are errors, so a typo never silently loosens a test.

This module also holds the semantic metrics the rules are measured with: box and mask
IoU, worst-instance IoU of instance images, depth difference in mm on valid pixels,
closing-axis and rotation angles, and the Cornell rectangle criterion.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt

from grasplog.errors import InputError
from grasplog.topics import (
    ARM_COMMAND,
    ARM_TRAJECTORY,
    DEPTH_IMAGE,
    DETECTIONS,
    GRASP_CANDIDATES,
    GRASP_TARGET,
    GROUND_TRUTH_PREFIX,
    INSTANCES,
    OBJECT_DEPTHS,
    REFINED,
)

__all__ = [
    "FIELD_KINDS",
    "RULE_KINDS",
    "FieldKind",
    "Rule",
    "RuleKind",
    "TolerancePolicy",
    "TopicPolicy",
    "axis_difference_rad",
    "box_iou",
    "cornell_criterion",
    "default_policy_text",
    "depth_difference_mm",
    "instance_worst_iou",
    "load_policy",
    "mask_iou",
    "quaternion_angle_rad",
    "schema_of",
]

RuleKind = Literal["exact", "abs", "abs_mm", "abs_deg", "rel", "iou", "valid_mm", "cornell", "ignore"]
RULE_KINDS: Final[tuple[RuleKind, ...]] = (
    "exact",
    "abs",
    "abs_mm",
    "abs_deg",
    "rel",
    "iou",
    "valid_mm",
    "cornell",
    "ignore",
)

#: What a field holds, which decides the rules that apply to it.
FieldKind = Literal[
    "label",  # class, count, id, name, flag: exact only
    "scalar",  # a number in its own unit
    "scalar_m",  # metres
    "vector",  # several numbers in their own unit (pixels, ns)
    "vector_m",  # a position or several lengths in metres
    "vector_rad",  # joint angles
    "axis_rad",  # an image-plane closing axis (modulo π)
    "rotation",  # a unit quaternion (x, y, z, w)
    "box",  # a pixel box (x0, y0, x1, y1)
    "mask",  # a boolean mask
    "id_image",  # a mono16 instance-id image
    "depth_image",  # a depth image in metres, 0 = missing
    "rectangle",  # a grasp as a Cornell rectangle
]

_ALLOWED: Final[dict[str, frozenset[str]]] = {
    "label": frozenset({"exact", "ignore"}),
    "scalar": frozenset({"exact", "ignore", "abs", "rel"}),
    "scalar_m": frozenset({"exact", "ignore", "abs", "rel", "abs_mm"}),
    "vector": frozenset({"exact", "ignore", "abs", "rel"}),
    "vector_m": frozenset({"exact", "ignore", "abs", "rel", "abs_mm"}),
    "vector_rad": frozenset({"exact", "ignore", "abs", "rel", "abs_deg"}),
    "axis_rad": frozenset({"exact", "ignore", "abs", "abs_deg"}),
    "rotation": frozenset({"exact", "ignore", "abs", "abs_deg"}),
    "box": frozenset({"exact", "ignore", "iou"}),
    "mask": frozenset({"exact", "ignore", "iou"}),
    "id_image": frozenset({"exact", "ignore", "iou"}),
    "depth_image": frozenset({"exact", "ignore", "abs", "valid_mm"}),
    "rectangle": frozenset({"ignore", "cornell"}),
}

_GRASP_FIELDS: Final[dict[str, FieldKind]] = {
    "instance_id": "label",
    "category": "label",
    "subcategory": "label",
    "rule": "label",
    "feasible": "label",
    "center_px": "vector",
    "angle_rad": "axis_rad",
    "width_m": "scalar_m",
    "width_px": "scalar",
    "jaw_m": "scalar_m",
    "depth_m": "scalar_m",
    "quality": "scalar",
    "position_camera_m": "vector_m",
    "rotation_camera_rad": "rotation",
    "position_m": "vector_m",
    "rotation_rad": "rotation",
    "rectangle": "rectangle",
}

#: The comparable fields of each message schema, and what they hold.
FIELD_KINDS: Final[dict[str, dict[str, FieldKind]]] = {
    "instances": {"shape": "label", "ids": "id_image"},
    "detections": {
        "count": "label",
        "instance_id": "label",
        "category": "label",
        "subcategory": "label",
        "class_name": "label",
        "bbox_px": "box",
        "mask": "mask",
        "score": "scalar",
    },
    "object_depths": {
        "count": "label",
        "target_id": "label",
        "instance_id": "label",
        "chosen_method": "label",
        "depth_m": "scalar_m",
        "methods": "vector_m",
        "valid_fraction": "scalar",
        "true_depth_m": "scalar_m",
    },
    "grasps": {"count": "label", "target_id": "label", **_GRASP_FIELDS},
    "grasp": dict(_GRASP_FIELDS),
    "trajectory": {
        "joint_names": "label",
        "count": "label",
        "positions_rad": "vector_rad",
        "velocities_rad_s": "vector",
        "time_from_start_ns": "vector",
        "gripper_width_m": "vector_m",
    },
    "command": {
        "sequence": "label",
        "kind": "label",
        "instance_id": "label",
        "joint_names": "label",
        "accepted": "label",
        "reason": "label",
        "target_rad": "vector_rad",
        "position_m": "vector_m",
        "rotation_rad": "rotation",
        "gripper_width_m": "scalar_m",
        "max_velocity_rad_s": "scalar",
    },
    "depth_image": {"depth_m": "depth_image", "valid": "mask"},
}

_TOPIC_SCHEMAS: Final[dict[str, str]] = {
    INSTANCES: "instances",
    REFINED: "instances",
    DETECTIONS: "detections",
    OBJECT_DEPTHS: "object_depths",
    GRASP_CANDIDATES: "grasps",
    GRASP_TARGET: "grasp",
    ARM_TRAJECTORY: "trajectory",
    ARM_COMMAND: "command",
    DEPTH_IMAGE: "depth_image",
}


def schema_of(topic: str) -> str | None:
    """The comparable schema of ``topic`` (``/ground_truth`` mirrors share their base's)."""
    if topic.startswith(GROUND_TRUTH_PREFIX + "/"):
        topic = topic[len(GROUND_TRUTH_PREFIX) :]
    return _TOPIC_SCHEMAS.get(topic)


# --------------------------------------------------------------------------- rules


@dataclass(frozen=True, slots=True)
class Rule:
    """One field's rule: ``kind`` and its limit (an upper bound, a lower bound for IoU).

    ``angle_deg`` is the Cornell criterion's angle limit (its ``limit`` is the IoU).
    """

    kind: RuleKind
    limit: float = 0.0
    angle_deg: float = 30.0

    def accepts(self, measure: float) -> bool:
        """True when a measured difference (or IoU) is within this rule."""
        if self.kind == "ignore":
            return True
        if math.isnan(measure):
            return False
        if self.kind == "cornell":  # Cornell: IoU strictly above the limit
            return measure > self.limit
        if self.kind == "iou":
            return measure >= self.limit
        if self.kind == "exact":
            return measure == 0.0
        return measure <= self.limit

    def describe(self) -> str:
        """``abs_mm <= 2``, ``iou >= 0.9``, ``exact``..."""
        if self.kind in ("exact", "ignore"):
            return self.kind
        if self.kind == "cornell":
            return f"cornell (iou > {self.limit:g}, angle <= {self.angle_deg:g} deg)"
        op = ">=" if self.kind == "iou" else "<="
        return f"{self.kind} {op} {self.limit:g}"


EXACT: Final = Rule("exact")
IGNORE: Final = Rule("ignore")


@dataclass(frozen=True, slots=True)
class TopicPolicy:
    """The rules of one topic: skip it, compare its bytes, or compare its fields."""

    ignore: bool = False
    bytes_only: bool = False
    fields: Mapping[str, Rule] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class TolerancePolicy:
    """Per-topic, per-field rules; ``source`` names the files it was read from."""

    topics: Mapping[str, TopicPolicy]
    source: str = "defaults"

    def topic(self, topic: str) -> TopicPolicy:
        """The policy of ``topic``; a ground-truth mirror falls back to its base topic."""
        found = self.topics.get(topic)
        if found is not None:
            return found
        schema = schema_of(topic)
        if schema is None or schema == "depth_image":
            return TopicPolicy(bytes_only=True)
        base = topic[len(GROUND_TRUTH_PREFIX) :] if topic.startswith(GROUND_TRUTH_PREFIX) else topic
        return self.topics.get(base, TopicPolicy(bytes_only=True))

    def rule(self, topic: str, field_name: str) -> Rule:
        """The rule of one field (exact when the policy does not name it)."""
        return self.topic(topic).fields.get(field_name, EXACT)

    def compares_fields(self, topic: str) -> bool:
        """True when differing messages of ``topic`` are decoded and compared per field."""
        policy = self.topic(topic)
        return not policy.ignore and not policy.bytes_only and schema_of(topic) is not None


def _parse_rule(raw: Any, *, where: str, kind_of_field: FieldKind) -> Rule:
    if isinstance(raw, str) and raw in ("exact", "ignore"):
        raw = {raw: True}
    if not isinstance(raw, Mapping):
        msg = f"{where} must be a rule table such as {{abs = 0.002}} or {{iou = 0.9}}, got {raw!r}; see `grasplog diff --help`"
        raise InputError(msg)
    keys = set(raw)
    if "cornell" in keys:
        extra = keys - {"cornell", "iou", "angle_deg"}
        if extra or raw["cornell"] is not True:
            msg = f"{where}: a Cornell rule is {{cornell = true, iou = 0.25, angle_deg = 30}}, got {dict(raw)!r}"
            raise InputError(msg)
        rule = Rule(
            "cornell",
            limit=_number(raw.get("iou", 0.25), where),
            angle_deg=_number(raw.get("angle_deg", 30.0), where),
        )
    else:
        if len(keys) != 1:
            msg = f"{where} must hold exactly one of {', '.join(RULE_KINDS)}, got {sorted(keys)}"
            raise InputError(msg)
        (kind,) = keys
        if kind not in RULE_KINDS:
            msg = f"{where}: unknown rule {kind!r}; rules are {', '.join(RULE_KINDS)}"
            raise InputError(msg)
        value = raw[kind]
        if kind in ("exact", "ignore"):
            if value is not True:
                msg = f"{where}: write {{{kind} = true}}, got {{{kind} = {value!r}}}"
                raise InputError(msg)
            rule = Rule(kind)
        else:
            rule = Rule(kind, limit=_number(value, where))
    if rule.kind not in _ALLOWED[kind_of_field]:
        allowed = ", ".join(sorted(_ALLOWED[kind_of_field]))
        msg = f"{where}: rule {rule.kind} does not apply to a {kind_of_field} field; use one of {allowed}"
        raise InputError(msg)
    return rule


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(float(value)):
        msg = f"{where} needs a number, got {value!r}"
        raise InputError(msg)
    if float(value) < 0:
        msg = f"{where} needs a limit >= 0, got {value!r}"
        raise InputError(msg)
    return float(value)


def _parse_policy(data: Mapping[str, Any], *, source: str) -> dict[str, TopicPolicy]:
    unknown = sorted(set(data) - {"topic"})
    if unknown:
        msg = f'{source}: unknown table(s) {", ".join(unknown)}; a tolerance policy holds only [topic."/name"] tables'
        raise InputError(msg)
    topics = data.get("topic", {})
    if not isinstance(topics, Mapping):
        msg = f'{source}: [topic] must be a table of topics, e.g. [topic."/grasp/target"]'
        raise InputError(msg)
    out: dict[str, TopicPolicy] = {}
    for topic, table in topics.items():
        if not topic.startswith("/") or not isinstance(table, Mapping):
            msg = f'{source}: topic tables are written [topic."/grasp/target"], got {topic!r}'
            raise InputError(msg)
        schema = schema_of(topic)
        kinds = FIELD_KINDS.get(schema, {}) if schema else {}
        ignore = table.get("ignore", False)
        bytes_only = table.get("bytes", schema is None)
        if not isinstance(ignore, bool) or not isinstance(bytes_only, bool):
            msg = f"{source}: {topic}: ignore and bytes take true or false"
            raise InputError(msg)
        fields: dict[str, Rule] = {}
        for name, raw in table.items():
            if name in ("ignore", "bytes"):
                continue
            if name not in kinds:
                known = ", ".join(sorted(kinds)) or "none (compare its bytes, or ignore it)"
                msg = f"{source}: {topic} has no comparable field {name!r}; its fields: {known}"
                raise InputError(msg)
            fields[name] = _parse_rule(raw, where=f"{source}: {topic}.{name}", kind_of_field=kinds[name])
        out[topic] = TopicPolicy(ignore=ignore, bytes_only=bytes_only, fields=fields)
    return out


def _merge(
    base: Mapping[str, TopicPolicy], over: Mapping[str, TopicPolicy], raw: Mapping[str, Any]
) -> dict[str, TopicPolicy]:
    """``over`` laid on ``base``: topic flags only where the file sets them, fields one by one."""
    merged = dict(base)
    tables = raw.get("topic", {})
    for topic, policy in over.items():
        old = merged.get(topic, TopicPolicy(bytes_only=schema_of(topic) is None))
        table = tables.get(topic, {})
        merged[topic] = TopicPolicy(
            ignore=policy.ignore if "ignore" in table else old.ignore,
            # naming field rules means comparing fields, unless the file says bytes = true
            bytes_only=policy.bytes_only if "bytes" in table else old.bytes_only and not policy.fields,
            fields={**old.fields, **policy.fields},
        )
    return merged


def default_policy_text() -> str:
    """The documented default policy, as TOML."""
    return (resources.files("grasplog.replay") / "default_tolerances.toml").read_text(encoding="utf-8")


@functools.cache
def _defaults() -> dict[str, TopicPolicy]:
    return _parse_policy(tomllib.loads(default_policy_text()), source="default_tolerances.toml")


def load_policy(path: str | Path | None = None) -> TolerancePolicy:
    """The default policy with ``path`` (a TOML file) laid over it field by field."""
    topics = dict(_defaults())
    if path is None:
        return TolerancePolicy(topics=topics)
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        msg = f"tolerance policy {p} does not exist; pass an existing TOML file or omit --tolerances for the defaults"
        raise InputError(msg) from err
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        msg = f"tolerance policy {p} is not readable TOML ({err}); fix the file"
        raise InputError(msg) from err
    merged = _merge(topics, _parse_policy(raw, source=str(p)), raw)
    return TolerancePolicy(topics=merged, source=f"defaults + {p}")


# --------------------------------------------------------------------------- metrics


def box_iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """IoU of two pixel boxes (x0, y0 inclusive; x1, y1 exclusive); 1.0 for two empty boxes."""
    area_a = max(0, a[2] - a[0]) * max(0, a[3] - a[1])
    area_b = max(0, b[2] - b[0]) * max(0, b[3] - b[1])
    iw = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = area_a + area_b - inter
    return 1.0 if union == 0 else inter / union


def mask_iou(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_]) -> float:
    """IoU of two boolean masks of one shape; 1.0 when both are empty, 0.0 when shapes differ."""
    if a.shape != b.shape:
        return 0.0
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else int(np.count_nonzero(a & b)) / union


def instance_worst_iou(a: npt.NDArray[np.uint16], b: npt.NDArray[np.uint16]) -> tuple[float, int]:
    """The lowest per-instance mask IoU of two instance-id images, and that instance's id.

    Every id present in either image counts (0, the background, does not); an instance
    present in one image only has IoU 0. Two images without instances give (1.0, 0).
    """
    if a.shape != b.shape:
        return 0.0, 0
    ids = np.union1d(np.unique(a), np.unique(b))
    worst, worst_id = 1.0, 0
    for raw_id in ids:
        if raw_id == 0:
            continue
        iou = mask_iou(a == raw_id, b == raw_id)
        if iou < worst:
            worst, worst_id = iou, int(raw_id)
    return worst, worst_id


def depth_difference_mm(
    expected_m: npt.NDArray[np.float32], actual_m: npt.NDArray[np.float32]
) -> tuple[float, int]:
    """Worst depth difference (mm) on pixels valid in both, and the count of pixels valid in one only.

    A depth of 0 (or NaN) is missing. Shapes that differ give (inf, every pixel).
    """
    if expected_m.shape != actual_m.shape:
        return math.inf, int(max(expected_m.size, actual_m.size))
    e = np.nan_to_num(expected_m.astype(np.float64), nan=0.0)
    a = np.nan_to_num(actual_m.astype(np.float64), nan=0.0)
    valid_e, valid_a = e > 0, a > 0
    both = valid_e & valid_a
    worst = float(np.max(np.abs(e[both] - a[both]))) * 1000.0 if both.any() else 0.0
    return worst, int(np.count_nonzero(valid_e ^ valid_a))


def axis_difference_rad(a_rad: float, b_rad: float) -> float:
    """Angle between two closing axes (rad, in [0, π/2]): axes π apart are the same axis."""
    d = math.fmod(abs(a_rad - b_rad), math.pi)
    return min(d, math.pi - d)


def quaternion_angle_rad(a_xyzw: tuple[float, ...], b_xyzw: tuple[float, ...]) -> float:
    """Rotation angle (rad, in [0, π]) between two unit quaternions (q and -q are one rotation)."""
    na = math.sqrt(sum(v * v for v in a_xyzw))
    nb = math.sqrt(sum(v * v for v in b_xyzw))
    if na == 0 or nb == 0:
        return math.pi
    dot = abs(sum(x * y for x, y in zip(a_xyzw, b_xyzw, strict=True))) / (na * nb)
    return 2.0 * math.acos(min(1.0, dot))


def cornell_criterion(expected: Any, actual: Any, *, angle_deg: float = 30.0) -> tuple[float, float]:
    """The Cornell rectangle metric of two grasps (:func:`grasplog.pipeline.cornell.as_rectangle` inputs).

    Returns (rectangle IoU, closing-axis difference in degrees). An angle beyond
    ``angle_deg`` reports IoU 0, so the criterion holds when the IoU exceeds the rule's
    limit (Cornell's 0.25). A grasp that cannot be drawn (no width) has IoU 0.
    """
    from grasplog.pipeline.cornell import angle_difference_rad, as_rectangle, rect_iou

    try:
        a, b = as_rectangle(expected), as_rectangle(actual)
    except InputError:
        return 0.0, math.nan
    diff_deg = math.degrees(angle_difference_rad(a.angle_rad, b.angle_rad))
    if not diff_deg <= angle_deg:
        return 0.0, diff_deg
    return rect_iou(a, b), diff_deg
