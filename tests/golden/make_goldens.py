"""Make (or remake) the goldens of grasplog's own suite from the synthetic cell.

    .venv/bin/python tests/golden/make_goldens.py            # every scenario, refuse changed inputs
    .venv/bin/python tests/golden/make_goldens.py hand-objects --force

Each scenario is recorded on the synthetic cell (virtual clock, byte-reproducible for
its seed and the dependency versions pinned in constraints.txt), replayed with the
recorded config and accepted with :func:`grasplog.replay.golden.accept_golden`: the
diff against the previous golden is printed first, and a golden whose input hash
changed is only replaced with ``--force``. Checking and updating goldens from their own
inputs afterwards needs no recording: ``pytest tests/test_goldens.py [--update-goldens]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class GoldenScenario:
    name: str
    description: str
    seed: int
    mount: str
    part: str
    frames_per_placement: int
    placements: tuple[int, ...] | None  # indexes kept from the part's script (None = all)

    def build(self) -> Any:
        from grasplog.recorder.scenario import demo_scenario

        scenario = demo_scenario(
            seed=self.seed,
            width=320,
            height=240,
            frames_per_placement=self.frames_per_placement,
            mount=self.mount,  # type: ignore[arg-type]
            parts=(self.part,),  # type: ignore[arg-type]
        )
        if self.placements is None:
            return scenario
        return dataclasses.replace(
            scenario, placements=tuple(scenario.placements[i] for i in self.placements)
        )


SCENARIOS = (
    GoldenScenario(
        "fixed-objects",
        "seed 000 cell: fixed camera beside a TM5-900, one object of each subcategory family alone on the table",
        seed=1,
        mount="fixed",
        part="objects",
        frames_per_placement=1,
        placements=(0, 6, 12, 15, 19, 21),
    ),
    GoldenScenario(
        "hand-objects",
        "seed 002 cell: eye-in-hand camera, objects alone on the table",
        seed=2,
        mount="hand",
        part="objects",
        frames_per_placement=1,
        placements=(0, 9, 15, 21),
    ),
    GoldenScenario(
        "fixed-stack",
        "seed 002 stacked bottles seen by the fixed camera, picked one by one",
        seed=3,
        mount="fixed",
        part="stack",
        frames_per_placement=1,
        placements=None,
    ),
)

TOLERANCES = """\
# Tolerance policy of this golden, laid over grasplog/replay/default_tolerances.toml.
# The defaults apply; the rules below only make explicit the ones this golden is about.
[topic."/grasp/target"]
position_m = { abs_mm = 2.0 }
angle_rad = { abs_deg = 1.0 }

[topic."/perception/refined"]
ids = { iou = 0.98 }
"""


def _provenance(s: GoldenScenario, scenario: Any, record: Any) -> str:
    versions = "\n".join(f"- {k} {v}" for k, v in sorted(record.tool_versions.items()))
    return f"""# Golden `{s.name}`

{s.description}.

- Made by `tests/golden/make_goldens.py {s.name}` from the synthetic cell (no downloaded data):
  `demo_scenario(seed={s.seed}, width=320, height=240, frames_per_placement={s.frames_per_placement},
  mount="{s.mount}", parts=("{s.part}",))`, placements {list(s.placements) if s.placements else "all"}
  ({scenario.frame_count} frames), recorded with the default pipeline config, then replayed and accepted.
- `golden.mcap`: the accepted replay (inputs copied from the recording, stage outputs regenerated).
- `golden.json`: input hash `{record.input_sha256}`, config hash `{record.config_sha256}`.
- `tolerances.toml`: the policy `tests/test_goldens.py` checks it with.

Dependency versions at acceptance (pinned in `constraints.txt`, which `make test` installs):

{versions}

Regenerate from its own input after an intended change: `pytest tests/test_goldens.py --update-goldens`.
Remake from the synthetic cell (new input, needs `--force`): `python tests/golden/make_goldens.py {s.name} --force`.
"""


def make(s: GoldenScenario, *, force: bool, echo: Callable[[str], None] = print) -> None:
    from grasplog.recorder.live import record_scenario
    from grasplog.replay.engine import ReplayEngine
    from grasplog.replay.golden import GOLDEN_COMPRESSION, accept_golden

    folder = HERE / s.name
    scenario = s.build()
    with tempfile.TemporaryDirectory(prefix=f"golden-{s.name}-") as tmp:
        recorded = Path(tmp) / f"{s.name}.mcap"
        record_scenario(scenario, recorded)
        replay = Path(tmp) / f"{s.name}.replay.mcap"
        with ReplayEngine(recorded, compression=GOLDEN_COMPRESSION) as engine:
            engine.run(replay)
        folder.mkdir(exist_ok=True)
        (folder / "tolerances.toml").write_text(TOLERANCES)
        result = accept_golden(replay, folder, force=force)
    (folder / "PROVENANCE.md").write_text(_provenance(s, scenario, result.record))
    echo(result.summary())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("names", nargs="*", help="scenarios to make (default: all)")
    parser.add_argument("--force", action="store_true", help="replace goldens whose input changed")
    args = parser.parse_args(argv)
    chosen = [s for s in SCENARIOS if not args.names or s.name in args.names]
    unknown = set(args.names) - {s.name for s in SCENARIOS}
    if unknown:
        print(f"unknown scenario(s) {sorted(unknown)}; known: {[s.name for s in SCENARIOS]}", file=sys.stderr)
        return 2
    for s in chosen:
        make(s, force=args.force)
    total = sum(p.stat().st_size for p in HERE.rglob("*") if p.is_file())
    print(f"tests/golden holds {total / 1e6:.2f} MB (limit 10 MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
