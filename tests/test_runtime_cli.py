"""``hibridge shell`` (scripted through stdin) and ``hibridge serve`` (a real uvicorn server
on 127.0.0.1)."""

from __future__ import annotations

import io
import json
import socket
import sys
import threading
import time
from typing import Any

import httpx
import pytest
from _helpers_runtime import trained_bundle

from hibridge.cli import main


@pytest.fixture(scope="session")
def det_bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], stdin: str,
        *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_shell_json_on_stdin(det_bundle: Any, monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:
    script = ("# a comment\nleft: Hello robot!\n\nright: Where is the pharmacy?\n/quit\n"
              "left: never read\n")
    rc, out, err = run(monkeypatch, capsys, script, "shell", str(det_bundle.directory),
                       "--names", "left,right", "--json", "--scenario", "mall")
    assert rc == 0 and err == ""
    docs = [json.loads(line) for line in out.splitlines()]
    assert [d["human"]["speaker"] for d in docs] == ["left", "right"]
    assert docs[0]["human"]["dialogue_act"] == "Statement"  # a greeting
    robot0 = docs[0]["robot"]
    after_answer = robot0 is not None and robot0["dialogue_act"].endswith("Answer")
    # a question right after the robot's answer continues its thread (the guideline)
    assert docs[1]["human"]["dialogue_act"] == ("Follow Up" if after_answer
                                                else "Factual Question")
    assert docs[1]["decision"]["after_turn"] == 2 + (docs[0]["robot"] is not None)
    for d in docs:
        assert (d["robot"] is not None) == d["decision"]["speak"]


def test_shell_human_output_and_line_errors(det_bundle: Any, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(monkeypatch, capsys, "left: Where is the bank?\nno colon here\n"
                       "a: x\nb: y\nc: z\n", "shell", str(det_bundle.directory))
    assert rc == 1  # scripted input with bad lines fails
    assert "p(speak) =" in out and "perceived: Factual Question -> robot" in out
    assert "line 2: expected `name: text`, got 'no colon here'" in err
    assert "line 5:" in err and "more than 3 people" in err
    # a line without text is refused by the manager's check, in its words
    rc, _, err = run(monkeypatch, capsys, "left:   \n", "shell", str(det_bundle.directory))
    assert rc == 1 and err.splitlines()[-2:] == [
        "line 1: left: empty utterance",
        "1 line of the script failed (line 1); the session went on without it, so the exit "
        "status is 1"]


def test_shell_and_serve_option_errors(det_bundle: Any, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str], tmp_path: Any) -> None:
    rc, _, err = run(monkeypatch, capsys, "", "shell", str(det_bundle.directory),
                     "--perception", "magic")
    assert rc == 1 and "--perception 'magic': choose one of rules, llm" in err
    monkeypatch.delenv("HIBRIDGE_LLM_BASE_URL", raising=False)
    rc, _, err = run(monkeypatch, capsys, "", "shell", str(det_bundle.directory),
                     "--generation", "llm")
    assert rc == 1 and "--generation llm needs an LLM endpoint" in err
    rc, _, err = run(monkeypatch, capsys, "", "shell", str(tmp_path / "missing"))
    assert rc == 1 and "is not a hibridge bundle directory" in err
    rc, _, err = run(monkeypatch, capsys, "", "serve", str(det_bundle.directory),
                     "--positions", "left:30")
    assert rc == 1 and "expected name=degrees pairs" in err
    rc, _, err = run(monkeypatch, capsys, "", "serve", str(det_bundle.directory),
                     "--robot-url", "misty.local")
    assert rc == 1 and "must start with http" in err


def test_help_texts(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(monkeypatch, capsys, "", "shell", "--help")
    assert rc == 0 and "name: text" in out and "--perception" in out
    rc, out, _ = run(monkeypatch, capsys, "", "serve", "--help")
    assert rc == 0 and "/sessions/{id}/utterances" in out and "--robot-url" in out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_real_server_on_loopback(det_bundle: Any) -> None:
    import uvicorn

    from hibridge.runtime.server import create_app, ws_protocol

    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(det_bundle), host="127.0.0.1", port=port,
                                           log_level="error", ws=ws_protocol()))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.started
        base = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=base, timeout=10) as c:
            assert c.get("/health").json()["status"] == "ok"
            sid = c.post("/sessions", json={"participants": ["left", "right"]}).json()["id"]
            out = c.post(f"/sessions/{sid}/utterances",
                         json={"speaker": "left", "text": "hello"}).json()
            assert out["human"]["dialogue_act"] == "Statement"
    finally:
        server.should_exit = True
        th.join(timeout=10)


def test_shell_with_llm_perception_and_generation(det_bundle: Any, tmp_path: Any,
                                                  monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from _llm_server import FakeLLMServer

    def reply(request: Any) -> str:
        prompt = request["messages"][-1]["content"]
        if "Last utterance:" in prompt:
            return "Opinion Question | right"
        return "ADDRESSEE: right\nUTTERANCE: What do you both like best here?"

    with FakeLLMServer(default=reply) as server:
        cfg = tmp_path / "llm.yaml"
        cfg.write_text(f"base_url: {server.url}\nmodel: test\nmax_retries: 0\n")
        rc, out, err = run(monkeypatch, capsys, "left: hm\nright: yes\n", "shell",
                           str(det_bundle.directory), "--names", "left,right", "--json",
                           "--perception", "llm", "--generation", "llm", "--llm-config",
                           str(cfg))
    assert rc == 0, err
    docs = [json.loads(line) for line in out.splitlines()]
    assert docs[0]["human"]["dialogue_act"] == "Opinion Question"
    assert docs[0]["human"]["addressee"] == "right"
    assert docs[0]["human"]["perception"] == {"source": "llm", "fallback_reason": None}
    spoken = [d["robot"] for d in docs if d["robot"] is not None]
    assert spoken and all(r["text"] == "What do you both like best here?"
                          and r["source"] == "llm" for r in spoken)


@pytest.mark.parametrize(("args", "message"), [
    (["--robot-url", "http://robot.local", "--positions", "Pat=nan,Com=-30"],
     "error: --positions 'Pat=nan,Com=-30': 'Pat=nan' is not a finite number of degrees, "
     "e.g. left=30,right=-30"),
    (["--robot-url", "http://robot.local", "--positions", "Pat=inf"],
     "error: --positions 'Pat=inf': 'Pat=inf' is not a finite number of degrees, "
     "e.g. left=30,right=-30"),
    (["--robot-url", "http://[::1"],
     "error: robot URL 'http://[::1' is not a valid URL (Invalid port: ':1'); give e.g. "
     "http://192.168.1.20"),
    (["--robot-url", "http://"],
     "error: robot URL 'http://' has no host name or address after http://; give e.g. "
     "http://192.168.1.20"),
])
def test_serve_refuses_bad_robot_options_before_serving(
        det_bundle: Any, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Any, args: list[str], message: str) -> None:
    rc, out, err = run(monkeypatch, capsys, "", "serve", str(det_bundle.directory),
                       "--db", str(tmp_path / "s.sqlite"), "--port", str(_free_port()), *args)
    assert rc == 1 and out == "" and err.strip() == message


def _bytes_stdin(monkeypatch: pytest.MonkeyPatch, data: bytes) -> None:
    """stdin as a real (strict UTF-8) text stream over bytes, like a pipe."""
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data), encoding="utf-8"))


def test_shell_refuses_a_line_that_is_not_utf8_and_goes_on(
        det_bundle: Any, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Any) -> None:
    from hibridge.data.io import read_dataset

    rec = tmp_path / "bad-rec.csv"
    _bytes_stdin(monkeypatch, b"Pat: caf\xe9 au lait?\n\xffPat: hi\nPat: caf\xc3\xa9?\n")
    rc = main(["shell", str(det_bundle.directory), "--json", "--record", str(rec)])
    out, err = capsys.readouterr()
    assert rc == 1
    assert err.splitlines() == [
        "line 1: byte 0xe9 at character 9 is not UTF-8; the line was ignored (type it again "
        "as UTF-8 text)",
        "line 2: byte 0xff at character 1 is not UTF-8; the line was ignored (type it again "
        "as UTF-8 text)",
        "2 lines of the script failed (lines 1, 2); the session went on without them, so the "
        "exit status is 1"]
    docs = [json.loads(line) for line in out.splitlines()]
    assert [(d["human"]["speaker"], d["human"]["text"]) for d in docs] == [("Pat", "café?")]
    conv = read_dataset(rec).conversations[0]
    assert [t.speaker for t in conv.turns if t.speaker != "robot"] == ["Pat"]


def test_shell_state_under_json_is_one_line(det_bundle: Any, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(monkeypatch, capsys, "left: Hello robot!\n/state\n", "shell",
                       str(det_bundle.directory), "--names", "left,right", "--json")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert len(lines) == 2
    state = json.loads(lines[1])
    assert [t["speaker"] for t in state["turns"]][0] == "left"
    assert state["participants"] == ["left", "right"]


def test_a_file_given_for_a_bundle_is_called_a_file(
        det_bundle: Any, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Any) -> None:
    table = tmp_path / "sim.csv"
    table.write_text("conversation_id,turn,speaker,addressee,dialogue_act\n")
    rc, _, err = run(monkeypatch, capsys, "", "replay", str(table), str(table))
    assert rc == 1
    assert err.strip() == (f"error: {table} is a file, not a hibridge bundle directory; give "
                           "the directory written by `hibridge train`")
    rc, _, err = run(monkeypatch, capsys, "", "shell", str(tmp_path / "missing"))
    assert rc == 1 and "is not a hibridge bundle directory (it does not exist)" in err


_PLUGIN = '''
from hibridge.runtime.generation import TemplateGenerator
from hibridge.runtime.perception import Perceived, RuleBasedPerception
from hibridge.runtime.robots import RecordingRobot

SPOKEN = []


class MyPerception:
    def perceive(self, speaker, text, history, participants, robot):
        p = RuleBasedPerception().perceive(speaker, text, history, participants, robot)
        return Perceived(p.dialogue_act, p.addressee, source="mine")


MADE = []


class MyGenerator:
    def __init__(self, scenario):
        MADE.append(scenario)
        self.templates = TemplateGenerator(scenario)

    def generate(self, request):
        g = self.templates.generate(request)
        return type(g)(g.text.upper(), g.dialogue_act, g.addressee, "mine")


class MyRobot(RecordingRobot):
    def __init__(self, participants):
        super().__init__()
        self.participants = list(participants)

    def say(self, text, addressee, act):
        SPOKEN.append((text, addressee, self.participants))
        super().say(text, addressee, act)


def broken(scenario):
    raise RuntimeError("no voice")


NUMBER = 3
'''


def test_shell_takes_adapters_of_ones_own_as_module_colon_class(
        det_bundle: Any, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Any) -> None:
    """--perception/--generation/--robot-adapter MODULE:CLASS (README, Extending): the user's
    classes perceive, write and speak; a spec that cannot be loaded or made fails at start-up with
    what to do."""
    from _helpers_runtime import with_threshold

    (tmp_path / "my_cli_adapters.py").write_text(_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    bundle = with_threshold(det_bundle, 0.0)
    import hibridge.models.bundle as bundles

    monkeypatch.setattr(bundles, "load_bundle", lambda *a, **k: bundle)  # always speaks
    rc, out, err = run(monkeypatch, capsys, "left: Where is the pharmacy?\n", "shell",
                       str(det_bundle.directory), "--names", "left,right", "--json",
                       "--scenario", "mall", "--perception", "my_cli_adapters:MyPerception",
                       "--generation", "my_cli_adapters:MyGenerator", "--robot-adapter",
                       "my_cli_adapters:MyRobot")
    assert rc == 0, err
    (doc,) = [json.loads(line) for line in out.splitlines()]
    assert doc["human"]["perception"]["source"] == "mine"
    assert doc["robot"]["source"] == "mine" and doc["robot"]["text"].isupper()
    import my_cli_adapters  # type: ignore[import-not-found]

    assert my_cli_adapters.SPOKEN == [(doc["robot"]["text"], doc["robot"]["addressee"],
                                   ["left", "right"])]
    # the generator made at start-up (to fail there) is the one the session uses: made once
    assert my_cli_adapters.MADE == ["mall"]
    for option, spec, message in (
            ("--perception", "no_such_module:X", "--perception 'no_such_module:X': no module "
             "named 'no_such_module'; install the package that has it, or add its directory "
             "to PYTHONPATH"),
            ("--perception", "my_cli_adapters:Missing",
             "module 'my_cli_adapters' has no 'Missing'"),
            ("--generation", "my_cli_adapters:NUMBER", "'NUMBER' is not a class or a factory (it "
             "is of type int)"),
            ("--generation", "my_cli_adapters:broken",
             "--generation 'my_cli_adapters:broken' raised RuntimeError when made: no voice"),
            ("--generation", "my_cli_adapters:MyPerception", "raised TypeError when made"),
            ("--perception", "my_cli_adapters:MyRobot", "raised TypeError when made")):
        rc, out, err = run(monkeypatch, capsys, "left: hi\n", "shell",
                           str(det_bundle.directory), option, spec)
        assert rc == 1 and out == "" and message in err, err
    rc, _, err = run(monkeypatch, capsys, "", "serve", str(det_bundle.directory),
                     "--robot-adapter", "my_cli_adapters:MyRobot", "--robot-url",
                     "http://robot.local")
    assert rc == 1 and "--robot-adapter and --robot-url both say which robot to drive" in err
