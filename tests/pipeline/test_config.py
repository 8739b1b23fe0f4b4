"""The pipeline config: `grasplog config` round trip, partial files, unknown keys, --set, precedence."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.cli import main
from grasplog.configs import shipped_configs
from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.config import (
    DEFAULT_IMPLEMENTATIONS,
    PipelineConfig,
    apply_overrides,
    default_config,
    layer_assignments,
    load_config_file,
    parse_set,
    resolve_config,
)
from grasplog.pipeline.learned.weights import SHIPPED_WEIGHTS, shipped
from grasplog.pipeline.registry import SLOTS, get_stage
from grasplog.pipeline.stages.segment_learned import DECODING_KEYS, LearnedSegmentConfig, decoding_for


def test_printed_toml_parses_back_to_the_same_config(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config"]) == 0
    text = capsys.readouterr().out
    parsed = tomllib.loads(text)
    assert set(parsed) == {"pipeline", *SLOTS}
    assert resolve_config([parsed]).canonical_json() == default_config().canonical_json()


def test_printed_toml_names_every_stage_and_comments_every_parameter(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["config"]) == 0
    text = capsys.readouterr().out
    config = default_config()
    for stage in config.stages:
        assert f"[{stage.slot}]" in text
        assert f'impl = "{DEFAULT_IMPLEMENTATIONS[stage.slot]}"' in text
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith(("#", "[", "impl")) and lines[i - 1].strip():
            assert lines[i - 1].startswith("#"), f"parameter without a comment: {line}"


def test_no_comments_round_trips_too(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "--no-comments"]) == 0
    text = capsys.readouterr().out
    assert not [line for line in text.splitlines()[1:] if line.startswith("#")]
    assert resolve_config([tomllib.loads(text)]).sha256() == default_config().sha256()


def test_partial_file_overrides_only_what_it_names(tmp_path: Path) -> None:
    path = tmp_path / "p.toml"
    path.write_text("[refine]\nkernel_px = 7\n[pipeline]\nseed = 3\n")
    config = apply_overrides(config_file=path)
    assert config.stage("refine").params.kernel_px == 7
    assert config.context.seed == 3
    default = default_config()
    for slot in SLOTS:
        if slot != "refine":
            assert config.stage(slot).as_dict() == default.stage(slot).as_dict()
    assert config.stage("refine").params.close is default.stage("refine").params.close


@pytest.mark.parametrize(
    ("layer", "names"),
    [
        ({"segment": {"min_area": 3}}, ["min_area", "[segment]"]),
        ({"refine": {"kernel": 3, "opn": True}}, ["kernel", "opn", "[refine]"]),
        ({"pipeline": {"threads_count": 2}}, ["threads_count", "[pipeline]"]),
        ({"segmentation": {"impl": "classical"}}, ["[segmentation]"]),
    ],
)
def test_unknown_keys_are_refused_by_name(layer: dict[str, dict[str, object]], names: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        resolve_config([layer])
    for name in names:
        assert name in str(info.value)


def test_unknown_key_in_a_file_fails_the_cli_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[classify]\ncolumnar_height = 1.0\n")
    assert main(["config", "--config", str(path)]) == 2
    assert "columnar_height" in capsys.readouterr().err


def test_bad_toml_and_missing_file_are_config_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[refine\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config_file(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config_file(tmp_path / "none.toml")


def test_shipped_configs_load_by_name_and_resolve(capsys: pytest.CaptureFixture[str]) -> None:
    """`--config heap-pass-turns` takes the shipped partial config of that name (a file of
    that name, if there is one, wins); each shipped one resolves to a valid config, and a
    name that is neither a file nor a shipped config says which ones there are."""
    names = shipped_configs()
    assert {"heap-pass", "heap-pass-turns"} <= set(names)
    for name in names:
        layer = load_config_file(name)
        assert layer["segment"]["heap_weights"]
        config = apply_overrides(config_file=name)
        assert config.stage("segment").params.heap_weights == layer["segment"]["heap_weights"]
    turns = apply_overrides(config_file="heap-pass-turns").stage("segment").params
    assert turns.heap_orientations == ("lr", "ud", "rot90", "rot180", "rot270")
    assert (turns.heap_max_px, turns.heap_replace_score) == (384, 0.3)
    with pytest.raises(ConfigError, match="or name a shipped one: heap-pass, heap-pass-turns"):
        load_config_file("heap-pas")
    assert main(["config", "--config", "heap-pass-turns"]) == 0
    assert 'heap_orientations = ["lr", "ud", "rot90", "rot180", "rot270"]' in capsys.readouterr().out


def test_a_layer_as_assignments_parses_back_to_itself() -> None:
    layer = load_config_file("heap-pass-turns")
    layer["refine"] = {"kernel_px": 5, "matte_full_difference": 12.5, "matte": True}
    layer["segment"]["heap_decodings"] = [[0.3, 1.2, 1.0]]
    assert parse_set(layer_assignments(layer)) == layer
    with pytest.raises(ConfigError, match=r"\[stage\] tables"):
        layer_assignments({"segment": 3})


def test_set_values_are_toml_typed() -> None:
    layer = parse_set(
        [
            "refine.kernel_px=3",
            "refine.matte_full_difference=12.5",
            "refine.open=false",
            'refine.kernel_shape="rect"',
            "segment.impl=classical",
        ]
    )
    assert layer == {
        "refine": {"kernel_px": 3, "matte_full_difference": 12.5, "open": False, "kernel_shape": "rect"},
        "segment": {"impl": "classical"},
    }
    config = resolve_config([layer])
    params = config.stage("refine").params
    assert (params.kernel_px, params.matte_full_difference, params.open, params.kernel_shape) == (
        3,
        12.5,
        False,
        "rect",
    )


def test_set_ints_widen_to_floats_but_strings_do_not_pass_as_numbers() -> None:
    assert (
        resolve_config([parse_set(["refine.matte_full_difference=12"])])
        .stage("refine")
        .params.matte_full_difference
        == 12.0
    )
    with pytest.raises(ConfigError, match=r"refine\.kernel_px"):
        resolve_config([parse_set(['refine.kernel_px="5"'])])
    with pytest.raises(ConfigError, match=r"stage\.param=value"):
        parse_set(["kernel_px=5"])


def test_list_values_are_checked_element_by_element() -> None:
    """A tuple key (segment.heap_decodings: triples) takes nested TOML lists and refuses
    anything else with what it expected, never passing a wrong shape on."""
    good = apply_overrides(segmenter="learned", assignments=["segment.heap_decodings=[[0.3, 1.2, 1]]"])
    assert good.stage("segment").params.heap_decodings == ((0.3, 1.2, 1.0),)
    for value, expected in (
        ("3", r"segment\.heap_decodings must be a list, got 3 \(int\)"),
        ("[1, 2]", r"segment\.heap_decodings\[0\] must be a list of 3 values, got 1 \(int\)"),
        ("[[1, 2]]", r"segment\.heap_decodings\[0\] must be a list of 3 values, got \[1, 2\]"),
        ('[[0.3, 1.2, "x"]]', r"segment\.heap_decodings\[0\]\[2\] must be float"),
    ):
        with pytest.raises(ConfigError, match=expected):
            apply_overrides(segmenter="learned", assignments=[f"segment.heap_decodings={value}"])


def test_precedence_set_over_file_over_session_over_defaults(tmp_path: Path) -> None:
    session = {"refine": {"kernel_px": 9, "erode_px": 1, "dilate_px": 2}, "pipeline": {"seed": 11}}
    path = tmp_path / "f.toml"
    path.write_text("[refine]\nkernel_px = 7\nerode_px = 3\n")
    config = apply_overrides(session, config_file=path, assignments=["refine.kernel_px=5"])
    params = config.stage("refine").params
    assert params.kernel_px == 5  # --set
    assert params.erode_px == 3  # --config
    assert params.dilate_px == 2  # session
    assert params.matte_margin_px == default_config().stage("refine").params.matte_margin_px  # default
    assert config.context.seed == 11


def test_choosing_another_impl_drops_the_old_parameters() -> None:
    config = resolve_config(
        [{"classify": {"columnar_min_height_mm": 30.0}}, {"classify": {"impl": "segmenter"}}]
    )
    assert config.stage("classify").impl == "segmenter"
    assert config.stage("classify").as_dict() == {"impl": "segmenter"}


def _decoding(config: PipelineConfig) -> dict[str, object]:
    params = config.stage("segment").params
    return {key: getattr(params, key) for key in DECODING_KEYS}


def test_the_default_weights_are_tuned_with_the_stage_defaults() -> None:
    # the stage's defaults must be the default weights' decoding, or choosing the
    # default weights by name would decode them differently from not naming them
    defaults = LearnedSegmentConfig()
    assert shipped(defaults.weights).decoding == {key: getattr(defaults, key) for key in DECODING_KEYS}
    for entry in SHIPPED_WEIGHTS:  # every shipped entry says how it was measured
        assert set(entry.decoding) == set(DECODING_KEYS), entry.name


def test_choosing_weights_brings_their_decoding_and_the_same_layer_still_wins() -> None:
    v8 = shipped("segmenter-v8").decoding
    assert v8["vote_into"] != LearnedSegmentConfig().vote_into  # the case this guards
    config = apply_overrides(assignments=['segment.weights="segmenter-v8"'])
    assert _decoding(config) == v8
    config = apply_overrides(assignments=['segment.weights="segmenter-v8"', "segment.vote_into=true"])
    assert config.stage("segment").params.vote_into is True
    assert config.stage("segment").params.vote_merge_px == v8["vote_merge_px"]


def test_weights_chosen_over_a_session_replace_its_decoding_but_not_its_other_parameters(
    tmp_path: Path,
) -> None:
    session = apply_overrides(
        assignments=['segment.weights="segmenter-v3"', "segment.score_threshold=0.3"]
    ).as_dict()
    assert _decoding(resolve_config([session])) == shipped("segmenter-v3").decoding
    config = apply_overrides(session, assignments=['segment.weights="segmenter-v8"'])
    assert _decoding(config) == shipped("segmenter-v8").decoding
    assert config.stage("segment").params.score_threshold == 0.3
    # a weights file has no registry entry: it decodes with the stage defaults
    config = apply_overrides(session, assignments=[f'segment.weights="{tmp_path / "mine.pt"}"'])
    defaults = LearnedSegmentConfig()
    assert _decoding(config) == {key: getattr(defaults, key) for key in DECODING_KEYS}


def test_naming_the_weights_already_chosen_keeps_the_lower_layers_decoding(tmp_path: Path) -> None:
    path = tmp_path / "f.toml"
    path.write_text('[segment]\nweights = "segmenter-v10"\nvote_into = false\ncore_threshold = 0.45\n')
    config = apply_overrides(config_file=path, assignments=['segment.weights="segmenter-v10"'])
    assert config.stage("segment").params.vote_into is False
    assert config.stage("segment").params.core_threshold == 0.45


def test_a_registry_entry_with_an_unknown_decoding_key_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    from grasplog.pipeline.learned import weights

    entry = dataclasses.replace(shipped("segmenter-v8"), decoding={"core_treshold": 0.3})
    monkeypatch.setattr(weights, "SHIPPED_WEIGHTS", (entry,))
    with pytest.raises(ModelError, match="core_treshold"):
        decoding_for("segmenter-v8")


@settings(max_examples=25, deadline=None)
@given(
    kernel_px=st.integers(0, 31),
    threshold_mm=st.floats(0.5, 50.0, allow_nan=False),
    seed=st.integers(0, 2**31 - 1),
    shape=st.sampled_from(["ellipse", "rect", "cross"]),
)
def test_any_valid_config_round_trips_through_toml(
    kernel_px: int, threshold_mm: float, seed: int, shape: str
) -> None:
    config = resolve_config(
        [
            {
                "pipeline": {"seed": seed},
                "refine": {"kernel_px": kernel_px, "kernel_shape": shape},
                "segment": {
                    "impl": "classical",
                    "height_threshold_mm": threshold_mm,
                    "flat_height_mm": min(threshold_mm, 2.5),
                },
            }
        ]
    )
    again = resolve_config([tomllib.loads(config.to_toml())])
    assert again.canonical_json() == config.canonical_json()


def test_every_registered_default_stage_builds() -> None:
    config = default_config()
    for stage in config.stages:
        info = get_stage(stage.slot, stage.impl)
        assert isinstance(stage.params, info.config_cls)


@pytest.mark.parametrize(
    ("flag", "impl", "classify"),
    [
        ("classical", "classical", "shape"),
        ("learned", "learned", "fused"),
        ("torchscript:m.pt", "torchscript", "segmenter"),
    ],
)
def test_segmenter_flag_picks_the_classifier_that_goes_with_it(flag: str, impl: str, classify: str) -> None:
    """A scripted model's classes are its owner's; the shipped learned model's are fused
    with the shape classifier's (alone they call the real mug a bottle); the classical
    segmenter has none; a session recorded with another classifier does not keep it."""
    from grasplog.pipeline.config import apply_overrides

    stored = {"segment": {"impl": "learned"}, "classify": {"impl": "segmenter"}}
    for base in (None, stored):
        config = apply_overrides(base, segmenter=flag)
        assert config.stage("segment").impl == impl
        assert config.stage("classify").impl == classify
    # --set still wins over the flag.
    other = "shape" if classify != "shape" else "segmenter"
    again = apply_overrides(None, segmenter=flag, assignments=[f'classify.impl="{other}"'])
    assert again.stage("classify").impl == other


def test_the_default_classifier_follows_the_segmenter() -> None:
    """Choosing a segmenter without naming a classifier gives the one that goes with it."""
    assert default_config().stage("classify").impl == "fused"
    for segmenter, classify in (("classical", "shape"), ("torchscript", "segmenter"), ("learned", "fused")):
        config = resolve_config([{"segment": {"impl": segmenter}}])
        assert config.stage("classify").impl == classify
    # a classifier named in any layer is kept
    named = resolve_config([{"classify": {"impl": "segmenter"}}, {"segment": {"impl": "classical"}}])
    assert named.stage("classify").impl == "segmenter"


def test_fused_classes_need_a_segmenter_with_class_probabilities() -> None:
    with pytest.raises(ConfigError, match=r'classify.impl = "shape"'):
        resolve_config([{"segment": {"impl": "classical"}, "classify": {"impl": "fused"}}])


def test_a_config_recorded_before_a_parameter_existed_resolves_to_what_it_ran() -> None:
    import json

    from grasplog.pipeline.config import complete_recorded
    from grasplog.replay.diff import config_differences

    recorded = json.loads(default_config().canonical_json())
    for key in ("grow_votes_px", "vote_into_ratio"):  # added after sessions were recorded
        del recorded["segment"][key]
    config = apply_overrides(recorded)
    params = config.stage("segment").params
    assert (params.grow_votes_px, params.vote_into_ratio) == (0.0, 4.0)  # what the stage did then
    defaults = default_config().stage("segment").params
    assert (defaults.grow_votes_px, defaults.vote_into_ratio) == (50.0, 20.0)  # new configs: the defaults
    # a replay compares against the recorded config as it ran: no difference
    assert config_differences(complete_recorded(recorded), json.loads(config.canonical_json())) == ()
    # an override still wins, and is the one difference
    changed = apply_overrides(recorded, assignments=["segment.grow_votes_px=50"])
    assert changed.stage("segment").params.grow_votes_px == 50.0
    diffs = config_differences(complete_recorded(recorded), json.loads(changed.canonical_json()))
    assert [(d.key, d.golden, d.candidate) for d in diffs] == [("segment.grow_votes_px", 0.0, 50.0)]
    # keys of another implementation are not filled in
    classical = json.loads(apply_overrides(segmenter="classical").canonical_json())
    assert "grow_votes_px" not in complete_recorded(classical)["segment"]
    assert apply_overrides(classical).stage("segment").impl == "classical"
