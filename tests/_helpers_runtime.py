"""Shared helpers of the runtime tests: small bundles trained once per test session."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

#: Tiny training budget: the runtime tests check plumbing, not model quality.
SMALL_PARAMS: dict[str, Any] = {
    "gate": {"max_epochs": 3, "aug_copies": 0},
    "behaviour": {"max_epochs": 3, "aug_copies": 0},
    "addressee-first-bayesian": {"predictive_samples": 16},
    "flat-bayesian": {"predictive_samples": 16},
}


@functools.cache
def simulated(n: int = 8, seed: int = 0) -> Any:
    from hibridge.simulation import simulate

    ds, _ = simulate("mall", n, seed)
    return ds


@functools.cache
def trained_bundle(root: str, structure: str = "addressee-first",
                   inference: str = "deterministic") -> Any:
    """Train (once), save under ``root`` and load back a bundle, as ``hibridge serve`` would."""
    from hibridge.models.bundle import load_bundle, train_bundle

    b = train_bundle(simulated(), structure, inference, SMALL_PARAMS, seed=0)
    d = Path(root) / f"{structure}-{inference}"
    b.save(d)
    return load_bundle(d)


class FakeChat:
    """A scripted ChatBackend: replies in order (an Exception instance is raised)."""

    def __init__(self, *replies: Any):
        self.replies = list(replies)
        self.calls: list[list[dict[str, str]]] = []

    def chat(self, messages: Any, temperature: float = 1.0, top_p: float = 1.0,
             max_tokens: int = 40) -> str:
        self.calls.append([dict(m) for m in messages])
        r = self.replies.pop(0) if self.replies else "nothing useful"
        if isinstance(r, BaseException):
            raise r
        return r


def with_threshold(bundle: Any, threshold: float) -> Any:
    """The same bundle with a gate that always (0) or never (> 1) speaks."""
    import copy
    import dataclasses

    gate = copy.copy(bundle.gate)
    gate.threshold = threshold
    return dataclasses.replace(bundle, gate=gate)
