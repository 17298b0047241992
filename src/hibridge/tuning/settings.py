"""What defines a study, and where it lives.

Storage (DESIGN.md "Scale"): in memory by default (one process); ``journal:PATH`` is an
``optuna.storages.JournalStorage`` over a ``JournalFileBackend`` file that several processes on
one machine share; any RDB URL (``postgresql://user:pass@host/db``) serves many machines.
SQLite is refused for parallel workers: concurrent writers lock the file and trials fail.
``trials`` is the number of trials *this call* adds (split over its local workers); to spread
75 trials over 5 machines, run ``--trials 15 --join`` on each after the study exists.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna

from hibridge._urls import db_error, redact
from hibridge.errors import ConfigError
from hibridge.evaluation.splits import SPLIT_UNITS
from hibridge.models.params import PRESETS
from hibridge.tuning.spaces import check_model

#: The paper's budget (Sec. 5.3).
PAPER_TRIALS = 75
PAPER_FOLDS = 10
#: The storage forms ``--storage`` takes (for messages).
STORAGE_FORMS = ("journal:PATH, sqlite:///PATH or a database URL such as "
                 "postgresql://user:pass@host/db")


@dataclass
class TuneSettings:
    """What defines a study (stored in the study so that joining processes agree)."""

    model: str
    n_folds: int = PAPER_FOLDS
    unit: str = "conversation"
    seed: int = 0
    #: epoch cap per training run; None = the model's default (the paper's 1000)
    max_epochs: int | None = None
    val_fraction: float = 0.2
    #: the defaults the searched values are applied on (``ours`` or ``paper``)
    preset: str = "ours"
    #: the run's own hyperparameters (a params file's section, e.g. inside ``evaluate --tune``),
    #: under the searched values: a trial trains the model the run scores, only the searched
    #: keys changed
    base: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        check_model(self.model)
        if self.n_folds < 2:
            raise ConfigError(f"folds must be at least 2, got {self.n_folds}")
        if self.unit not in SPLIT_UNITS:
            raise ConfigError(f"unknown split unit {self.unit!r}; choose 'conversation' or "
                              "'turn'")
        if self.preset not in PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; choose one of "
                              f"{', '.join(PRESETS)}")
        if self.max_epochs is not None and self.max_epochs < 1:
            raise ConfigError(f"max_epochs must be >= 1, got {self.max_epochs}")

    def identity(self) -> dict[str, Any]:
        out = {"model": self.model, "n_folds": self.n_folds, "unit": self.unit,
               "seed": self.seed, "max_epochs": self.max_epochs,
               "val_fraction": self.val_fraction, "preset": self.preset}
        if self.base:  # absent when empty: studies made before it existed still join
            out["base"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.base}
        return out

    def deviations_from_paper(self) -> list[str]:
        out = []
        if self.max_epochs is not None:
            out.append(f"training capped at {self.max_epochs} epochs per fold (the paper "
                       "trained up to 1000 with early stopping)")
        if self.n_folds != PAPER_FOLDS:
            out.append(f"{self.n_folds} folds instead of the paper's {PAPER_FOLDS}")
        if self.unit == "conversation":
            out.append("folds grouped by conversation (the paper split by turn)")
        return out


def base_params(model: str, section: Mapping[str, Any], overrides: Mapping[str, Any]
                ) -> tuple[tuple[str, Any], ...]:
    """The fixed values every trial of ``model`` starts from (``tune --params/--set``),
    checked before any work: a key the model does not take, or a bad value, is refused here
    instead of failing every trial. A key the study searches is left out when it comes from
    the params file (each trial draws its own: a best file of an earlier study can be the
    start of another) and pinned when ``--set`` gives it (``suggest_params(pinned=...)``)."""
    from hibridge.estimators import make_estimator
    from hibridge.models.params import KEYS, validate_params
    from hibridge.tuning.spaces import searched_keys

    searched = searched_keys(model) if section else frozenset()
    values = {**{k: v for k, v in section.items() if k not in searched}, **overrides}
    if not values:
        return ()
    where = f"--params/--set for {model}"
    known = {k: v for k, v in values.items() if k in KEYS}
    values.update(validate_params(known, KEYS, where))
    # a key this model does not take names the others; a value is checked as fit checks it
    make_estimator(model, **values).check_params()
    return tuple(sorted(values.items()))


def is_parallel(workers: int, join: bool) -> bool:
    return workers > 1 or join


def check_storage(storage: str | None, workers: int = 1, join: bool = False) -> str | None:
    """Validate a storage spec before any work: ``None``/``memory`` (one process),
    ``journal:PATH`` or an RDB URL. SQLite with parallel workers is refused, with why; a
    ``join`` on SQLite (resuming or extending a study, one process at a time) is not."""
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    spec = (storage or "").strip()
    if spec in ("", "memory"):
        if is_parallel(workers, join):
            what = "--join" if join else f"--workers {workers}"
            raise ConfigError(f"{what} needs a storage the processes share; an in-memory study "
                              "lives in one process: use --storage journal:PATH (processes on "
                              "one machine) or --storage postgresql://user:pass@host/db "
                              "(many machines)")
        return None
    if spec.startswith("journal:"):
        if not spec[len("journal:"):].strip():
            raise ConfigError("--storage journal:PATH needs a file path after 'journal:'")
        return spec
    if spec.startswith("sqlite:"):
        if workers > 1:
            raise ConfigError("SQLite cannot serve parallel workers: concurrent writers lock "
                              "the database file and trials fail with 'database is locked'. "
                              "Use --storage journal:PATH for several processes on one machine "
                              "or an RDB server such as --storage postgresql://user:pass@host/db "
                              "for many machines (--join on SQLite resumes or extends a study "
                              "from one process at a time)")
        return spec
    if "://" in spec:
        return spec
    raise ConfigError(f"unknown storage {redact(str(storage))!r}: use {STORAGE_FORMS}, or "
                      "leave it out (in memory)")


def journal_path(spec: str | None) -> Path | None:
    """The file of a ``journal:PATH`` spec (None for any other storage)."""
    if spec is None or not spec.startswith("journal:"):
        return None
    return Path(spec[len("journal:"):]).expanduser()


def open_storage(spec: str | None) -> optuna.storages.BaseStorage | None:
    """An Optuna storage for a spec accepted by :func:`check_storage`. A URL that cannot be
    read, an unknown database type or a missing directory is refused before any connection
    is tried, saying what is wrong; a database's own error is its first line, without the
    password or SQLAlchemy's link."""
    if spec is None:
        return None
    path = journal_path(spec)
    if path is not None:
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        if path.parent and not path.parent.is_dir():
            raise ConfigError(f"journal storage {path}: directory {path.parent} does not exist")
        return JournalStorage(JournalFileBackend(str(path)))
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    shown = redact(spec)
    try:
        url = make_url(spec)
    except (ArgumentError, ValueError):  # ValueError: a port that is not a number
        raise ConfigError(f"--storage {shown}: not a database URL (its host, port or name "
                          f"cannot be read); use {STORAGE_FORMS}") from None
    if url.host and "@" in url.host:  # the driver would print the password's tail as host
        raise ConfigError(f"--storage {shown}: the password holds '@'; write it as %40 "
                          "(postgresql://user:p%40ss@host/db)")
    try:
        url.get_dialect()
    except NoSuchModuleError:
        raise ConfigError(f"--storage {shown}: unknown database type "
                          f"{url.drivername!r}; use {STORAGE_FORMS}") from None
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:") \
            and not str(url.database).startswith("file:"):
        path = Path(str(url.database)).expanduser()
        if not path.parent.is_dir():
            raise ConfigError(f"sqlite storage {path}: directory {path.parent} does not exist")
        if path.is_dir():
            raise ConfigError(f"sqlite storage {path}: is a directory; name a database file "
                              f"in it, e.g. sqlite:///{path / 'study.db'}")
    try:
        return optuna.storages.RDBStorage(spec)
    except ImportError as e:  # optuna re-raises a missing driver as a bare ImportError
        missing = e if isinstance(e, ModuleNotFoundError) else e.__cause__
        name = getattr(missing, "name", None) or url.drivername
        hint = "; for PostgreSQL: pip install psycopg2-binary" \
            if url.get_backend_name() == "postgresql" else ""
        raise ConfigError(f"--storage {shown}: the database driver is not installed "
                          f"({name}){hint}") from None
    except Exception as e:  # sqlalchemy / driver errors: unreachable server, bad credentials
        raise ConfigError(f"cannot open storage {shown}: {db_error(e)}") from None


def default_study_name(model: str) -> str:
    return f"hibridge-{model}"
