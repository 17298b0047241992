"""Where bundles and results go by default, and what an overwrite would lose.

Rasa's convention: ``hibridge train DATA`` without ``--out`` writes
``models/<YYYYMMDD-HHMMSS>-<model name>/``, and every command that takes a BUNDLE uses the
latest bundle under ``models/`` when it is omitted. ``train``, ``surrogates`` and ``evaluate``
refuse to replace a non-empty output that is not theirs (or that holds work that would be lost)
unless ``--force`` is given, and say what would be lost.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from hibridge.errors import ConfigError

#: Default bundle directory (relative to the working directory); HIBRIDGE_MODELS_DIR overrides.
MODELS_DIR = "models"
BUNDLE_MARKER = "bundle.json"


def models_dir() -> Path:
    return Path(os.environ.get("HIBRIDGE_MODELS_DIR") or MODELS_DIR)


def default_bundle_out(model_name: str, now: float | None = None) -> Path:
    """``models/20261216-101500-addressee-first-bayesian`` (local time; a suffix ``-2``,
    ``-3``... if that second is taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if now is None else now))
    base = models_dir() / f"{stamp}-{model_name}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def latest_bundle() -> Path:
    """The newest bundle under ``models/`` (by its timestamped name, then modification time)."""
    root = models_dir()
    found = [d for d in root.iterdir() if (d / BUNDLE_MARKER).is_file()] if root.is_dir() else []
    if not found:
        raise ConfigError(f"no BUNDLE given and no trained bundle under {root}/; train one with "
                          "`hibridge train DATA` (it is saved there) or name the bundle "
                          "directory")
    return max(found, key=lambda d: (d.name[:15], d.stat().st_mtime, d.name))


def resolve_bundle(bundle: Path | None) -> Path:
    """``bundle``, or the latest one under ``models/`` when omitted."""
    return latest_bundle() if bundle is None else bundle


def resolve_bundle_and_data(bundle: Path | None, data: Path | None) -> tuple[Path, Path]:
    """For ``CMD [BUNDLE] DATA``: one positional argument is DATA (bundle = the latest)."""
    if data is None:
        if bundle is None or (bundle / BUNDLE_MARKER).is_file():
            raise ConfigError("missing argument DATA (a conversation table .csv or .jsonl)")
        return latest_bundle(), bundle
    return resolve_bundle(bundle), data


def bundle_contents(directory: Path) -> str:
    """A short description of a bundle directory: model, training time, surrogates."""
    parts = []
    try:
        doc = json.loads((directory / BUNDLE_MARKER).read_text(encoding="utf-8"))
        parts.append(f"a trained {doc.get('model_name', 'model')} bundle"
                     + (f" from {doc['created']}" if doc.get("created") else ""))
    except (OSError, ValueError, AttributeError):
        parts.append("a bundle")
    sur = directory / "surrogates"
    if sur.is_dir():
        trees = len(list(sur.glob("*.png"))) or None
        parts.append("its surrogate trees" + (f" ({trees} drawings)" if trees else ""))
    others = sorted(p.name for p in directory.iterdir()
                    if p.name not in ("bundle.json", "standardizer.json", "gate", "model",
                                      "surrogates"))
    if others:
        parts.append(f"other files ({', '.join(others[:5])}{', ...' if len(others) > 5 else ''})")
    return parts[0] + ("" if len(parts) == 1 else " with " + " and ".join(parts[1:]))


def check_train_out(out: Path, force: bool) -> None:
    """Refuse to replace a non-empty directory without ``--force`` (saying what is lost)."""
    if not out.is_dir() or not any(out.iterdir()):
        return
    if (out / BUNDLE_MARKER).is_file():
        if not force:
            raise ConfigError(f"{out}: already holds {bundle_contents(out)}; training would "
                              "replace all of it: add --force, or choose another --out")
        return
    raise ConfigError(f"{out}: is not empty and is not a hibridge bundle; choose another --out "
                      "(hibridge never replaces a folder it did not write)")


def check_surrogates_out(target: Path, force: bool) -> None:
    """``surrogates --out DIR``: DIR must be a bundle (or empty / new) unless ``--force``."""
    if not target.is_dir() or not any(target.iterdir()):
        return
    if (target / BUNDLE_MARKER).is_file() or force:
        return
    raise ConfigError(f"{target}: is not empty and is not a hibridge bundle; surrogates are "
                      "written into a bundle directory: add --force to write into it anyway")


def check_results_out(out: Path, force: bool) -> None:
    """``evaluate --out DIR``: new, empty, or a results directory (resumed) unless --force."""
    if not out.is_dir() or not any(out.iterdir()):
        return
    if (out / "checkpoints" / "run.json").is_file() or (out / "results.json").is_file():
        return
    if not force:
        names = sorted(p.name for p in out.iterdir())
        raise ConfigError(f"{out}: is not empty ({', '.join(names[:5])}"
                          f"{', ...' if len(names) > 5 else ''}) and is not a hibridge results "
                          "directory; add --force to write the results into it, or choose "
                          "another --out")


def check_tagger_out(out: Path, data: Path, force: bool) -> None:
    """Refuse, before training, an --out whose replacement would lose something: a folder
    hibridge did not write, the DATA inside it, or (without ``--force``) a trained tagger."""
    from hibridge.runtime.tagger import is_tagger_dir

    if not out.is_dir() or not any(out.iterdir()):
        return
    if not is_tagger_dir(out):
        raise ConfigError(f"{out}: is not empty and is not a hibridge tagger directory; choose "
                          "another --out (hibridge never replaces a folder it did not write)")
    if Path(data).resolve().is_relative_to(out.resolve()):  # DATA inside the folder
        raise ConfigError(f"{out}: holds DATA ({data}); replacing the tagger directory would "
                          "delete it: move DATA or choose another --out")
    if not force:
        raise ConfigError(f"{out}: already holds a trained tagger; training would replace it: "
                          "add --force, or choose another --out")
