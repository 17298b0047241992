"""Batched decisions (the service predicts the turns of many sessions in one model pass): a
batched decision equals the one the session makes alone, for the same state, bit for bit."""

from __future__ import annotations

import asyncio
import copy
import dataclasses
import json
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import simulated, trained_bundle

from hibridge.features import decision_points
from hibridge.runtime.manager import DialogueManager, run_steps
from hibridge.runtime.server import UtteranceIn, _utterance_step, create_app
from hibridge.runtime.session import (
    MAX_BATCH_ROWS,
    MIN_BATCH_ROWS,
    Predictor,
    Session,
    predictor_for,
)


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def _strip(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k not in ("latency_ms", "explanation_ms")}


def _rows(n: int) -> np.ndarray:
    X = decision_points(simulated().conversations[:3]).X
    return np.asarray(X[:n], dtype=np.float64)


def test_a_row_is_predicted_the_same_alone_and_in_any_batch(det_bundle: Any) -> None:
    p = predictor_for(det_bundle)
    assert p is predictor_for(det_bundle) and p.batched == {"gate": True, "model": True}
    X = _rows(40)
    alone = [p.predict(X[i:i + 1])[0].prediction for i in range(len(X))]
    for batch in (X[:3], X[:MIN_BATCH_ROWS + 1], X, X[::-1]):
        got = p.predict(batch)
        assert len(got) == len(batch)
    together = p.predict(X)
    for a, t in zip(alone, together, strict=True):
        t = t.prediction
        assert a.p_speak.tolist() == t.p_speak.tolist() and a.speak.tolist() == t.speak.tolist()
        assert a.behaviour.proba.tolist() == t.behaviour.proba.tolist()
        for head in a.behaviour.head_proba:
            assert a.behaviour.head_proba[head].tolist() == t.behaviour.head_proba[head].tolist()
    # and it is the bundle's own prediction (which bounds its threads on every call)
    ref = det_bundle.predict(X)
    np.testing.assert_allclose([t.prediction.p_speak[0] for t in together], ref.p_speak,
                               atol=1e-6)
    np.testing.assert_allclose(np.concatenate([t.prediction.behaviour.proba for t in together]),
                               ref.behaviour.proba, atol=1e-6)
    # a replaced gate gets a new predictor
    other = copy.copy(det_bundle)
    other.gate = copy.copy(det_bundle.gate)
    assert predictor_for(other) is not p


@pytest.mark.slow
def test_a_bayesian_bundle_is_batched_and_decides_each_row_as_alone(
        tmp_path_factory: pytest.TempPathFactory) -> None:
    """The local sampler draws each row's noise from that row's own generator, so a Bayesian
    model is batched too; passes stay below the size where it would switch to shared weight
    draws."""
    bayes = trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"),
                           inference="bayesian")
    p = Predictor(bayes)
    assert p.batched == {"gate": True, "model": True}
    X = _rows(MAX_BATCH_ROWS + 40)              # two passes
    together = p.predict(X)
    for i in (0, 7, MIN_BATCH_ROWS, MAX_BATCH_ROWS, len(X) - 1):
        alone = p.predict(X[i:i + 1])[0].prediction.behaviour
        got = together[i].prediction.behaviour
        # the same draws: equal up to the rounding of the sampled products (1e-7 = the
        # Predictor's PROBE_TOLERANCE; without per-row noise they differ by ~1e-2)
        np.testing.assert_allclose(got.proba, alone.proba, rtol=0, atol=1e-7)
        np.testing.assert_allclose(got.mutual_information, alone.mutual_information, rtol=0,
                                   atol=1e-7)
        ref = bayes.predict(X[i:i + 1]).behaviour   # a lone Bundle.predict of the row
        np.testing.assert_allclose(got.proba, ref.proba, atol=1e-6)
        np.testing.assert_allclose(got.mutual_information, ref.mutual_information, atol=1e-6)


def test_a_model_whose_rows_depend_on_the_batch_is_called_one_row_at_a_time(
        det_bundle: Any) -> None:
    class BatchDependent:
        """The deterministic model, nudged by the other rows (a model the probe must catch)."""

        def __init__(self, inner: Any):
            self.inner = inner

        def predict_uncertainty(self, X: np.ndarray) -> Any:
            pred = self.inner.predict_uncertainty(X)
            nudge = 1e-3 * float(np.abs(X).sum())
            proba = pred.proba * (1.0 + nudge * np.arange(pred.proba.shape[1]))
            return dataclasses.replace(pred, proba=proba / proba.sum(axis=1, keepdims=True))

    b = copy.copy(det_bundle)
    b.model = BatchDependent(det_bundle.model)
    p = Predictor(b)
    assert p.batched == {"gate": True, "model": False}
    X = _rows(5)
    for i, got in enumerate(p.predict(X)):
        ref = b.model.predict_uncertainty(X[i:i + 1])  # exactly the row alone
        assert got.prediction.behaviour.proba.tolist() == ref.proba.tolist()


def test_batched_steps_decide_as_each_session_alone(det_bundle: Any) -> None:
    """Five sessions at different points of their conversations step together (one model
    pass per round); each decision equals the one an identical session makes alone."""
    app = create_app(det_bundle, names=["left", "right"])
    store = app.state.store
    lines = [("left", "Hello robot!"), ("right", "Where is the pharmacy?"),
             ("left", "And a cafe?"), ("right", "Thanks a lot.")]
    sids = [store.create("c", None, None).sid for _ in range(5)]
    refs = [DialogueManager(Session(det_bundle, ["left", "right"], clock=lambda: 0.0))
            for _ in sids]
    for j, (sid, ref) in enumerate(zip(sids, refs, strict=True)):  # different histories
        for k in range(j):
            who, text = lines[k % 4]
            store.step(sid, _utterance_step(UtteranceIn(speaker=who, text=text,
                                                        start=10.0 * k, end=10.0 * k + 1)))
            ref.handle_utterance(who, text, 10.0 * k, 10.0 * k + 1)
    calls: list[int] = []
    predictor = predictor_for(det_bundle)
    real = predictor.predict

    def counted(X: np.ndarray) -> Any:
        calls.append(len(X))
        return real(X)

    predictor.predict = counted  # type: ignore[method-assign]
    try:
        for rnd in range(3):
            k = 10 + rnd
            t = 20.0 * k
            jobs = [(sid, _utterance_step(UtteranceIn(speaker="left", text=f"turn {k}",
                                                      start=t, end=t + 1)))
                    for sid in sids]
            # a bad job in the middle fails alone; a second step of one session runs after
            # its first
            jobs.insert(2, (sids[0], _utterance_step(UtteranceIn(speaker="robot", text="x"))))
            jobs.append((sids[1], _utterance_step(UtteranceIn(
                speaker="right", text="again", start=t + 6, end=t + 7))))
            calls.clear()
            results = store.step_many(jobs)
            assert calls == [5, 1]  # one pass for the five sessions, one for the second step
            assert [ok for ok, _ in results] == [True, True, False, True, True, True, True]
            assert "robot's name" in str(results[2][1])
            got = [json.loads(r[1][1].body) for i, r in enumerate(results) if i != 2]
            want = [ref.handle_utterance("left", f"turn {k}", t, t + 1) for ref in refs]
            want.append(refs[1].handle_utterance("right", "again", t + 6, t + 7))
            for g, w in zip(got, want, strict=True):
                assert _strip(g["decision"]) == _strip(w.to_dict()["decision"])
                assert (g["robot"] is None) == (w.robot is None)
                if w.robot is not None:
                    assert g["robot"]["text"] == w.robot.turn.text
    finally:
        del predictor.predict
    for sid, ref in zip(sids, refs, strict=True):  # committed: a rebuild has the same state
        store._forget(sid)
        fresh = store.get(sid).manager.session
        assert (fresh.state.features() == ref.session.state.features()).all()
        assert [t.text for t in fresh.transcript] == [t.text for t in ref.session.transcript]


def test_run_steps_is_the_plain_method(det_bundle: Any) -> None:
    a = DialogueManager(Session(det_bundle, ["left", "right"]))
    b = DialogueManager(Session(det_bundle, ["left", "right"]))
    out_a = a.handle_utterance("left", "Where is the pharmacy?", 0.0, 1.5)
    out_b = run_steps(b.handle_utterance_steps("left", "Where is the pharmacy?", 0.0, 1.5),
                      b.session)
    assert _strip(out_a.to_dict()["decision"]) == _strip(out_b.to_dict()["decision"])
    ticked = [_strip(o.to_dict()["decision"]) for o in a.tick(100.0)]
    assert ticked and ticked == [_strip(o.to_dict()["decision"])
                                 for o in run_steps(b.tick_steps(100.0), b.session)]


def test_the_inline_worker_batches_requests_that_arrive_together(det_bundle: Any) -> None:
    from hibridge.runtime.server import _Arrivals, _InlineWorker

    app = create_app(det_bundle, names=["left", "right"])
    store = app.state.store
    sids = [store.create("c", None, None).sid for _ in range(4)]
    sizes: list[int] = []
    real = store.step_many

    def recorded(jobs: Any) -> Any:
        sizes.append(len(jobs))
        return real(jobs)

    store.step_many = recorded  # type: ignore[method-assign]
    arrivals = _Arrivals()
    worker = _InlineWorker(store, arrivals)

    async def main() -> list[Any]:
        marks = [arrivals.enter() for _ in sids]  # four requests being read

        async def request(i: int) -> Any:
            for _ in range(3 * i):  # they reach the worker one loop iteration apart
                await asyncio.sleep(0)
            arrivals.leave(marks[i])
            return await worker.step(sids[i], _utterance_step(UtteranceIn(
                speaker="left", text=f"hi {i}", start=1.0, end=2.0)))

        return await asyncio.gather(*(request(i) for i in range(len(sids))))

    out = asyncio.run(main())
    assert sizes == [4] and [json.loads(o[1].body)["human"]["text"] for o in out] == [f"hi {i}"
                                                                    for i in range(4)]
    assert arrivals.n == 0


def test_an_explanation_uses_the_decision_s_own_prediction(
        tmp_path_factory: pytest.TempPathFactory) -> None:
    """The explainer gets the decision point's known outputs instead of predicting the row
    again: the same explanation (paths, texts), with the decision's own numbers."""
    from _helpers_service import bundle_with_surrogates

    from hibridge.models.bundle import load_bundle

    b = load_bundle(bundle_with_surrogates(str(tmp_path_factory.getbasetemp()
                                               / "runtime_bundles")))
    s = Session(b, ["left", "right"])
    calls: list[int] = []
    real = b.model.predict_uncertainty

    def counted(X: Any) -> Any:
        calls.append(len(X))
        return real(X)

    for k, (who, text) in enumerate([("left", "Where is the pharmacy?"),
                                     ("right", "Thanks a lot."), ("left", "And a cafe?")]):
        s.observe(s.make_turn(who, text, "Factual Question", "robot", 5.0 * k, 5.0 * k + 1))
        b.model.predict_uncertainty = counted  # the explainer must not predict again
        try:
            d = s.decide()
        finally:
            del b.model.predict_uncertainty
        assert calls == [] and d.explanation is not None
        again = s._explain(s.decision_row(), d.addressee, d.addressee_reason)  # predicts
        assert d.explanation == again


def test_a_batch_survives_a_failed_read_of_its_versions(det_bundle: Any) -> None:
    app = create_app(det_bundle, names=["left", "right"])
    store = app.state.store
    sids = [store.create("c", None, None).sid for _ in range(3)]

    def broken(_: Any) -> Any:
        raise OSError("the database went away for a moment")

    store.db.heads = broken  # type: ignore[method-assign]
    out = store.step_many([(sid, _utterance_step(UtteranceIn(speaker="left", text="hi",
                                                             start=1.0, end=2.0)))
                           for sid in sids])
    assert [ok for ok, _ in out] == [True, True, True]
    assert all(len(store.get(sid).manager.session.transcript) >= 1 for sid in sids)
