"""Against a real PostgreSQL server (tests/_postgres.py starts a throwaway one): two
``hibridge serve`` replicas sharing sessions, and ``hibridge tune`` workers sharing a study."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from _helpers_runtime import trained_bundle
from _helpers_service import ROOT, Served

from hibridge.runtime.store import SessionDB

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def test_two_replicas_share_sessions(postgres: Any, det_bundle: Any) -> None:
    url = postgres.database()
    args = ("--db", url, "--names", "left,right")
    with Served(det_bundle.directory, *args) as a, Served(det_bundle.directory, *args) as b, \
            a.client() as ca, b.client() as cb:
        assert ca.get("/health").json()["database"] == "postgresql"
        sid = ca.post("/sessions").json()["id"]
        # alternate replicas, as a load balancer without stickiness would
        for k in range(6):
            c = (ca, cb)[k % 2]
            r = c.post(f"/sessions/{sid}/utterances",
                       json={"speaker": ("left", "right")[k % 2], "text": f"line {k}",
                             "start": 10.0 * k, "end": 10.0 * k + 1})
            assert r.status_code == 200, r.text
        sa, sb = ca.get(f"/sessions/{sid}").json(), cb.get(f"/sessions/{sid}").json()
        assert sa == sb and [t["text"] for t in sa["turns"] if t["speaker"] != "robot"] == \
            [f"line {k}" for k in range(6)]
        assert len(sa["history"]) == 6
        # both replicas write the same session at once: every turn lands exactly once
        errors: list[str] = []

        def talk(c: Any, who: str) -> None:
            for k in range(8):
                r = c.post(f"/sessions/{sid}/utterances", json={"speaker": who,
                                                               "text": f"{who} {k}"})
                if r.status_code != 200:
                    errors.append(r.text)

        threads = [threading.Thread(target=talk, args=(ca, "left")),
                   threading.Thread(target=talk, args=(cb, "right"))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        final = cb.get(f"/sessions/{sid}").json()
        texts = [t["text"] for t in final["turns"] if t["speaker"] != "robot"]
        assert sorted(texts[6:]) == sorted([f"left {k}" for k in range(8)]
                                           + [f"right {k}" for k in range(8)])
        assert [t["turn"] for t in final["turns"]] == list(range(len(final["turns"])))
        assert ca.get(f"/sessions/{sid}").json() == final
        stored = SessionDB(url).load(sid)
        assert stored is not None and len(stored.turns) == len(final["turns"])
        assert len(stored.decisions) == 6 + 16


def test_every_replica_tells_why_a_session_is_gone(postgres: Any,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """What one replica evicted or expired, another tells too (the reasons are rows of the
    shared database, the most recent KEEP_GONE of them)."""
    from hibridge.runtime import store

    monkeypatch.setattr(store, "KEEP_GONE", 2)
    url = postgres.database()
    a, b = SessionDB(url), SessionDB(url)
    made = []
    for k in range(4):  # a cap of one: each new session evicts the one before
        sid = f"{k:016d}"
        evicted = a.create(sid, "c", 10.0 + k, {}, {}, cap=1, per_client=1, ttl=60)
        assert evicted == ([] if k == 0 else [(made[-1], "quota")])
        made.append(sid)
    b.delete(made[-1], "expired", 20.0)
    assert [b.gone(x) for x in made] == [None, None, "quota", "expired"]  # 0, 1 pruned
    assert [a.gone(x) for x in made] == [None, None, "quota", "expired"]
    a.close()
    b.close()


def test_sockets_on_every_replica_get_every_turn(postgres: Any, det_bundle: Any) -> None:
    """Turns made through either replica (HTTP or a socket) reach the sockets of both, once,
    in order, as the same messages the replica that made them sent."""
    from websockets.sync.client import connect

    url = postgres.database()
    args = ("--db", url, "--names", "left,right")
    with Served(det_bundle.directory, *args) as a, Served(det_bundle.directory, *args) as b, \
            a.client() as ca, b.client() as cb:
        sid = ca.post("/sessions").json()["id"]
        ca.post(f"/sessions/{sid}/utterances", json={"speaker": "left", "text": "before",
                                                     "start": 0.0, "end": 1.0})
        with connect(f"ws://127.0.0.1:{a.port}/sessions/{sid}/ws") as wa, \
                connect(f"ws://127.0.0.1:{b.port}/sessions/{sid}/ws") as wb:
            snaps = [json.loads(w.recv(timeout=30)) for w in (wa, wb)]
            assert [s["type"] for s in snaps] == ["snapshot", "snapshot"]
            assert snaps[0]["turns"] == snaps[1]["turns"] and snaps[0]["turns"][0]["text"] == \
                "before"
            replies = []
            for k in range(1, 5):  # alternate replicas, as a load balancer would
                r = (ca, cb)[k % 2].post(f"/sessions/{sid}/utterances", json={
                    "speaker": ("left", "right")[k % 2], "text": f"line {k}",
                    "start": 10.0 * k, "end": 10.0 * k + 1})
                assert r.status_code == 200, r.text
                replies.append(r.json())
            wb.send(json.dumps({"type": "utterance", "speaker": "left", "text": "by socket",
                                "start": 60.0, "end": 61.0}))
            got = [[json.loads(w.recv(timeout=30)) for _ in range(5)] for w in (wa, wb)]
            assert got[0] == got[1]
            assert [m["human"]["text"] for m in got[0]] == [
                "line 1", "line 2", "line 3", "line 4", "by socket"]
            assert got[0][:4] == replies  # what each replica replied is what every socket got
            # nothing more (no duplicates from the poll)
            for w in (wa, wb):
                with pytest.raises(TimeoutError):
                    w.recv(timeout=1.0)


def test_tune_workers_share_one_postgres_study(postgres: Any, tmp_path: Path) -> None:
    import optuna

    from hibridge.data.io import write_dataset
    from hibridge.data.simulate import simulate

    data = tmp_path / "mall.csv"
    write_dataset(simulate("mall", 12, 0)[0], data)
    url = postgres.database()
    out = tmp_path / "best.yaml"
    base = [sys.executable, "-m", "hibridge.cli", "tune", str(data), "--model", "gate",
            "--folds", "2", "--max-epochs", "2", "--storage", url, "--quiet"]
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    first = subprocess.run([*base, "--trials", "4", "--workers", "2", "--out", str(out)],
                           capture_output=True, text=True, timeout=600, env=env)
    assert first.returncode == 0, first.stderr + first.stdout
    assert "4 added" in first.stdout and "4 complete" in first.stdout
    assert out.is_file() and "gate:" in out.read_text()
    joined = tmp_path / "joined.yaml"
    second = subprocess.run([*base, "--trials", "2", "--join", "--out", str(joined)],
                            capture_output=True, text=True, timeout=600, env=env)
    assert second.returncode == 0, second.stderr + second.stdout
    assert "2 added" in second.stdout and "6 complete" in second.stdout
    study = optuna.load_study(study_name="hibridge-gate", storage=url)
    numbers = sorted(t.number for t in study.trials)
    assert numbers == list(range(6))
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    rows = list(csv.DictReader((tmp_path / "joined.trials.csv").open()))
    assert sorted(int(r["number"]) for r in rows) == numbers
    # each command wrote its own params file once (no stray copies beside it)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("mall.")) == [
        "best.trials.csv", "best.yaml", "joined.trials.csv", "joined.yaml"]
