"""The pipeline config: one implementation per slot, its frozen parameters, run settings.

Precedence (DESIGN.md §5): ``--set stage.param=value`` over ``--config FILE`` (partial
TOML) over the config stored in a session over the defaults. Unknown keys are errors.
The canonical form is JSON with sorted keys and no whitespace; its sha256 is the
config hash recorded in every session.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import inspect
import itertools
import json
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from grasplog.configs import SHIPPED_CONFIGS_DIR, shipped_configs
from grasplog.errors import ConfigError
from grasplog.pipeline.registry import ABSENT, SLOTS, StageContext, get_stage

__all__ = [
    "DEFAULT_IMPLEMENTATIONS",
    "PipelineConfig",
    "StageConfig",
    "apply_overrides",
    "classifier_for",
    "complete_recorded",
    "default_config",
    "field_docs",
    "layer_assignments",
    "load_config_file",
    "parse_set",
    "resolve_config",
]

#: The implementation each slot uses unless configured otherwise; the classifier's
#: default follows the segmenter (:func:`classifier_for`).
DEFAULT_IMPLEMENTATIONS: Final[dict[str, str]] = {
    "segment": "learned",
    "classify": "fused",
    "refine": "morphology",
    "depth": "imputation",
    "grasp": "rules",
    "locate": "pinhole",
    "plan": "dls",
}

_RUN_FIELDS: Final = ("seed", "threads", "deterministic", "robot")


@dataclass(frozen=True, slots=True)
class StageConfig:
    """One slot: the implementation's registered name and its parameters."""

    slot: str
    impl: str
    params: Any

    def as_dict(self) -> dict[str, Any]:
        return {"impl": self.impl, **_params_dict(self.params)}


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    """The fully resolved pipeline config."""

    context: StageContext = field(default_factory=StageContext)
    stages: tuple[StageConfig, ...] = ()

    def stage(self, slot: str) -> StageConfig:
        for s in self.stages:
            if s.slot == slot:
                return s
        msg = f"the config has no {slot} stage"
        raise ConfigError(msg)

    def as_dict(self) -> dict[str, Any]:
        run = {name: getattr(self.context, name) for name in _RUN_FIELDS}
        return {"pipeline": run, **{s.slot: s.as_dict() for s in self.stages}}

    def canonical_json(self) -> str:
        """Sorted keys, no whitespace: the bytes the config hash is taken of."""
        return json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)

    def sha256(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    def to_toml(self, *, comments: bool = True) -> str:
        """The config as TOML, each parameter commented with its doc."""
        return _to_toml(self, comments=comments)


def _params_dict(params: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


@typing.no_type_check
def field_docs(cls: type[Any]) -> dict[str, str]:
    """Attribute docstrings (``x: int = 1`` followed by a string) or ``metadata['help']``,
    of the class and of the dataclasses it extends."""
    docs: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        if "help" in f.metadata:
            docs[f.name] = str(f.metadata["help"])
    for klass in cls.__mro__:
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(inspect.getsource(klass).lstrip())
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs.setdefault(node.target.id, " ".join(nxt.value.value.split()))
    return docs


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check ``value`` against a config field's type (ints widen to floats)."""
    if isinstance(annotation, str):
        annotation = eval(annotation, vars(typing) | vars(types))
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif annotation is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif annotation is str:
        if isinstance(value, str):
            return value
    elif origin is typing.Literal:
        if value in args:
            return value
        msg = f"{where} must be one of {', '.join(repr(a) for a in args)}, got {value!r}"
        raise ConfigError(msg)
    elif origin is tuple:
        # anything but a list of the right length falls through to the error below
        is_list = isinstance(value, (list, tuple))
        if is_list and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if is_list and len(args) == len(value):
            return tuple(
                _coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
    elif origin in (typing.Union, types.UnionType):
        for a in args:
            try:
                return _coerce(value, a, where)
            except ConfigError:
                continue
    else:
        return value
    name = getattr(annotation, "__name__", str(annotation))
    if origin is tuple:
        name = "a list" if len(args) == 2 and args[1] is Ellipsis else f"a list of {len(args)} values"
    msg = f"{where} must be {name}, got {value!r} ({type(value).__name__}); fix the value in your config or --set"
    raise ConfigError(msg)


def _build_params(cls: type[Any], values: Mapping[str, Any], slot: str, impl: str) -> Any:
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        msg = f"unknown key(s) {', '.join(unknown)} in [{slot}] ({impl}); known keys: {', '.join(sorted(known)) or 'none'}"
        raise ConfigError(msg)
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(v, hints.get(k, known[k].type), f"{slot}.{k}") for k, v in values.items()}
    try:
        params = cls(**kwargs)
    except (TypeError, ValueError) as err:
        msg = f"invalid [{slot}] ({impl}) parameters: {err}"
        raise ConfigError(msg) from err
    validate = getattr(params, "validate", None)
    if callable(validate):
        validate()
    return params


def default_config() -> PipelineConfig:
    """Every slot's default implementation with default parameters."""
    return resolve_config([])


def resolve_config(layers: Iterable[Mapping[str, Any]]) -> PipelineConfig:
    """Merge config layers (lowest precedence first) over the defaults and validate.

    Each layer is a partial nested mapping ``{"pipeline": {...}, "segment": {"impl":
    ..., ...}}``. Choosing another ``impl`` for a slot discards the parameters the
    lower layers gave for the previous implementation.
    """
    merged: dict[str, dict[str, Any]] = {
        "pipeline": {},
        **{slot: {"impl": impl} for slot, impl in DEFAULT_IMPLEMENTATIONS.items()},
    }
    classify_chosen = False
    for layer in layers:
        for section, values in layer.items():
            if section not in merged:
                msg = f"unknown section [{section}] in the pipeline config; sections are pipeline, {', '.join(SLOTS)}"
                raise ConfigError(msg)
            if not isinstance(values, Mapping):
                msg = f"[{section}] must be a table, got {values!r}"
                raise ConfigError(msg)
            if section == "segment" and not classify_chosen and "impl" in values:
                # the default classifier goes with the segmenter
                follows = classifier_for(str(values["impl"]))
                if follows != merged["classify"]["impl"]:
                    merged["classify"] = {"impl": follows}
            if section == "classify" and "impl" in values:
                classify_chosen = True
            if "impl" in values and values["impl"] != merged[section].get("impl"):
                merged[section] = {"impl": values["impl"]}
            merged[section].update(_linked_values(section, merged[section], values))
            merged[section].update(values)
    segment_impl, classify_impl = merged["segment"]["impl"], merged["classify"]["impl"]
    if classify_impl == "fused" and segment_impl != "learned":
        msg = f'classify.impl = "fused" weighs segment.learned\'s class probabilities against the shape, and segment.{segment_impl} gives none; set classify.impl = "{classifier_for(str(segment_impl))}" (or choose the segmenter with --segmenter, which picks its classifier)'
        raise ConfigError(msg)
    run = dict(merged.pop("pipeline"))
    unknown = sorted(set(run) - set(_RUN_FIELDS))
    if unknown:
        msg = f"unknown key(s) {', '.join(unknown)} in [pipeline]; known keys: {', '.join(_RUN_FIELDS)}"
        raise ConfigError(msg)
    hints = typing.get_type_hints(StageContext)
    context = StageContext(**{k: _coerce(v, hints[k], f"pipeline.{k}") for k, v in run.items()})
    if context.threads < 1:
        msg = f"pipeline.threads must be >= 1, got {context.threads}"
        raise ConfigError(msg)
    stages = []
    for slot in SLOTS:
        values = dict(merged[slot])
        impl = values.pop("impl")
        if not isinstance(impl, str):
            msg = f"{slot}.impl must be a string, got {impl!r}"
            raise ConfigError(msg)
        info = get_stage(slot, impl)
        stages.append(
            StageConfig(slot=slot, impl=impl, params=_build_params(info.config_cls, values, slot, impl))
        )
    return PipelineConfig(context=context, stages=tuple(stages))


def _linked_values(slot: str, current: Mapping[str, Any], layer: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters that go with the values ``layer`` changes in ``current`` (a slot's
    merged table so far): choosing other weights for ``segment.learned`` brings the
    decoding those weights were tuned with, as choosing another ``impl`` brings its
    defaults. Keys the layer itself sets are applied after these and win."""
    impl = current.get("impl")
    if not isinstance(impl, str):
        return {}
    info = get_stage(slot, impl)
    out: dict[str, Any] = {}
    for key, values_for in info.linked.items():
        if key not in layer:
            continue
        before = current.get(key, _default_of(info.config_cls, key))
        if layer[key] != before:
            out.update(values_for(layer[key]))
    return out


def _default_of(cls: type[Any], name: str) -> Any:
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    return None


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a (partial) TOML config file, or a shipped one by name (``heap-pass``) when
    no file of that name exists."""
    p = Path(path)
    if not p.exists() and isinstance(path, str) and path in shipped_configs():
        p = SHIPPED_CONFIGS_DIR / f"{path}.toml"
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as err:
        msg = f"config file {p} does not exist; write one with `grasplog config > {p.name}`, or name a shipped one: {', '.join(shipped_configs())}"
        raise ConfigError(msg) from err
    except tomllib.TOMLDecodeError as err:
        msg = f"config file {p} is not valid TOML: {err}"
        raise ConfigError(msg) from err


def parse_set(assignments: Iterable[str]) -> dict[str, Any]:
    """Turn ``--set stage.param=value`` strings (TOML-typed values) into a layer."""
    layer: dict[str, dict[str, Any]] = {}
    for text in assignments:
        key, sep, raw = text.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            msg = f"--set expects stage.param=value (for example refine.kernel_px=5), got {text!r}"
            raise ConfigError(msg)
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word is a string: --set segment.impl=learned
        layer.setdefault(section, {})[name] = value
    return layer


def layer_assignments(layer: Mapping[str, Any]) -> list[str]:
    """A (partial) config layer as ``stage.param=value`` assignments (TOML-typed, the
    inverse of :func:`parse_set`): how a tool that takes ``--set`` only, like the
    benchmarks, takes ``--config``."""
    out: list[str] = []
    for section, params in layer.items():
        if not isinstance(params, Mapping):
            msg = f"a config layer holds [stage] tables of parameters, got {section} = {params!r}"
            raise ConfigError(msg)
        out.extend(f"{section}.{name}={json.dumps(value)}" for name, value in params.items())
    return out


def classifier_for(segment_impl: str) -> str:
    """The classify implementation that goes with a segmenter.

    The learned segmenter's classes are fused with the shape classifier's (each is right
    where the other is weak: alone, the shipped model calls the real mug of tests/data a
    bottle and every pair of scissors something else); a scripted model's classes are
    its own (its class map names them); the classical segmenter has none, so the shape
    classifier decides.
    """
    return {"learned": "fused", "torchscript": "segmenter"}.get(segment_impl, "shape")


def complete_recorded(stored: Mapping[str, Any]) -> dict[str, Any]:
    """A config recorded in a session, with the parameters added since then at the value
    that reproduces what the stage did when it was recorded (their ``ABSENT`` field
    metadata; the others keep their defaults, which are that behaviour)."""
    out: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in stored.items()}
    for slot in SLOTS:
        section = out.get(slot)
        if not isinstance(section, dict):
            continue
        impl = section.get("impl", DEFAULT_IMPLEMENTATIONS[slot])
        try:
            info = get_stage(slot, str(impl))
        except ConfigError:
            continue  # resolving reports it
        for f in dataclasses.fields(info.config_cls):
            if ABSENT in f.metadata and f.name not in section:
                section[f.name] = f.metadata[ABSENT]
    return out


def apply_overrides(
    base: Mapping[str, Any] | None = None,
    *,
    config_file: str | Path | None = None,
    assignments: Iterable[str] = (),
    segmenter: str | None = None,
) -> PipelineConfig:
    """Resolve a config by the precedence of DESIGN.md §5.

    ``base`` is the config stored in a session (or None), completed by
    :func:`complete_recorded`; ``segmenter`` is the
    ``--segmenter`` flag (``classical``, ``learned`` or ``torchscript:PATH``).
    """
    layers: list[Mapping[str, Any]] = []
    if base:
        layers.append(complete_recorded(base))
    if config_file is not None:
        layers.append(load_config_file(config_file))
    if segmenter:
        impl, _, path = segmenter.partition(":")
        seg: dict[str, Any] = {"impl": impl}
        if path:
            seg["path"] = path
        layers.append({"segment": seg, "classify": {"impl": classifier_for(impl)}})
    sets = parse_set(assignments)
    if sets:
        layers.append(sets)
    return resolve_config(layers)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return str(value)


def _to_toml(config: PipelineConfig, *, comments: bool) -> str:
    lines = ["# grasplog pipeline config. Every key is optional in a file given with --config.", ""]
    lines.append("[pipeline]")
    run_docs = {
        "seed": "Seed of every stage that needs randomness.",
        "threads": "Threads for OpenCV and torch; outputs are bit-identical only at a fixed count.",
        "deterministic": "Ask torch for deterministic algorithms.",
        "robot": "Arm model: tm5_700, tm5_900 or open_manipulator_p.",
    }
    for name in _RUN_FIELDS:
        if comments:
            lines.append(f"# {run_docs[name]}")
        lines.append(f"{name} = {_toml_value(getattr(config.context, name))}")
    for stage in config.stages:
        info = get_stage(stage.slot, stage.impl)
        lines.extend(["", f"[{stage.slot}]"])
        if comments:
            others = [i.name for i in _implementations(stage.slot) if i.name != stage.impl]
            alt = f" (others: {', '.join(others)})" if others else ""
            lines.append(f"# {info.summary}{alt}")
        lines.append(f"impl = {_toml_value(stage.impl)}")
        docs = field_docs(info.config_cls) if comments else {}
        for key, value in _params_dict(stage.params).items():
            if value is None:
                continue
            if key in docs:
                lines.append(f"# {docs[key]}")
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _implementations(slot: str) -> tuple[Any, ...]:
    from grasplog.pipeline.registry import implementations

    return implementations(slot)
