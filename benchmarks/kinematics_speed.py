"""Speed of forward kinematics and of 100-iteration damped-least-squares IK (DESIGN.md §8).

Run on demand: ``taskset -c 0 .venv/bin/python benchmarks/kinematics_speed.py``. Prints,
per robot, the median of 7 runs of FK (``RobotModel.fk``, the gripper frame, µs per call)
and of IK forced to use all 100 iterations (an unreachable target, ms per call), next to
the baselines of DESIGN.md §8 (pinocchio FK 0.3 µs, DLS IK 100 iterations 1.6 ms), then
the typical IK cost on reachable targets (round trip from a perturbed seed). The last line
is one JSON object (IK, tm5_900).
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

from grasplog.pipeline.kinematics import ROBOTS, load_robot, pose_matrix

BASELINE_FK_US = 0.3
BASELINE_IK_MS = 1.6


def _median_per_call(fn: object, calls: int, runs: int = 7) -> float:
    timings = []
    for _ in range(runs):
        start = time.perf_counter()
        for _ in range(calls):
            fn()  # type: ignore[operator]
        timings.append((time.perf_counter() - start) / calls)
    return statistics.median(timings)


def _raw_pinocchio_fk_us(robot: object, q: np.ndarray) -> float:
    """forwardKinematics + updateFramePlacement without RobotModel's checks and lock."""
    import pinocchio as pin

    model = robot._model  # type: ignore[attr-defined]
    data = model.createData()
    fid = robot.frame_id("gripper")  # type: ignore[attr-defined]

    def call() -> None:
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)

    return _median_per_call(call, 20_000) * 1e6


def _measure(name: str) -> float:
    """Print one robot's figures; return its 100-iteration IK time (ms)."""
    robot = load_robot(name)
    q = np.asarray(robot.home_rad)
    fk_us = _median_per_call(lambda: robot.fk(q), 20_000) * 1e6
    raw_us = _raw_pinocchio_fk_us(robot, q)
    unreachable = pose_matrix((5.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    ik_full = _median_per_call(lambda: robot.ik(unreachable, q0=q, max_iterations=100), 30) * 1e3
    rng = np.random.default_rng(0)
    targets = []
    for _ in range(50):
        qt = rng.uniform(np.asarray(robot.lower_rad) * 0.8, np.asarray(robot.upper_rad) * 0.8)
        targets.append((robot.fk(qt), robot.clip(qt + rng.uniform(-0.2, 0.2, robot.nq))))
    start = time.perf_counter()
    iterations = [robot.ik(T, q0=seed).iterations for T, seed in targets]
    typical_ms = (time.perf_counter() - start) / len(targets) * 1e3
    print(
        f"{name:20s} FK {fk_us:6.2f} µs (bare pinocchio {raw_us:.2f} µs, baseline {BASELINE_FK_US} µs)   "
        f"IK 100 it {ik_full:6.2f} ms (baseline {BASELINE_IK_MS} ms)   "
        f"IK round trip {typical_ms:5.2f} ms, median {statistics.median(iterations):.0f} iterations"
    )
    return ik_full


def main() -> None:
    ik_ms = {name: _measure(name) for name in ROBOTS}
    value = ik_ms["tm5_900"]
    print(
        json.dumps(
            {
                "benchmark": "kinematics_ik_100_iterations",
                "value": round(value, 3),
                "unit": "ms",
                "baseline": BASELINE_IK_MS,
                "ratio": round(value / BASELINE_IK_MS, 2),
                "target": 5.0,
            }
        )
    )


if __name__ == "__main__":
    main()
