"""Field-by-field comparison of two decoded messages under a tolerance policy.

One comparator per message schema (see :data:`grasplog.replay.tolerances.FIELD_KINDS`).
Objects inside a message (detections, object depths, grasps) pair by ``instance_id``;
an id present on one side only is an ``instance_id`` difference. Every comparator
returns one :class:`FieldResult` per compared field with the measured difference in the
rule's unit (mm, degrees, IoU...), so a diff can say not only *that* a field moved but
by how much.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from grasplog.replay.tolerances import (
    Rule,
    TolerancePolicy,
    axis_difference_rad,
    box_iou,
    cornell_criterion,
    depth_difference_mm,
    instance_worst_iou,
    mask_iou,
    quaternion_angle_rad,
    schema_of,
)
from grasplog.types import (
    ArmCommand,
    DepthImage,
    DetectionArray,
    Grasp,
    GraspArray,
    InstanceImage,
    JointTrajectory,
    ObjectDepthArray,
    Pose,
)

__all__ = ["FieldResult", "compare_values"]


@dataclass(frozen=True, slots=True)
class FieldResult:
    """One compared field: its path, rule, measured difference and both values (short text).

    ``measure`` is in the rule's unit: mm for ``abs_mm``, degrees for ``abs_deg``, the
    IoU for ``iou``, 0 (equal) or 1 for ``exact``.
    """

    field: str
    rule: Rule
    measure: float
    within: bool
    expected: str
    actual: str

    @property
    def metric(self) -> str:
        """The rule's name and limit, e.g. ``abs_mm <= 2``."""
        return self.rule.describe()


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (tuple, list)):
        items = [_short(v) for v in value]
        return "(" + ", ".join(items[:8]) + (", ..." if len(items) > 8 else "") + ")"
    return str(value)


class _Collector:
    def __init__(self, topic: str, policy: TolerancePolicy) -> None:
        self.topic = topic
        self.policy = policy
        self.results: list[FieldResult] = []

    def rule(self, name: str) -> Rule:
        return self.policy.rule(self.topic, name)

    def add(self, path: str, rule: Rule, measure: float, expected: Any, actual: Any) -> None:
        self.results.append(
            FieldResult(
                field=path,
                rule=rule,
                measure=measure,
                within=rule.accepts(measure),
                expected=expected if isinstance(expected, str) else _short(expected),
                actual=actual if isinstance(actual, str) else _short(actual),
            )
        )

    def label(self, name: str, path: str, expected: Any, actual: Any) -> None:
        rule = self.rule(name)
        if rule.kind != "ignore":
            self.add(path, rule, 0.0 if expected == actual else 1.0, expected, actual)

    def numbers(
        self,
        name: str,
        path: str,
        expected: Sequence[float] | float,
        actual: Sequence[float] | float,
        *,
        euclidean: bool = False,
        axis: bool = False,
    ) -> None:
        """A scalar, a point (Euclidean) or a list (worst element) under its rule."""
        rule = self.rule(name)
        if rule.kind == "ignore":
            return
        e = np.atleast_1d(np.asarray(expected, dtype=np.float64))
        a = np.atleast_1d(np.asarray(actual, dtype=np.float64))
        if e.shape != a.shape:
            self.add(path, rule, math.inf, f"{e.size} values", f"{a.size} values")
            return
        same_nan = np.isnan(e) & np.isnan(a)
        if rule.kind == "exact":
            equal = bool(np.all((e == a) | same_nan))
            self.add(path, rule, 0.0 if equal else 1.0, expected, actual)
            return
        if axis:
            diff = np.array([axis_difference_rad(x, y) for x, y in zip(e, a, strict=True)])
        else:
            diff = np.abs(e - a)
        diff = np.where(same_nan, 0.0, diff)
        diff = np.where(np.isnan(diff), math.inf, diff)
        if rule.kind == "rel":
            diff = diff / np.maximum(np.abs(np.nan_to_num(e)), 1e-12)
        size = float(np.linalg.norm(diff)) if euclidean else float(np.max(diff, initial=0.0))
        if rule.kind == "abs_mm":
            size *= 1000.0
        elif rule.kind == "abs_deg":
            size = math.degrees(size)
        self.add(path, rule, size, expected, actual)

    def pose(
        self,
        position_name: str,
        rotation_name: str,
        path: str,
        expected: Pose | None,
        actual: Pose | None,
    ) -> None:
        if (expected is None) != (actual is None):
            for name in (position_name, rotation_name):
                rule = self.rule(name)
                if rule.kind != "ignore":
                    self.add(f"{path}{name}", rule, math.inf, _pose_text(expected), _pose_text(actual))
            return
        if expected is None or actual is None:
            return
        self.numbers(
            position_name, f"{path}{position_name}", expected.position_m, actual.position_m, euclidean=True
        )
        rule = self.rule(rotation_name)
        if rule.kind == "ignore":
            return
        angle = quaternion_angle_rad(expected.orientation_xyzw, actual.orientation_xyzw)
        measure = (
            (0.0 if expected.orientation_xyzw == actual.orientation_xyzw else 1.0)
            if rule.kind == "exact"
            else math.degrees(angle)
            if rule.kind == "abs_deg"
            else angle
        )
        self.add(f"{path}{rotation_name}", rule, measure, expected.orientation_xyzw, actual.orientation_xyzw)


def _pose_text(pose: Pose | None) -> str:
    return "none" if pose is None else f"position {_short(pose.position_m)} m"


def _ids(collect: _Collector, path: str, expected: Sequence[int], actual: Sequence[int]) -> list[int]:
    """Report the instance ids present on one side only; return those on both, in order."""
    if set(expected) != set(actual):
        collect.label("instance_id", f"{path}instance_id", sorted(expected), sorted(actual))
    common = set(actual)
    return [i for i in expected if i in common]


# --------------------------------------------------------------------------- schemas


def _instances(c: _Collector, e: InstanceImage, a: InstanceImage) -> None:
    c.label("shape", "shape", tuple(e.ids.shape), tuple(a.ids.shape))
    rule = c.rule("ids")
    if rule.kind == "ignore":
        return
    if rule.kind == "exact":
        equal = e.ids.shape == a.ids.shape and bool(np.array_equal(e.ids, a.ids))
        c.add("ids", rule, 0.0 if equal else 1.0, "instance ids", "equal" if equal else "different")
        return
    worst, worst_id = instance_worst_iou(e.ids, a.ids)
    path = f"ids[{worst_id}]" if worst_id else "ids"
    c.add(
        path,
        rule,
        worst,
        f"{int(np.count_nonzero(e.ids == worst_id))} px" if worst_id else "no instances",
        f"{int(np.count_nonzero(a.ids == worst_id))} px" if worst_id else "no instances",
    )


def _detections(c: _Collector, e: DetectionArray, a: DetectionArray) -> None:
    c.label("count", "count", len(e.detections), len(a.detections))
    by_id = {d.instance_id: d for d in a.detections}
    common = _ids(c, "", [d.instance_id for d in e.detections], list(by_id))
    mine = {d.instance_id: d for d in e.detections}
    for iid in common:
        de, da, p = mine[iid], by_id[iid], f"detections[{iid}]."
        for name in ("category", "subcategory", "class_name"):
            c.label(name, p + name, getattr(de, name), getattr(da, name))
        rule = c.rule("bbox_px")
        if rule.kind == "exact":
            c.add(p + "bbox_px", rule, 0.0 if de.bbox_px == da.bbox_px else 1.0, de.bbox_px, da.bbox_px)
        elif rule.kind == "iou":
            c.add(p + "bbox_px", rule, box_iou(de.bbox_px, da.bbox_px), de.bbox_px, da.bbox_px)
        rule = c.rule("mask")
        area_e, area_a = f"{int(de.mask.sum())} px", f"{int(da.mask.sum())} px"
        if rule.kind == "exact":
            same = de.mask.shape == da.mask.shape and bool(np.array_equal(de.mask, da.mask))
            c.add(p + "mask", rule, 0.0 if same else 1.0, area_e, area_a)
        elif rule.kind == "iou":
            c.add(p + "mask", rule, mask_iou(de.mask, da.mask), area_e, area_a)
        c.numbers("score", p + "score", de.score, da.score)


def _object_depths(c: _Collector, e: ObjectDepthArray, a: ObjectDepthArray) -> None:
    c.label("count", "count", len(e.objects), len(a.objects))
    c.label("target_id", "target_id", e.target_id, a.target_id)
    by_id = {o.instance_id: o for o in a.objects}
    mine = {o.instance_id: o for o in e.objects}
    for iid in _ids(c, "", [o.instance_id for o in e.objects], list(by_id)):
        oe, oa, p = mine[iid], by_id[iid], f"objects[{iid}]."
        c.label("chosen_method", p + "chosen_method", oe.chosen_method, oa.chosen_method)
        c.numbers("depth_m", p + "depth_m", oe.depth_m, oa.depth_m)
        names_e = [n for n, _ in oe.methods]
        names_a = [n for n, _ in oa.methods]
        if names_e != names_a:
            c.add(p + "methods", c.rule("methods"), math.inf, names_e, names_a)
        else:
            for (name, ve), (_, va) in zip(oe.methods, oa.methods, strict=True):
                c.numbers("methods", f"{p}methods[{name}]", ve, va)
        c.numbers("valid_fraction", p + "valid_fraction", oe.valid_fraction, oa.valid_fraction)
        c.numbers("true_depth_m", p + "true_depth_m", oe.true_depth_m, oa.true_depth_m)


def _grasp_fields(c: _Collector, p: str, ge: Grasp, ga: Grasp) -> None:
    if ge.instance_id != ga.instance_id:
        c.label("instance_id", p + "instance_id", ge.instance_id, ga.instance_id)
    for name in ("category", "subcategory", "rule", "feasible"):
        c.label(name, p + name, getattr(ge, name), getattr(ga, name))
    c.numbers("center_px", p + "center_px", ge.center_px, ga.center_px, euclidean=True)
    c.numbers("angle_rad", p + "angle_rad", ge.angle_rad, ga.angle_rad, axis=True)
    for name in ("width_m", "width_px", "jaw_m", "depth_m", "quality"):
        c.numbers(name, p + name, getattr(ge, name), getattr(ga, name))
    c.pose("position_camera_m", "rotation_camera_rad", p, ge.pose_camera, ga.pose_camera)
    c.pose("position_m", "rotation_rad", p, ge.pose_base, ga.pose_base)
    rule = c.rule("rectangle")
    if rule.kind == "cornell":
        iou, angle_deg = cornell_criterion(ge, ga, angle_deg=rule.angle_deg)
        c.add(p + "rectangle", rule, iou, "rectangle", f"iou {iou:.3f}, axis off by {angle_deg:.1f} deg")


def _grasps(c: _Collector, e: GraspArray, a: GraspArray) -> None:
    c.label("count", "count", len(e.grasps), len(a.grasps))
    c.label("target_id", "target_id", e.target_id, a.target_id)
    by_id = {g.instance_id: g for g in a.grasps}
    mine = {g.instance_id: g for g in e.grasps}
    for iid in _ids(c, "", [g.instance_id for g in e.grasps], list(by_id)):
        _grasp_fields(c, f"grasps[{iid}].", mine[iid], by_id[iid])


def _grasp(c: _Collector, e: Grasp, a: Grasp) -> None:
    _grasp_fields(c, "", e, a)


def _trajectory(c: _Collector, e: JointTrajectory, a: JointTrajectory) -> None:
    c.label("joint_names", "joint_names", e.joint_names, a.joint_names)
    c.label("count", "count", len(e.points), len(a.points))
    if len(e.points) != len(a.points) or e.joint_names != a.joint_names:
        return
    for i, (pe, pa) in enumerate(zip(e.points, a.points, strict=True)):
        p = f"points[{i}]."
        c.numbers("positions_rad", p + "positions_rad", pe.positions_rad, pa.positions_rad)
        c.numbers("velocities_rad_s", p + "velocities_rad_s", pe.velocities_rad_s, pa.velocities_rad_s)
        c.numbers(
            "time_from_start_ns",
            p + "time_from_start_ns",
            float(pe.time_from_start_ns),
            float(pa.time_from_start_ns),
        )
        c.numbers("gripper_width_m", p + "gripper_width_m", pe.gripper_width_m, pa.gripper_width_m)


def _command(c: _Collector, e: ArmCommand, a: ArmCommand) -> None:
    for name in ("sequence", "kind", "instance_id", "joint_names", "accepted", "reason"):
        c.label(name, name, getattr(e, name), getattr(a, name))
    c.numbers("target_rad", "target_rad", e.target_rad, a.target_rad)
    c.pose("position_m", "rotation_rad", "", e.pose_base, a.pose_base)
    c.numbers("gripper_width_m", "gripper_width_m", e.gripper_width_m, a.gripper_width_m)
    c.numbers("max_velocity_rad_s", "max_velocity_rad_s", e.max_velocity_rad_s, a.max_velocity_rad_s)


def _depth_image(c: _Collector, e: DepthImage, a: DepthImage) -> None:
    de, da = e.depth_m(), a.depth_m()
    rule = c.rule("depth_m")
    worst_mm, mismatch = depth_difference_mm(de, da)
    if rule.kind == "valid_mm":
        c.add("depth_m", rule, worst_mm, "valid pixels", f"worst {worst_mm:.3g} mm")
    elif rule.kind == "abs":
        c.add("depth_m", rule, worst_mm / 1000.0, "valid pixels", f"worst {worst_mm / 1000.0:.3g} m")
    elif rule.kind == "exact":
        same = de.shape == da.shape and bool(np.array_equal(de, da))
        c.add("depth_m", rule, 0.0 if same else 1.0, "depth", "equal" if same else "different")
    rule = c.rule("valid")
    if rule.kind == "iou":
        ve, va = de > 0, da > 0
        c.add("valid", rule, mask_iou(ve, va), f"{int(ve.sum())} valid px", f"{int(va.sum())} valid px")
    elif rule.kind == "exact":
        c.add("valid", rule, 0.0 if mismatch == 0 else 1.0, "valid pixels", f"{mismatch} differ")


_COMPARATORS: Final[dict[str, Callable[[_Collector, Any, Any], None]]] = {
    "instances": _instances,
    "detections": _detections,
    "object_depths": _object_depths,
    "grasps": _grasps,
    "grasp": _grasp,
    "trajectory": _trajectory,
    "command": _command,
    "depth_image": _depth_image,
}


def compare_values(topic: str, expected: Any, actual: Any, policy: TolerancePolicy) -> list[FieldResult]:
    """Every compared field of two decoded messages of ``topic`` (empty when nothing applies)."""
    schema = schema_of(topic)
    if schema is None:
        return []
    collect = _Collector(topic, policy)
    _COMPARATORS[schema](collect, expected, actual)
    return collect.results
