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


#: An estimator plugin's module: the class prior of hibridge's own baseline engine, with the
#: shared hyperparameters the protocol sets (``install_estimator_plugin``).
PLUGIN_ESTIMATOR = '''
from hibridge.baselines.classic import PriorBaseline
from hibridge.estimators import HibridgeEstimator
from hibridge.taxonomy import JOINT_CLASSES


class MineClassifier(HibridgeEstimator):
    classes = JOINT_CLASSES

    def __init__(self, seed=0, n_threads=1, val_unit="conversation"):
        self.seed, self.n_threads, self.val_unit = seed, n_threads, val_unit

    @property
    def name(self):
        return "mine"

    def _make_engine(self, seed):
        return PriorBaseline(seed=seed)
'''


@pytest.fixture
def install_estimator_plugin(tmp_path, monkeypatch):  # noqa: ANN201 - a generator fixture
    """``install(module, source, {name: "module:object"})``: an installed distribution (a
    ``*.dist-info`` with METADATA and entry_points.txt, group ``hibridge.estimators``) and its
    module under ``tmp_path / "site"``, first on sys.path (worker processes get the parent's
    sys.path). The test gets a registry of the built-ins only, as a fresh process has, and
    ``install.fresh()`` forgets what was loaded since; the modules go again afterwards."""
    import sys

    import hibridge.estimators as E

    modules: list[str] = []

    def fresh() -> None:
        monkeypatch.setattr(E, "REGISTRY", {k: v for k, v in E.REGISTRY.items()
                                            if k in E.BUILTIN_NAMES})
        monkeypatch.setattr(E, "_CLASSES", {k: v for k, v in E._CLASSES.items()
                                            if k in E._BUILTIN_CLASSES})
        monkeypatch.setattr(E, "_plugins_loaded", False)
        E._plugin_points.cache_clear()  # the process "starts" with the packages now installed
        for m in modules:
            sys.modules.pop(m, None)

    def install(module: str, source: str, entry_points: dict[str, str]) -> Path:
        site = tmp_path / "site"
        info = site / f"{module}-0.1.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text(
            f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text("[hibridge.estimators]\n" + "".join(
            f"{k} = {v}\n" for k, v in entry_points.items()))
        (site / f"{module}.py").write_text(source)
        modules.append(module)
        monkeypatch.syspath_prepend(str(site))
        fresh()
        return site

    install.fresh = fresh  # type: ignore[attr-defined]
    yield install
    for m in modules:
        sys.modules.pop(m, None)
    E._plugin_points.cache_clear()  # the temporary package goes with the test


#: Files that take longest (seconds on 2 busy cores, round 22's `--durations=0`): they start
#: first, so that no worker is left running one of them alone at the end (xdist's own order,
#: by the number of tests, sent the README tour and the demo last, one after the other on one
#: worker: 4 min while the other worker idled). A file not listed keeps xdist's order (more
#: tests first) after these; a stale figure only costs balance, never a test.
LONGEST_FILES: dict[str, float] = {
    "test_readme_tour.py": 139, "test_demo.py": 97, "test_cli_robustness.py": 97,
    "test_evaluation_report.py": 68, "test_service_postgres.py": 63,
    "test_evaluation_protocol.py": 60, "test_service_browser.py": 53,
    "test_estimators_contract.py": 53, "test_explain_cli.py": 50, "test_tuning.py": 50,
    "test_runtime_tagger.py": 44, "test_service_durable.py": 35,
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Longest files first (``LONGEST_FILES``), then by the number of tests, each file's
    tests in their own order; ``make test`` runs xdist with ``--no-loadscope-reorder`` so
    that it sends the files in this order. Deterministic, so every worker collects the same
    list."""
    by_file: dict[str, list[pytest.Item]] = {}
    for item in items:
        by_file.setdefault(item.path.name, []).append(item)
    order = sorted(by_file, key=lambda f: (-LONGEST_FILES.get(f, 0.0), -len(by_file[f])))
    items[:] = [item for f in order for item in by_file[f]]
