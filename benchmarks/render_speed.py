"""Speed of synthetic scene rendering (``grasplog.datasets.render_scene``).

Run on demand: ``.venv/bin/python benchmarks/render_speed.py [--scenes N] [--runs R]``.
Renders scenes of 8 objects (touching, stacked and tools mixes, so shadows on objects,
stacking and occlusion are all exercised) at 640×480 (D435 preset) and at 1280×720
(L515 preset). For each scene it keeps the fastest of R renders (the least disturbed
by other processes on a shared machine) and prints the median of those over the scenes,
with the median wall and CPU time for reference, and the same for a fixed reference
kernel (a 640×480×3 float32 multiply, 0.27 ms on this machine near idle) so a reader can
judge how loaded the machine was. The baseline is the issue's budget: 30 ms per
640×480 scene with about 8 objects. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from grasplog.datasets import SceneSpec, render_scene
from grasplog.datasets.presets import scene_spec

BASELINE_MS = 30.0
REFERENCE_IDLE_MS = 0.27


def _specs(n: int, *, camera: str, width: int, height: int) -> list[SceneSpec]:
    names = ("touching", "stacked", "tools")
    return [
        scene_spec(names[i % 3], seed=i, n_objects=8, camera=camera, width=width, height=height)
        for i in range(n)
    ]


def _time(specs: list[SceneSpec], runs: int) -> tuple[float, float, float]:
    """(median over scenes of the fastest render, median wall, median CPU) in ms."""
    best = [float("inf")] * len(specs)
    walls, cpus = [], []
    for _ in range(runs):
        for k, spec in enumerate(specs):
            w0, c0 = time.perf_counter(), time.process_time()
            render_scene(spec)
            wall = (time.perf_counter() - w0) * 1e3
            best[k] = min(best[k], wall)
            walls.append(wall)
            cpus.append((time.process_time() - c0) * 1e3)
    return statistics.median(best), statistics.median(walls), statistics.median(cpus)


def _reference_ms() -> float:
    a = np.random.default_rng(0).random((480, 640, 3), dtype=np.float32)
    times = []
    for _ in range(50):
        start = time.perf_counter()
        _ = a * np.float32(2.0)
        times.append((time.perf_counter() - start) * 1e3)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12, help="scenes per resolution")
    parser.add_argument("--runs", type=int, default=5, help="renders of each scene (the fastest counts)")
    args = parser.parse_args()
    vga = _specs(args.scenes, camera="d435", width=640, height=480)
    for spec in vga[:3]:
        render_scene(spec)  # warm the texture bank and the model cache
    ref = _reference_ms()
    best, wall, cpu = _time(vga, args.runs)
    print(f"reference kernel: {ref:.3f} ms (near idle {REFERENCE_IDLE_MS} ms)")
    print(
        f"640x480 d435, 8 objects: fastest {best:.1f} ms, median wall {wall:.1f} ms, "
        f"median CPU {cpu:.1f} ms per scene (budget {BASELINE_MS:.0f} ms)"
    )
    hd = _specs(max(3, args.scenes // 3), camera="l515", width=1280, height=720)
    render_scene(hd[0])
    best_hd, wall_hd, cpu_hd = _time(hd, max(2, args.runs // 2))
    print(
        f"1280x720 l515, 8 objects: fastest {best_hd:.1f} ms, median wall {wall_hd:.1f} ms, CPU {cpu_hd:.1f} ms"
    )
    result = {
        "benchmark": "render_speed",
        "value": round(best, 2),
        "unit": "ms_per_scene_640x480_8_objects",
        "median_wall_ms": round(wall, 2),
        "median_cpu_ms": round(cpu, 2),
        "reference_ms": round(ref, 3),
        "baseline": BASELINE_MS,
        "ratio": round(best / BASELINE_MS, 3),
        "target": BASELINE_MS,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
