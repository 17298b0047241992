"""What a study writes: the best params file (which `train`/`evaluate --params` read) and
every trial as CSV, atomically."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import yaml

from hibridge._atomic import atomic_write_texts
from hibridge.errors import ConfigError
from hibridge.tuning.studies import TuneResult, metric_name


def trials_path(out: str | Path) -> Path:
    """``BEST.yaml`` -> ``BEST.trials.csv`` beside it."""
    p = Path(out)
    return p.with_name(p.stem + ".trials.csv")


def best_text(result: TuneResult, suffix: str = ".yaml") -> str:
    """The best params file text (YAML with a provenance comment, or JSON)."""
    sections = result.sections()
    if suffix.lower() == ".json":
        return json.dumps(sections, indent=2, sort_keys=True) + "\n"
    s = result.settings
    head = [f"# hibridge tune: best of {len(result.trials)} trials of study "
            f"{result.study_name!r} (trial {result.best_number}), mean {metric_name(s.model)} "
            f"{result.best_value:.4f} over {s.n_folds} folds (split by {s.unit}, seed {s.seed})"]
    head += [f"# deviation from the paper: {d}" for d in s.deviations_from_paper()]
    if s.base:
        head.append("# trained on top of: " + ", ".join(f"{k}={v}" for k, v in s.base))
    preset = "" if s.preset == "ours" else f" --preset {s.preset}"
    head.append(f"# pass to: hibridge train --params FILE{preset} / hibridge evaluate "
                f"--params FILE{preset}")
    return "\n".join(head) + "\n" + yaml.safe_dump(sections, sort_keys=True)


def trials_csv(result: TuneResult) -> str:
    """Every trial: number, state, value, seconds, per-fold scores and each parameter."""
    keys = sorted({k for t in result.trials for k in t.params})
    n_folds = result.settings.n_folds
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["number", "state", "value", "seconds"]
               + [f"fold_{k}" for k in range(n_folds)] + [f"param_{k}" for k in keys])
    for t in result.trials:
        folds = [repr(v) for v in t.fold_scores] + [""] * (n_folds - len(t.fold_scores))
        params = [json.dumps(t.params[k]) if isinstance(t.params.get(k), list)
                  else ("" if k not in t.params else str(t.params[k])) for k in keys]
        w.writerow([t.number, t.state, "" if t.value is None else repr(float(t.value)),
                    "" if t.seconds is None else f"{t.seconds:.3f}"] + folds[:n_folds] + params)
    return buf.getvalue()


def write_outputs(result: TuneResult, out: str | Path) -> tuple[Path, Path]:
    """Write BEST (YAML, or JSON by suffix) and BEST.trials.csv, both or neither, creating
    missing parent directories (as ``train`` and ``evaluate`` create their outputs')."""
    p = Path(out)
    csv_path = trials_path(p)
    atomic_write_texts([(csv_path, trials_csv(result)), (p, best_text(result, p.suffix))])
    return p, csv_path


def check_out(out: str | Path) -> Path:
    """Refuse an output path ``load_params`` could not read back (before any work); whether
    it can be written is ``hibridge.outputs.check_output_file``'s check."""
    p = Path(out)
    if p.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise ConfigError(f"--out {p}: use a .yaml, .yml or .json file (hibridge train --params "
                          "reads those)")
    return p
