"""Record throughput: SessionWriter against a bare ``mcap.writer.Writer``, same bytes.

An L515-shaped stream, paced in real time: RGB 1280×720 rgb8 at 30 fps, depth 640×480
16UC1 at 30 fps, joint states at 100 Hz, detections (3 full-frame masks) at 30 fps,
about 101 MB/s. Each run records ``--seconds`` of it and measures the process's CPU
seconds (``time.process_time``: every thread, user + system) per recorded second,
closing included. For each codec, SessionWriter (every topic in that codec, zstd at
the bare writer's fixed level 3, lz4 at its level 0) and the bare writer (the same CDR
bytes from ``grasplog.topics.encode``, the same codec, the same 4 MiB chunks) run
interleaved, alternating which goes first, ``--runs`` times; the figure is the median.
SessionWriter with its default per-topic compression (colour raw, depth zstd-1, small
topics zstd-3) runs too. A pacing-only run (encode, no writer) gives the floor.

``--stress`` feeds twice the stream (≈ 200 MB/s: every topic at double rate) for
``--seconds`` (default 30) with no compression and reports drops per topic.

Run: ``nice -n 10 .venv/bin/python benchmarks/record_throughput.py`` (about 6 minutes).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import heapq
import json
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from grasplog import topics
from grasplog.recorder import Compression, SessionInfo, SessionWriter, VirtualClock
from grasplog.types import ArmState, ColorImage, DepthImage, Detection, DetectionArray

CHUNK_SIZE = 4 * 1024 * 1024
START_NS = 1_700_000_000_000_000_000
JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")


def _frames(seed: int = 0) -> dict[str, list[Any]]:
    """A few distinct frames per topic (cycled), sensor-like: smooth scene + noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:720, 0:1280]
    colour, depth, dets = [], [], []
    for k in range(4):
        base = np.stack([(x + 9 * k) / 5, y / 3, (x + y) / 7], axis=-1) % 256
        colour.append((base + rng.normal(0, 6, base.shape)).clip(0, 255).astype(np.uint8))
        _, dx = np.mgrid[0:480, 0:640]
        depth.append((600 + 150 * np.sin((dx + 13 * k) / 40) + rng.normal(0, 3, dx.shape)).astype(np.uint16))
        masks = []
        for i in range(3):
            m = np.zeros((720, 1280), np.bool_)
            m[100 + 150 * i : 220 + 150 * i, 200 + 100 * k : 420 + 100 * k] = True
            masks.append(Detection(i + 1, (200, 100, 420, 220), "long", "long", 0.9, m))
        dets.append(masks)
    return {"colour": colour, "depth": depth, "dets": dets}


def schedule(seconds: float, rate_factor: float) -> Iterator[tuple[int, str]]:
    """``(log time ns, topic)`` of the stream, in time order."""
    rates = {topics.COLOR_IMAGE: 30, topics.DEPTH_IMAGE: 30, topics.JOINT_STATES: 100, topics.DETECTIONS: 30}
    streams = [
        [(i * int(1e9 / (hz * rate_factor)), topic) for i in range(int(seconds * hz * rate_factor))]
        for topic, hz in rates.items()
    ]
    yield from heapq.merge(*streams)


def value_for(topic: str, t_ns: int, i: int, frames: dict[str, list[Any]]) -> Any:
    stamp = START_NS + t_ns
    if topic == topics.COLOR_IMAGE:
        return ColorImage(stamp, frames["colour"][i % 4])
    if topic == topics.DEPTH_IMAGE:
        return DepthImage(stamp, frames["depth"][i % 4])
    if topic == topics.JOINT_STATES:
        return ArmState(stamp, JOINTS, tuple(0.01 * i + j for j in range(6)), (0.0,) * 6, (0.0,) * 6)
    return DetectionArray(stamp, 1280, 720, tuple(frames["dets"][i % 4]))


def paced(
    seconds: float, rate_factor: float, sink: Callable[[str, int, Any], None], frames: dict[str, list[Any]]
) -> float:
    """Feed the stream to ``sink(topic, log_time_ns, value)`` in real time; returns lag (s)."""
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    for t_ns, topic in schedule(seconds, rate_factor):
        ahead = t_ns / 1e9 - (time.perf_counter() - t0)
        if ahead > 0:
            time.sleep(ahead)
        i = counts.get(topic, 0)
        counts[topic] = i + 1
        sink(topic, START_NS + t_ns, value_for(topic, t_ns, i, frames))
    return max(0.0, time.perf_counter() - t0 - seconds)


def run_session(
    path: Path, seconds: float, rate: float, comp: Compression | None, frames: dict[str, list[Any]]
) -> dict[str, Any]:
    cpu0 = time.process_time()
    writer = SessionWriter(
        path,
        clock=VirtualClock(START_NS),
        session_info=SessionInfo(start_time_ns=START_NS),
        default_compression=comp,
        chunk_size=CHUNK_SIZE,
    )
    lag = paced(seconds, rate, lambda topic, log, value: writer.write(topic, value, log_time_ns=log), frames)
    summary = writer.close()
    cpu = time.process_time() - cpu0
    return {
        "cpu_s_per_s": cpu / seconds,
        "drops": summary.total_dropped,
        "drops_per_topic": dict(summary.dropped),
        "bytes": summary.bytes_written,
        "lag_s": lag,
    }


def run_bare(
    path: Path, seconds: float, rate: float, codec: str, frames: dict[str, list[Any]]
) -> dict[str, Any]:
    from mcap.writer import CompressionType, Writer

    cpu0 = time.process_time()
    kind = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}[codec]
    writer = Writer(str(path), chunk_size=CHUNK_SIZE, compression=kind)
    writer.start(profile="ros2", library="bare")
    channels: dict[str, int] = {}
    sequences: dict[str, int] = {}

    def sink(topic: str, log_ns: int, value: Any) -> None:
        if topic not in channels:
            msgtype = topics.spec_for(topic).msgtype
            schema = writer.register_schema(
                name=msgtype, encoding="ros2msg", data=topics.schema_text(msgtype).encode()
            )
            channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
        seq = sequences.get(topic, 0)
        sequences[topic] = seq + 1
        writer.add_message(channels[topic], log_ns, topics.encode(topic, value), value.stamp_ns, seq)

    lag = paced(seconds, rate, sink, frames)
    writer.finish()
    cpu = time.process_time() - cpu0
    return {"cpu_s_per_s": cpu / seconds, "drops": 0, "bytes": path.stat().st_size, "lag_s": lag}


def run_floor(seconds: float, rate: float, frames: dict[str, list[Any]]) -> float:
    cpu0 = time.process_time()
    paced(seconds, rate, lambda topic, log, value: topics.encode(topic, value), frames)
    return (time.process_time() - cpu0) / seconds


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="recorded seconds per run (10; stress 30)"
    )
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--codecs", default="none,lz4,zstd")
    parser.add_argument(
        "--stress", action="store_true", help="twice the stream, no compression, drops per topic"
    )
    parser.add_argument("--out-dir", default=None, help="where session files go (deleted after each run)")
    args = parser.parse_args()
    out_dir = Path(tempfile.mkdtemp(prefix="grasplog-bench-", dir=args.out_dir))
    frames = _frames()
    try:
        if args.stress:
            seconds = args.seconds or 30.0
            result = run_session(out_dir / "stress.mcap", seconds, 2.0, Compression("none"), frames)
            (out_dir / "stress.mcap").unlink()
            mb_s = result["bytes"] / seconds / 1e6
            print(
                f"stress: {mb_s:.0f} MB/s for {seconds:.0f} s, {result['cpu_s_per_s']:.3f} CPU s/s, lag {result['lag_s']:.2f} s"
            )
            print(f"drops per topic: {result['drops_per_topic'] or 'none'}")
            print(
                json.dumps(
                    {
                        "benchmark": "record_throughput_stress",
                        "value": result["drops"],
                        "unit": "dropped_messages",
                        "target": 0,
                        "drops_per_topic": result["drops_per_topic"],
                        "mb_per_s": round(mb_s, 1),
                        "cpu_s_per_s": round(result["cpu_s_per_s"], 4),
                        "lag_s": round(result["lag_s"], 3),
                    }
                )
            )
            return
        seconds = args.seconds or 10.0
        codecs = [c for c in args.codecs.split(",") if c]
        levels = {"none": 0, "lz4": 0, "zstd": 3}
        ours: dict[str, list[dict[str, Any]]] = {c: [] for c in codecs}
        bare: dict[str, list[dict[str, Any]]] = {c: [] for c in codecs}
        default: list[dict[str, Any]] = []
        floor: list[float] = []
        for run in range(args.runs):
            floor.append(run_floor(min(seconds, 3.0), 1.0, frames))
            for codec in codecs:
                order = ("ours", "bare") if (run + codecs.index(codec)) % 2 == 0 else ("bare", "ours")
                for impl in order:
                    path = out_dir / f"{impl}-{codec}.mcap"
                    if impl == "ours":
                        r = run_session(path, seconds, 1.0, Compression(codec, levels[codec]), frames)  # type: ignore[arg-type]
                        ours[codec].append(r)
                    else:
                        r = run_bare(path, seconds, 1.0, codec, frames)
                        bare[codec].append(r)
                    path.unlink()
                    print(
                        f"run {run + 1} {codec:4s} {impl:4s} {r['cpu_s_per_s']:.3f} CPU s/s, drops {r['drops']}, "
                        f"{r['bytes'] / seconds / 1e6:.0f} MB/s, lag {r['lag_s']:.2f} s",
                        flush=True,
                    )
            path = out_dir / "default.mcap"
            r = run_session(path, seconds, 1.0, None, frames)
            path.unlink()
            default.append(r)
            print(
                f"run {run + 1} default ours {r['cpu_s_per_s']:.3f} CPU s/s, drops {r['drops']}, "
                f"{r['bytes'] / seconds / 1e6:.0f} MB/s",
                flush=True,
            )
        per_codec: dict[str, Any] = {}
        for codec in codecs:
            value = statistics.median(r["cpu_s_per_s"] for r in ours[codec])
            baseline = statistics.median(r["cpu_s_per_s"] for r in bare[codec])
            per_codec[codec] = {
                "value": round(value, 4),
                "baseline": round(baseline, 4),
                "ratio": round(value / baseline, 3),
                "drops": sum(r["drops"] for r in ours[codec]),
                "mb_per_s_ours": round(statistics.median(r["bytes"] for r in ours[codec]) / seconds / 1e6, 1),
                "mb_per_s_bare": round(statistics.median(r["bytes"] for r in bare[codec]) / seconds / 1e6, 1),
                "min_max_ours": [
                    round(min(r["cpu_s_per_s"] for r in ours[codec]), 4),
                    round(max(r["cpu_s_per_s"] for r in ours[codec]), 4),
                ],
                "min_max_bare": [
                    round(min(r["cpu_s_per_s"] for r in bare[codec]), 4),
                    round(max(r["cpu_s_per_s"] for r in bare[codec]), 4),
                ],
            }
            print(
                f"{codec:4s}: SessionWriter {value:.3f}, bare mcap Writer {baseline:.3f} CPU s per recorded s, ratio {value / baseline:.2f}"
            )
        default_value = statistics.median(r["cpu_s_per_s"] for r in default)
        print(
            f"default per-topic compression: {default_value:.3f} CPU s/s; pacing+encode floor {statistics.median(floor):.3f}"
        )
        worst = max(per_codec, key=lambda c: per_codec[c]["ratio"])
        print(
            json.dumps(
                {
                    "benchmark": "record_throughput",
                    "value": per_codec[worst]["value"],
                    "unit": "cpu_s_per_s",
                    "baseline": per_codec[worst]["baseline"],
                    "ratio": per_codec[worst]["ratio"],
                    "codec": worst,
                    "target": 1.2,
                    "drops": sum(v["drops"] for v in per_codec.values()) + sum(r["drops"] for r in default),
                    "per_codec": per_codec,
                    "default_compression": {
                        "value": round(default_value, 4),
                        "drops": sum(r["drops"] for r in default),
                        "mb_per_s": round(statistics.median(r["bytes"] for r in default) / seconds / 1e6, 1),
                    },
                    "floor_pacing_encode": round(statistics.median(floor), 4),
                    "runs": args.runs,
                    "seconds": seconds,
                }
            )
        )
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)


if __name__ == "__main__":
    main()
