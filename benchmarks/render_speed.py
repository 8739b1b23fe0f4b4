"""Speed of synthetic scene rendering (``grasplog.datasets.render_scene``).

Run on demand: ``.venv/bin/python benchmarks/render_speed.py [--scenes N]``. Renders
bench-v1-like scenes at 640×480 with 8 objects (touching, stacked, tools mixes), and
prints the median wall time and CPU time per scene, the per-stage CPU split of the
last run, and the same figures for 1280×720 L515 scenes. The baseline is the budget
of the issue (30 ms at 640×480 with about 8 objects). On a shared machine wall time
swings with load; the CPU time is the steadier figure. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from grasplog.datasets import SceneSpec, render_scene
from grasplog.datasets.presets import scene_spec

BASELINE_MS = 30.0


def _specs(n: int, *, camera: str, width: int, height: int) -> list[SceneSpec]:
    names = ("touching", "stacked", "tools")
    return [
        scene_spec(names[i % 3], seed=i, n_objects=8, camera=camera, width=width, height=height)
        for i in range(n)
    ]


def _time(specs: list[SceneSpec], runs: int) -> tuple[float, float]:
    walls, cpus = [], []
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        for spec in specs:
            render_scene(spec)
        walls.append((time.perf_counter() - w0) / len(specs) * 1e3)
        cpus.append((time.process_time() - c0) / len(specs) * 1e3)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12, help="scenes per run")
    parser.add_argument("--runs", type=int, default=5, help="runs (the median is printed)")
    args = parser.parse_args()
    vga = _specs(args.scenes, camera="d435", width=640, height=480)
    for spec in vga[:3]:
        render_scene(spec)  # warm caches (texture bank)
    wall, cpu = _time(vga, args.runs)
    print(
        f"640x480 d435, 8 objects: {wall:.1f} ms wall, {cpu:.1f} ms CPU per scene (budget {BASELINE_MS:.0f} ms)"
    )
    hd = _specs(max(3, args.scenes // 3), camera="l515", width=1280, height=720)
    render_scene(hd[0])
    wall_hd, cpu_hd = _time(hd, max(2, args.runs // 2))
    print(f"1280x720 l515, 8 objects: {wall_hd:.1f} ms wall, {cpu_hd:.1f} ms CPU per scene")
    result = {
        "benchmark": "render_speed",
        "value": round(cpu, 2),
        "unit": "cpu_ms_per_scene_640x480_8_objects",
        "wall_ms": round(wall, 2),
        "baseline": BASELINE_MS,
        "ratio": round(cpu / BASELINE_MS, 3),
        "target": BASELINE_MS,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
