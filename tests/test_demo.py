"""``grasplog demo``: the full loop on a small scenario, every artefact where it says."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from grasplog.demo import DEMO_FILES, run_demo
from grasplog.recorder.scenario import demo_scenario
from grasplog.replay.diff import diff_sessions
from grasplog.replay.reader import SessionReader


def test_demo_runs_the_full_loop(tmp_path: Path) -> None:
    script = demo_scenario(
        seed=3, width=320, height=240, frames_per_placement=1, parts=("stack",), stack_size=2
    )
    text = run_demo(tmp_path / "out", scenario=script, show_progress=False)
    out = tmp_path / "out"
    for name in DEMO_FILES:
        assert (out / name).is_file(), name
        assert str(out / name) in text, (name, text)
    assert "diff      identical" in text
    assert diff_sessions(out / "demo.mcap", out / "replay.mcap").identical
    with SessionReader(out / "demo.mcap") as reader:
        assert reader.session_info is not None
        assert reader.session_info.scenario == "demo"
    with SessionReader(out / "replay.mcap") as reader:
        assert "segment" in reader.metadata()["grasplog.timing"]
    verify = subprocess.run(
        [str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(out / "demo.rrd")],
        check=False,
        capture_output=True,
        timeout=60,
    )
    assert verify.returncode == 0, verify.stderr
    md = (out / "report" / "report.md").read_text(encoding="utf-8")
    # The replay's measured latency fills the timing table; the stack fills depth and grasps.
    assert "| replay | segment |" in md
    assert "### Depth imputation (seed 002 Table 5, mm)\n\n| object |" in md
    assert "| demo rate | demo score | demo IoU | replay rate |" in md
