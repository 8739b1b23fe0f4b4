"""How much a replay adds to the pipeline, on one core.

A 15 fps stream (colour and depth 640x480, joint states at 100 Hz, the live pipeline's
outputs on every frame) is recorded from the synthetic cell once, then measured three
ways, interleaved over several rounds (absolute figures swing 1.5-2.5x on this machine):

- **pipeline alone**: the same observations (nearest depth, latest arm state) already
  decoded in memory, through ``Pipeline.run`` (the baseline);
- **replay**: ``ReplayEngine.run`` (read, decode, run, encode, write a replay session);
- **reading**: every message of the session read and decoded (``SessionReader``).

The last line is JSON: ``value`` = replay frames/s / pipeline-alone frames/s (target
>= 0.8, replay adds at most a quarter), both frame rates, the replay's multiple of real
time, and reading's multiple of real time (target >= 20x).

    .venv/bin/python benchmarks/replay_speed.py [--frames 30] [--rounds 3] [--read-only]

``--read-only`` skips the pipeline and the replay and measures reading alone, in CPU
time (``time.process_time``, steadier than wall time on a shared machine): its JSON
``value`` is read+decode's multiple of real time, ``baseline`` the raw read's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

FPS = 15.0
FRAME_NS = round(1e9 / FPS)
ARM_PERIOD_NS = 10_000_000
#: The arm's pose while it watches (rad).
POSE_RAD = (0.0, -0.3, 1.2, 0.0, 1.5, 0.0)


def _pin_one_core() -> int:
    os.environ["OMP_NUM_THREADS"] = "1"
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[-1]})
    return cores[-1]


def _record(path: Path, frames: int, *, width: int, height: int) -> tuple[list[Any], int]:
    """Write the stream session; return the observations the live loop saw and its duration (ns)."""
    from grasplog import topics
    from grasplog.datasets.synthetic import make_scene
    from grasplog.pipeline.config import default_config
    from grasplog.pipeline.core import Pipeline
    from grasplog.pipeline.kinematics import load_robot
    from grasplog.recorder.clock import VirtualClock
    from grasplog.recorder.metadata import SessionInfo
    from grasplog.recorder.writer import SessionWriter
    from grasplog.types import ArmState, Observation

    config = default_config()
    pipeline = Pipeline(config)
    joints = load_robot(config.context.robot).joint_names
    start_ns = 1_000_000_000
    end_ns = start_ns + frames * FRAME_NS
    observations: list[Observation] = []
    with SessionWriter(
        path, clock=VirtualClock(start_ns), session_info=SessionInfo(start_time_ns=start_ns)
    ) as w:
        w.set_pipeline(config.canonical_json(), config.sha256(), pipeline.model_info())
        arm_t = start_ns
        arm: ArmState | None = None
        for i in range(frames):
            stamp = start_ns + i * FRAME_NS
            scene = make_scene(seed=i % 8, preset="bench-v1", width=width, height=height, stamp_ns=stamp)
            obs = scene.observation
            if i == 0:
                w.set_calibration(obs.calibration)
            while arm_t <= stamp:
                arm = ArmState(stamp_ns=arm_t, joint_names=joints, position_rad=POSE_RAD)
                w.write(topics.JOINT_STATES, arm, log_time_ns=arm_t)
                arm_t += ARM_PERIOD_NS
            w.write(topics.COLOR_IMAGE, obs.color, log_time_ns=stamp)
            if obs.background is not None and i == 0:
                w.write(topics.BACKGROUND, obs.background, log_time_ns=stamp)
            assert obs.depth is not None
            depth = type(obs.depth)(stamp_ns=stamp, raw=obs.depth.raw, depth_scale_m=obs.depth.depth_scale_m)
            w.write(topics.DEPTH_IMAGE, depth, log_time_ns=stamp + 1_000_000)
            seen = Observation(
                color=obs.color,
                depth=depth,
                calibration=obs.calibration,
                arm_state=arm,
                background=obs.background if i == 0 else observations[0].background,
            )
            observations.append(seen)
            w.write_output(pipeline.run(seen), log_time_ns=stamp + 2_000_000)
        while arm_t < end_ns:
            tail = ArmState(stamp_ns=arm_t, joint_names=joints, position_rad=POSE_RAD)
            w.write(topics.JOINT_STATES, tail, log_time_ns=arm_t)
            arm_t += ARM_PERIOD_NS
    return observations, end_ns - start_ns


def _pipeline_alone(observations: list[Any]) -> float:
    from grasplog.pipeline.config import default_config
    from grasplog.pipeline.core import Pipeline

    pipeline = Pipeline(default_config())
    start = time.perf_counter()
    for obs in observations:
        pipeline.run(obs)
    return time.perf_counter() - start


def _replay(session: Path, out: Path) -> tuple[float, int]:
    from grasplog.replay.engine import ReplayEngine

    start = time.perf_counter()
    with ReplayEngine(session) as engine:
        result = engine.run(out)
    return time.perf_counter() - start, result.frames_run


def _read(session: Path, *, decode: bool, clock: Any = time.perf_counter) -> float:
    from grasplog.replay.reader import SessionReader

    start = clock()
    with SessionReader(session) as reader:
        for _ in reader.messages(decode=decode):
            pass
    return float(clock() - start)


def _read_only(session: Path, rounds: int, duration_s: float, size_mb: float, frames: int) -> None:
    """Reading alone, CPU seconds: read+decode and raw, interleaved over ``rounds``."""
    _read(session, decode=True)  # warm up: the first decode of each type builds its deserializer
    read, read_raw = [], []
    for r in range(rounds):
        read.append(_read(session, decode=True, clock=time.process_time))
        read_raw.append(_read(session, decode=False, clock=time.process_time))
        print(
            f"round {r}: read+decode {duration_s / read[-1]:.1f}x real time ({read[-1] * 1e3:.0f} ms cpu), "
            f"read raw {duration_s / read_raw[-1]:.1f}x ({read_raw[-1] * 1e3:.0f} ms cpu)"
        )
    read_x = duration_s / statistics.median(read)
    read_raw_x = duration_s / statistics.median(read_raw)
    print(
        f"{frames} frames at {FPS:g} fps ({duration_s:.1f} s, {size_mb:.1f} MB), median CPU time:\n"
        f"  reading and decoding every message {read_x:.1f}x real time (target >= 20x)\n"
        f"  reading raw (baseline) {read_raw_x:.1f}x real time"
    )
    print(
        json.dumps(
            {
                "benchmark": "replay_speed_read",
                "value": round(read_x, 1),
                "unit": "x_realtime_cpu",
                "baseline": round(read_raw_x, 1),
                "ratio": round(read_x / read_raw_x, 3),
                "target": 20.0,
                "frames": frames,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--read-only", action="store_true", help="measure reading alone (CPU time)")
    args = parser.parse_args()
    core = _pin_one_core()
    with tempfile.TemporaryDirectory(prefix="grasplog-bench-") as tmp:
        session = Path(tmp) / "stream.mcap"
        observations, duration_ns = _record(session, args.frames, width=args.width, height=args.height)
        size_mb = session.stat().st_size / 1e6
        duration_s = duration_ns / 1e9
        if args.read_only:
            _read_only(session, args.rounds, duration_s, size_mb, len(observations))
            return
        alone, replay, read, read_raw = [], [], [], []
        frames = len(observations)
        for r in range(args.rounds):
            alone.append(_pipeline_alone(observations))
            seconds, frames_run = _replay(session, Path(tmp) / f"replay{r}.mcap")
            assert frames_run == frames, (frames_run, frames)
            replay.append(seconds)
            read.append(_read(session, decode=True))
            read_raw.append(_read(session, decode=False))
            print(
                f"round {r}: pipeline alone {frames / alone[-1]:.1f} fps, replay {frames / replay[-1]:.1f} fps, "
                f"read+decode {duration_s / read[-1]:.0f}x real time, read raw {duration_s / read_raw[-1]:.0f}x"
            )
    pipeline_fps = frames / statistics.median(alone)
    replay_fps = frames / statistics.median(replay)
    read_x = duration_s / statistics.median(read)
    read_raw_x = duration_s / statistics.median(read_raw)
    replay_x = duration_s / statistics.median(replay)
    ratio = replay_fps / pipeline_fps
    print(
        f"{frames} frames {args.width}x{args.height} at {FPS:g} fps ({duration_s:.1f} s, {size_mb:.1f} MB), core {core}:\n"
        f"  pipeline alone (baseline) {pipeline_fps:.1f} fps\n"
        f"  replay (read, decode, run, encode, write) {replay_fps:.1f} fps = {ratio:.2f} of the baseline "
        f"(target >= 0.8), {replay_x:.2f}x real time\n"
        f"  reading and decoding every message {read_x:.0f}x real time (target >= 20x); raw {read_raw_x:.0f}x"
    )
    print(
        json.dumps(
            {
                "benchmark": "replay_speed",
                "value": round(ratio, 3),
                "unit": "replay_fps/pipeline_fps",
                "baseline": round(pipeline_fps, 2),
                "ratio": round(ratio, 3),
                "target": 0.8,
                "replay_fps": round(replay_fps, 2),
                "pipeline_fps": round(pipeline_fps, 2),
                "replay_x_realtime": round(replay_x, 2),
                "read_x_realtime": round(read_x, 1),
                "read_raw_x_realtime": round(read_raw_x, 1),
                "read_target": 20.0,
                "frames": frames,
            }
        )
    )


if __name__ == "__main__":
    main()
