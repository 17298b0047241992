"""Shared pytest fixtures. Areas append their own fixtures here; keep existing ones."""

from __future__ import annotations

from pathlib import Path

import pytest

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"


@pytest.fixture(scope="module")
def one_torch_thread():  # noqa: ANN201 - a generator fixture
    """Torch on one thread for a module of small nets (fastest, and least disturbed by a busy
    machine); the caller's setting comes back afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def datasets_dir() -> Path:
    """The real datasets beside the repository (``../shared/datasets``); skip when absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"real datasets not found at {DATASETS}")
    return DATASETS


@pytest.fixture(scope="session")
def spring_dataset(datasets_dir: Path):
    """The 25 SPRING dialogues as a Dataset (imported once per test session)."""
    from hibridge.data.importers.spring import import_spring

    root = datasets_dir / "spring-hospital"
    return import_spring(root / "dialogues", root / "dialogue_acts.csv")


@pytest.fixture(scope="session")
def postgres():  # noqa: ANN201 - returns tests/_postgres.Cluster
    """A PostgreSQL server for the whole test session (tests/_postgres.py): the one in
    HIBRIDGE_TEST_POSTGRES_URL, else a throwaway cluster; skips with the reason otherwise."""
    from _postgres import start

    cluster = start()
    if isinstance(cluster, str):
        pytest.skip(cluster)
    yield cluster
    cluster.stop()
