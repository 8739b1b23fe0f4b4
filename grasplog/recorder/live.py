"""The record loop: source → pipeline → arm link → SessionWriter.

``grasplog record`` calls :func:`record`. The synthetic cell (``--demo`` or ``--source
synthetic``) runs a :class:`~grasplog.recorder.scenario.Scenario` on a virtual clock:
frames, arm states at 100 Hz and every pipeline output get log times from the script,
never from the wall clock, so the same seed gives the same bytes (in demo mode the
session metadata holds no host and no wall time, and measured latencies stay out of the
file). Live sources (``folder:DIR``, ``realsense``) run on a monotonic clock.

Either way the simulated arm listens on loopback and the loop sends it the pipeline's
accepted commands through the real UDP arm link. SIGINT/SIGTERM set a stop flag; the
file is closed in ``finally`` so an interrupted session is complete and readable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

from grasplog import topics
from grasplog.errors import InputError
from grasplog.pipeline import geometry as g
from grasplog.pipeline.config import PipelineConfig, default_config
from grasplog.recorder.cell import ARM_PERIOD_NS, Cell, RecordReport, StopFlag
from grasplog.recorder.scenario import Placement, Scenario, demo_scenario
from grasplog.recorder.sources import Shot, SyntheticCamera, SyntheticFrame, open_source
from grasplog.types import (
    ArmState,
    CameraMount,
    Observation,
    PipelineOutput,
    Source,
)

__all__ = ["RecordOptions", "RecordReport", "record", "record_scenario"]

_NS_PER_S: Final = 1_000_000_000
#: Virtual time the demo starts at (ns): a fixed epoch, never the wall clock.
DEMO_START_NS: Final = 1_000_000_000


@dataclass(frozen=True, slots=True)
class RecordOptions:
    """What ``grasplog record`` asked for.

    Attributes:
        output: The session file to write.
        demo: Run the demo scenario (virtual clock, byte-reproducible per seed).
        source: ``synthetic``, ``folder:DIR`` or ``realsense[:SERIAL]``.
        arm: Robot model of the simulated arm.
        camera_mount: ``fixed`` (eye-to-hand) or ``hand`` (eye-in-hand).
        seed: Scenario seed.
        color_encoding: ``raw`` (lossless) or ``jpeg`` (the pipeline sees the decoded frame).
        duration_s: Stop after this much recorded time (s), None = until the source ends.
        config: The resolved pipeline config.
        show_progress: Draw a progress bar on a terminal.
    """

    output: Path
    demo: bool = False
    source: str = "synthetic"
    arm: str = "tm5_900"
    camera_mount: str = "fixed"
    seed: int = 0
    color_encoding: str = "raw"
    duration_s: float | None = None
    config: PipelineConfig = field(default_factory=default_config)
    show_progress: bool = False


# --------------------------------------------------------------------------- scenario


def _session_info(*, demo: bool, scenario: str, extra: dict[str, str]) -> Any:
    from grasplog.recorder.metadata import SessionInfo

    live = SessionInfo.live(scenario=scenario, extra=extra)
    # Demo sessions are byte-reproducible: no host, no wall time (tool versions stay).
    return dataclasses.replace(live, start_time_ns=DEMO_START_NS, host="") if demo else live


def _camera_pose(scenario: Scenario, robot: Any, state: ArmState | None) -> Any:
    if scenario.mount == "fixed":
        return scenario.T_world_from_camera
    q = scenario.observe_q if state is None else _ordered(state, robot.joint_names)
    return (
        g.invert_transform(scenario.T_base_from_world)
        @ robot.fk(q, frame="tool0")
        @ scenario.T_tool0_from_camera
    )


def _ordered(state: ArmState, names: tuple[str, ...]) -> tuple[float, ...]:
    by_name = dict(zip(state.joint_names, state.position_rad, strict=False))
    return tuple(float(by_name[n]) for n in names)


def _calibration_for(scenario: Scenario, obs: Observation) -> Any:
    """The calibration the pipeline gets: the truth the synthetic source knows."""
    return dataclasses.replace(
        obs.calibration,
        mount=scenario.mount,
        T_world_from_camera=scenario.T_world_from_camera if scenario.mount == "fixed" else None,
        T_base_from_world=scenario.T_base_from_world,
        T_tool0_from_camera=scenario.T_tool0_from_camera,
    )


def _truth_hit(scene: Any, target: Any) -> int | None:
    """Index (0-based, scene object order) of the true object under the target grasp centre."""
    if target is None:
        return None
    dets = scene.ground_truth_detections()
    u, v = (round(c) for c in target.center_px)
    for det in dets.detections:
        h, w = det.mask.shape
        if 0 <= v < h and 0 <= u < w and bool(det.mask[v, u]):
            return int(det.instance_id) - 1
    return None


def _nearest_truth(scene: Any) -> int:
    depths = scene.ground_truth_depths()
    if depths.target_id > 0:
        return int(depths.target_id) - 1
    return 0


def record_scenario(
    scenario: Scenario,
    path: str | Path,
    *,
    config: PipelineConfig | None = None,
    color_encoding: Literal["raw", "jpeg"] | str = "raw",
    show_progress: bool = False,
    demo: bool = True,
    duration_s: float | None = None,
    stop: Callable[[], bool] | None = None,
) -> RecordReport:
    """Record ``scenario`` on the synthetic cell to ``path`` (virtual clock).

    ``demo`` keeps wall time, host and measured latencies out of the file (the same
    scenario and config then give the same bytes). ``stop`` is polled between frames.
    """
    from grasplog.progress import progress
    from grasplog.recorder.clock import VirtualClock

    wall0 = time.perf_counter()
    out = Path(path)
    report = RecordReport(path=out)
    clock = VirtualClock(DEMO_START_NS)
    info = _session_info(
        demo=demo,
        scenario="demo" if demo else "synthetic",
        extra={
            "seed": str(scenario.seed),
            "arm": scenario.arm,
            "mount": scenario.mount,
            "placements": str(len(scenario.placements)),
            "resolution": f"{scenario.width}x{scenario.height}",
        },
    )
    cfg = config if config is not None else default_config()
    if cfg.context.robot != scenario.arm:
        cfg = dataclasses.replace(cfg, context=dataclasses.replace(cfg.context, robot=scenario.arm))
    limit_ns = None if duration_s is None else DEMO_START_NS + round(duration_s * _NS_PER_S)
    with StopFlag() as flag:
        cell = Cell(
            path=out,
            config=cfg,
            arm_name=scenario.arm,
            color_encoding=color_encoding,
            session_info=info,
            clock=clock,
            report=report,
            collect_latency=True,
            lossless=True,
        )
        try:
            _run_scenario(
                cell,
                scenario,
                should_stop=lambda: bool(flag) or (stop is not None and stop()),
                limit_ns=limit_ns,
                items=lambda it: progress(
                    it,
                    total=len(scenario.placements),
                    desc="record",
                    unit="placement",
                    enabled=None if show_progress else False,
                ),
            )
        finally:
            report.recorded_s = (cell.now_ns() - DEMO_START_NS) / _NS_PER_S
            report.latency_ms = cell.latency_medians_ms()
            if not demo:
                cell.writer.set_timing({k: f"{v:.3f}" for k, v in report.latency_ms.items()})
            report.stopped_by = flag.reason or report.stopped_by
            cell.close()
            report.wall_s = time.perf_counter() - wall0
    return report


def _run_scenario(
    cell: Cell,
    scenario: Scenario,
    *,
    should_stop: Callable[[], bool],
    limit_ns: int | None,
    items: Callable[[Iterator[Placement]], Iterator[Placement]],
) -> None:
    period = round(_NS_PER_S / scenario.fps)
    gap = round(scenario.placement_gap_s * _NS_PER_S)
    t = DEMO_START_NS
    cell.tick_to(t)
    cell.move_to(scenario.observe_q, t)
    t = cell.wait_idle(t)
    first_obs = True
    next_pid = 0
    for placement in items(iter(scenario.placements)):
        objects = list(placement.objects)
        for round_index in range(max(1, placement.rounds)):
            if should_stop() or not objects:
                break
            if limit_ns is not None and t >= limit_ns:
                cell.report.stopped_by = "duration"
                return
            pid = next_pid
            next_pid += 1
            t += gap
            T_wc = _camera_pose(scenario, cell.robot, cell.last_state)
            spec = scenario.scene_spec(placement, T_world_from_camera=T_wc, objects=objects)
            shot = Shot(
                spec=spec, frames=scenario.frames_per_placement, placement_id=pid, label=placement.part
            )
            info = json.loads(placement.description()) | {
                "round": round_index,
                "objects": [o.kind for o in objects],
            }
            cell.event("placement_start", t, placement_id=pid, text=json.dumps(info, sort_keys=True))
            cell.report.placements += 1
            output: PipelineOutput | None = None
            frame: SyntheticFrame | None = None
            for k in range(shot.frames):
                stamp = t + (k + 1) * period
                frame = SyntheticCamera.render(shot, k, stamp_ns=stamp)
                obs = dataclasses.replace(
                    frame.observation, calibration=_calibration_for(scenario, frame.observation)
                )
                if first_obs:
                    cell.writer.set_calibration(obs.calibration)
                    first_obs = False
                plate = frame.background
                if k == 0 and plate is not None:
                    cell.tick_to(t + period // 2)
                    plate = dataclasses.replace(plate, stamp_ns=t + period // 2)
                    cell.writer.write(topics.BACKGROUND, plate, log_time_ns=t + period // 2)
                obs = dataclasses.replace(obs, background=plate)
                output = cell.frame(obs, truth=frame.scene)
                if should_stop():
                    break
            t = t + (shot.frames + 1) * period
            assert frame is not None
            if placement.part == "calibration":
                t = _touch_points(
                    cell, scenario=scenario, placement=placement, pid=pid, t=t, obs=frame.observation
                )
            removed = None
            if placement.grasp and output is not None and not should_stop():
                t, removed = _grasp(cell, scenario=scenario, pid=pid, t=t, output=output, scene=frame.scene)
            cell.event("placement_end", t, placement_id=pid)
            if placement.part == "stack":
                index = removed if removed is not None else _nearest_truth(frame.scene)
                if 0 <= index < len(objects):
                    objects.pop(index)
        if should_stop():
            break


def _touch_points(
    cell: Cell, *, scenario: Scenario, placement: Placement, pid: int, t: int, obs: Observation
) -> int:
    """Marked (PnP) and touched points of a calibration placement as /events."""
    T_wc = _camera_pose(scenario, cell.robot, cell.last_state)
    intr = obs.calibration.color
    step = 200_000_000
    for i, p in enumerate(placement.marked_points_world_m):
        t += step
        uv = scenario.clicked_pixel(pid, 100 + i, p, T_world_from_camera=T_wc, intrinsics=intr)
        text = json.dumps({"role": "marked", "world_m": list(p)})
        cell.event(
            "touch_point",
            t,
            placement_id=pid,
            point_id=100 + i,
            pixel_uv=(float(uv[0]), float(uv[1])),
            text=text,
        )
    for i, p in enumerate(placement.touch_points_world_m):
        t += step
        uv = scenario.clicked_pixel(pid, i, p, T_world_from_camera=T_wc, intrinsics=intr)
        measured = scenario.measured_touch_base_m(pid, i, p)
        cell.event(
            "touch_point",
            t,
            placement_id=pid,
            point_id=i,
            pixel_uv=(float(uv[0]), float(uv[1])),
            position_base_m=(float(measured[0]), float(measured[1]), float(measured[2])),
            text=json.dumps({"role": "touched"}),
        )
    return t


def _grasp(
    cell: Cell, *, scenario: Scenario, pid: int, t: int, output: PipelineOutput, scene: Any
) -> tuple[int, int | None]:
    """Execute the last frame's accepted commands, judge the grasp, return to observe."""
    target = output.target
    hit = _truth_hit(scene, target)
    commands = output.commands
    accepted = [c for c in commands if c.accepted]
    sent = cell.send(commands) if commands else 0
    if accepted:
        cell.report.grasps_attempted += 1
        t = cell.wait_idle(t)
    success = bool(accepted) and sent == len(accepted) and hit is not None
    if success:
        cell.report.grasps_succeeded += 1
    reason = (
        "no target"
        if target is None
        else "not located"
        if target.pose_base is None
        else "no accepted command"
        if not accepted
        else "arm link refused a command"
        if sent != len(accepted)
        else "grasp centre on no object"
        if hit is None
        else "ok"
    )
    text = json.dumps(
        {
            "success": success,
            "reason": reason,
            "instance_id": target.instance_id if target is not None else 0,
            "truth_index": hit,
            "commands_sent": sent,
        },
        sort_keys=True,
    )
    t += ARM_PERIOD_NS
    cell.event("grasp_result", t, placement_id=pid, text=text)
    if accepted:
        cell.move_to(scenario.observe_q, t)
        t = cell.wait_idle(t)
    return t, hit if success else None


# --------------------------------------------------------------------------- live sources


def _record_live(source: Source, options: RecordOptions) -> RecordReport:
    from grasplog.recorder.clock import MonotonicClock

    wall0 = time.perf_counter()
    report = RecordReport(path=options.output)
    clock = MonotonicClock(epoch_ns=time.time_ns())
    info = _session_info(demo=False, scenario=f"live:{options.source}", extra={"arm": options.arm})
    cfg = options.config
    if cfg.context.robot != options.arm:
        cfg = dataclasses.replace(cfg, context=dataclasses.replace(cfg.context, robot=options.arm))
    start = clock.now_ns()
    with StopFlag() as flag:
        cell = Cell(
            path=options.output,
            config=cfg,
            arm_name=options.arm,
            color_encoding=options.color_encoding,
            session_info=info,
            clock=clock,
            report=report,
            collect_latency=True,
            lossless=False,
        )
        try:
            first = True
            for obs in source:
                if flag:
                    break
                now = clock.now_ns()
                if options.duration_s is not None and now - start >= options.duration_s * _NS_PER_S:
                    report.stopped_by = "duration"
                    break
                if first:
                    cell.writer.set_calibration(obs.calibration)
                    first = False
                cell.tick_to(now)
                output = cell.frame(_restamp(obs, now, session_start_ns=start))
                if output is not None and output.commands:
                    cell.send(output.commands)
        finally:
            report.recorded_s = (clock.now_ns() - start) / _NS_PER_S
            report.latency_ms = cell.latency_medians_ms()
            report.source_skipped = int(getattr(source, "frames_skipped", 0))
            timing = {k: f"{v:.3f}" for k, v in report.latency_ms.items()}
            timing["source_frames_skipped"] = str(report.source_skipped)
            cell.writer.set_timing(timing)
            report.stopped_by = flag.reason or report.stopped_by
            with contextlib.suppress(Exception):
                source.close()
            cell.close()
            report.wall_s = time.perf_counter() - wall0
    return report


def _restamp(obs: Observation, now_ns: int, *, session_start_ns: int) -> Observation:
    """Frames stamped before the session (a file source counts from 0) get the capture time."""
    if obs.stamp_ns >= session_start_ns:
        return obs
    color = dataclasses.replace(obs.color, stamp_ns=now_ns)
    depth = None if obs.depth is None else dataclasses.replace(obs.depth, stamp_ns=now_ns)
    return dataclasses.replace(obs, color=color, depth=depth)


def record(options: RecordOptions) -> RecordReport:
    """Record a session as :class:`RecordOptions` says (``grasplog record``)."""
    mount = options.camera_mount
    if mount not in ("fixed", "hand"):
        msg = f"--camera-mount must be fixed or hand, got {mount!r}"
        raise InputError(msg)
    if options.demo or options.source == "synthetic":
        scenario = demo_scenario(seed=options.seed, arm=options.arm, mount=_mount(mount))
        return record_scenario(
            scenario,
            options.output,
            config=options.config,
            color_encoding=options.color_encoding,
            show_progress=options.show_progress,
            demo=options.demo,
            duration_s=options.duration_s,
        )
    return _record_live(open_source(options.source), options)


def _mount(text: str) -> CameraMount:
    return "hand" if text == "hand" else "fixed"
