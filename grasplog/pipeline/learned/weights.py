"""Segmenter weights files: writing, loading with a sha256 check, and the shipped registry.

A weights file is a ``torch.save`` of a plain dict (loaded with ``weights_only=True``,
so a file can never run code)::

    {"format": "grasplog-segmenter", "version": 1, "spec": {...ModelSpec...},
     "state_dict": {...}, "meta": {...how it was trained...}}

A training run's ``.partial.pt`` is such a file with one more key, ``"training_state"``
(optimiser moments, losses so far, options), read back by :func:`load_training_state`.

The weights shipped in ``grasplog/models/`` are listed in :data:`SHIPPED_WEIGHTS` with
their sha256 and the exact command line that produced them (also in
``grasplog/models/MODELS.md`` and ``models.json``).
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from grasplog.errors import ModelError

if TYPE_CHECKING:
    import torch

    from grasplog.pipeline.learned.model import ModelSpec

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SHIPPED_WEIGHTS",
    "Checkpoint",
    "ShippedWeights",
    "load_checkpoint",
    "load_training_state",
    "save_checkpoint",
    "sha256_file",
    "shipped",
    "shipped_path",
]

FORMAT: Final = "grasplog-segmenter"
FORMAT_VERSION: Final = 1


@dataclass(frozen=True, slots=True)
class ShippedWeights:
    """A weights file inside the package: file name, sha256 and how it was made."""

    name: str
    filename: str
    sha256: str
    command: str
    notes: str = ""
    decoding: dict[str, Any] = field(default_factory=dict)
    """``segment.*`` decoding values the weights were tuned and measured with; choosing
    the weights in a config brings them (keys the same layer sets win)."""


def _load_registry() -> tuple[ShippedWeights, ...]:
    text = resources.files("grasplog.models").joinpath("models.json").read_text(encoding="utf-8")
    data = json.loads(text)
    return tuple(ShippedWeights(**entry) for entry in data["models"])


#: The shipped weights, read from ``grasplog/models/models.json``.
SHIPPED_WEIGHTS: Final[tuple[ShippedWeights, ...]] = _load_registry()


def shipped(name: str) -> ShippedWeights:
    """The registry entry of shipped weights ``name``."""
    for entry in SHIPPED_WEIGHTS:
        if entry.name == name:
            return entry
    known = ", ".join(e.name for e in SHIPPED_WEIGHTS) or "none"
    msg = f"no shipped segmenter weights named {name!r}; shipped: {known}; or give a weights file path"
    raise ModelError(msg)


def shipped_path(name: str) -> Path:
    """Filesystem path of shipped weights ``name``."""
    entry = shipped(name)
    path = Path(str(resources.files("grasplog.models").joinpath(entry.filename)))
    if not path.is_file():
        msg = f"the shipped weights {entry.filename} are missing from the installed package; reinstall grasplog or train them with: {entry.command}"
        raise ModelError(msg)
    return path


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    try:
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as err:
        msg = f"cannot read the weights file {path}: {err}; check the path"
        raise ModelError(msg) from err
    return digest.hexdigest()


@dataclass(frozen=True, slots=True, eq=False)
class Checkpoint:
    """A loaded weights file."""

    spec: ModelSpec
    state_dict: dict[str, torch.Tensor]
    meta: dict[str, Any]
    sha256: str


def save_checkpoint(
    path: Path,
    *,
    spec: ModelSpec,
    state_dict: dict[str, torch.Tensor],
    meta: dict[str, Any],
    training_state: dict[str, Any] | None = None,
) -> str:
    """Write a weights file; returns its sha256. ``training_state`` makes it resumable."""
    import torch

    payload: dict[str, Any] = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "spec": spec.to_dict(),
        "state_dict": {k: v.detach().contiguous().clone() for k, v in state_dict.items()},
        "meta": meta,
    }
    if training_state is not None:
        payload["training_state"] = training_state
    # Through a buffer: torch.save names the archive's folder after the file, so writing
    # to the path directly would make the bytes (and the sha256) depend on the file name.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # via a temporary file, so an interruption never leaves half a file behind
        temporary = path.with_name(path.name + ".tmp")
        temporary.write_bytes(buffer.getvalue())
        temporary.replace(path)
    except OSError as err:
        msg = f"cannot write the weights file {path}: {err}; check the folder is writable"
        raise ModelError(msg) from err
    return sha256_file(path)


def load_checkpoint(path: Path, *, expected_sha256: str | None = None) -> Checkpoint:
    """Read a weights file, checking its sha256 when ``expected_sha256`` is given."""
    from grasplog.pipeline.learned.model import ModelSpec

    if not path.is_file():
        msg = f"segmenter weights {path} do not exist; train them with `grasplog train segmenter -o {path}`"
        raise ModelError(msg)
    digest = sha256_file(path)
    if expected_sha256 is not None and digest != expected_sha256:
        msg = f"segmenter weights {path} have sha256 {digest}, expected {expected_sha256}; the file is corrupt or not the recorded one, reinstall or retrain it"
        raise ModelError(msg)
    payload = _read_payload(path)
    spec = ModelSpec.from_dict(dict(payload["spec"]))
    return Checkpoint(
        spec=spec, state_dict=dict(payload["state_dict"]), meta=dict(payload.get("meta", {})), sha256=digest
    )


def load_training_state(path: Path) -> dict[str, Any] | None:
    """An interrupted run's state from its ``.partial.pt``: the training-state keys plus
    ``"spec"`` (as a dict) and ``"state_dict"``; None if the file holds weights only."""
    payload = _read_payload(path)
    state = payload.get("training_state")
    if not isinstance(state, dict):
        return None
    return {**state, "spec": dict(payload["spec"]), "state_dict": dict(payload["state_dict"])}


def _read_payload(path: Path) -> dict[str, Any]:
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unrelated types for a bad file
        msg = f"{path} is not a readable torch weights file ({type(err).__name__}: {err}); retrain it with `grasplog train segmenter`"
        raise ModelError(msg) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        msg = f"{path} is not a grasplog segmenter weights file (no format tag {FORMAT!r}); for a scripted model use segment.impl = 'torchscript'"
        raise ModelError(msg)
    if int(payload.get("version", 0)) > FORMAT_VERSION:
        msg = f"{path} has weights format version {payload.get('version')}, newer than this grasplog's {FORMAT_VERSION}; upgrade grasplog"
        raise ModelError(msg)
    return payload
