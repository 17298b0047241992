"""``hibridge serve`` as a lab leaves it running: sessions survive SIGKILL, the command refuses
unsafe or impossible settings before it claims to serve, and the token stays secret."""

from __future__ import annotations

import copy
import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
from _helpers_runtime import trained_bundle
from _helpers_service import ROOT, Served, free_port
from fastapi.testclient import TestClient

from hibridge.cli import main
from hibridge.errors import ConfigError
from hibridge.runtime.server import create_app

LINES = [("left", "Hello robot!"), ("right", "Where is the pharmacy?"),
         ("left", "And a cafe?"), ("right", "Thanks a lot."), ("left", "Goodbye then")]


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def _strip(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k not in ("latency_ms", "explanation_ms")}


def _say(c: Any, sid: str, k: int, who: str, text: str) -> dict[str, Any]:
    r = c.post(f"/sessions/{sid}/utterances",
               json={"speaker": who, "text": text, "start": 10.0 * k, "end": 10.0 * k + 1.5})
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.slow
def test_sigkill_and_restart_keep_every_acknowledged_turn(det_bundle: Any,
                                                          tmp_path: Path) -> None:
    db = tmp_path / "sessions.sqlite"
    args = ("--names", "left,right", "--db", str(db))
    reference = TestClient(create_app(copy.copy(det_bundle), names=["left", "right"]))
    ref_sid = reference.post("/sessions").json()["id"]
    with Served(det_bundle.directory, *args) as first:
        with first.client() as c:
            sid = c.post("/sessions").json()["id"]
            for k, (who, text) in enumerate(LINES[:4]):
                out, ref = _say(c, sid, k, who, text), _say(reference, ref_sid, k, who, text)
                assert _strip(out["decision"]) == _strip(ref["decision"])
            # a live utterance inside the robot's floor window: pending when killed
            t0 = c.get(f"/sessions/{sid}").json()["turns"][-1]["end"] + 0.5
            live = c.post(f"/sessions/{sid}/events", json={
                "event": "utterance", "speaker": "left", "text": "one more", "start": t0,
                "end": t0 + 1})
            assert live.status_code == 200 and live.json()["outcomes"] == []
            before = c.get(f"/sessions/{sid}").json()
        first.kill()  # SIGKILL: no shutdown hook runs
    reference.post(f"/sessions/{ref_sid}/events", json={
        "event": "utterance", "speaker": "left", "text": "one more", "start": t0,
        "end": t0 + 1})
    with Served(det_bundle.directory, *args) as second, second.client() as c:
        after = c.get(f"/sessions/{sid}").json()
        assert after == before
        ref_state = reference.get(f"/sessions/{ref_sid}").json()
        assert [(t["speaker"], t["text"], t["start"]) for t in after["turns"]] == \
            [(t["speaker"], t["text"], t["start"]) for t in ref_state["turns"]]
        assert len(after["history"]) == 4 and after["turn_taking"]["state"] == "human_turn"
        # the session continues with the same state: the pending live turn, then a new one
        tick = c.post(f"/sessions/{sid}/events", json={"event": "tick", "now": t0 + 3.5}).json()
        ref_tick = reference.post(f"/sessions/{ref_sid}/events",
                                  json={"event": "tick", "now": t0 + 3.5}).json()
        assert [o["human"]["text"] for o in tick["outcomes"]] == ["one more"]
        assert [_strip(o["decision"]) for o in tick["outcomes"]] == \
            [_strip(o["decision"]) for o in ref_tick["outcomes"]]
        assert [o["robot"] for o in tick["outcomes"]] == \
            [o["robot"] for o in ref_tick["outcomes"]]
        nxt = _say(c, sid, 9, *LINES[4])
        ref = _say(reference, ref_sid, 9, *LINES[4])
        assert _strip(nxt["decision"]) == _strip(ref["decision"])
        assert nxt["robot"] == ref["robot"]
        assert nxt["decision"]["after_turn"] == len(after["turns"]) + 1 + len(
            [o for o in tick["outcomes"] if o["robot"]]) + 1


def test_default_database_lives_beside_the_bundle(tmp_path: Path) -> None:
    from hibridge.runtime.store import database_url

    bundle = tmp_path / "lab" / "bundle"
    bundle.mkdir(parents=True)
    assert database_url(None, bundle) == \
        f"sqlite:///{(tmp_path / 'lab' / 'hibridge-sessions.sqlite').resolve()}"
    assert database_url("postgresql://u:p@h/db") in ("postgresql://u:p@h/db",
                                                      "postgresql+psycopg://u:p@h/db")
    assert database_url("sqlite:///x.db") == "sqlite:///x.db"
    with pytest.raises(ConfigError, match="directory .* does not exist") as e:
        database_url(str(tmp_path / "nope" / "x.sqlite"))
    assert str(e.value) == (f"--db {tmp_path / 'nope' / 'x.sqlite'}: directory "
                            f"{tmp_path / 'nope'} does not exist")


def test_serve_refuses_unsafe_settings(det_bundle: Any, capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("HIBRIDGE_TOKEN", raising=False)
    rc = main(["serve", str(det_bundle.directory), "--host", "0.0.0.0", "--db",
               str(tmp_path / "s.sqlite")])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 1 and "--host 0.0.0.0 exposes the service beyond this machine" in err
    assert "serving" not in err
    # an address that cannot be one is said to be that, not that it lacks a token
    rc = main(["serve", str(det_bundle.directory), "--host", "999.1.1.1", "--db",
               str(tmp_path / "s.sqlite")])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 1 and err == ("error: --host 999.1.1.1 is not an IP address; give one of this "
                               "machine's addresses (127.0.0.1 for this machine only, 0.0.0.0 "
                               "for every interface) or a host name")
    rc = main(["serve", str(det_bundle.directory), "--db", "mysql+nodriver://x/y"])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 1 and "--db mysql+nodriver://x/y" in err and "serving" not in err
    rc = main(["serve", str(det_bundle.directory), "--db", "postgresql://u:hunter2@127.0.0.1:"
               f"{free_port()}/db"])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 1 and "cannot open the session database" in err and "hunter2" not in err


def test_port_in_use_fails_before_saying_serving(det_bundle: Any, tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "hibridge.cli", "serve",
                            str(det_bundle.directory), "--port", str(port), "--db",
                            str(tmp_path / "s.sqlite")], capture_output=True, text=True,
                           timeout=120, env={"PYTHONPATH": str(ROOT / "src"),
                                             "PATH": "/usr/bin:/bin"})
    assert r.returncode == 1
    assert f"cannot listen on 127.0.0.1:{port}" in r.stderr and "serving" not in r.stderr


@pytest.mark.slow
def test_token_from_the_environment_never_appears(det_bundle: Any, tmp_path: Path) -> None:
    secret = "tok-" + "9" * 20
    with Served(det_bundle.directory, "--host", "127.0.0.1", "--db",
                str(tmp_path / "s.sqlite"), env={"HIBRIDGE_TOKEN": secret},
                token=secret) as s:
        assert httpx.get(s.base + "/health").status_code == 401
        with s.client() as c:
            sid = c.post("/sessions", json={"participants": ["a"]}).json()["id"]
            bodies = [c.get(p).text for p in ("/health", "/version", f"/sessions/{sid}",
                                              "/openapi.json")]
            bodies.append(httpx.get(s.base + f"/sessions/{sid}?token=wrong").text)
        s.kill()
    assert all(secret not in b for b in bodies) and secret not in s.output
    assert "?token=…" in s.output


def test_served_without_a_token_answers_only_to_this_machines_names(det_bundle: Any,
                                                                   tmp_path: Path) -> None:
    """The real server: a rebound name is refused (HTTP and socket); a frame past the body
    limit gets an error frame and the socket keeps working (uvicorn's own limit is higher)."""
    from websockets.sync.client import connect

    with Served(det_bundle.directory, "--db", str(tmp_path / "s.sqlite")) as s, \
            s.client() as c:
        sid = c.post("/sessions", json={"participants": ["a"]}).json()["id"]
        r = c.get(f"/sessions/{sid}", headers={"Host": f"rebound.example:{s.port}"})
        assert r.status_code == 403 and "Host header" in r.json()["error"]
        url = f"ws://127.0.0.1:{s.port}/sessions/{sid}/ws"
        rebound = socket.create_connection(("127.0.0.1", s.port))  # a name for 127.0.0.1
        with connect(f"ws://rebound.example:{s.port}/sessions/{sid}/ws", sock=rebound) as ws:
            with pytest.raises(Exception) as closed:  # noqa: B017 - websockets' own type
                ws.recv(timeout=10)
        assert closed.value.rcvd.code == 4403  # type: ignore[attr-defined]
        with connect(url, max_size=None) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "snapshot"
            ws.send("[" * 100_000)
            assert "larger than 65536 bytes" in json.loads(ws.recv(timeout=10))["error"]
            ws.send(json.dumps({"type": "utterance", "speaker": "a", "text": "hello"}))
            assert json.loads(ws.recv(timeout=20))["type"] == "outcome"


def test_a_rebuilt_session_has_the_live_state_features_and_decisions(det_bundle: Any,
                                                                     tmp_path: Path) -> None:
    """A restart (a second app on the same database) rebuilds the session with the features,
    the turn taker AND the template rotation of the live one, so it goes on deciding and
    speaking exactly as a never-restarted session: the robot's sentences rotate, and the
    next sentence's duration feeds the features."""
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    live = create_app(copy.copy(det_bundle), names=["left", "right"], db=url)
    reference = create_app(copy.copy(det_bundle), names=["left", "right"])
    cl, cr = TestClient(live), TestClient(reference)
    sid, ref_sid = cl.post("/sessions").json()["id"], cr.post("/sessions").json()["id"]
    for k in range(6):
        who, text = LINES[k % 4]
        assert _strip(_say(cl, sid, k, who, text)["decision"]) == \
            _strip(_say(cr, ref_sid, k, who, text)["decision"])
    before = live.state.store.get(sid).manager
    assert before.generator.state()["next"], "the robot spoke: the rotation moved"
    restarted = create_app(copy.copy(det_bundle), names=["left", "right"], db=url)
    after = restarted.state.store.get(sid).manager
    assert after is not before
    assert after.generator.state() == before.generator.state()
    assert (after.session.state.features() == before.session.state.features()).all()
    with TestClient(restarted) as c2:
        for k in range(6, 10):
            who, text = LINES[k % 4]
            got, ref = _say(c2, sid, k, who, text), _say(cr, ref_sid, k, who, text)
            assert _strip(got["decision"]) == _strip(ref["decision"])
            assert got["robot"] == ref["robot"]
    spoken = [t["text"] for t in cr.get(f"/sessions/{ref_sid}").json()["turns"]
              if t["speaker"] == "robot"]
    assert len(spoken) >= 2
