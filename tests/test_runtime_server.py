"""The HTTP + WebSocket service, through FastAPI's TestClient (no network): endpoints,
validation before state, durability across app instances, LRU cap / TTL / quotas, token,
Origin and size limits."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import trained_bundle, with_threshold
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from hibridge import __version__
from hibridge.runtime.server import MAX_TEXT_CHARS, create_app, loopback_hosts
from hibridge.runtime.store import SessionDB
from hibridge.runtime.turn_taking import ONSET_HOLD


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


@pytest.fixture(scope="session")
def speaking_bundle(det_bundle: Any) -> Any:
    return with_threshold(det_bundle, 0.0)  # always speak: every response has a robot turn


@pytest.fixture
def client(speaking_bundle: Any) -> TestClient:
    app = create_app(speaking_bundle, names=["left", "right"], scenario="mall", max_sessions=2)
    return TestClient(app)


def _features(client: TestClient, sid: str) -> np.ndarray:
    entry = client.app.state.store.get(sid)  # type: ignore[attr-defined]
    return entry.manager.session.state.features().copy()


def test_page_version_health(client: TestClient) -> None:
    r = client.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    script = r.text.split("<script>")[1]
    assert "/sessions/" in script and "http://" not in script and "https://" not in script
    js = client.get("/app.js")
    assert js.status_code == 200 and "javascript" in js.headers["content-type"]
    assert "/sessions/" in js.text and "cdn" not in js.text.lower()
    v = client.get("/version").json()
    assert v["version"] == __version__ and v["model"]["model_name"] == \
        "addressee-first-deterministic" and v["threshold"] == 0.0
    assert client.get("/health").json() == {
        "status": "ok", "sessions": 0, "max_sessions": 2, "max_sessions_per_client": 2,
        "session_ttl_s": 3600.0, "database": "sqlite"}


def test_openapi_documents_bodies_and_responses(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/sessions/{sid}/utterances"]["post"]
    ref = post["requestBody"]["content"]["application/json"]["schema"]["$ref"]
    assert ref.endswith("/UtteranceIn")
    schemas = spec["components"]["schemas"]
    assert {"speaker", "text", "start", "end"} <= set(schemas["UtteranceIn"]["properties"])
    assert schemas["UtteranceIn"]["properties"]["text"]["description"].startswith("What was")
    assert post["responses"]["200"]["content"]["application/json"]["schema"]["$ref"] \
        .endswith("/OutcomeOut")
    assert "413" in post["responses"] and "p_speak" in schemas["DecisionOut"]["properties"]
    ev = spec["paths"]["/sessions/{sid}/events"]["post"]["requestBody"]
    assert "oneOf" in str(ev) or "discriminator" in str(spec["components"])
    # every operation says what it is for; the socket, which OpenAPI cannot describe, is in
    # the API's description with the close codes the server really sends
    ops = {(m, path): op for path, item in spec["paths"].items() for m, op in item.items()}
    assert len(ops) == 7 and all(len(op.get("description", "")) > 60 for op in ops.values())
    desc = spec["info"]["description"]
    assert "/sessions/{sid}/ws" in desc and '"type": "snapshot"' in desc
    import inspect

    from hibridge.runtime import server

    code = inspect.getsource(server)
    for close in ("4401", "4403", "4404", "4410", "4429"):
        assert close in desc and code.count(close) >= 2, close
    # the status codes are those the server sends: never FastAPI's 422 (a 400 here), and
    # the export's 409; the limits the server checks are in the schema
    assert "422" not in json.dumps(spec["paths"]) and "HTTPValidationError" not in schemas
    exp = spec["paths"]["/sessions/{sid}/export"]["get"]["responses"]
    assert exp["200"]["content"]["application/json"]["schema"]["$ref"].endswith("/ExportOut")
    assert "409" in exp and set(schemas["ExportOut"]["properties"]) == {
        "conversation_id", "format", "table", "decisions"}
    assert schemas["UtteranceIn"]["properties"]["text"]["maxLength"] == 2000
    assert schemas["UtteranceIn"]["properties"]["speaker"]["maxLength"] == 64
    participants = schemas["NewSessionIn"]["properties"]["participants"]
    assert participants["uniqueItems"] is True  # (it applies to the list of the anyOf)
    assert participants["anyOf"][0]["maxItems"] == 3
    sid = client.post("/sessions", json={"participants": ["a"]}).json()["id"]
    r = client.get(f"/sessions/{sid}/export?format=xml")
    assert r.status_code == 400 and "'format'" in r.json()["error"]
    assert client.get(f"/sessions/{sid}/export").status_code == 409


def test_session_utterance_and_transcript(client: TestClient) -> None:
    s = client.post("/sessions", json={}).json()
    sid = s["id"]
    assert s["participants"] == ["left", "right"] and s["turns"] == [] and s["history"] == []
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
    out2 = client.post(f"/sessions/{sid}/utterances",
                       json={"speaker": "right", "text": "Thanks!"}).json()
    assert [c["kind"] for c in out2["commands"]] == ["light", "look_at", "gesture", "say",
                                                      "light"]
    assert client.get(f"/sessions/{sid}").json()["history"] == [d, out2["decision"]]


def test_an_empty_participant_list_declares_nobody(speaking_bundle: Any,
                                                   tmp_path: Path) -> None:
    """{"participants": []} is nobody declared in advance, not the --names (a missing field
    is), and stays so after a restart (the session is rebuilt from the database)."""
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    c = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    empty = c.post("/sessions", json={"participants": []}).json()
    assert empty["participants"] == []
    assert c.post("/sessions", json={}).json()["participants"] == ["left", "right"]
    assert c.post("/sessions").json()["participants"] == ["left", "right"]
    sid = empty["id"]
    r = c.post(f"/sessions/{sid}/utterances", json={"speaker": "carol", "text": "hi"})
    assert r.status_code == 200
    again = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    assert again.get(f"/sessions/{sid}").json()["participants"] == ["carol"]
    schema = c.get("/openapi.json").json()["components"]["schemas"]["NewSessionIn"]
    assert "[] : nobody declared" in schema["properties"]["participants"]["description"]


def test_a_stored_session_this_version_cannot_take_is_a_409_not_the_clients_fault(
        speaking_bundle: Any, tmp_path: Path) -> None:
    """Names an earlier version stored may be one person now (it kept a zero-width space in
    "\u200bleft"): a GET of that session answers 409 naming the stored session, not a 400
    blaming the request, and the stored row is left as it was."""
    import sqlalchemy as sa

    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    c = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    sid = c.post("/sessions").json()["id"]
    engine = sa.create_engine(url)
    with engine.begin() as conn:  # as the earlier version stored it
        cfg = json.loads(conn.execute(sa.text("SELECT config FROM hibridge_sessions WHERE "
                                              "id = :i"), {"i": sid}).scalar_one())
        cfg["participants"] = ["left", "\u200bleft"]
        conn.execute(sa.text("UPDATE hibridge_sessions SET config = :c WHERE id = :i"),
                     {"c": json.dumps(cfg), "i": sid})
    again = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    r = again.get(f"/sessions/{sid}")
    assert r.status_code == 409
    assert r.json()["error"].startswith(f"session {sid!r} was stored by an earlier hibridge "
                                        "with participants this version cannot take")
    with engine.begin() as conn:
        kept = conn.execute(sa.text("SELECT config FROM hibridge_sessions WHERE id = :i"),
                            {"i": sid}).scalar_one()
    assert json.loads(kept)["participants"] == ["left", "\u200bleft"]


@pytest.mark.parametrize("body, status, message", [
    ({"text": "hi"}, 400, "'speaker' must be a non-empty string"),
    ({"speaker": "left", "text": ""}, 400, "'text' must be a non-empty string"),
    ({"speaker": "left", "text": "  "}, 400, "'text' must be a non-empty string"),
    ({"speaker": "left", "text": "hi", "start": "soon"}, 400, "'start' must be a number"),
    (["left", "hi"], 400, "the body must be a JSON object"),
    ({"speaker": "robot", "text": "hi"}, 400, "'robot' is the robot's name"),
    ({"speaker": "ALL", "text": "hi"}, 400, "other than ALL"),
    ({"speaker": "left", "text": "x", "start": 1e300, "end": 1e300}, 400,
     "'start' must be a number of seconds between 0 and 1e+10"),
    ({"speaker": "left", "text": "x", "start": -1}, 400, "'start' must be a number"),
    ({"speaker": "left", "text": "x", "start": 5, "end": 4}, 400, "'end' is before 'start'"),
    ({"speaker": "left", "text": "bad \ud800"}, 400, "not valid unicode"),
    ({"speaker": "l\ud800", "text": "hi"}, 400, "not valid unicode"),
    ({"speaker": "left", "text": "x" * (MAX_TEXT_CHARS + 1)}, 413, "longer than 2000"),
    ({"speaker": "x" * 65, "text": "hi"}, 400, "longer than 64"),
    ({"speaker": "carol", "text": "hi", "mood": "happy"}, 400,
     "unknown field 'mood'; accepted fields: speaker, text, start, end"),
    ({"speaker": "carol", "text": "hi", "start": True}, 400, "'start' must be a number"),
    ({"speaker": "le\u0000ft", "text": "hi"}, 400,
     "'speaker' has the control character U+0000 at character 3; remove it (names must be "
     "printable)"),
    ({"speaker": "left", "text": "a\u0000b"}, 400,
     "'text' has the control character U+0000 at character 2; remove it (of the control "
     "characters only tabs and line breaks may be in a text)"),
    ({"speaker": "left", "text": "a\u009bb"}, 400, "the control character U+009B"),
    ({"speaker": "left", "text": "a\u007fb"}, 400, "the control character U+007F"),
])
def test_bad_utterances_leave_the_session_as_it_was(client: TestClient, body: Any, status: int,
                                                    message: str) -> None:
    sid = client.post("/sessions").json()["id"]
    client.post(f"/sessions/{sid}/utterances", json={"speaker": "left", "text": "hello",
                                                     "start": 0, "end": 1})
    before, feats = client.get(f"/sessions/{sid}").json(), _features(client, sid)
    r = client.post(f"/sessions/{sid}/utterances", content=json.dumps(body),
                    headers={"content-type": "application/json"})  # \ud800 escaped
    assert r.status_code == status and message in r.json()["error"], r.text
    assert client.get(f"/sessions/{sid}").json() == before
    assert np.array_equal(_features(client, sid), feats)
    ok = client.post(f"/sessions/{sid}/utterances", json={"speaker": "right", "text": "ok"})
    assert ok.status_code == 200 and ok.json()["decision"]["after_turn"] == 3


@pytest.mark.parametrize("raw, message", [
    (b'{"speaker": "left", "text": "x", "start": 1' + b"0" * 400 + b"}", "'start' must be"),
    (b'{"speaker": "left", "text": "x", "start": 1' + b"0" * 5000 + b"}",
     "the body is not valid JSON (a number has more than 4300 digits)"),
    (b"[" * 30_000 + b"]" * 30_000, "not valid JSON"),
    (b'{"speaker": "left", "text": "x", "start": NaN}', "'start' must be"),
    (b'{"speaker": "left", "text": "x", "start": 1e400}', "'start' must be"),
    (b"\xff\xfe{", "not valid JSON"),
    (b"\xc3(", "the body is not valid JSON: it is not UTF-8 text (byte 1 cannot be read)"),
    (b'{"speaker": "left", "text": "bad \\ud800"}', "not valid unicode"),
])
def test_hostile_bodies_are_400_never_500(client: TestClient, raw: bytes, message: str) -> None:
    sid = client.post("/sessions").json()["id"]
    r = client.post(f"/sessions/{sid}/utterances", content=raw,
                    headers={"content-type": "application/json"})
    assert r.status_code == 400 and message in r.json()["error"], r.text
    assert client.get(f"/sessions/{sid}").json()["turns"] == []


def test_fourth_person_and_time_order_rejected_before_state(client: TestClient) -> None:
    sid = client.post("/sessions", json={"participants": ["a", "b", "c"]}).json()["id"]
    assert client.post(f"/sessions/{sid}/utterances",
                       json={"speaker": "a", "text": "hi", "start": 10, "end": 11}
                       ).status_code == 200
    before = client.get(f"/sessions/{sid}").json()
    r = client.post(f"/sessions/{sid}/utterances", json={"speaker": "d", "text": "me too"})
    assert r.status_code == 400 and "d would make more than 3 people" in r.json()["error"]
    r = client.post(f"/sessions/{sid}/utterances",
                    json={"speaker": "b", "text": "earlier", "start": 1, "end": 2})
    assert r.status_code == 400 and "turns must arrive in time order" in r.json()["error"]
    assert client.get(f"/sessions/{sid}").json() == before


def test_a_turn_before_the_robots_reply_says_how_to_avoid_it(speaking_bundle: Any) -> None:
    """A complete turn that started in the gap before the robot's reply (placed 2 s after the
    last turn's end) is refused for time order; the message says the onset event avoids it."""
    c = TestClient(create_app(speaking_bundle, names=["left", "right"], explain=False))
    sid = c.post("/sessions").json()["id"]
    r = c.post(f"/sessions/{sid}/utterances",
               json={"speaker": "left", "text": "Where is the pharmacy?", "start": 0, "end": 2})
    turns = c.get(f"/sessions/{sid}").json()["turns"]
    if turns[-1]["speaker"] != "robot":
        pytest.skip("this bundle stayed silent here")
    reply = turns[-1]["start"]
    r = c.post(f"/sessions/{sid}/utterances",
               json={"speaker": "right", "text": "thanks", "start": reply - 0.5,
                     "end": reply + 1})
    assert r.status_code == 400
    assert r.json()["error"].endswith(
        f"turns must arrive in time order (that turn is the robot's reply, placed at "
        f"{reply:g} s: report a voice onset as soon as someone starts to speak, "
        "speech_started or the service's onset event, and the robot holds its reply while "
        "they speak)")
    assert c.get(f"/sessions/{sid}").json()["turns"] == turns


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
    r = client.post("/sessions", json={"participants": ["a", "a"]})
    assert r.status_code == 400 and "distinct" in r.json()["error"]
    r = client.post("/sessions", json={"scenario": "zoo"})
    assert r.status_code == 400 and "unknown scenario 'zoo'" in r.json()["error"]
    r = client.post("/sessions", json={"participants": ["a\u0000b"]})
    assert r.status_code == 400 and r.json() == {
        "error": "'participants' has the control character U+0000 at character 2; remove it "
                 "(names must be printable)"}
    r = client.post("/sessions", json={"names": ["a"]})
    assert r.status_code == 400 and r.json() == {
        "error": "unknown field 'names'; accepted fields: participants, scenario"}
    assert client.get("/nowhere").json() == {"error": "Not Found"}
    assert client.get("/health").json()["sessions"] == 0


def test_cap_evicts_the_least_recently_used(client: TestClient) -> None:
    a, b = (client.post("/sessions").json()["id"] for _ in range(2))
    client.post(f"/sessions/{a}/utterances", json={"speaker": "left", "text": "hi"})
    c = client.post("/sessions").json()["id"]  # b is the least recently used, not a
    assert client.get("/health").json()["sessions"] == 2
    assert client.get(f"/sessions/{b}").status_code == 404
    assert client.get(f"/sessions/{a}").status_code == 200
    d = client.post("/sessions").json()["id"]  # c now least recently used (a was just read)
    assert client.get(f"/sessions/{c}").status_code == 404
    assert {client.get(f"/sessions/{x}").status_code for x in (a, d)} == {200}


def test_an_evicted_session_is_told_why_it_is_gone(speaking_bundle: Any, tmp_path: Path
                                                  ) -> None:
    """An evicted id got the 404 of an id that never existed; it is told why (404, as an
    expired one), by the cap or the client's quota, and eviction dropped it from the
    database too."""
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    c = TestClient(create_app(speaking_bundle, names=["left"], max_sessions=2, db=url))
    a = c.post("/sessions").json()["id"]
    c.post(f"/sessions/{a}/utterances", json={"speaker": "left", "text": "hi"})
    b, _ = (c.post("/sessions").json()["id"] for _ in range(2))
    r = c.get(f"/sessions/{a}")
    assert r.status_code == 404 and r.json() == {
        "error": f"session {a!r} was evicted to make room: the server keeps at most 2 "
                 f"sessions (--max-sessions); create a new one with POST /sessions"}
    assert SessionDB(url).load(a) is None  # its turns and decisions went with it
    posted = c.post(f"/sessions/{a}/utterances", json={"speaker": "left", "text": "hi"})
    assert posted.status_code == 404 and posted.json() == r.json()
    with c.websocket_connect(f"/sessions/{a}/ws") as ws:
        with pytest.raises(WebSocketDisconnect) as refused:
            ws.receive_json()
    assert refused.value.code == 4404 and refused.value.reason.startswith(
        f"session {a!r} was evicted to make room")
    never = c.get("/sessions/0123456789abcdef")
    assert never.json() == {"error": "no session '0123456789abcdef'; create one with "
                                     "POST /sessions"}
    q = TestClient(create_app(speaking_bundle, names=["left"], max_sessions=4,
                              max_sessions_per_client=1))
    first = q.post("/sessions").json()["id"]
    q.post("/sessions")
    assert q.get(f"/sessions/{first}").json()["error"] == (
        f"session {first!r} was evicted to make room: one client keeps at most 1 sessions "
        f"(--max-sessions-per-client); create a new one with POST /sessions")


def test_a_new_app_on_the_same_database_tells_why_a_session_is_gone(
        speaking_bundle: Any, tmp_path: Path) -> None:
    """The reason was remembered per process: after a restart (or on another replica) an
    evicted or expired id was told "no session". The database keeps it now."""
    now = [1000.0]
    url = f"sqlite:///{tmp_path / 's.sqlite'}"

    def app() -> TestClient:
        return TestClient(create_app(speaking_bundle, names=["left"], max_sessions=2, db=url,
                                     session_ttl=60, clock=lambda: now[0]))

    first = app()
    a, b, c = [], [], []
    for ids in (a, b, c):  # c evicts a, the least recently used
        ids.append(first.post("/sessions").json()["id"])
        now[0] += 1
    (a,), (b,), (c,) = a, b, c
    now[0] += 60  # b, then c, idle past the TTL
    expired = first.get(f"/sessions/{b}")
    told = {sid: first.get(f"/sessions/{sid}") for sid in (a, b)}
    assert expired.json() == told[b].json() == {
        "error": f"session {b!r} expired after 60 s idle; create a new one with POST /sessions"}
    assert told[a].json() == {
        "error": f"session {a!r} was evicted to make room: the server keeps at most 2 "
                 f"sessions (--max-sessions); create a new one with POST /sessions"}
    again = app()  # a restarted server (or another replica) on the same database
    for sid, r in told.items():
        after = again.get(f"/sessions/{sid}")
        assert (after.status_code, after.json()) == (404, r.json())
    assert first.get(f"/sessions/{c}").status_code == 404  # expired, told by one app ...
    assert "expired after 60 s idle" in again.get(f"/sessions/{c}").json()["error"]  # ... both


def test_the_reasons_kept_are_the_most_recent(speaking_bundle: Any, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the last KEEP_GONE closed ids keep their reason (pruned as new ones come); an
    older one is told what an id that never existed is."""
    from sqlalchemy import select

    from hibridge.runtime import store

    monkeypatch.setattr(store, "KEEP_GONE", 3)
    now = [1000.0]
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    c = TestClient(create_app(speaking_bundle, names=["left"], max_sessions=1, db=url,
                              clock=lambda: now[0]))
    ids = []
    for _ in range(6):  # each new session evicts the one before
        ids.append(c.post("/sessions").json()["id"])
        now[0] += 1
    db = SessionDB(url)
    with db.engine.connect() as conn:
        kept = [r[0] for r in conn.execute(select(store.gone_table.c.id)
                                           .order_by(store.gone_table.c.at))]
    assert kept == ids[2:5]  # ids[5] is live; ids[0] and ids[1] were pruned
    assert [db.gone(x) for x in ids] == [None, None, "quota", "quota", "quota", None]  # = cap
    assert c.get(f"/sessions/{ids[1]}").json() == {
        "error": f"no session {ids[1]!r}; create one with POST /sessions"}
    assert "evicted to make room" in c.get(f"/sessions/{ids[2]}").json()["error"]


def test_a_database_of_an_earlier_version_opens_and_gains_the_gone_table(
        tmp_path: Path) -> None:
    """A database made before ``hibridge_gone`` existed keeps its sessions and gets the
    table (``create_all`` adds missing tables, leaves the others)."""
    from sqlalchemy import create_engine, insert, inspect

    from hibridge.runtime import store

    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    engine = create_engine(url)
    old = [t for t in store._metadata.sorted_tables if t is not store.gone_table]
    store._metadata.create_all(engine, tables=old)
    with engine.begin() as conn:
        conn.execute(insert(store.sessions_table).values(
            id="a" * 16, client="c", created=1.0, last_used=2.0, version=0,
            config='{"participants": ["left"], "scenario": null}', turn_taking="{}"))
    assert "hibridge_gone" not in inspect(engine).get_table_names()
    engine.dispose()
    db = SessionDB(url)
    assert "hibridge_gone" in inspect(db.engine).get_table_names()
    loaded = db.load("a" * 16)
    assert loaded is not None and loaded.config["participants"] == ["left"]
    assert db.gone("a" * 16) is None
    db.delete("a" * 16, "expired", 3.0)
    assert (db.load("a" * 16), db.gone("a" * 16)) == (None, "expired")


def test_one_client_cannot_evict_another(speaking_bundle: Any) -> None:
    app = create_app(speaking_bundle, names=["left"], max_sessions=4,
                     max_sessions_per_client=2)
    alice = TestClient(app, client=("10.0.0.1", 1000))
    mallory = TestClient(app, client=("10.0.0.2", 1000))
    mine = [alice.post("/sessions").json()["id"] for _ in range(2)]
    theirs = [mallory.post("/sessions").json()["id"] for _ in range(20)]
    assert all(alice.get(f"/sessions/{s}").status_code == 200 for s in mine)
    assert [mallory.get(f"/sessions/{s}").status_code for s in theirs[-2:]] == [200, 200]
    assert mallory.get(f"/sessions/{theirs[0]}").status_code == 404
    assert alice.get("/health").json()["sessions"] == 4


def test_idle_sessions_expire(speaking_bundle: Any) -> None:
    now = [1000.0]
    app = create_app(speaking_bundle, names=["left"], session_ttl=60, clock=lambda: now[0])
    c = TestClient(app)
    old, kept = c.post("/sessions").json()["id"], c.post("/sessions").json()["id"]
    now[0] += 50
    assert c.get(f"/sessions/{kept}").status_code == 200  # a read is a use
    now[0] += 20
    assert c.get("/health").json()["sessions"] == 1  # old expired, not swept yet
    r = c.get(f"/sessions/{old}")
    assert r.status_code == 404 and "expired after 60 s idle" in r.json()["error"]
    assert c.get(f"/sessions/{old}").json() == r.json()  # also once it is deleted
    assert c.get(f"/sessions/{kept}").status_code == 200
    assert c.get("/health").json()["session_ttl_s"] == 60
    now[0] += 61  # kept expires too, and a new session sweeps it from the database
    assert c.get("/health").json()["sessions"] == 0
    c.post("/sessions")
    assert c.get(f"/sessions/{kept}").json()["error"] == (
        f"session {kept!r} expired after 60 s idle; create a new one with POST /sessions")


def test_sessions_survive_a_new_app_on_the_same_database(speaking_bundle: Any,
                                                          tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    first = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    sid = first.post("/sessions").json()["id"]
    for k, (who, text) in enumerate([("left", "Where is the bank?"), ("right", "Thanks!"),
                                     ("left", "And the pharmacy?")]):
        first.post(f"/sessions/{sid}/utterances",
                   json={"speaker": who, "text": text, "start": 10.0 * k, "end": 10.0 * k + 1})
    first.post(f"/sessions/{sid}/events", json={"event": "utterance", "speaker": "right",
                                                "text": "hm", "start": 24.5, "end": 25})
    before, feats = first.get(f"/sessions/{sid}").json(), _features(first, sid)
    second = TestClient(create_app(speaking_bundle, names=["somebody"], db=url))
    assert second.get(f"/sessions/{sid}").json() == before
    assert np.array_equal(_features(second, sid), feats)
    # the pending live utterance survived too: a tick closes it
    r = second.post(f"/sessions/{sid}/events", json={"event": "tick", "now": 27.5}).json()
    assert [o["human"]["text"] for o in r["outcomes"]] == ["hm"]
    # and the first app, now stale, catches up from the database before it writes
    out = first.post(f"/sessions/{sid}/utterances", json={"speaker": "left", "text": "ok"})
    assert out.json()["decision"]["after_turn"] == len(before["turns"]) + 3
    assert first.get(f"/sessions/{sid}").json() == second.get(f"/sessions/{sid}").json()
    assert len(SessionDB(url).load(sid).turns) == len(before["turns"]) + 4


def test_websocket_streams_and_survives_bad_frames(client: TestClient) -> None:
    sid = client.post("/sessions", json={"participants": ["Alice", "Bruno"]}).json()["id"]
    with client.websocket_connect(f"/sessions/{sid}/ws") as ws:
        snap = ws.receive_json()
        assert snap["type"] == "snapshot" and snap["participants"] == ["Alice", "Bruno"]
        client.post(f"/sessions/{sid}/utterances", json={"speaker": "Alice", "text": "Hi!"})
        msg = ws.receive_json()
        assert msg["type"] == "outcome" and msg["human"]["text"] == "Hi!"
        for bad, message in [('{"type": "hello"}', "send {\"type\": \"utterance\""),
                             ("not json", "not valid JSON"),
                             ("[" * 50_000, "nested too deeply"),
                             ("[" * 100_000, "larger than 65536 bytes"),
                             # 30,000 characters, 90,000 bytes: the limit is in bytes, as HTTP's
                             ('"' + "\u20ac" * 30_000 + '"', "larger than 65536 bytes"),
                             ('{"type": "utterance", "speaker": "Bruno", "text": "x\\ud800"}',
                              "not valid unicode"),
                             ('{"type": "utterance", "speaker": "Bruno", "text": "x", '
                              '"start": 1' + "0" * 400 + "}", "'start' must be"),
                             ('{"type": "utterance", "speaker": "Bruno", "text": "x", '
                              '"start": 1' + "0" * 5000 + "}",
                              "the message is not valid JSON (a number has more than 4300 digits)"),
                             ('{"type": "utterance", "speaker": "Carl", "text": "x", '
                              '"start": 0.1}', "time order"),
                             ('{"type": "utterance", "speaker": "Bruno", "text": "x", "to": 1}',
                              "unknown field 'to'; accepted fields: speaker, text, start, "
                              "end")]:
            ws.send_text(bad)
            err = ws.receive_json()
            assert err["type"] == "error" and message in err["error"], (bad[:40], err)
        ws.send_bytes(b"\x00\x01")
        assert "binary frames are not accepted" in ws.receive_json()["error"]
        ws.send_json({"type": "utterance", "speaker": "Bruno", "text": "Where is the bank?"})
        msg = ws.receive_json()
        assert msg["human"]["speaker"] == "Bruno" and msg["robot"] is not None
    assert [t["speaker"] for t in client.get(f"/sessions/{sid}").json()["turns"]] == \
        ["Alice", "robot", "Bruno", "robot"]


def test_a_json_problem_is_in_the_clients_terms_and_never_cut_inside_a_word() -> None:
    import json

    from hibridge.runtime.server import _json_problem

    try:
        json.loads('{"start": 1' + "0" * 5000 + "}")
    except ValueError as e:
        text = _json_problem(e, "message")
    assert text == "the message is not valid JSON (a number has more than 4300 digits)"
    assert "set_int_max_str_digits" not in text
    long = ValueError("word " * 60)
    text = _json_problem(long, "message")
    assert text.startswith("the message is not valid JSON (word word")
    assert text.endswith("word ...)") and len(text) < 170


def test_an_evicted_session_tells_its_socket_and_closes_it(speaking_bundle: Any) -> None:
    from starlette.websockets import WebSocketDisconnect

    c = TestClient(create_app(speaking_bundle, names=["left"], max_sessions=1))
    sid = c.post("/sessions").json()["id"]
    with c.websocket_connect(f"/sessions/{sid}/ws") as ws:
        assert ws.receive_json()["type"] == "snapshot"
        c.post("/sessions")  # the cap is 1: the first session goes
        err = ws.receive_json()
        assert err["type"] == "error" and "evicted" in err["error"]
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4410
    assert c.get(f"/sessions/{sid}").status_code == 404


def test_an_expired_session_tells_its_socket_and_closes_it(speaking_bundle: Any) -> None:
    """A socket listening on a session that then sits idle past the TTL is told, as on
    eviction, without sending anything first (it used to learn it only when it spoke)."""
    from starlette.websockets import WebSocketDisconnect

    now = [1000.0]
    c = TestClient(create_app(speaking_bundle, names=["left"], session_ttl=60,
                              clock=lambda: now[0], poll_interval=0.05))
    sid = c.post("/sessions").json()["id"]
    with c.websocket_connect(f"/sessions/{sid}/ws") as ws:
        assert ws.receive_json()["type"] == "snapshot"
        now[0] += 61
        err = ws.receive_json()
        assert err == {"type": "error", "error": f"session {sid!r} expired after 60 s idle; "
                                                 "create a new one with POST /sessions"}
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4410
    assert c.get(f"/sessions/{sid}").json()["error"] == err["error"]


def test_a_socket_gets_the_steps_another_app_made_on_the_same_database(
        speaking_bundle: Any, tmp_path: Path) -> None:
    """Two apps on one database (two replicas): a socket on the second gets the turn the
    first made (from the database), then its own, in order and once each."""
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    one = TestClient(create_app(speaking_bundle, names=["left"], db=url))
    two = TestClient(create_app(speaking_bundle, names=["left"], db=url, poll_interval=0))
    sid = one.post("/sessions").json()["id"]
    with two.websocket_connect(f"/sessions/{sid}/ws") as ws:
        assert ws.receive_json()["turns"] == []
        by_one = one.post(f"/sessions/{sid}/utterances",
                          json={"speaker": "left", "text": "first", "start": 0.0, "end": 1.0})
        by_two = two.post(f"/sessions/{sid}/utterances",
                          json={"speaker": "left", "text": "second", "start": 9.0, "end": 10.0})
        # without polling, the second app's own step finds the version it skipped
        assert ws.receive_json() == by_one.json()
        assert ws.receive_json() == by_two.json()
        ws.send_json({"type": "utterance", "speaker": "left", "text": "third"})
        assert ws.receive_json()["human"]["text"] == "third"


def test_a_complete_turn_after_a_heard_utterance_replies_with_both(client: TestClient) -> None:
    """A heard utterance still open when a complete turn arrives is closed first: its
    outcome reaches the HTTP reply ("earlier") and the sockets, and its text the transcript."""
    sid = client.post("/sessions").json()["id"]
    r = client.post(f"/sessions/{sid}/events", json={
        "event": "utterance", "speaker": "left", "text": "where are the toilets?",
        "start": 0.0, "end": 1.5})
    assert r.status_code == 200 and r.json()["outcomes"] == []
    with client.websocket_connect(f"/sessions/{sid}/ws") as ws:
        assert ws.receive_json()["type"] == "snapshot"
        r = client.post(f"/sessions/{sid}/utterances", json={
            "speaker": "right", "text": "and the lifts?", "start": 5.0, "end": 6.0})
        assert r.status_code == 200, r.text
        body = r.json()
        (earlier,) = body["earlier"]
        assert earlier["human"]["text"] == "where are the toilets?"
        assert body["human"]["text"] == "and the lifts?"
        got = [ws.receive_json(), ws.receive_json()]
    assert [m["human"]["text"] for m in got] == ["where are the toilets?", "and the lifts?"]
    texts = [t["text"] for t in client.get(f"/sessions/{sid}").json()["turns"]]
    assert texts[0] == "where are the toilets?" and "and the lifts?" in texts
    # the robot's name, ALL and their look-alikes are refused with the session's words
    for who, msg in [("Robot", "a look-alike of the robot 'robot'"),
                     ("All", "a look-alike of ALL")]:
        r = client.post(f"/sessions/{sid}/utterances", json={"speaker": who, "text": "hi"})
        assert r.status_code == 400 and msg in r.json()["error"], r.text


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
    # the onset holds the floor until right's utterance comes, or for ONSET_HOLD s at most
    assert r["state"] == "human_turn"
    assert r["next_deadline"] == pytest.approx(out["robot"]["end"] + 1.0 + ONSET_HOLD)
    before = client.get(f"/sessions/{sid}").json()
    for raw, msg in [(b'{"event": "dance"}', "unknown event 'dance'"),
                     (b'{"event": "tick"}', "'now' must be a number of seconds"),
                     (b'{"event": "tick", "now": NaN}', "'now' must be a number"),
                     (b'{"event": "tick", "now": Infinity}', "'now' must be a number"),
                     (b'{"event": "onset", "speaker": "x", "t": -Infinity}', "'t' must be"),
                     (b'{"event": "utterance", "speaker": "left", "text": "x", "start": 9}',
                      "'end' must be a number of seconds"),
                     (b'{"speaker": "left"}', "with an 'event'"),
                     (b'{"event": "tick", "now": 1, "at": 2}',
                      "unknown field 'at'; accepted fields: event, now")]:
        bad = client.post(f"/sessions/{sid}/events", content=raw,
                          headers={"content-type": "application/json"})
        assert bad.status_code == 400 and msg in bad.json()["error"], bad.text
    assert client.get(f"/sessions/{sid}").json() == before


def test_a_tick_before_the_last_tick_is_a_400_and_changes_nothing(speaking_bundle: Any,
                                                                   tmp_path: Path) -> None:
    """/events tick now=5.5 then now=1.0 was a 200; now a 400 that leaves the session (and its
    database row) as it was, also after a restart. A late utterance is still taken."""
    url = f"sqlite:///{tmp_path / 's.sqlite'}"
    c = TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))
    sid = c.post("/sessions").json()["id"]

    def ev(body: dict[str, Any], app: TestClient = c) -> Any:
        return app.post(f"/sessions/{sid}/events", json=body)

    assert ev({"event": "utterance", "speaker": "left", "text": "where is", "start": 0,
               "end": 1}).status_code == 200
    assert ev({"event": "tick", "now": 2.5}).json()["outcomes"] == []
    before, stored = c.get(f"/sessions/{sid}").json(), SessionDB(url).load(sid)
    for app in (c, TestClient(create_app(speaking_bundle, names=["left", "right"], db=url))):
        r = ev({"event": "tick", "now": 1.0}, app)
        assert r.status_code == 400 and r.json() == {
            "error": "a tick at 1 s is before the last tick at 2.5 s; the clock cannot go "
                     "back"}
        assert app.get(f"/sessions/{sid}").json() == before
        after = SessionDB(url).load(sid)
        assert (after.turn_taking, after.version) == (stored.turn_taking, stored.version)
    # speech-to-text delivers late: an utterance that started before the last tick is taken
    assert ev({"event": "utterance", "speaker": "left", "text": "the bank?", "start": 2.0,
               "end": 2.4}).status_code == 200
    (out,) = ev({"event": "tick", "now": 4.4}).json()["outcomes"]
    assert out["human"]["text"] == "where is the bank?"


def test_a_fourth_person_in_the_live_stream_is_refused_at_once(client: TestClient) -> None:
    sid = client.post("/sessions", json={"participants": ["a", "b"]}).json()["id"]

    def ev(body: dict[str, Any]) -> Any:
        return client.post(f"/sessions/{sid}/events", json=body)

    assert ev({"event": "utterance", "speaker": "c", "text": "hi", "start": 0,
               "end": 1}).status_code == 200  # c is pending: the third person
    r = ev({"event": "utterance", "speaker": "d", "text": "me", "start": 1.2, "end": 2})
    assert r.status_code == 400 and "more than 3 people" in r.json()["error"]
    r = ev({"event": "tick", "now": 3.0})  # the pending turn is intact and closes normally
    assert r.status_code == 200 and [o["human"]["speaker"] for o in r.json()["outcomes"]] \
        == ["c"]


def test_onsets_are_checked_like_utterances_and_a_lost_one_expires(client: TestClient) -> None:
    """A voice onset from a 4th person or out of time order is refused before anything
    changes; an onset whose utterance never comes releases the floor after ONSET_HOLD s."""
    sid = client.post("/sessions", json={"participants": ["a", "b", "c"]}).json()["id"]

    def ev(body: dict[str, Any]) -> Any:
        return client.post(f"/sessions/{sid}/events", json=body)

    assert ev({"event": "utterance", "speaker": "a", "text": "Where is the pharmacy?",
               "start": 30, "end": 32}).status_code == 200
    before = client.get(f"/sessions/{sid}").json()
    r = ev({"event": "onset", "speaker": "d", "t": 32.5})
    assert r.status_code == 400 and "d would make more than 3 people" in r.json()["error"]
    r = ev({"event": "onset", "speaker": "b", "t": 0.5})
    assert r.status_code == 400 and "the voice onset is at 0.5 s, before" in r.json()["error"]
    r = ev({"event": "onset", "speaker": "robot", "t": 33})
    assert r.status_code == 400 and "robot's name" in r.json()["error"]
    assert client.get(f"/sessions/{sid}").json() == before
    r = ev({"event": "onset", "speaker": "b", "t": 32.5}).json()  # b's words never arrive
    assert r["state"] == "human_turn" and r["next_deadline"] == 32.5 + ONSET_HOLD
    assert ev({"event": "tick", "now": 40}).json()["outcomes"] == []  # still held
    r = ev({"event": "tick", "now": 32.5 + ONSET_HOLD + 5}).json()
    (out,) = r["outcomes"]
    assert out["human"]["speaker"] == "a" and out["decision"] is not None


def test_one_person_has_one_spelling(client: TestClient) -> None:
    """Names are NFC-normalised: "Zoe" + a combining diaeresis (speech-to-text may send it) is
    the same person as the precomposed "Zoë", not a new one taking a slot."""
    sid = client.post("/sessions", json={"participants": ["Zo\u00eb", "left"]}).json()["id"]
    r = client.post(f"/sessions/{sid}/utterances", json={"speaker": "Zoe\u0308", "text": "hi"})
    assert r.status_code == 200 and r.json()["human"]["speaker"] == "Zo\u00eb"
    assert client.get(f"/sessions/{sid}").json()["participants"] == ["Zo\u00eb", "left"]
    r = client.post("/sessions", json={"participants": ["Zoe\u0308", "Zo\u00eb"]})
    assert r.status_code == 400 and "distinct" in r.json()["error"]


def test_invisible_and_look_alike_names_and_blank_texts_are_refused(client: TestClient) -> None:
    """A name of a zero-width space, "\ufeffleft" beside "left", a fullwidth or zero-width
    split "robot", and a text of only format characters: each a 400 that creates or changes
    nothing."""
    for names, message in (
            (["\u200b"], "participants must be a list of names"),
            (["\ufeffleft", "left"], "participant names must be distinct"),
            (["\uff52\uff4f\uff42\uff4f\uff54"], "is a look-alike of the robot 'robot'"),
            (["r\u200bobot"], "cannot include the robot ('robot') or ALL"),
            (["A\u200bLL"], "must be a printable name other than ALL")):
        r = client.post("/sessions", json={"participants": names})
        assert r.status_code == 400 and message in r.json()["error"], (names, r.text)
    assert client.get("/health").json()["sessions"] == 0
    sid = client.post("/sessions").json()["id"]
    before = client.get(f"/sessions/{sid}").json()
    for body, message in (({"speaker": "left", "text": "\u200b"}, "'text' must be a non-empty"),
                          ({"speaker": "left", "text": " \ufeff "}, "'text' must be a non-empty"),
                          ({"speaker": "\u200b", "text": "hi"}, "'speaker' must be a non-empty")):
        r = client.post(f"/sessions/{sid}/utterances", json=body)
        assert r.status_code == 400 and message in r.json()["error"], (body, r.text)
    assert client.get(f"/sessions/{sid}").json() == before
    r = client.post(f"/sessions/{sid}/utterances", json={"speaker": "\ufeffleft", "text": "hi"})
    assert r.status_code == 200 and r.json()["human"]["speaker"] == "left"


# -- safety ---------------------------------------------------------------------------------


def test_token_guards_every_request_and_socket(speaking_bundle: Any) -> None:
    app = create_app(speaking_bundle, names=["left"], token="s3cret-token")
    c = TestClient(app)
    for path in ("/", "/health", "/version", "/openapi.json", "/app.js"):
        r = c.get(path)
        assert r.status_code == 401 and "s3cret" not in r.text
        assert r.headers["www-authenticate"] == "Bearer"
    assert c.get("/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
    auth = {"Authorization": "Bearer s3cret-token"}
    sid = c.post("/sessions", headers=auth).json()["id"]
    assert c.get("/?token=s3cret-token").status_code == 200
    with c.websocket_connect(f"/sessions/{sid}/ws") as ws:  # refused with a code and why
        with pytest.raises(WebSocketDisconnect) as refused:
            ws.receive_json()
    assert refused.value.code == 4401 and "token" in refused.value.reason
    with c.websocket_connect(f"/sessions/{sid}/ws?token=s3cret-token") as ws:
        assert ws.receive_json()["type"] == "snapshot"
    out = c.post(f"/sessions/{sid}/utterances", headers=auth,
                 json={"speaker": "left", "text": "hi"})
    assert out.status_code == 200 and "s3cret" not in out.text


def test_the_docs_pages_work_with_the_token(speaking_bundle: Any, client: TestClient) -> None:
    """/docs?token=T fetched /openapi.json without the token (a 401): the docs pages now ask
    for the schema with the token they were opened with, and only that one (a page opened
    with the header, or with a wrong token beside it, never holds the token)."""
    import re

    c = TestClient(create_app(speaking_bundle, names=["left"], token="s3cr3t"))
    for path in ("/docs", "/redoc"):
        assert c.get(path).status_code == 401
        page = c.get(f"{path}?token=s3cr3t")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        assert page.headers["referrer-policy"] == "no-referrer"
        (url,) = set(re.findall(r"""['"](/openapi\.json[^'"]*)['"]""", page.text))
        assert url == "/openapi.json?token=s3cr3t"
        schema = c.get(url)  # what the page's script fetches: no Authorization header
        assert schema.status_code == 200 and schema.json()["info"]["title"] == "hibridge"
        for headers, query in (({"Authorization": "Bearer s3cr3t"}, ""),
                               ({"Authorization": "Bearer s3cr3t"}, "?token=x'%3Cscript%3E")):
            other = c.get(path + query, headers=headers)
            assert other.status_code == 200 and "s3cr3t" not in other.text
            assert "token=" not in other.text  # a wrong token is not echoed into the page
    # without a token, the pages are as FastAPI's own
    page = client.get("/docs")
    assert page.status_code == 200 and "'/openapi.json'" in page.text
    assert client.get("/openapi.json").status_code == 200


def test_with_a_token_the_schema_declares_the_bearer_scheme(speaking_bundle: Any,
                                                            client: TestClient) -> None:
    """Swagger UI's "Try it out" sent no token (a 401): with --token the schema declares the
    bearer scheme for every operation, so its Authorize button sends it; without, nothing."""
    c = TestClient(create_app(speaking_bundle, names=["left"], token="s3cr3t"))
    schema = c.get("/openapi.json", headers={"Authorization": "Bearer s3cr3t"}).json()
    assert schema["security"] == [{"bearer": []}]
    assert schema["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    assert "DecisionOut" in schema["components"]["schemas"]  # the rest is still there
    plain = client.get("/openapi.json").json()
    assert "security" not in plain and "securitySchemes" not in plain["components"]


def test_the_docs_pages_load_nothing_from_the_network(speaking_bundle: Any) -> None:
    """FastAPI's pages load Swagger UI and ReDoc from a CDN (a blank page where the robot's
    service has no network): every script, style and icon now comes from this server, with
    the page's token when it was opened with one."""
    import re

    c = TestClient(create_app(speaking_bundle, names=["left"], token="s3cr3t"))
    kinds = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
    for path, n in (("/docs", 3), ("/redoc", 2)):
        page = c.get(f"{path}?token=s3cr3t").text
        assert not re.search(r"https?://", page), path  # no CDN, no web fonts
        urls = set(re.findall(r"""(?:src|href|url)\s*[=:]\s*['"](/docs-assets/[^'"]+)['"]""",
                              page))
        assert len(urls) == n, (path, urls)
        for url in urls:
            assert url.endswith("?token=s3cr3t")
            r = c.get(url)
            ext = url.split("?")[0][url.rindex("."):]
            assert r.status_code == 200 and r.headers["content-type"].startswith(kinds[ext])
            assert len(r.content) > 1000
            assert c.get(url.split("?")[0]).status_code == 401  # the guard covers them
    r = c.get("/docs-assets/../server.py?token=s3cr3t")
    assert r.status_code == 404
    assert c.get("/docs-assets/secret.txt?token=s3cr3t").json()["error"] == (
        "no docs asset 'secret.txt'")


def test_the_docs_scripts_load_nothing_from_the_web(client: TestClient) -> None:
    """The pages' own HTML had no web URL, but ReDoc's script drew Redocly's logo in its side
    menu from cdn.redoc.ly: the served copy draws a local 1 px image instead (the browser test
    records every request the pages make)."""
    import re

    redoc = client.get("/docs-assets/redoc.standalone.js").content
    assert b"cdn.redoc.ly" not in redoc
    assert not re.search(rb'src:"https?://', redoc)  # no image the script draws is remote
    assert b'src:"data:image/svg+xml,' in redoc and b"API docs by Redocly" in redoc


def test_origin_content_type_and_size_limits(client: TestClient) -> None:
    evil = {"Origin": "http://evil.example"}
    r = client.post("/sessions", headers=evil, json={})
    assert r.status_code == 403 and "cross-origin" in r.json()["error"]
    assert client.get("/health", headers={"Origin": "http://testserver"}).status_code == 200
    sid = client.post("/sessions").json()["id"]
    with client.websocket_connect(f"/sessions/{sid}/ws", headers=evil) as ws:
        with pytest.raises(WebSocketDisconnect) as refused:
            ws.receive_json()
    assert refused.value.code == 4403 and "cross-origin" in refused.value.reason
    with client.websocket_connect("/sessions/no-such-session/ws") as ws:
        with pytest.raises(WebSocketDisconnect) as gone:
            ws.receive_json()
    assert gone.value.code == 4404 and "no-such-session" in gone.value.reason
    with client.websocket_connect(f"/sessions/{sid}/ws",
                                  headers={"Origin": "http://testserver"}) as ws:
        assert ws.receive_json()["type"] == "snapshot"
    r = client.post(f"/sessions/{sid}/utterances", content=b'{"speaker":"left","text":"hi"}',
                    headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["error"]
    r = client.post(f"/sessions/{sid}/utterances",
                    json={"speaker": "left", "text": "x" * 10_000_000})
    assert r.status_code == 413 and "larger than 65536 bytes" in r.json()["error"]
    assert client.get(f"/sessions/{sid}").json()["turns"] == []


def test_allowed_origins(speaking_bundle: Any) -> None:
    c = TestClient(create_app(speaking_bundle, allow_origins=["https://lab.example"]))
    assert c.get("/health", headers={"Origin": "https://lab.example"}).status_code == 200
    assert c.get("/health", headers={"Origin": "https://lab.example.evil"}).status_code == 403


def test_an_allowed_origin_can_call_the_http_api_from_a_browser(speaking_bundle: Any) -> None:
    """CORS: the preflight (which carries no token) is answered, and replies name the origin,
    so a page served from an --allow-origin can fetch, not only open sockets."""
    lab = "https://lab.example"
    c = TestClient(create_app(speaking_bundle, names=["left"], allow_origins=[lab + "/"],
                              token="t0ken"))
    pre = c.options("/sessions", headers={"Origin": lab, "Access-Control-Request-Method":
                                          "POST", "Access-Control-Request-Headers":
                                          "authorization,content-type"})
    assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == lab
    assert "authorization" in pre.headers["access-control-allow-headers"].lower()
    r = c.post("/sessions", headers={"Origin": lab, "Authorization": "Bearer t0ken"}, json={})
    assert r.status_code == 201 and r.headers["access-control-allow-origin"] == lab
    r = c.post("/sessions", headers={"Origin": lab}, json={})  # the token is still required
    assert r.status_code == 401 and r.headers["access-control-allow-origin"] == lab
    evil = c.options("/sessions", headers={"Origin": "https://evil.example",
                                           "Access-Control-Request-Method": "POST"})
    assert evil.status_code == 400 and "access-control-allow-origin" not in evil.headers


def test_without_a_token_only_this_machines_names_reach_the_server(speaking_bundle: Any
                                                                   ) -> None:
    """DNS rebinding: a page on attacker.example whose name resolves to 127.0.0.1 sends an
    Origin equal to its Host, so the Origin check alone lets it in; the Host check does not."""
    hosts = loopback_hosts("127.0.0.1", ["https://lab.example"])
    assert hosts == ["127.0.0.1", "::1", "lab.example", "localhost"]
    app = create_app(speaking_bundle, names=["left"], hosts=hosts)
    c = TestClient(app, base_url="http://127.0.0.1:5005")
    sid = c.post("/sessions", json={}).json()["id"]
    before = c.get(f"/sessions/{sid}").json()
    rebound = {"Host": "attacker.example:5005", "Origin": "http://attacker.example:5005"}
    for r in (c.post("/sessions", headers=rebound, json={}), c.get(f"/sessions/{sid}",
              headers={"Host": "attacker.example:5005"}),
              c.post(f"/sessions/{sid}/utterances", headers=rebound,
                     json={"speaker": "left", "text": "hi"})):
        assert r.status_code == 403 and "Host header 'attacker.example:5005'" in \
            r.json()["error"] and "--token" in r.json()["error"]
    with c.websocket_connect(f"/sessions/{sid}/ws", headers=rebound) as ws:
        with pytest.raises(WebSocketDisconnect) as refused:
            ws.receive_json()
    assert refused.value.code == 4403 and "Host header" in refused.value.reason
    assert c.get(f"/sessions/{sid}").json() == before
    for host in ("localhost:5005", "127.0.0.1", "[::1]:5005", "lab.example"):
        assert c.get("/health", headers={"Host": host}).status_code == 200, host


def test_socket_quota_per_client(speaking_bundle: Any) -> None:
    c = TestClient(create_app(speaking_bundle, names=["left"], max_sockets_per_client=1))
    sid = c.post("/sessions").json()["id"]
    with c.websocket_connect(f"/sessions/{sid}/ws") as first:
        assert first.receive_json()["type"] == "snapshot"
        with c.websocket_connect(f"/sessions/{sid}/ws") as second:
            with pytest.raises(WebSocketDisconnect) as refused:
                second.receive_json()
        assert refused.value.code == 4429 and "too many open sockets" in refused.value.reason
    with c.websocket_connect(f"/sessions/{sid}/ws") as again:  # the slot was given back
        assert again.receive_json()["type"] == "snapshot"


def test_an_empty_session_has_nothing_to_export(client: TestClient) -> None:
    sid = client.post("/sessions", json={}).json()["id"]
    for fmt in ("csv", "jsonl"):
        r = client.get(f"/sessions/{sid}/export", params={"format": fmt})
        assert r.status_code == 409 and "no turns yet" in r.json()["error"]


def test_export_is_a_canonical_table(client: TestClient, tmp_path: Path) -> None:
    """GET /sessions/{id}/export: the transcript as a table `validate` accepts, plus decisions."""
    from hibridge.data.io import read_dataset, validate_file

    sid = client.post("/sessions", json={}).json()["id"]
    client.post(f"/sessions/{sid}/utterances",
                json={"speaker": "left", "text": "Where is the bank?", "start": 0.0, "end": 1.2})
    client.post(f"/sessions/{sid}/utterances", json={"speaker": "right", "text": "Thanks!"})
    doc = client.get(f"/sessions/{sid}/export").json()
    assert doc["conversation_id"] == sid and doc["format"] == "csv"
    p = tmp_path / "s.csv"
    p.write_text(doc["table"])
    assert validate_file(p) == []
    ds = read_dataset(p)
    turns = client.get(f"/sessions/{sid}").json()["turns"]
    assert [t.speaker for t in ds.conversations[0].turns] == [t["speaker"] for t in turns]
    assert len(doc["decisions"]) >= 2
    # one row per decision (the gate of this bundle always speaks), pointing at its turns:
    # human turn 0 -> robot turn 1, human turn 2 -> robot turn 3
    assert [(d["after_turn"], d["human_turn"], d["robot_turn"], d["robot_text"])
            for d in doc["decisions"]] == [(1, 0, 1, turns[1]["text"]), (3, 2, 3, turns[3]["text"])]
    history = client.get(f"/sessions/{sid}").json()["history"]
    assert [d["decision"] for d in doc["decisions"]] == [
        {k: v for k, v in h.items() if k != "explanation"} for h in history]
    assert client.get(f"/sessions/{sid}/export?format=jsonl").json()["table"].startswith("{")
    assert client.get(f"/sessions/{sid}/export?format=xml").status_code in (400, 422)
    bad = client.get(f"/sessions/{sid}/export?format=xml")
    assert (bad.status_code, bad.json()) == (400, {"error": "'format' Input should be 'csv' or "
                                                            "'jsonl'"})
    assert client.get("/sessions/nope/export").status_code == 404


def _failing_robot(state: dict[str, Any]) -> Any:
    """An HTTPRobot whose speech endpoint answers 500 while ``state["down"]``."""
    import httpx

    from hibridge.runtime.robots import HTTPRobot

    def handler(req: httpx.Request) -> httpx.Response:
        if state["down"] and (req.url.path == "/api/tts/speak" or state.get("all")):
            return httpx.Response(500, text="tts fault")
        return httpx.Response(200, json={})

    return lambda people: HTTPRobot("http://robot.local", participants=people,
                                    transport=httpx.MockTransport(handler))


def test_reading_a_session_needs_no_robot(speaking_bundle: Any) -> None:
    """A failed step drops the session from memory; rebuilding it to read it from the
    database sends the robot nothing, so a robot that is down does not make a read a 502."""
    state = {"down": False}
    app = create_app(speaking_bundle, names=["left", "right"], explain=False,
                     robot=_failing_robot(state), workers=1)
    with TestClient(app) as c:
        sid = c.post("/sessions", json={}).json()["id"]
        state.update(down=True, all=True)  # every command fails: the light too
        body = {"speaker": "left", "text": "Hello, where are the toilets?"}
        assert c.post(f"/sessions/{sid}/utterances", json=body).status_code == 502
        r = c.get(f"/sessions/{sid}")
        assert r.status_code == 200 and r.json()["turns"] == [], r.text
        state.update(down=False, all=False)
        assert c.post(f"/sessions/{sid}/utterances", json=body).status_code == 200


def test_a_robot_failure_at_an_open_floor_restores_the_whole_session(
        speaking_bundle: Any) -> None:
    """The robot fails while speaking at a FloorOpen decision (no human turn in the step):
    the floor window, the rotation and the last decision in memory stay the database's, so
    the retry decides and speaks."""
    from hibridge.runtime.checkpoint import manager_state

    state = {"down": False}
    app = create_app(speaking_bundle, names=["left", "right"], explain=False,
                     robot=_failing_robot(state), workers=1)
    store = app.state.store
    with TestClient(app) as c:
        sid = c.post("/sessions", json={}).json()["id"]

        def ev(**kw: Any) -> Any:
            return c.post(f"/sessions/{sid}/events", json=kw)

        ev(event="utterance", speaker="left", text="Hello there.", start=0.0, end=1.0)
        r = ev(event="tick", now=3.5).json()
        assert r["state"] == "robot_floor"
        deadline = r["next_deadline"]
        before = manager_state(store.get(sid).manager)
        last = store.get(sid).manager.session.last_decision
        state["down"] = True
        r = ev(event="tick", now=deadline + 0.1)
        m = store.get(sid).manager
        stored = store.db.load(sid)
        assert manager_state(m) == stored.turn_taking == before
        assert m.turn_taking.floor_until == deadline
        assert m.session.last_decision == last
        assert r.status_code == 502
        assert r.json()["error"] == (
            "the robot failed, so nothing was changed (send the request again later): robot "
            "at http://robot.local/api/tts/speak answered HTTP 500: tts fault")
        state["down"] = False
        r = ev(event="tick", now=deadline + 0.2).json()
        assert [o["robot"] is not None for o in r["outcomes"]] == [True]
        assert r["state"] == "robot_floor"


def test_http_and_the_socket_render_an_error_alike(speaking_bundle: Any) -> None:
    """One rendering of errors: the same refused utterance gets the same message over HTTP
    (with its status) and as a WebSocket error frame, whatever refused it (the body's
    validation, the manager's checks, a robot that is down)."""
    state = {"down": False}
    app = create_app(speaking_bundle, names=["a", "b", "c"], explain=False,
                     robot=_failing_robot(state), workers=1)
    with TestClient(app) as c:
        sid = c.post("/sessions", json={}).json()["id"]
        ok = c.post(f"/sessions/{sid}/utterances",
                    json={"speaker": "a", "text": "hi", "start": 10, "end": 11})
        assert ok.status_code == 200, ok.text
        refused = [({"speaker": "robot", "text": "hi"}, 400),
                   ({"speaker": "d", "text": "hi"}, 400),
                   ({"speaker": "b", "text": "hi", "start": 1, "end": 2}, 400),
                   ({"speaker": "b", "text": "  "}, 400),
                   ({"speaker": "b", "text": "hi", "mood": "happy"}, 400),
                   ({"speaker": "b", "text": "Where are the toilets?"}, 502)]
        with c.websocket_connect(f"/sessions/{sid}/ws") as ws:
            assert ws.receive_json()["type"] == "snapshot"
            for body, status in refused:
                state["down"] = status == 502
                r = c.post(f"/sessions/{sid}/utterances", json=body)
                ws.send_json({"type": "utterance", **body})
                assert r.status_code == status, r.text
                assert ws.receive_json() == {"type": "error", "error": r.json()["error"]}
        assert [t["speaker"] for t in c.get(f"/sessions/{sid}").json()["turns"]] == \
            ["a", "robot"]


def test_a_robot_that_is_down_is_a_502_and_the_turn_is_not_taken(
        speaking_bundle: Any) -> None:
    state = {"down": True}
    app = create_app(speaking_bundle, names=["left", "right"], explain=False,
                     robot=_failing_robot(state), workers=1)
    with TestClient(app) as c:
        sid = c.post("/sessions", json={}).json()["id"]
        body = {"speaker": "left", "text": "Hello, where are the toilets?"}
        r = c.post(f"/sessions/{sid}/utterances", json=body)
        assert r.status_code == 502 and r.json()["error"].startswith("the robot failed, so "
                                                                     "nothing was changed")
        assert c.get(f"/sessions/{sid}").json()["turns"] == []
        with c.websocket_connect(f"/sessions/{sid}/ws") as ws:
            assert ws.receive_json()["type"] == "snapshot"
            ws.send_json({"type": "utterance", **body})
            err = ws.receive_json()
            assert err["type"] == "error" and err["error"].startswith("the robot failed")
        state["down"] = False
        assert c.post(f"/sessions/{sid}/utterances", json=body).status_code == 200
        turns = c.get(f"/sessions/{sid}").json()["turns"]
        assert [t["speaker"] for t in turns] == ["left", "robot"]
    spec = app.openapi()
    assert "502" in spec["paths"]["/sessions/{sid}/utterances"]["post"]["responses"]


def test_misty_utterance_ids_are_unique_in_a_session_across_rebuilds_and_restarts(
        speaking_bundle: Any, tmp_path: Path) -> None:
    """Misty matches its TextToSpeechComplete events by UtteranceId: the id restarted at
    hibridge-1 with every rebuilt robot (after a 502, a robot timeout, a restart). Now it is
    the session's id and the robot's utterance number: a refused step sent again reuses the
    id of the utterance never spoken, and no two spoken utterances share one."""
    import httpx

    from hibridge.runtime.robots import HTTPRobot

    state: dict[str, Any] = {"fault": None}
    spoken: list[tuple[str, int]] = []  # (UtteranceId, HTTP status) of each speak request

    def handler(req: httpx.Request) -> httpx.Response:
        if req.url.path != "/api/tts/speak":
            return httpx.Response(200, json={"status": "Success"})
        uid = json.loads(req.content)["UtteranceId"]
        if state["fault"] == "timeout":
            spoken.append((uid, 0))
            raise httpx.ReadTimeout("robot busy", request=req)
        status = 500 if state["fault"] == "500" else 200
        spoken.append((uid, status))
        return httpx.Response(status, json={"status": "Success"})

    def robot(people: Any) -> Any:
        return HTTPRobot("http://robot.local", participants=people,
                         transport=httpx.MockTransport(handler))

    url = f"sqlite:///{tmp_path / 's.sqlite'}"

    def app() -> TestClient:
        return TestClient(create_app(speaking_bundle, names=["left", "right"], explain=False,
                                     robot=robot, db=url, workers=1))

    c = app()
    sid = c.post("/sessions").json()["id"]

    def turn(client: TestClient, k: int) -> int:
        return client.post(f"/sessions/{sid}/utterances",
                           json={"speaker": "left", "text": f"Question {k}?",
                                 "start": 20.0 * k, "end": 20.0 * k + 1}).status_code

    assert turn(c, 0) == 200
    for k, fault in enumerate(("500", "timeout"), start=1):
        state["fault"] = fault
        assert turn(c, k) == 502  # refused: the session is rebuilt, with a new robot
        state["fault"] = None
        assert turn(c, k) == 200
    assert turn(app(), 3) == 200  # a restart: a new app on the same database
    ids = [f"hibridge-{sid}-{n}" for n in range(1, 5)]
    assert spoken == [(ids[0], 200), (ids[1], 500), (ids[1], 200), (ids[2], 0),
                      (ids[2], 200), (ids[3], 200)]
    ok = [uid for uid, status in spoken if status == 200]
    assert len(ok) == len(set(ok)) == 4
    other = c.post("/sessions").json()["id"]
    c.post(f"/sessions/{other}/utterances", json={"speaker": "left", "text": "Hi?"})
    assert spoken[-1] == (f"hibridge-{other}-1", 200)


def test_a_close_reason_is_cut_at_a_word_within_the_frame_limit() -> None:
    from hibridge.runtime.server import close_reason

    assert close_reason("too many open sockets") == "too many open sockets"
    long = ("session 'abc' was evicted to make room: the server keeps at most 2 sessions "
            "(--max-sessions); create a new one with POST /sessions")
    cut = close_reason(long)
    assert len(cut.encode()) <= 123 and cut.endswith("; create a new one with...")
    assert long.startswith(cut[:-3])
    word = close_reason("é" * 200)  # no space: cut between characters, never inside one
    assert word == "é" * 60 + "..." and len(word.encode()) == 123


def test_a_users_adapter_that_fails_is_a_502_naming_it_and_nothing_changes(
        speaking_bundle: Any) -> None:
    """A perception or generator of the user's own that raises or returns what it may not was
    a bare 500 (or a 400 blaming the client for the generator's made-up addressee)."""
    from hibridge.runtime.generation import TemplateGenerator
    from hibridge.runtime.perception import Perceived, RuleBasedPerception

    mode = {"p": "ok", "g": "ok"}

    class MyPerception:
        def perceive(self, *args: Any) -> Any:
            if mode["p"] == "raise":
                raise RuntimeError("asr down")
            if mode["p"] == "ghost":
                return Perceived("Statement", "nobody_here")
            return RuleBasedPerception().perceive(*args)

    class MyGenerator:
        def generate(self, request: Any) -> Any:
            g = TemplateGenerator("mall").generate(request)
            return dataclasses.replace(g, addressee="ghost") if mode["g"] == "ghost" else g

    app = create_app(speaking_bundle, names=["left", "right"], explain=False, workers=1,
                     perception=MyPerception, generator=lambda s: MyGenerator())
    with TestClient(app) as c:
        sid = c.post("/sessions", json={}).json()["id"]
        body = {"speaker": "left", "text": "Hello, where are the toilets?"}
        for key, value, message in (
                ("p", "raise", "the perception test_runtime_server.MyPerception raised "
                               "RuntimeError: asr down, so nothing was changed"),
                ("p", "ghost", "returned the addressee 'nobody_here', who is not in the "
                               "conversation"),
                ("g", "ghost", "the generator test_runtime_server.MyGenerator returned the "
                               "addressee 'ghost', who is not in the group")):
            mode[key] = value
            r = c.post(f"/sessions/{sid}/utterances", json=body)
            assert r.status_code == 502 and message in r.json()["error"], r.text
            assert c.get(f"/sessions/{sid}").json()["turns"] == []
            mode[key] = "ok"
        assert c.post(f"/sessions/{sid}/utterances", json=body).status_code == 200
        turns = c.get(f"/sessions/{sid}").json()["turns"]
        assert [t["speaker"] for t in turns] == ["left", "robot"]


def test_a_session_at_the_largest_time_takes_turns_without_times(client: TestClient) -> None:
    """A turn at 1e10 s (accepted) placed the robot's reply past it, and the next utterance
    without times was refused ("'start' must be ...", a field the client never sent) for
    good. The service fills in missing times as the library does, at most 1e10 s."""
    sid = client.post("/sessions", json={}).json()["id"]
    r = client.post(f"/sessions/{sid}/utterances",
                    json={"speaker": "left", "text": "a", "start": 1e10, "end": 1e10})
    assert r.status_code == 200, r.text
    assert r.json()["robot"]["start"] <= 1e10 and r.json()["robot"]["end"] <= 1e10
    again = client.post(f"/sessions/{sid}/utterances",
                        json={"speaker": "right", "text": "hello again"})
    assert again.status_code == 200, again.text
