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
import secrets
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Final, Literal

import numpy as np

from grasplog import topics
from grasplog.errors import GrasplogError, InputError, PipelineError
from grasplog.pipeline import geometry as g
from grasplog.pipeline.base import instance_image
from grasplog.pipeline.config import PipelineConfig, default_config
from grasplog.recorder.scenario import Placement, Scenario, demo_scenario
from grasplog.recorder.sources import Shot, SyntheticCamera, SyntheticFrame, open_source
from grasplog.types import (
    ArmCommand,
    ArmState,
    CameraInfo,
    CameraMount,
    ColorImage,
    Event,
    EventKind,
    Observation,
    PipelineOutput,
    Source,
)

__all__ = ["RecordOptions", "RecordReport", "record", "record_scenario"]

_NS_PER_S: Final = 1_000_000_000
#: Virtual time the demo starts at (ns): a fixed epoch, never the wall clock.
DEMO_START_NS: Final = 1_000_000_000
#: Period of /joint_states and /tf (ns): 100 Hz.
ARM_PERIOD_NS: Final = 10_000_000
#: Log-time delay of pipeline outputs after their frame on the virtual clock (ns).
PIPELINE_DELAY_NS: Final = 1_000_000
#: Longest a simulated grasp may take before the loop moves on (ns).
MOTION_TIMEOUT_NS: Final = 20 * _NS_PER_S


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


@dataclass(slots=True)
class RecordReport:
    """What a recording did (counts, virtual and wall durations, how it ended)."""

    path: Path
    frames: int = 0
    placements: int = 0
    grasps_attempted: int = 0
    grasps_succeeded: int = 0
    commands_sent: int = 0
    commands_refused: int = 0
    pipeline_errors: int = 0
    stage_status: dict[str, dict[str, int]] = field(default_factory=dict)
    messages: int = 0
    dropped: int = 0
    recorded_s: float = 0.0
    wall_s: float = 0.0
    stopped_by: str = ""
    latency_ms: dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        """A few lines for the terminal."""
        lines = [
            f"wrote {self.path}: {self.messages} messages, {self.frames} frames in {self.placements} placements, "
            f"{self.recorded_s:.1f} s recorded in {self.wall_s:.1f} s",
        ]
        if self.grasps_attempted:
            lines.append(
                f"grasps: {self.grasps_succeeded}/{self.grasps_attempted} succeeded; "
                f"commands sent {self.commands_sent}, refused by the safety envelope {self.commands_refused}"
            )
        skipped = {s: c.get("skipped", 0) for s, c in self.stage_status.items() if c.get("skipped")}
        if skipped:
            lines.append(
                "stages skipped on some frames: " + ", ".join(f"{s} ×{n}" for s, n in skipped.items())
            )
        if self.pipeline_errors:
            lines.append(f"pipeline errors (frames kept, outputs missing): {self.pipeline_errors}")
        if self.dropped:
            lines.append(f"dropped by the writer: {self.dropped} messages (see /diagnostics)")
        if self.latency_ms:
            lines.append(
                "median stage latency (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in self.latency_ms.items())
            )
        if self.stopped_by:
            lines.append(f"stopped by {self.stopped_by}; the file was closed cleanly")
        return "\n".join(lines)


# --------------------------------------------------------------------------- stop flag


class _StopFlag:
    """Set by SIGINT/SIGTERM while installed (main thread only)."""

    def __init__(self) -> None:
        self.reason = ""
        self._previous: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return bool(self.reason)

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.reason = signal.Signals(signum).name

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------------- session plumbing


class _Cell:
    """Writer, clock, simulated arm, UDP link and pipeline of one recording."""

    def __init__(
        self,
        *,
        path: Path,
        config: PipelineConfig,
        arm_name: str,
        color_encoding: str,
        session_info: Any,
        clock: Any,
        report: RecordReport,
        collect_latency: bool,
    ) -> None:
        from grasplog.pipeline.core import Pipeline
        from grasplog.pipeline.kinematics import load_robot
        from grasplog.recorder.arm_link import UdpArmLink
        from grasplog.recorder.sim_arm import ArmServer, SimulatedArm
        from grasplog.recorder.writer import SessionWriter

        if color_encoding not in ("raw", "jpeg"):
            msg = f"color encoding must be raw or jpeg, got {color_encoding!r}"
            raise InputError(msg)
        self.report = report
        self.clock = clock
        self.robot = load_robot(arm_name)
        self.pipeline = Pipeline(config)
        self.collect_latency = collect_latency
        self._latency: dict[str, list[int]] = {}
        self.writer: Any = None
        self.server: Any = None
        self.link: Any = None
        try:
            self.writer = SessionWriter(
                path,
                clock=clock,
                session_info=session_info,
                color_encoding=color_encoding,  # type: ignore[arg-type]
                queue_size=1 << 20,
                queue_bytes=1 << 31,
            )
            self.arm = SimulatedArm(self.robot, rate_hz=100, start_ns=clock.now_ns())
            key = secrets.token_bytes(32)
            self.server = ArmServer(self.arm, host="127.0.0.1", port=0, key=key)
            self.link = UdpArmLink(self.server.address, key=key)
        except BaseException:
            self.close()
            raise
        self.next_tick_ns: int | None = None
        self.last_state: ArmState | None = None
        self.writer.set_pipeline(config.canonical_json(), config.sha256(), self.pipeline.model_info())
        urdf = self.robot.urdf_text
        self.writer.write(topics.ROBOT_DESCRIPTION, urdf)
        self.writer.add_attachment("robot_description.urdf", urdf.encode("utf-8"), "application/xml")
        self.writer.write(topics.TF_STATIC, self.arm.tf_static(clock.now_ns()))

    # ------------------------------------------------------------------ time

    def tick_to(self, t_ns: int) -> None:
        """Advance the arm to ``t_ns``, writing /joint_states and /tf on every 10 ms tick."""
        if self.next_tick_ns is None:
            self.next_tick_ns = t_ns
        while self.next_tick_ns <= t_ns:
            tick = self.next_tick_ns
            self._set_clock(tick)
            self.arm.advance_to(tick)
            state = self.arm.state(tick)
            self.writer.write(topics.JOINT_STATES, state, log_time_ns=tick)
            self.writer.write(topics.TF, self.arm.tf(tick), log_time_ns=tick)
            self.last_state = state
            self.next_tick_ns = tick + ARM_PERIOD_NS
        self._set_clock(t_ns)

    def _set_clock(self, t_ns: int) -> None:
        setter = getattr(self.clock, "set", None)
        if callable(setter) and t_ns > self.clock.now_ns():
            setter(t_ns)

    def now_ns(self) -> int:
        return int(self.clock.now_ns())

    # ------------------------------------------------------------------ writing

    def event(self, kind: EventKind, t_ns: int, **kw: Any) -> None:
        self.tick_to(t_ns)
        self.writer.write(topics.EVENTS, Event(stamp_ns=t_ns, kind=kind, **kw), log_time_ns=t_ns)

    def frame(self, obs: Observation, *, truth: Any = None) -> PipelineOutput | None:
        """Log one frame and its ground truth, run the pipeline on what replay will see."""
        t = obs.stamp_ns
        self.tick_to(t)
        seen_color = self.writer.encode_decode_color(obs.color)
        seen = dataclasses.replace(obs, color=seen_color, arm_state=self.last_state)
        calib = obs.calibration
        w = self.writer
        w.write(topics.COLOR_INFO, CameraInfo(stamp_ns=t, intrinsics=calib.color), log_time_ns=t)
        if obs.depth is not None:
            w.write(
                topics.DEPTH_INFO,
                CameraInfo(stamp_ns=obs.depth.stamp_ns, intrinsics=calib.depth),
                log_time_ns=t,
            )
        w.write(topics.COLOR_IMAGE, obs.color, log_time_ns=t)
        if obs.depth is not None:
            w.write(topics.DEPTH_IMAGE, obs.depth, log_time_ns=t)
        if truth is not None:
            self._write_truth(truth, t)
        self.report.frames += 1
        try:
            output = self.pipeline.run(seen)
        except PipelineError as err:
            self.report.pipeline_errors += 1
            self.event("note", t, text=f"pipeline error: {err}")
            return None
        for slot, status, _ in output.status:
            counts = self.report.stage_status.setdefault(slot, {})
            counts[status] = counts.get(status, 0) + 1
        if self.collect_latency:
            for slot, ns in output.latency_ns:
                self._latency.setdefault(slot, []).append(ns)
        w.write_output(output, log_time_ns=t + PIPELINE_DELAY_NS)
        return output

    def _write_truth(self, scene: Any, t: int) -> None:
        dets = scene.ground_truth_detections()
        self.writer.write(topics.ground_truth(topics.DETECTIONS), dets, log_time_ns=t)
        self.writer.write(topics.ground_truth(topics.INSTANCES), instance_image(dets), log_time_ns=t)
        self.writer.write(
            topics.ground_truth(topics.OBJECT_DEPTHS), scene.ground_truth_depths(), log_time_ns=t
        )
        grasps = scene.ground_truth_grasps()
        self.writer.write(topics.ground_truth(topics.GRASP_CANDIDATES), grasps, log_time_ns=t)
        target = grasps.target()
        if target is not None:
            self.writer.write(topics.ground_truth(topics.GRASP_TARGET), target, log_time_ns=t)

    # ------------------------------------------------------------------ arm

    def send(self, commands: tuple[ArmCommand, ...]) -> int:
        """Send the accepted commands over the UDP link; returns how many the arm took."""
        sent = 0
        for command in commands:
            if not command.accepted:
                self.report.commands_refused += 1
                continue
            if self.link.send(command):
                sent += 1
        self.report.commands_sent += sent
        return sent

    def move_to(self, q: tuple[float, ...], t_ns: int) -> None:
        """Loop-issued move (not a pipeline output, so not on /arm/command)."""
        cmd = ArmCommand(
            stamp_ns=t_ns,
            sequence=0,
            kind="move_joints",
            joint_names=self.robot.joint_names,
            target_rad=q,
            max_velocity_rad_s=1.0,
        )
        self.link.send(cmd)

    def wait_idle(self, t_ns: int) -> int:
        """Tick until the arm has stopped (or a timeout); returns the time reached (ns)."""
        deadline = t_ns + MOTION_TIMEOUT_NS
        t = t_ns
        while t < deadline:
            t += ARM_PERIOD_NS
            self.tick_to(t)
            if self.arm.idle:
                break
        return t

    # ------------------------------------------------------------------ close

    def latency_medians_ms(self) -> dict[str, float]:
        return {k: float(np.median(v)) / 1e6 for k, v in self._latency.items() if v}

    def close(self) -> None:
        for part in (self.link, self.server):
            if part is not None:
                with contextlib.suppress(Exception):
                    part.close()
        if self.writer is not None:
            summary = self.writer.close()
            if summary is not None:
                self.report.messages = int(getattr(summary, "total_messages", 0))
                self.report.dropped = int(getattr(summary, "total_dropped", 0))


# --------------------------------------------------------------------------- scenario


def _session_info(*, demo: bool, scenario: str, extra: dict[str, str]) -> Any:
    from grasplog.recorder.metadata import SessionInfo

    if not demo:
        return SessionInfo.live(scenario=scenario, extra=extra)
    live = SessionInfo.live(scenario=scenario, extra=extra)
    # Demo sessions are byte-reproducible: no host, no wall time.
    return dataclasses.replace(live, start_time_ns=DEMO_START_NS, host="")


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
    with _StopFlag() as flag:
        cell = _Cell(
            path=out,
            config=cfg,
            arm_name=scenario.arm,
            color_encoding=color_encoding,
            session_info=info,
            clock=clock,
            report=report,
            collect_latency=True,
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
    cell: _Cell,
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
    cell: _Cell, *, scenario: Scenario, placement: Placement, pid: int, t: int, obs: Observation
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
    cell: _Cell, *, scenario: Scenario, pid: int, t: int, output: PipelineOutput, scene: Any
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
    with _StopFlag() as flag:
        cell = _Cell(
            path=options.output,
            config=cfg,
            arm_name=options.arm,
            color_encoding=options.color_encoding,
            session_info=info,
            clock=clock,
            report=report,
            collect_latency=True,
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
                output = cell.frame(dataclasses.replace(obs, color=_restamp(obs.color, now)))
                if output is not None and output.commands:
                    cell.send(output.commands)
        finally:
            report.recorded_s = (clock.now_ns() - start) / _NS_PER_S
            report.latency_ms = cell.latency_medians_ms()
            cell.writer.set_timing({k: f"{v:.3f}" for k, v in report.latency_ms.items()})
            report.stopped_by = flag.reason or report.stopped_by
            with contextlib.suppress(Exception):
                source.close()
            cell.close()
            report.wall_s = time.perf_counter() - wall0
    return report


def _restamp(color: ColorImage, stamp_ns: int) -> ColorImage:
    # File sources stamp from 0; a live session stamps with the capture clock.
    return color if color.stamp_ns > 0 else dataclasses.replace(color, stamp_ns=stamp_ns)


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
    source = open_source(options.source)
    try:
        return _record_live(source, options)
    except GrasplogError:
        raise
    finally:
        source.close()


def _mount(text: str) -> CameraMount:
    return "hand" if text == "hand" else "fixed"
