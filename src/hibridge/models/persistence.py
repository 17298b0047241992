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
import math
import struct
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from torch import Tensor

from hibridge._atomic import atomic_directory as _atomic_directory
from hibridge._atomic import atomic_write_text
from hibridge.errors import BundleDamagedError, BundleError
from hibridge.models.nets import encoded_width

FORMAT_NAME = "hibridge-model"
FORMAT_VERSION = 1
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
CONFIG_FILE = "model.json"
WEIGHTS_FILE = "weights.safetensors"
#: Marker files that identify a directory hibridge may overwrite: a model, a bundle or an
#: estimator (``hibridge.estimators.base.ESTIMATOR_FILE``; named here, not imported, because
#: the estimators import this module).
KNOWN_MARKERS: tuple[str, ...] = (CONFIG_FILE, "bundle.json", "estimator.json")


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


#: torch dtype -> safetensors dtype tag.
_DTYPES: dict[torch.dtype, str] = {
    torch.float64: "F64", torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16",
    torch.int64: "I64", torch.int32: "I32", torch.int16: "I16", torch.int8: "I8",
    torch.uint8: "U8", torch.bool: "BOOL",
}
_ITEMSIZE: dict[str, int] = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4,
                             "I16": 2, "I8": 1, "U8": 1, "BOOL": 1}
#: Largest safetensors header we read (a real one is a few kB).
MAX_HEADER_BYTES = 16 << 20
#: Largest total number of tensor elements in one model file (2**31 floats = 8 GB).
MAX_ELEMENTS = 1 << 31
#: Config keys that size a network, with their upper bounds (see models.params.MAX_SIZES).
SIZE_LIMITS: dict[str, int] = {
    "hidden_units": 65_536, "hidden_layers": 64, "n_inputs": 100_000,
    "predictive_samples": 100_000, "batch_size": 1_000_000, "aug_copies": 1_000,
    "turn_units": 65_536,
}


def safetensors_bytes(tensors: Mapping[str, Tensor], metadata: Mapping[str, str]) -> bytes:
    """A safetensors file as bytes that depend only on the tensors and the metadata: names and
    metadata keys sorted, so equal models give byte-identical files and equal checksums (the
    safetensors library orders the metadata by a randomised hash map)."""
    header: dict[str, Any] = {"__metadata__": {str(k): str(v) for k, v in
                                                sorted(metadata.items())}}
    chunks: list[bytes] = []
    offset = 0
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        if t.dtype not in _DTYPES:
            raise BundleError(f"cannot store tensor {name} of dtype {t.dtype}")
        raw = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
        header[name] = {"dtype": _DTYPES[t.dtype], "shape": list(t.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    head = json.dumps(header, separators=(",", ":"), sort_keys=False).encode("utf-8")
    head += b" " * (-len(head) % 8)
    return struct.pack("<Q", len(head)) + head + b"".join(chunks)


def read_safetensors_header(path: Path) -> dict[str, Any]:
    """The JSON header of a safetensors file, checked for sane sizes BEFORE any tensor is
    allocated: header length, dtypes, shapes and offsets consistent with the file size."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        first = fh.read(8)
        if len(first) < 8:
            raise BundleError(f"{path} is truncated (no safetensors header)")
        n = struct.unpack("<Q", first)[0]
        if n > MAX_HEADER_BYTES or n + 8 > size:
            raise BundleError(f"{path}: implausible safetensors header of {n} bytes")
        try:
            header = json.loads(fh.read(n))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise BundleError(f"{path}: damaged safetensors header ({e})") from None
    if not isinstance(header, dict):
        raise BundleError(f"{path}: damaged safetensors header")
    total = 0
    for name, info in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype, shape = info["dtype"], [int(x) for x in info["shape"]]
            begin, end = (int(x) for x in info["data_offsets"])
        except (KeyError, TypeError, ValueError):
            raise BundleError(f"{path}: damaged entry for tensor {name!r}") from None
        if dtype not in _ITEMSIZE or any(x < 0 for x in shape):
            raise BundleError(f"{path}: tensor {name!r} has dtype {dtype!r} / shape {shape}")
        numel = math.prod(shape)
        total += numel
        if total > MAX_ELEMENTS or end - begin != numel * _ITEMSIZE[dtype] or \
                not 0 <= begin <= end <= size - 8 - n:
            raise BundleError(f"{path}: tensor {name!r} (shape {shape}) does not fit the file")
    header["__total_elements__"] = total
    return header


def _size_values(obj: Any, key: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            yield from _size_values(v, str(k))
    elif isinstance(obj, list | tuple) and key not in ("heads",):
        for v in obj:
            yield from _size_values(v, key)
    elif key in SIZE_LIMITS:
        yield key, obj


def check_architecture(config: Mapping[str, Any], total_elements: int, where: str) -> None:
    """Refuse a config whose recorded architecture is absurd or larger than its weights file,
    BEFORE the network is built (a forged ``hidden_units: 2000000000`` would try to allocate
    gigabytes): every size key within ``SIZE_LIMITS``, and the smallest network the sizes imply
    (one block: inputs -> hidden layers) must fit in the elements the file holds."""
    for scope in ("params", "spec"):
        sub = config.get(scope)
        if sub is None:
            continue
        for key, value in _size_values(sub):
            if isinstance(value, bool) or not isinstance(value, int | float) or \
                    not math.isfinite(value) or value < 0 or value > SIZE_LIMITS[key]:
                raise BundleError(f"{where}: recorded {key} = {value!r} is outside the sane "
                                  f"range 0..{SIZE_LIMITS[key]:,} (forged or damaged config)")
    spec = config.get("spec")
    if isinstance(spec, Mapping):
        hu = int(spec.get("hidden_units", 0) or 0)
        hl = int(spec.get("hidden_layers", 0) or 0)
        n_in = int(spec.get("n_inputs", 0) or 0)
        # the window's turns go through the shared encoder first
        n_in = encoded_width(n_in, int(spec.get("turn_units", 0) or 0))
        if hl > 0 and hu > 0:
            smallest = n_in * hu + (hl - 1) * hu * hu
            if smallest > total_elements:
                raise BundleError(
                    f"{where}: the recorded architecture ({n_in} inputs, {hl} x {hu} hidden) "
                    f"needs at least {smallest:,} weights but the file holds "
                    f"{total_elements:,} (forged or damaged config)")
    threshold = config.get("threshold")
    if threshold is not None and (not isinstance(threshold, int | float)
                                  or not math.isfinite(threshold)):
        raise BundleError(f"{where}: recorded threshold {threshold!r} is not a finite number")
    params = config.get("params")
    if isinstance(params, Mapping):
        for k, v in params.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise BundleError(f"{where}: recorded hyperparameter {k} = {v!r} is not finite")


def check_finite(tensors: Mapping[str, Tensor], where: str) -> None:
    """Every floating-point tensor holds only finite numbers (NaN weights would give NaN
    probabilities with exit code 0)."""
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise BundleError(f"{where}: tensor {name} holds {bad} non-finite value"
                              f"{'s' if bad != 1 else ''} (NaN or infinity); the bundle is "
                              "damaged or forged: train it again")


def write_model_files(directory: str | Path, kind: str, config: Mapping[str, Any],
                      tensors: Mapping[str, Tensor]) -> None:
    """Write ``model.json`` + ``weights.safetensors`` into an existing (temporary) directory."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    (d / WEIGHTS_FILE).write_bytes(safetensors_bytes(tensors, {"format": FORMAT, "kind": kind}))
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
                 version: int = FORMAT_VERSION, oldest: int = 1,
                 too_old: str | None = None) -> int:
    """Accept ``name/<v>`` with ``oldest`` <= v <= version and return v; explain anything
    else (``too_old``: what to say of a version below ``oldest``)."""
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
    if v < oldest:
        raise BundleError(too_old or f"{where}: format {value} is older than this hibridge "
                                     f"reads ({name}/{oldest} and later)")
    return v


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


def retrain_remedy(directory: Path, command: str, what: str = "it", tail: str = "") -> str:
    """What to do about a damaged saved model (a bundle, a tagger): restore it, or train it
    again into the same directory with ``hibridge COMMAND``."""
    return (f"restore {what} from a copy, or train it again with `hibridge {command} DATA "
            f"--out {directory} --force`{tail}")


def verify_files(directory: Path, files: Any) -> None:
    """Every listed file is inside ``directory``, exists and has its recorded SHA-256 (a
    forged list naming ``../..`` would otherwise have files elsewhere read and hashed)."""
    if not isinstance(files, Mapping) or not files:
        raise BundleError(f"{directory}: the file checksums are missing from its config")
    root = directory.resolve()
    for name, digest in files.items():
        p = directory / str(name)
        if Path(str(name)).is_absolute() or not p.resolve().is_relative_to(root):
            raise BundleError(f"{directory} lists a file outside itself ({name!r}); it was "
                              "not written by hibridge")
        if not p.is_file():
            raise BundleDamagedError(f"{directory} is incomplete: {name} is missing")
        if sha256_file(p) != digest:
            raise BundleDamagedError(f"{directory} was modified or truncated: checksum mismatch "
                                     f"for {name}")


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
        raise BundleDamagedError(f"{d} was modified: checksum mismatch for the config in "
                                 f"{CONFIG_FILE}")
    verify_files(d, doc.get("files"))
    header = read_safetensors_header(d / WEIGHTS_FILE)
    check_architecture(config, int(header["__total_elements__"]), str(d))
    try:
        tensors = aligned(load_file(str(d / WEIGHTS_FILE)))
    except Exception as e:  # safetensors raises its own error types
        raise BundleError(f"{d / WEIGHTS_FILE} cannot be read: {e}") from e
    check_finite(tensors, str(d))
    return kind, config, tensors


def aligned(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Each tensor copied into its own torch allocation. safetensors hands back tensors at
    whatever offset they have in the file; on some CPUs the BLAS kernels then take another
    path for the last rows of a batch, and a reloaded model differed from the one saved in
    the 8th digit (AMD EPYC, torch 2.13). Aligned copies predict bit for bit the same."""
    return {k: v.clone(memory_format=torch.contiguous_format) for k, v in tensors.items()}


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
