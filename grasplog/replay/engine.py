"""The deterministic replay engine: the recorded inputs through the same stages, lockstep.

DESIGN.md §6, as implemented here:

- **Total order, open loop.** Messages are pulled in ``(log_time, channel, sequence)``
  order. Inputs are never re-timed and nothing the pipeline outputs feeds back.
- **Which frames.** The pipeline runs on each colour frame whose stamp has recorded
  pipeline outputs (or on every colour frame with ``all_frames``).
- **Pairing of inputs.** A frame is paired with the depth frame of the nearest stamp
  (ties go to the earlier one; the engine holds a frame until the first depth stamp at
  or after it has been read, at most 16 frames), the latest ``/joint_states`` and
  background plate with a log time not after the frame's (equal counts), and the
  session's ``grasplog.calibration`` (else intrinsics from the latest camera_info).
- **No clock.** Outputs carry the colour frame's stamp (checked: an output stamped
  otherwise is a ReplayError) and are written at the **log time of their colour frame**:
  a replay needs no clock, and its outputs sort right after the frame they were computed
  from. Latency is measured (monotonic counter) and goes to ``grasplog.timing`` only,
  outside identity.
- **Config.** The session's stored config, overridden with the precedence of DESIGN.md §5
  (``--set`` over ``--config`` over the stored config over the defaults). Every key that
  differs from the stored config is reported, the thread count included: outputs are
  bit-identical only at one thread count, so a change there is a config difference, not
  silent drift.
- **Output.** A replay session with the same topics: every input copied byte for byte
  (so a replay is itself replayable and diffable; ``/diagnostics`` is the replay writer's
  own), the regenerated pipeline topics, the resolved config in ``grasplog.pipeline``,
  the models in ``grasplog.models``, per-stage latency in ``grasplog.timing`` and a
  ``grasplog.replay`` record (source, input hash, source config hash).

Replaying one session twice with one config gives byte-identical messages.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from grasplog import topics
from grasplog.errors import ConfigError, GrasplogError, PipelineError, ReplayError
from grasplog.pipeline.config import PipelineConfig, apply_overrides, complete_recorded
from grasplog.pipeline.core import Pipeline
from grasplog.recorder.clock import VirtualClock
from grasplog.recorder.metadata import SessionInfo
from grasplog.recorder.writer import Compression, SessionWriter
from grasplog.replay.diff import config_differences, diff_sessions
from grasplog.replay.identity import InputHasher, is_copied_input
from grasplog.replay.pairing import header_stamp_ns
from grasplog.replay.results import ReplayedMessage, ReplayOptions, ReplayReport, ReplayResult, StageTiming
from grasplog.types import (
    ArmState,
    CameraCalibration,
    CameraInfo,
    ColorImage,
    DepthImage,
    Observation,
    PipelineOutput,
)

__all__ = [
    "META_REPLAY",
    "ReplayEngine",
    "ReplayOptions",
    "ReplayReport",
    "ReplayResult",
    "ReplayedMessage",
    "StageTiming",
    "replay_session",
]

#: Metadata record a replay adds: what it replayed, with which input and config.
META_REPLAY: Final = "grasplog.replay"
_COLOR_TOPICS: Final = (topics.COLOR_IMAGE, topics.COLOR_COMPRESSED)
_IMAGE_OUTPUTS: Final = frozenset({topics.INSTANCES, topics.REFINED})
#: Depth messages kept for nearest-stamp pairing (a depth stream may lead colour by this many).
_DEPTH_WINDOW: Final = 32
#: Frames that may wait for a later depth frame before taking the nearest one read so far.
_MAX_WAITING: Final = 16
# Records a replay writes itself instead of copying.
_OWN_METADATA: Final = frozenset(
    {
        "grasplog.session",
        "grasplog.pipeline",
        "grasplog.models",
        "grasplog.timing",
        "grasplog.health",
        META_REPLAY,
    }
)


# --------------------------------------------------------------------------- frames


@dataclass(slots=True)
class _Frame:
    color: ColorImage
    message: Any
    arm_state: ArmState | None
    background: ColorImage | None
    depth: DepthImage | None = None
    resolved: bool = False


@dataclass(slots=True)
class _Copy:
    message: Any


class _DepthTracker:
    """Nearest-stamp depth for each frame (ties go to the earlier depth frame).

    Depth stamps increase in log order, so once a depth stamp at or after a frame's has
    been read, no later depth frame can be nearer: the frame is resolved then. The
    last :data:`_DEPTH_WINDOW` depth messages are kept undecoded (stamps come from their
    bytes); only the depth frames chosen are decoded.
    """

    __slots__ = ("_decoded", "recent")

    def __init__(self) -> None:
        self.recent: deque[tuple[int, Any]] = deque(maxlen=_DEPTH_WINDOW)
        self._decoded: tuple[Any, DepthImage] | None = None

    def _value(self, message: Any) -> DepthImage:
        if self._decoded is None or self._decoded[0] is not message:
            self._decoded = (message, _decode(topics.DEPTH_IMAGE, message))
        return self._decoded[1]

    def nearest(self, stamp_ns: int, *extra: tuple[int, Any]) -> DepthImage | None:
        best = min((*self.recent, *extra), key=lambda d: (abs(d[0] - stamp_ns), d[0]), default=None)
        return None if best is None else self._value(best[1])

    def offer(self, frame: _Frame) -> None:
        """Resolve a new frame at once when a depth at or after its stamp was already read."""
        if any(stamp >= frame.color.stamp_ns for stamp, _ in self.recent):
            frame.depth, frame.resolved = self.nearest(frame.color.stamp_ns), True

    def add(self, message: Any, pending: deque[_Frame | _Copy]) -> None:
        """A depth message was read: resolve the waiting frames it closes."""
        stamp = header_stamp_ns(message.msgtype, message.data)
        if stamp is None:
            msg = f"a {topics.DEPTH_IMAGE} message logged at {message.log_time_ns} ns has no header stamp"
            raise ReplayError(msg)
        entry = (stamp, message)
        waiting = [f for f in pending if isinstance(f, _Frame) and not f.resolved]
        for frame in waiting:
            if stamp >= frame.color.stamp_ns:
                frame.depth, frame.resolved = self.nearest(frame.color.stamp_ns, entry), True
        self.recent.append(entry)

    def bound(self, pending: deque[_Frame | _Copy]) -> None:
        """A depth stream that stops (or lags far behind) must not hold frames forever."""
        waiting = [f for f in pending if isinstance(f, _Frame) and not f.resolved]
        for frame in waiting[: max(0, len(waiting) - _MAX_WAITING)]:
            frame.depth, frame.resolved = self.nearest(frame.color.stamp_ns), True


def _resolves_without_stored(
    config_file: str | Path | None, assignments: Sequence[str], segmenter: str | None
) -> bool:
    """True when the overrides alone resolve: the stored config is what fails."""
    try:
        apply_overrides(None, config_file=config_file, assignments=assignments, segmenter=segmenter)
    except ConfigError:
        return False
    return True


def _stored_config(reader: Any) -> dict[str, Any] | None:
    stored = reader.pipeline_config()
    return dict(stored) if stored else None


def _calibration(reader: Any) -> CameraCalibration | None:
    calib: CameraCalibration | None = reader.calibration()
    return calib


def _calibration_from_infos(color: CameraInfo | None, depth: CameraInfo | None) -> CameraCalibration | None:
    if color is None:
        return None
    return CameraCalibration(color=color.intrinsics, depth=(depth or color).intrinsics)


class ReplayEngine:
    """Replay one session: build the pipeline from the resolved config, run it lockstep.

    Args:
        session: The session file.
        config: A resolved config to use as is (overrides are then not applied).
        config_file, assignments, segmenter: Overrides (DESIGN.md §5) of the stored config.
        all_frames: Run on every colour frame.
        show_progress: Progress bar on a terminal.
        timer: The latency counter (ns); only ``grasplog.timing`` sees it.
        compression: Chunk compression of every topic of the replay file (None keeps
            the writer's per-topic defaults; goldens use zstd to stay small). It changes
            the file's bytes, never its messages.
    """

    def __init__(
        self,
        session: str | Path,
        *,
        config: PipelineConfig | None = None,
        config_file: str | Path | None = None,
        assignments: Sequence[str] = (),
        segmenter: str | None = None,
        all_frames: bool = False,
        show_progress: bool = False,
        timer: Callable[[], int] = time.perf_counter_ns,
        compression: Compression | None = None,
    ) -> None:
        from grasplog.replay.reader import SessionReader

        self.session = Path(session)
        if not self.session.is_file():
            msg = f"session {self.session} does not exist; pass the .mcap file written by `grasplog record`"
            raise ReplayError(msg)
        self._reader = SessionReader(self.session)
        try:
            stored = _stored_config(self._reader)
            # as it ran: a parameter added since takes the value that reproduces the recording
            self._stored = complete_recorded(stored) if stored else None
            self.config = config if config is not None else self._resolve(config_file, assignments, segmenter)
        except BaseException:
            self._reader.close()
            raise
        resolved = json.loads(self.config.canonical_json())
        self.config_differences = config_differences(self._stored, resolved) if self._stored else ()
        self.all_frames = all_frames
        self.show_progress = show_progress
        self._timer = timer
        self._compression = compression

    def _resolve(
        self, config_file: str | Path | None, assignments: Sequence[str], segmenter: str | None
    ) -> PipelineConfig:
        try:
            return apply_overrides(
                self._stored, config_file=config_file, assignments=assignments, segmenter=segmenter
            )
        except ConfigError as err:
            if self._stored is not None and _resolves_without_stored(config_file, assignments, segmenter):
                msg = (
                    f"the pipeline config stored in {self.session} does not resolve with this grasplog "
                    f"({err}); override the offending keys with --config/--set, or re-record the session "
                    "(a golden: remake it with tests/golden/make_goldens.py --force)"
                )
                raise ReplayError(msg) from err
            raise

    def close(self) -> None:
        """Release the session file."""
        self._reader.close()

    def __enter__(self) -> ReplayEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ setup

    def _source_config_sha256(self) -> str:
        if self._stored is None:
            return ""
        sha = self._reader.config_sha256()
        return str(sha) if sha else ""

    def _frames_with_outputs(self) -> set[int]:
        present = set(self._reader.topics())
        # Every frame the pipeline ran on has its detections (or, when segment was skipped,
        # nothing at all); reading the small topics spares the image chunks.
        small = [t for t in topics.PIPELINE_TOPICS if t in present and t not in _IMAGE_OUTPUTS]
        wanted = small or [t for t in topics.PIPELINE_TOPICS if t in present]
        stamps: set[int] = set()
        if wanted:
            for m in self._reader.messages(topics=wanted, decode=False):
                stamp = header_stamp_ns(m.msgtype, m.data)
                if stamp is not None:
                    stamps.add(stamp)
        return stamps

    def _metadata(self) -> dict[str, dict[str, str]]:
        raw = self._reader.metadata()
        return {str(k): dict(v) for k, v in raw.items()} if raw else {}

    # ------------------------------------------------------------------ run

    def run(self, output: str | Path | None = None, *, keep_messages: bool = False) -> ReplayResult:
        """Replay into ``output`` (a temporary file when None) and return what was done.

        With ``keep_messages`` the result holds every written message (bytes and, for
        pipeline outputs, values) and every pipeline output, for use from code and tests.
        """
        if output is None:
            with tempfile.TemporaryDirectory(prefix="grasplog-replay-") as tmp:
                return self._run(Path(tmp) / "replay.mcap", keep_messages=keep_messages)
        return self._run(Path(output), keep_messages=keep_messages)

    def _run(self, output: Path, *, keep_messages: bool) -> ReplayResult:
        if output.resolve() == self.session.resolve():
            msg = f"the replay output {output} is the session itself; pass another path with -o"
            raise ReplayError(msg)
        meta = self._metadata()
        try:
            info = (
                SessionInfo.from_metadata(meta["grasplog.session"])
                if "grasplog.session" in meta
                else SessionInfo()
            )
        except GrasplogError:
            info = SessionInfo()
        pipeline = Pipeline(self.config)
        output.parent.mkdir(parents=True, exist_ok=True)
        writer = SessionWriter(
            output,
            clock=VirtualClock(),
            session_info=info,
            diagnostics_interval_ns=0,
            default_compression=self._compression,
        )
        state = _RunState(keep_messages=keep_messages)
        try:
            for name, record in meta.items():
                if name not in _OWN_METADATA:
                    writer.add_metadata(name, record)
            for attachment in self._reader.attachments():
                writer.add_attachment(attachment.name, attachment.data, attachment.media_type)
            writer.set_pipeline(self.config.canonical_json(), self.config.sha256(), pipeline.model_info())
            self._stream(pipeline, writer, state)
            writer.add_metadata(
                META_REPLAY,
                {
                    "source": self.session.name,
                    "input_sha256": state.hasher.hexdigest(),
                    "source_config_sha256": self._source_config_sha256(),
                    "all_frames": json.dumps(self.all_frames),
                    "frames_run": str(state.frames_run),
                },
            )
            writer.set_timing(_timing_record(state))
        finally:
            summary = writer.close()
        if summary.total_dropped:
            msg = f"the replay writer dropped {summary.total_dropped} messages writing {output}; this is a bug, please report it"
            raise ReplayError(msg)
        return ReplayResult(
            source=str(self.session),
            output=str(output),
            frames_run=state.frames_run,
            color_frames=state.color_frames,
            input_sha256=state.hasher.hexdigest(),
            config=self.config,
            source_config_sha256=self._source_config_sha256(),
            config_differences=self.config_differences,
            timing=_timings(state),
            pipeline_ns=state.pipeline_ns,
            messages=tuple(state.kept),
            outputs=tuple(state.outputs),
        )

    def _stream(self, pipeline: Pipeline, writer: SessionWriter, state: _RunState) -> None:
        from grasplog.progress import progress

        present = set(self._reader.topics())
        color_topic = next((t for t in _COLOR_TOPICS if t in present), None)
        has_depth = topics.DEPTH_IMAGE in present
        run_stamps = None if self.all_frames else self._frames_with_outputs()
        calib = _calibration(self._reader)
        color_info: CameraInfo | None = None
        depth_info: CameraInfo | None = None
        arm: ArmState | None = None
        background: ColorImage | None = None
        tracker = _DepthTracker()
        pending: deque[_Frame | _Copy] = deque()

        def flush(*, final: bool) -> None:
            while pending:
                head = pending[0]
                if isinstance(head, _Frame) and not head.resolved:
                    if not final:
                        return
                    head.depth, head.resolved = tracker.nearest(head.color.stamp_ns), True
                pending.popleft()
                if isinstance(head, _Copy):
                    _copy(writer, head.message, state)
                    continue
                _copy(writer, head.message, state)
                frame_calib = calib or _calibration_from_infos(color_info, depth_info)
                if frame_calib is None:
                    msg = f"{self.session} has no grasplog.calibration metadata and no camera_info before the frame stamped {head.color.stamp_ns} ns; a replay needs the intrinsics"
                    raise ReplayError(msg)
                self._run_frame(pipeline, writer, state, head, frame_calib)

        inputs = sorted(t for t in present if is_copied_input(t))
        total = sum(s.count for t, s in self._reader.topics().items() if t in inputs)
        messages: Iterator[Any] = self._reader.messages(inputs, decode=False)
        shown = progress(
            messages, total=total, desc="replay", unit="msg", enabled=None if self.show_progress else False
        )
        for m in shown:
            topic = m.topic
            if topic == color_topic:
                state.color_frames += 1
                stamp = header_stamp_ns(m.msgtype, m.data)
                if run_stamps is None or stamp in run_stamps:
                    color = _decode(topic, m)
                    frame = _Frame(color=color, message=m, arm_state=arm, background=background)
                    frame.resolved = not has_depth
                    tracker.offer(frame)
                    pending.append(frame)
                    tracker.bound(pending)
                    flush(final=False)
                    continue
            elif topic == topics.DEPTH_IMAGE:
                tracker.add(m, pending)
            elif topic == topics.JOINT_STATES:
                arm = _decode(topic, m)
                for item in pending:  # equal log times count as "not after the frame's"
                    if isinstance(item, _Frame) and item.message.log_time_ns == m.log_time_ns:
                        item.arm_state = arm
            elif topic == topics.BACKGROUND:
                background = _decode(topic, m)
            elif topic == topics.COLOR_INFO:
                color_info = _decode(topic, m)
            elif topic == topics.DEPTH_INFO:
                depth_info = _decode(topic, m)
            pending.append(_Copy(m))
            flush(final=False)
        flush(final=True)

    def _run_frame(
        self,
        pipeline: Pipeline,
        writer: SessionWriter,
        state: _RunState,
        frame: _Frame,
        calib: CameraCalibration,
    ) -> None:
        observation = Observation(
            color=frame.color,
            depth=frame.depth,
            calibration=calib,
            arm_state=frame.arm_state,
            background=frame.background,
        )
        start = self._timer()
        try:
            out = pipeline.run(observation, timer=self._timer)
        except PipelineError as err:
            msg = f"replay of {self.session} failed on the frame stamped {frame.color.stamp_ns} ns: {err}"
            raise ReplayError(msg) from err
        state.pipeline_ns += self._timer() - start
        state.frames_run += 1
        for stage, ns in out.latency_ns:
            total, count, worst = state.latency.get(stage, (0, 0, 0))
            state.latency[stage] = (total + ns, count + 1, max(worst, ns))
        log_ns = frame.message.log_time_ns
        for topic, value in topics.output_messages(out):
            data = topics.encode(topic, value)
            msgtype = topics.spec_for(topic).msgtype
            stamp = header_stamp_ns(msgtype, data)
            if stamp != frame.color.stamp_ns:
                msg = (
                    f"the pipeline stamped its {topic} output {stamp} ns for the colour frame stamped "
                    f"{frame.color.stamp_ns} ns; every output must carry its colour frame's stamp "
                    "(DESIGN.md §3): fix the stage that builds it"
                )
                raise ReplayError(msg)
            writer.write_encoded(
                topic, data, log_time_ns=log_ns, publish_time_ns=frame.color.stamp_ns, droppable=False
            )
            if state.keep_messages:
                state.kept.append(ReplayedMessage(topic, msgtype, log_ns, bytes(data), value))
        if state.keep_messages:
            state.outputs.append(out)


def _decode(topic: str, message: Any) -> Any:
    try:
        return topics.decode(topic, message.data, msgtype=message.msgtype)
    except GrasplogError as err:
        msg = f"cannot replay: the {topic} message logged at {message.log_time_ns} ns does not decode ({err})"
        raise ReplayError(msg) from err


@dataclass(slots=True)
class _RunState:
    keep_messages: bool
    hasher: InputHasher = field(default_factory=InputHasher)
    frames_run: int = 0
    color_frames: int = 0
    pipeline_ns: int = 0
    latency: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    kept: list[ReplayedMessage] = field(default_factory=list)
    outputs: list[PipelineOutput] = field(default_factory=list)


def _timings(state: _RunState) -> tuple[StageTiming, ...]:
    from grasplog.pipeline.registry import SLOTS

    return tuple(
        StageTiming(
            stage=s, count=state.latency[s][1], total_ns=state.latency[s][0], max_ns=state.latency[s][2]
        )
        for s in SLOTS
        if s in state.latency
    )


def _timing_record(state: _RunState) -> dict[str, str]:
    record = {
        t.stage: json.dumps(
            {"count": t.count, "mean_ns": round(t.mean_ns), "max_ns": t.max_ns, "total_ns": t.total_ns},
            sort_keys=True,
        )
        for t in _timings(state)
    }
    record["source"] = "replay"
    record["frames"] = str(state.frames_run)
    record["pipeline_total_ns"] = str(state.pipeline_ns)
    return record


def _copy(writer: SessionWriter, message: Any, state: _RunState) -> None:
    """Copy a recorded message unchanged (bytes, log and publish times); a replay never drops."""
    state.hasher.update(message.topic, message.log_time_ns, message.data)
    writer.write_encoded(
        message.topic,
        message.data,
        log_time_ns=message.log_time_ns,
        publish_time_ns=message.publish_time_ns,
        droppable=False,
    )
    if state.keep_messages:
        state.kept.append(
            ReplayedMessage(message.topic, message.msgtype, message.log_time_ns, bytes(message.data))
        )


# --------------------------------------------------------------------------- the CLI's entry


def _default_output(session: Path) -> Path:
    return session.with_name(f"{session.stem}.replay.mcap")


def replay_session(options: ReplayOptions) -> ReplayReport:
    """``grasplog replay``: replay a session, optionally check it against its own outputs."""
    with ReplayEngine(
        options.session,
        config_file=options.config_file,
        assignments=options.assignments,
        segmenter=options.segmenter,
        all_frames=options.all_frames,
        show_progress=options.show_progress,
    ) as engine:
        if options.output is None and options.check:
            with tempfile.TemporaryDirectory(prefix="grasplog-check-") as tmp:
                result = engine.run(Path(tmp) / "replay.mcap")
                checked = diff_sessions(options.session, result.output, tolerances=options.tolerances)
            return ReplayReport(result=result, diff=checked, kept_output=False)
        output = options.output if options.output is not None else _default_output(options.session)
        result = engine.run(output)
    diff = diff_sessions(options.session, output, tolerances=options.tolerances) if options.check else None
    return ReplayReport(result=result, diff=diff)
