"""The recording cell: writer, clock, simulated arm, UDP arm link and pipeline together.

:class:`Cell` is what the record loop (:mod:`grasplog.recorder.live`) drives: it ticks the
simulated arm at 100 Hz writing ``/joint_states`` and ``/tf``, logs each frame, its
ground truth and every pipeline output (fed the frame replay will see: the JPEG-decoded
one when colour is lossy), and sends accepted commands over the UDP link. Log times
are nanoseconds from the injected clock, never read behind the caller's back.
"""

from __future__ import annotations

import contextlib
import dataclasses
import secrets
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Final

import numpy as np

from grasplog import topics
from grasplog.errors import InputError, PipelineError
from grasplog.pipeline.base import instance_image
from grasplog.pipeline.config import PipelineConfig
from grasplog.types import ArmCommand, ArmState, CameraInfo, Event, EventKind, Observation, PipelineOutput

__all__ = ["ARM_PERIOD_NS", "MOTION_TIMEOUT_NS", "PIPELINE_DELAY_NS", "Cell", "RecordReport", "StopFlag"]

_NS_PER_S: Final = 1_000_000_000
#: Period of /joint_states and /tf (ns): 100 Hz.
ARM_PERIOD_NS: Final = 10_000_000
#: Log-time delay of pipeline outputs after their frame on the virtual clock (ns).
PIPELINE_DELAY_NS: Final = 1_000_000
#: Longest a simulated grasp may take before the loop moves on (ns).
MOTION_TIMEOUT_NS: Final = 20 * _NS_PER_S


#: A live session closes its open chunks after this long without a message (s).
LIVE_IDLE_FLUSH_S = 1.0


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
    source_skipped: int = 0
    """Frames the camera produced that the loop never saw (it ran slower than the camera)."""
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
        if self.source_skipped:
            seen = self.frames + self.source_skipped
            lines.append(
                f"camera frames never processed: {self.source_skipped} of {seen} (the pipeline ran slower "
                "than the camera); lower --fps or use --segmenter classical to keep up"
            )
        if self.latency_ms:
            lines.append(
                "median stage latency (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in self.latency_ms.items())
            )
        if self.stopped_by:
            lines.append(f"stopped by {self.stopped_by}; the file was closed cleanly")
        return "\n".join(lines)


class StopFlag:
    """Set by SIGINT/SIGTERM while installed (main thread only)."""

    def __init__(self) -> None:
        self.reason = ""
        self._previous: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return bool(self.reason)

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.reason = signal.Signals(signum).name

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class Cell:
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
        lossless: bool,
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
                color_encoding="jpeg" if color_encoding == "jpeg" else "raw",
                # On a virtual clock nothing may be dropped (the bytes must repeat); a
                # live session keeps the writer's bounded queue and counts its drops.
                queue_size=1 << 20 if lossless else 1024,
                queue_bytes=1 << 31 if lossless else 512 * 1024 * 1024,
                # A stalled live stream must not keep its last messages in memory.
                idle_flush_s=None if lossless else LIVE_IDLE_FLUSH_S,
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
