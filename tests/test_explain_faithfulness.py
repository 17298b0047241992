"""Faithfulness on real (small) networks: 200 sampled decisions of SPRING and simulated data.

For every decision the stated decision equals the model's (and the live session's), every
INDIVIDUAL explanation names the person the runtime addresses, and every narrated reason is a
condition that holds on that decision point's raw features (checked against the data)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import check_faithful, sample_points  # noqa: E402

from hibridge.data.simulate import simulate  # noqa: E402
from hibridge.explain import fit_bundle_surrogates  # noqa: E402
from hibridge.models.bundle import train_bundle  # noqa: E402

pytestmark = pytest.mark.slow

PARAMS = {"gate": {"max_epochs": 12, "hidden_units": 16, "aug_copies": 0},
          "behaviour": {"max_epochs": 12, "hidden_units": 16, "aug_copies": 0}}


def _case(ds, structure: str, n: int, seed: int) -> dict[str, int]:  # noqa: ANN001
    b = train_bundle(ds, structure, "deterministic", PARAMS, seed=0)
    ss = fit_bundle_surrogates(b, ds, max_depth=6, n_synthetic=1500, n_gate_synthetic=1500)
    return check_faithful(b, ds, ss, sample_points(ds, n, seed=seed))


def test_200_decisions_state_the_model_decision_and_true_reasons(datasets_dir: Path) -> None:
    from hibridge.data.importers.spring import import_spring

    root = datasets_dir / "spring-hospital"
    spring = import_spring(root / "dialogues", root / "dialogue_acts.csv")
    mall, _ = simulate("mall", 16, seed=3)
    totals: dict[str, int] = {}
    for ds, structure, n, seed in ((spring, "addressee-first", 70, 0),
                                   (spring, "dialogue-act-first", 30, 1),
                                   (mall, "dialogue-act-first", 60, 2),
                                   (mall, "flat", 40, 3)):
        for k, v in _case(ds, structure, n, seed).items():
            totals[k] = totals.get(k, 0) + v
    assert totals["decisions"] == 200
    assert totals["individual"] >= 10 and totals["named"] == totals["individual"]
    assert totals["facts"] >= 400  # the check covers real sentences, not empty texts
