"""Model directories: safetensors tensors + a JSON config with a format version and checksums.

A model directory holds ``model.json`` and ``weights.safetensors``. ``model.json`` records
``format`` (``hibridge-model/1``), the model ``kind`` (what ``load_model`` dispatches on), the
model's JSON ``config``, a SHA-256 of every tensor file and of the config itself, so an edited,
truncated or foreign directory is refused with a message instead of silently mispredicting.
Nothing is ever pickled. Writes go to a temporary sibling directory that is renamed into
place, so a failure never leaves a half-written model.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

from hibridge._atomic import atomic_directory as _atomic_directory
from hibridge._atomic import atomic_write_text
from hibridge.errors import BundleError

FORMAT_NAME = "hibridge-model"
FORMAT_VERSION = 1
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
CONFIG_FILE = "model.json"
WEIGHTS_FILE = "weights.safetensors"
#: Marker files that identify a directory hibridge may overwrite.
KNOWN_MARKERS: tuple[str, ...] = (CONFIG_FILE, "bundle.json")


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def canonical_json(obj: Any) -> str:
    """Stable serialisation used for config checksums."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def sha256_json(obj: Any) -> str:
    return hashlib.sha256(canonical_json(obj).encode("utf-8")).hexdigest()


@contextlib.contextmanager
def atomic_directory(target: str | Path) -> Iterator[Path]:
    """``hibridge._atomic.atomic_directory`` that only replaces an existing ``target`` if it is
    empty or a hibridge model or bundle directory (never a user's unrelated folder)."""
    target = Path(target)
    if target.exists():
        if not target.is_dir():
            raise BundleError(f"{target} exists and is not a directory")
        if any(target.iterdir()) and not any((target / m).exists() for m in KNOWN_MARKERS):
            raise BundleError(f"refusing to overwrite {target}: it is not empty and not a "
                              "hibridge model directory; choose another output directory")
    with _atomic_directory(target) as tmp:
        yield tmp


def write_model_files(directory: str | Path, kind: str, config: Mapping[str, Any],
                      tensors: Mapping[str, Tensor]) -> None:
    """Write ``model.json`` + ``weights.safetensors`` into an existing (temporary) directory."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    plain = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    save_file(plain, str(d / WEIGHTS_FILE), metadata={"format": FORMAT, "kind": kind})
    doc = {
        "format": FORMAT,
        "kind": kind,
        "config": dict(config),
        "config_sha256": sha256_json(dict(config)),
        "files": {WEIGHTS_FILE: sha256_file(d / WEIGHTS_FILE)},
    }
    atomic_write_text(d / CONFIG_FILE, json.dumps(doc, indent=2, allow_nan=True) + "\n")


def save_model_dir(directory: str | Path, kind: str, config: Mapping[str, Any],
                   tensors: Mapping[str, Tensor]) -> None:
    """Atomically (re)write a model directory."""
    with atomic_directory(directory) as tmp:
        write_model_files(tmp, kind, config, tensors)


def check_format(value: Any, where: str, name: str = FORMAT_NAME,
                 version: int = FORMAT_VERSION) -> None:
    """Accept ``name/<v>`` with v <= version; explain anything else."""
    if not isinstance(value, str) or "/" not in value or value.split("/", 1)[0] != name:
        raise BundleError(f"{where} is not a {name} file (format {value!r})")
    try:
        v = int(value.split("/", 1)[1])
    except ValueError:
        raise BundleError(f"{where}: unreadable format version {value!r}") from None
    if v > version:
        raise BundleError(f"{where} was written by a newer format ({value}); this hibridge "
                          f"reads up to {name}/{version}: upgrade hibridge")
    if v < 1:
        raise BundleError(f"{where}: unsupported format {value!r}")


def read_json(path: Path, what: str) -> dict[str, Any]:
    """A JSON object file, or a BundleError saying it is missing / damaged."""
    if not path.is_file():
        raise BundleError(f"{path.parent} is not a {what} directory: {path.name} is missing")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BundleError(f"{path} is damaged (edited or truncated?): {e}") from e
    if not isinstance(doc, dict):
        raise BundleError(f"{path} is damaged: expected a JSON object")
    return doc


def verify_files(directory: Path, files: Any) -> None:
    """Every listed file exists and has its recorded SHA-256."""
    if not isinstance(files, Mapping) or not files:
        raise BundleError(f"{directory}: the file checksums are missing from its config")
    for name, digest in files.items():
        p = directory / str(name)
        if not p.is_file():
            raise BundleError(f"{directory} is incomplete: {name} is missing")
        if sha256_file(p) != digest:
            raise BundleError(f"{directory} was modified or truncated: checksum mismatch for "
                              f"{name}")


def load_model_dir(directory: str | Path, expected_kind: str | tuple[str, ...] | None = None
                   ) -> tuple[str, dict[str, Any], dict[str, Tensor]]:
    """(kind, config, tensors) of a verified model directory."""
    d = Path(directory)
    if not d.is_dir():
        raise BundleError(f"{d} is not a hibridge model directory (it does not exist)")
    doc = read_json(d / CONFIG_FILE, "hibridge model")
    check_format(doc.get("format"), str(d / CONFIG_FILE))
    kind = doc.get("kind")
    config = doc.get("config")
    if not isinstance(kind, str) or not isinstance(config, dict):
        raise BundleError(f"{d / CONFIG_FILE} is damaged: kind or config missing")
    if expected_kind is not None:
        allowed = (expected_kind,) if isinstance(expected_kind, str) else expected_kind
        if kind not in allowed:
            raise BundleError(f"{d} holds a {kind!r} model, expected {' or '.join(allowed)}")
    if sha256_json(config) != doc.get("config_sha256"):
        raise BundleError(f"{d} was modified: checksum mismatch for the config in "
                          f"{CONFIG_FILE}")
    verify_files(d, doc.get("files"))
    try:
        tensors = load_file(str(d / WEIGHTS_FILE))
    except Exception as e:  # safetensors raises its own error types
        raise BundleError(f"{d / WEIGHTS_FILE} cannot be read: {e}") from e
    return kind, config, tensors


def check_tensors(tensors: Mapping[str, Tensor], shapes: Mapping[str, tuple[int, ...]],
                  where: str) -> None:
    """The loaded tensors are exactly the expected names and shapes."""
    missing = [k for k in shapes if k not in tensors]
    extra = [k for k in tensors if k not in shapes]
    if missing or extra:
        raise BundleError(f"{where}: tensors do not match the model (missing {missing}, "
                          f"unexpected {extra})")
    for k, s in shapes.items():
        if tuple(tensors[k].shape) != tuple(s):
            raise BundleError(f"{where}: tensor {k} has shape {tuple(tensors[k].shape)}, "
                              f"expected {tuple(s)}")


def to_float32(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {k: v.to(torch.float32) for k, v in tensors.items()}
