"""The HTTP + WebSocket service, through FastAPI's TestClient (no network)."""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import pytest
from _helpers_runtime import trained_bundle
from fastapi.testclient import TestClient

from hibridge import __version__
from hibridge.runtime.server import create_app


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


@pytest.fixture
def client(det_bundle: Any) -> TestClient:
    gate = copy.copy(det_bundle.gate)
    gate.threshold = 0.0  # always speak, so every response has a robot turn
    app = create_app(dataclasses.replace(det_bundle, gate=gate), names=["left", "right"],
                     scenario="mall", max_sessions=2)
    return TestClient(app)


def test_page_version_health(client: TestClient) -> None:
    r = client.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert '<script src="app.js"></script>' in r.text and "http" not in r.text.split(
        "<script")[1]  # nothing loaded from elsewhere
    js = client.get("/app.js")
    assert js.status_code == 200 and "javascript" in js.headers["content-type"]
    assert "/sessions/" in js.text and "cdn" not in js.text.lower()
    v = client.get("/version").json()
    assert v["version"] == __version__ and v["model"]["model_name"] == \
        "addressee-first-deterministic" and v["threshold"] == 0.0
    assert client.get("/health").json() == {"status": "ok", "sessions": 0}


def test_session_utterance_and_transcript(client: TestClient) -> None:
    s = client.post("/sessions", json={}).json()
    sid = s["id"]
    assert s["participants"] == ["left", "right"] and s["turns"] == []
    r = client.post(f"/sessions/{sid}/utterances",
                    json={"speaker": "left", "text": "Where is the bank?", "start": 0.0,
                          "end": 1.2})
    assert r.status_code == 200
    out = r.json()
    assert out["type"] == "outcome" and out["human"]["dialogue_act"] == "Factual Question"
    d = out["decision"]
    assert d["speak"] is True and len(d["top"]) == 3
    assert [x["probability"] for x in d["ranking"]] == sorted(
        (x["probability"] for x in d["ranking"]), reverse=True)
    assert out["robot"]["speaker"] == "robot" and out["robot"]["start"] == 3.2
    kinds = [c["kind"] for c in out["commands"]]
    assert kinds == ["light", "light", "look_at", "gesture", "say", "light"]
    got = client.get(f"/sessions/{sid}").json()
    assert [t["speaker"] for t in got["turns"]] == ["left", "robot"]
    assert got["last_decision"] == d and got["scenario"] == "mall"
    # the second request's commands are only its own
    out2 = client.post(f"/sessions/{sid}/utterances",
                       json={"speaker": "right", "text": "Thanks!"}).json()
    assert [c["kind"] for c in out2["commands"]] == ["light", "look_at", "gesture", "say",
                                                      "light"]


@pytest.mark.parametrize("body, message", [
    ({"text": "hi"}, "'speaker' must be a non-empty string"),
    ({"speaker": "left", "text": ""}, "'text' must be a non-empty string"),
    ({"speaker": "left", "text": "hi", "start": "soon"}, "'start' must be a number"),
    (["left", "hi"], "the body must be a JSON object"),
    ({"speaker": "robot", "text": "hi"}, "'robot' is the robot's name"),
])
def test_bad_utterances_are_400(client: TestClient, body: Any, message: str) -> None:
    sid = client.post("/sessions").json()["id"]
    r = client.post(f"/sessions/{sid}/utterances", json=body)
    assert r.status_code == 400 and message in r.json()["error"]


def test_errors(client: TestClient) -> None:
    r = client.get("/sessions/nope")
    assert r.status_code == 404
    assert r.json() == {"error": "no session 'nope'; create one with POST /sessions"}
    r = client.post("/sessions", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "not valid JSON" in r.json()["error"]
    r = client.post("/sessions", json={"participants": "left"})
    assert r.status_code == 400 and "participants must be a list" in r.json()["error"]
    r = client.post("/sessions", json={"participants": ["a", "b", "c", "d"]})
    assert r.status_code == 400 and "more than 3" in r.json()["error"]
    r = client.post("/sessions", json={"scenario": "zoo"})
    assert r.status_code == 400 and "unknown scenario 'zoo'" in r.json()["error"]


def test_sessions_are_bounded(client: TestClient) -> None:
    ids = [client.post("/sessions").json()["id"] for _ in range(3)]
    assert client.get("/health").json()["sessions"] == 2
    assert client.get(f"/sessions/{ids[0]}").status_code == 404  # oldest idle evicted
    assert client.get(f"/sessions/{ids[2]}").status_code == 200


def test_websocket_streams_snapshot_and_outcomes(client: TestClient) -> None:
    sid = client.post("/sessions", json={"participants": ["Alice", "Bruno"]}).json()["id"]
    with client.websocket_connect(f"/sessions/{sid}/ws") as ws:
        snap = ws.receive_json()
        assert snap["type"] == "snapshot" and snap["participants"] == ["Alice", "Bruno"]
        # a turn posted over HTTP is broadcast to the socket
        client.post(f"/sessions/{sid}/utterances", json={"speaker": "Alice", "text": "Hi!"})
        msg = ws.receive_json()
        assert msg["type"] == "outcome" and msg["human"]["text"] == "Hi!"
        # a turn sent over the socket comes back as an outcome
        ws.send_json({"type": "utterance", "speaker": "Bruno", "text": "Where is the bank?"})
        msg = ws.receive_json()
        assert msg["human"]["speaker"] == "Bruno" and msg["robot"] is not None
        ws.send_json({"type": "hello"})
        assert ws.receive_json()["type"] == "error"
    assert [t["speaker"] for t in client.get(f"/sessions/{sid}").json()["turns"]] == \
        ["Alice", "robot", "Bruno", "robot"]


def test_live_events_follow_the_silence_windows(client: TestClient) -> None:
    sid = client.post("/sessions").json()["id"]

    def ev(**body: Any) -> dict[str, Any]:
        r = client.post(f"/sessions/{sid}/events", json=body)
        assert r.status_code == 200, r.text
        return r.json()

    r = ev(event="utterance", speaker="left", text="where is", start=0.0, end=1.0)
    assert r["outcomes"] == [] and r["next_deadline"] == 3.0 and r["state"] == "human_turn"
    assert ev(event="utterance", speaker="left", text="the bank?", start=1.5,
              end=2.0)["outcomes"] == []
    assert ev(event="tick", now=3.9)["outcomes"] == []
    r = ev(event="tick", now=4.0)
    (out,) = r["outcomes"]
    assert out["human"]["text"] == "where is the bank?"
    assert out["human"]["dialogue_act"] == "Factual Question"
    assert out["robot"]["start"] == 4.0 and r["state"] == "robot_floor"
    assert r["next_deadline"] == pytest.approx(out["robot"]["end"] + 3.0)
    assert [c["kind"] for c in r["commands"]][-1] == "light"
    r = ev(event="onset", speaker="right", t=out["robot"]["end"] + 1.0)
    assert r["state"] == "human_turn" and r["next_deadline"] is None
    for body, msg in [({"event": "dance"}, "unknown event 'dance'"),
                      ({"event": "tick"}, "'now' must be a number of seconds"),
                      ({"event": "utterance", "speaker": "left", "text": "x", "start": 9},
                       "'end' must be a number of seconds")]:
        bad = client.post(f"/sessions/{sid}/events", json=body)
        assert bad.status_code == 400 and msg in bad.json()["error"]
