"""The CLI's info, recover and --version: output, one-line errors, exit codes (DESIGN.md §3)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from grasplog import __version__, topics
from grasplog.cli import main


def test_version_through_python_m() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "grasplog", "--version"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"grasplog {__version__}"


def test_info_table_and_json(tiny_session: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tiny_session)]) == 0
    out = capsys.readouterr().out
    assert topics.COLOR_IMAGE in out
    assert "sensor_msgs/msg/Image" in out
    assert "dropped:    0" in out
    assert "grasplog.calibration" in out
    assert "robot.urdf" in out
    assert main(["info", "--json", str(tiny_session)]) == 0
    facts = json.loads(capsys.readouterr().out)
    by_topic = {t["topic"]: t for t in facts["topics"]}
    assert by_topic[topics.DEPTH_IMAGE]["count"] == 5
    assert facts["format_version"] == topics.FORMAT_VERSION
    assert facts["metadata"]["grasplog.models"] == {"m": "ab"}


def test_info_on_a_truncated_file_says_so(
    tiny_session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    data = tiny_session.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["info", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "damaged:" in out
    assert "grasplog recover" in out


def test_recover_exit_codes(tiny_session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["recover", str(tiny_session), "-o", str(tmp_path / "a.mcap")]) == 0
    assert "recovered all" in capsys.readouterr().out
    cut = tmp_path / "cut.mcap"
    data = tiny_session.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["recover", str(cut), "-o", str(tmp_path / "b.mcap")]) == 3
    assert "lost" in capsys.readouterr().out
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["recover", str(junk), "-o", str(tmp_path / "c.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("grasplog: error:")
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    "argv",
    [
        ["info", "/no/such/file.mcap"],
        ["recover", "/no/such/file.mcap", "-o", "/tmp/x.mcap"],
        ["info"],
        ["train", "segmenter", "--presets", "isolated,piles", "-o", "/tmp/never-written.pt"],
        ["train", "segmenter", "--scale-range", "2.2,0.75", "-o", "/tmp/never-written.pt"],
        ["train", "segmenter", "--scale-range", "0.75", "-o", "/tmp/never-written.pt"],
        ["train", "segmenter", "--fine-core", "-o", "/tmp/never-written.pt"],
        [
            "train",
            "segmenter",
            "--init",
            "segmenter-v7",
            "--input-width",
            "256",
            "-o",
            "/tmp/never-written.pt",
        ],
    ],
)
def test_errors_are_one_line_with_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's usage errors exit through its own path
        code = int(exit_.code or 0)
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("grasplog: error:")
    assert err.count("\n") == 1
    assert "Traceback" not in err


def test_newer_session_is_refused_by_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grasplog.recorder import SessionInfo, SessionWriter, VirtualClock

    path = tmp_path / "future.mcap"
    with SessionWriter(path, clock=VirtualClock(), session_info=SessionInfo(format_version="3.1")):
        pass
    assert main(["info", str(path)]) == 2
    assert "upgrade grasplog" in capsys.readouterr().err


def test_train_segmenter_records_its_recipe(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grasplog.pipeline.learned.weights import load_checkpoint

    out = tmp_path / "seg.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "1", "--threads", "1", "--input-width", "64"]
    assert main([*args, "--instance-weights", "--vary-camera", "-o", str(out)]) == 0
    checkpoint = load_checkpoint(out)
    assert checkpoint.spec.depth_feature == "plane"
    assert checkpoint.spec.input_width == 64
    assert checkpoint.meta["options"]["instance_weights"] is True
    assert checkpoint.meta["options"]["vary_camera"] is True
    assert checkpoint.meta["options"]["presets"] == ["isolated", "touching", "stacked", "tools"]
    assert "scale_range" not in checkpoint.meta["options"]  # the default is not recorded
    assert "contact_core" not in checkpoint.meta["options"]
    assert "center_weight" not in checkpoint.meta["options"]
    assert (
        main(
            [
                *args,
                "--presets",
                "stacked,tools",
                "--scale-range",
                "0.75,2.2",
                "--contact-core",
                "--center-weight",
                "4",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert load_checkpoint(out).meta["options"]["contact_core"] is True
    assert load_checkpoint(out).meta["options"]["center_weight"] == 4.0
    assert main([*args, "--center-weight", "0", "-o", str(out)]) == 2
    assert load_checkpoint(out).meta["options"]["presets"] == ["stacked", "tools"]
    assert load_checkpoint(out).meta["options"]["scale_range"] == [0.75, 2.2]
    assert main([*args, "--depth-feature", "median", "-o", str(out)]) == 0
    checkpoint = load_checkpoint(out)
    assert checkpoint.spec.depth_feature == "median"
    assert "instance_weights" not in checkpoint.meta["options"]
    assert "vary_camera" not in checkpoint.meta["options"]
    assert checkpoint.meta["options"]["crop_px"] == [192, 160]  # the defaults
    assert checkpoint.meta["options"]["batch_size"] == 8
    assert main([*args, "--crop", "96,64", "--batch-size", "2", "-o", str(out)]) == 0
    assert load_checkpoint(out).meta["options"]["crop_px"] == [96, 64]
    assert load_checkpoint(out).meta["options"]["batch_size"] == 2
    capsys.readouterr()
    assert main([*args, "--crop", "96x64", "-o", str(out)]) == 2
    assert "--crop expects W,H" in capsys.readouterr().err
    assert main([*args, "--crop", "16,64", "-o", str(out)]) == 2
    assert "at least 32 input pixels" in capsys.readouterr().err


def test_train_segmenter_grows_init_weights_by_a_fine_core(tmp_path: Path) -> None:
    from grasplog.pipeline.learned.weights import load_checkpoint

    base, grown = tmp_path / "base.pt", tmp_path / "grown.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "1", "--threads", "1"]
    assert main([*args, "--input-width", "64", "-o", str(base)]) == 0
    grow = ["--init", str(base), "--fine-channels", "2", "--fine-core", "--contact-core"]
    assert main([*args, *grow, "-o", str(grown)]) == 0
    spec = load_checkpoint(grown).spec
    assert (spec.input_width, spec.fine_channels, spec.fine_core) == (64, 2, True)
    assert load_checkpoint(grown).meta["options"]["init"] == str(base)


def test_train_segmenter_embedding_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from grasplog.pipeline.learned.weights import load_checkpoint

    base, tuned = tmp_path / "base.pt", tmp_path / "tuned.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "1", "--threads", "1"]
    assert (
        main([*args, "--input-width", "64", "--embed-channels", "3", "--embed-weight", "4", "-o", str(base)])
        == 0
    )
    assert load_checkpoint(base).meta["options"]["embed_weight"] == 4.0
    assert load_checkpoint(base).spec.embed_coord_px == 0.0
    assert main([*args, "--init", str(base), "--embed-coords", "16", "-o", str(tuned)]) == 0
    assert load_checkpoint(tuned).spec.embed_coord_px == 16.0
    capsys.readouterr()
    assert main([*args, "--input-width", "64", "--embed-coords", "16", "-o", str(tuned)]) == 2
    assert "add --embed-channels" in capsys.readouterr().err
    assert (
        main(
            [*args, "--input-width", "64", "--embed-channels", "3", "--embed-coords", "-1", "-o", str(tuned)]
        )
        == 2
    )
    assert "--embed-coords must be >= 0" in capsys.readouterr().err
    assert main([*args, "--input-width", "64", "--embed-weight", "0", "-o", str(tuned)]) == 2
    assert "--embed-weight expects a weight in (0, 100]" in capsys.readouterr().err
    plain = tmp_path / "plain.pt"
    assert main([*args, "--input-width", "64", "-o", str(plain)]) == 0
    capsys.readouterr()
    assert main([*args, "--init", str(plain), "--embed-coords", "16", "-o", str(tuned)]) == 2
    assert "has none: add --embed-channels" in capsys.readouterr().err
    pushed = tmp_path / "pushed.pt"
    assert main([*args, "--init", str(base), "--embed-push-px", "12", "-o", str(pushed)]) == 0
    assert load_checkpoint(pushed).meta["options"]["embed_push_px"] == 12
    assert "embed_push_px" not in load_checkpoint(base).meta["options"]  # off: older runs' bytes
    capsys.readouterr()
    assert main([*args, "--init", str(base), "--embed-push-px", "-1", "-o", str(pushed)]) == 2
    assert "--embed-push-px expects a radius in 0..64" in capsys.readouterr().err


def test_train_segmenter_rescales_the_depth_channel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import torch

    from grasplog.pipeline.learned.weights import load_checkpoint

    base, tuned = tmp_path / "base.pt", tmp_path / "tuned.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "1", "--threads", "1"]
    assert main([*args, "--input-width", "64", "-o", str(base)]) == 0
    assert load_checkpoint(base).spec.depth_scale_m == 0.1
    tune = ["--init", str(base), "--depth-scale", "0.02", "--learning-rate", "1e-12"]
    assert main([*args, *tune, "-o", str(tuned)]) == 0
    b, t = load_checkpoint(base), load_checkpoint(tuned)
    assert t.spec.depth_scale_m == 0.02
    # five times the input on the depth channel, a fifth of its weights: the same network
    w_base, w_tuned = b.state_dict["stem.0.weight"], t.state_dict["stem.0.weight"]
    torch.testing.assert_close(w_tuned[:, 3], w_base[:, 3] * 0.2, rtol=0, atol=1e-6)
    torch.testing.assert_close(w_tuned[:, :3], w_base[:, :3], rtol=0, atol=1e-6)
    capsys.readouterr()
    assert main([*args, "--depth-scale", "0", "-o", str(tuned)]) == 2
    assert "--depth-scale must be in [0.001, 1]" in capsys.readouterr().err


def test_train_segmenter_says_what_resume_will_do(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "seg.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "1", "--threads", "1", "--input-width", "64"]
    assert main([*args, "--resume", "-o", str(out)]) == 0
    assert (
        "no " + str(out.with_suffix(".partial.pt")) + " to resume from; starting afresh"
        in capsys.readouterr().err
    )
    out.with_suffix(".partial.pt").write_bytes(b"left by an older run")
    assert main([*args, "-o", str(out)]) == 0
    assert "add --resume to continue it" in capsys.readouterr().err


def test_an_interrupted_training_says_how_to_resume(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from grasplog.datasets import training

    real = training.augment_sample
    calls = 0

    def ctrl_c_in_epoch_2(*args: object, **kwargs: object) -> object:
        nonlocal calls
        calls += 1
        if calls > 2:  # two scenes an epoch: Ctrl-C during the second
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    out = tmp_path / "seg.pt"
    args = ["train", "segmenter", "--scenes", "2", "--epochs", "3", "--threads", "1", "--input-width", "64"]
    monkeypatch.setattr(training, "augment_sample", ctrl_c_in_epoch_2)
    assert main([*args, "-o", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(  # after what is left of the progress bar
        f"grasplog: interrupted; the run so far is in {out.with_suffix('.partial.pt')}: add --resume to continue it"
    )
    monkeypatch.undo()
    assert main([*args, "--resume", "-o", str(out)]) == 0
    assert "resumed at epoch 1" in capsys.readouterr().out
