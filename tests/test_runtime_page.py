"""Headless check of the browser page: run ``app.js`` under node with a minimal DOM, feed it the
real messages of the service, and read what it renders (skipped without node)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from _helpers_runtime import trained_bundle, with_threshold
from fastapi.testclient import TestClient

from hibridge.runtime.server import create_app

NODE = shutil.which("node")

HARNESS = r"""
const fs = require("fs");
const [appPath, versionPath, msgsPath] = process.argv.slice(2);
function El(tag) {
  return {tag, className: "", textContent: "", children: [], style: {}, value: "",
          listeners: {}, scrollTop: 0, scrollHeight: 0,
          append(...els) { this.children.push(...els); },
          prepend(...els) { this.children.unshift(...els); },
          replaceChildren(...els) { this.children = els; },
          addEventListener(type, fn) { this.listeners[type] = fn; }};
}
const ids = {};
global.document = {
  getElementById: (id) => (ids[id] = ids[id] || El("div#" + id)),
  createElement: (tag) => El(tag),
};
global.location = {protocol: "http:", host: "127.0.0.1:5005", search: "", hash: "",
                   pathname: "/"};
const urls = [];
global.history = {replaceState: (s, t, url) => urls.push(url)};
const posted = [];
global.fetch = async (path, opts) => {
  posted.push([opts.method, path, opts.body ? JSON.parse(opts.body) : null]);
  const body = path === "/version" ? JSON.parse(fs.readFileSync(versionPath, "utf8"))
             : path === "/sessions" ? {id: "abc"} : {};
  return {ok: true, statusText: "OK", json: async () => body};
};
let sock = null;
global.WebSocket = class { constructor(url) { this.url = url; sock = this; } close() {} };
ids["names"] = El("input");
eval(fs.readFileSync(appPath, "utf8"));
function text(e) { return [e.textContent, ...e.children.map(text)].filter(Boolean).join(""); }
setTimeout(async () => {
  const msgs = JSON.parse(fs.readFileSync(msgsPath, "utf8"));
  for (const m of msgs) sock.onmessage({data: JSON.stringify(m)});
  document.getElementById("text").value = "where is the bank?";
  document.getElementById("speaker").value = "right";
  await ids["say"].listeners.submit({preventDefault() {}});
  const bars = ids["decision"].children.filter((c) => c.className.startsWith("bar"))
    .map((b) => b.children[0].textContent.replace("\u200b", ""));
  console.log(JSON.stringify({
    url: sock.url, model: ids["model"].textContent,
    transcript: ids["transcript"].children.map(text),
    speakers: ids["people-list"].children.map((o) => o.value), speaker: ids["speaker"].value,
    history: ids["history"].children.map(text),
    decision: text(ids["decision"]), bars, explanation: text(ids["explanation"]),
    light: ids["light"].className, posted, urls}));
}, 20);
"""


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_page_renders_live_messages(det_bundle: Any, tmp_path: Path) -> None:
    client = TestClient(create_app(with_threshold(det_bundle, 0.0)))
    sid = client.post("/sessions", json={"participants": ["left", "right"]}).json()["id"]
    with client.websocket_connect(f"/sessions/{sid}/ws") as ws:
        snapshot = ws.receive_json()
        out = client.post(f"/sessions/{sid}/utterances",
                          json={"speaker": "left", "text": "Hello robot!"}).json()
        ws.receive_json()
    (tmp_path / "version.json").write_text(json.dumps(client.get("/version").json()))
    (tmp_path / "msgs.json").write_text(json.dumps([snapshot, out]))
    (tmp_path / "h.js").write_text(HARNESS)
    app_js = Path(__file__).resolve().parents[1] / "src/hibridge/runtime/web/app.js"
    r = subprocess.run([NODE, str(tmp_path / "h.js"), str(app_js), str(tmp_path / "version.json"),
                        str(tmp_path / "msgs.json")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    page = json.loads(r.stdout)
    assert page["url"] == "ws://127.0.0.1:5005/sessions/abc/ws"
    assert page["model"] == "hibridge 0.1.0 · addressee-first-deterministic"
    assert page["speakers"] == ["left", "right"] and page["speaker"] == "right"
    assert len(page["history"]) == 1 and page["history"][0].startswith("after turn 1: speak")
    human, robot = page["transcript"]
    assert human.startswith("left → robot: Hello robot!") and "[Statement]" in human
    assert robot.startswith(f"robot → {out['robot']['addressee']}: {out['robot']['text']}")
    d = out["decision"]
    assert page["bars"] == ["p(speak)"] + [t["class"] for t in d["top"]]  # sorted by value
    assert page["decision"].startswith(f"Speak — {d['leaf']} to ")
    assert f"{100 * d['top'][0]['probability']:.1f}%" in page["decision"]
    assert "No explanation for this bundle" in page["explanation"]
    assert page["light"] == "light speaking"
    # the names field as the page filled it: the server's --names (none for this app)
    assert page["posted"][1] == ["POST", "/sessions", {"participants": []}]
    assert page["urls"] == ["/#session=abc"]  # a reload resumes this session
    assert page["posted"][-1] == ["POST", "/sessions/abc/utterances",
                                  {"speaker": "right", "text": "where is the bank?"}]


ERRORS_TAIL = r"""
setTimeout(async () => {
  const msgs = JSON.parse(fs.readFileSync(msgsPath, "utf8"));
  for (const m of msgs) sock.onmessage({data: JSON.stringify(m)});
  const notes = ids["notes"].children.map(text);
  const errors = [];
  document.getElementById("text").value = "hi";
  document.getElementById("speaker").value = "left";
  global.fetch = async () => { throw new TypeError("Failed to fetch"); };
  await ids["say"].listeners.submit({preventDefault() {}});
  errors.push(ids["err"].textContent);
  global.fetch = async () => ({ok: false, status: 502, statusText: "",
                               json: async () => { throw new SyntaxError("not JSON"); }});
  await ids["say"].listeners.submit({preventDefault() {}});
  errors.push(ids["err"].textContent);
  console.log(JSON.stringify({notes, errors}));
}, 20);
"""


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_page_shows_llm_fallbacks_and_server_errors(det_bundle: Any, tmp_path: Path) -> None:
    """An LLM that was not used is said on the page, and a server that cannot be reached or
    answers an error page without JSON gives a message that says what happened."""
    client = TestClient(create_app(with_threshold(det_bundle, 0.0)))
    sid = client.post("/sessions", json={"participants": ["left", "right"]}).json()["id"]
    out = client.post(f"/sessions/{sid}/utterances",
                      json={"speaker": "left", "text": "Hello robot!"}).json()
    out["type"] = "outcome"
    out["human"]["perception"] = {"source": "rules", "fallback_reason":
                                  "LLM perception failed (timed out); used the rules"}
    out["robot"]["fallback_reason"] = "LLM generation failed (HTTP 500); used the templates"
    (tmp_path / "version.json").write_text(json.dumps(client.get("/version").json()))
    (tmp_path / "msgs.json").write_text(json.dumps([out]))
    (tmp_path / "h.js").write_text(HARNESS.split("setTimeout(async")[0] + ERRORS_TAIL)
    app_js = Path(__file__).resolve().parents[1] / "src/hibridge/runtime/web/app.js"
    r = subprocess.run([NODE, str(tmp_path / "h.js"), str(app_js), str(tmp_path / "version.json"),
                        str(tmp_path / "msgs.json")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    page = json.loads(r.stdout)
    assert page["notes"] == ["Perception: LLM perception failed (timed out); used the rules",
                             "Robot's words: LLM generation failed (HTTP 500); used the "
                             "templates"]
    assert page["errors"] == ["Could not reach the server (Failed to fetch); is hibridge serve "
                              "still running?", "HTTP 502"]


def test_every_input_of_the_page_has_an_accessible_name() -> None:
    import re

    html = (Path(__file__).resolve().parents[1] / "src/hibridge/runtime/web/index.html"
            ).read_text()
    inputs = re.findall(r"<input\b[^>]*>", html)
    assert len(inputs) == 3
    assert [i for i in inputs if "aria-label=" not in i] == []
