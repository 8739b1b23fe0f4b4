"""benchmarks/segmenter_accuracy.py end to end on two scenes: its tables and its last line,
one JSON object with every figure (the figures themselves are the benchmark's business)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "segmenter_accuracy.py"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("segmenter_accuracy_under_test", BENCHMARK)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_last_line_is_one_json_object_with_the_per_class_figures(
    capsys: pytest.CaptureFixture[str],
) -> None:
    bench = _load()
    assert (
        bench.main(
            ["--scenes", "2", "--scenario", "tools", "--validation", "--no-baseline", "--config", "heap-pass"]
        )
        == 0
    )
    out = capsys.readouterr().out.strip().splitlines()
    assert "segment.learned.heap/heap-v5" in next(line for line in out if line.startswith("models:"))
    result = json.loads(out[-1])
    assert result["benchmark"] == "segmenter_accuracy"
    assert result["scenes"] == 2
    tools = result["by_scenario"]["learned"]["tools"]
    assert 0.0 <= tools["ap50"] <= 1.0
    assert tools["ap50_by_class"], "the per-subcategory figures are in the JSON line"
    assert all(v is None or 0.0 <= v <= 1.0 for v in tools["ap50_by_class"].values())
    assert result["value"] == tools["ap50"]  # two tools scenes: "all" is "tools"
