"""Robot adapters: gaze rule, gesture table, light states, and the HTTP adapter's payloads
against a local server."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

from hibridge.errors import ConfigError, ServiceError
from hibridge.runtime.robots import (
    GESTURES,
    GROUP,
    ConsoleRobot,
    HTTPRobot,
    RecordingRobot,
    gaze_target,
    gesture_for,
    group_yaw,
)
from hibridge.taxonomy import LEAVES


class _Robot(BaseHTTPRequestHandler):
    def do_POST(self) -> None:  # noqa: N802
        n = int(self.headers.get("Content-Length", 0))
        self.server.received.append((self.path, json.loads(self.rfile.read(n))))  # type: ignore[attr-defined]
        status = 500 if self.path == "/fail" or self.server.fail else 200  # type: ignore[attr-defined]
        self.send_response(status)
        self.send_header("Content-Length", "2")
        self.end_headers()
        self.wfile.write(b"{}")

    def log_message(self, *args: Any) -> None:
        pass


@pytest.fixture
def robot_server() -> Iterator[ThreadingHTTPServer]:
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Robot)
    srv.received = []  # type: ignore[attr-defined]
    srv.fail = False  # type: ignore[attr-defined]
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def test_gaze_rule_and_gestures() -> None:
    assert gaze_target("ALL") == GROUP and gaze_target("left") == "left"
    assert set(GESTURES) == set(LEAVES)
    assert len({g.name for g in GESTURES.values()}) == 5  # one distinct gesture per act
    assert gesture_for("Offer") == GESTURES["Question"]  # fine acts map to their leaf
    with pytest.raises(ConfigError, match="no gesture for dialogue act 'Dance'"):
        gesture_for("Dance")
    assert group_yaw({"left": 30, "right": -30, "mid": 0}, ["left", "right"]) == 0.0
    assert group_yaw({"left": 40, "right": 10}, ["left", "right"]) == 25.0
    assert group_yaw({}, ["left"]) is None


def test_recording_and_console_robots() -> None:
    r = RecordingRobot()
    r.set_light("speaking")
    r.look_at(GROUP)
    r.gesture("Answer")
    r.say("Hello both", "ALL", "Question")
    assert [c.to_dict() for c in r.take()] == [
        {"kind": "light", "state": "speaking"}, {"kind": "look_at", "target": "GROUP"},
        {"kind": "gesture", "act": "Answer", "gesture": "both_arms_high"},
        {"kind": "say", "text": "Hello both", "addressee": "ALL", "act": "Question"}]
    assert r.commands == []
    with pytest.raises(ConfigError, match="unknown light state 'blue'"):
        r.set_light("blue")
    lines: list[str] = []
    c = ConsoleRobot(lines.append)
    c.set_light("listening")
    c.look_at(GROUP)
    c.say("Hi", "left", "Question")
    assert lines == ["(light green)", "(looks at the group)", "robot -> left [Question]: Hi"]


def test_http_robot_misty_payloads(robot_server: ThreadingHTTPServer) -> None:
    url = f"http://127.0.0.1:{robot_server.server_address[1]}"
    r = HTTPRobot(url, positions={"left": 30, "right": -10}, participants=["left", "right"])
    r.set_light("speaking")
    r.look_at("left")
    r.look_at(GROUP)
    r.gesture("Follow-up")
    r.say("Hello left", "left", "Question")
    r.set_light("listening")
    r.close()
    assert robot_server.received == [  # type: ignore[attr-defined]
        ("/api/led", {"red": 255, "green": 0, "blue": 0}),
        ("/api/head", {"Pitch": 0, "Roll": 0, "Yaw": 30.0, "Velocity": 60, "Units": "degrees"}),
        ("/api/head", {"Pitch": 0, "Roll": 0, "Yaw": 10.0, "Velocity": 60, "Units": "degrees"}),
        ("/api/arms/set", {"LeftArmPosition": -45.0, "RightArmPosition": 90.0,
                           "LeftArmVelocity": 60, "RightArmVelocity": 60, "Units": "degrees"}),
        ("/api/tts/speak", {"Text": "Hello left", "Flush": False, "UtteranceId": "hibridge-1"}),
        ("/api/led", {"red": 0, "green": 255, "blue": 0}),
    ]


def test_http_robot_hibridge_dialect_and_errors(robot_server: ThreadingHTTPServer) -> None:
    url = f"http://127.0.0.1:{robot_server.server_address[1]}/"
    r = HTTPRobot(url, dialect="hibridge")
    r.look_at("left")
    r.say("Hi", "ALL", "Statement")
    r.gesture("Statement")
    r.set_light("listening")
    assert robot_server.received == [  # type: ignore[attr-defined]
        ("/look_at", {"target": "left", "yaw": None}),
        ("/say", {"text": "Hi", "addressee": "ALL", "act": "Statement"}),
        ("/gesture", {"act": "Statement", "gesture": "both_arms_forward", "left_arm": 0.0,
                      "right_arm": 0.0}),
        ("/light", {"state": "listening", "rgb": [0, 255, 0]}),
    ]
    robot_server.fail = True  # type: ignore[attr-defined]
    with pytest.raises(ServiceError, match=r"robot at http://127\.0\.0\.1:\d+/say answered "
                                           r"HTTP 500"):
        r.say("Hi", "ALL", "Statement")
    r.close()
    with pytest.raises(ConfigError, match="unknown robot dialect 'nao'"):
        HTTPRobot(url, dialect="nao")
    with pytest.raises(ConfigError, match="must start with http"):
        HTTPRobot("192.168.1.2")
    dead = HTTPRobot("http://127.0.0.1:9", timeout=0.5)
    with pytest.raises(ServiceError, match="is unreachable"):
        dead.set_light("listening")


@pytest.mark.parametrize(("url", "message"), [
    ("http://[::1", "robot URL 'http://[::1' is not a valid URL (Invalid port: ':1'); give "
                    "e.g. http://192.168.1.20"),
    ("http://", "robot URL 'http://' has no host name or address after http://; give e.g. "
                "http://192.168.1.20"),
    ("ftp://robot", "robot URL 'ftp://robot' must start with http:// or https://, e.g. "
                    "http://192.168.1.20"),
    ("http://robot:99999", "robot URL 'http://robot:99999' has port 99999; a port is 1 to "
                           "65535"),
    ("http://robot/?x=1", "robot URL 'http://robot/?x=1' has a query or a fragment; give the "
                          "robot's base URL, e.g. http://192.168.1.20"),
])
def test_http_robot_url_is_checked_by_httpx_at_once(url: str, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        HTTPRobot(url)
    assert str(e.value) == message
    assert HTTPRobot("http://[::1]:8080/").base_url == "http://[::1]:8080"


@pytest.mark.parametrize("yaw", [float("nan"), float("inf"), "left"])
def test_http_robot_refuses_non_finite_positions(yaw: Any) -> None:
    with pytest.raises(ConfigError, match=r"position of 'Pat': .* is not a finite number of "
                                          r"degrees"):
        HTTPRobot("http://robot.local", positions={"Pat": yaw, "Com": -30})


def test_any_httpx_error_is_a_robot_error() -> None:
    """httpx.InvalidURL and StreamError are not httpx.HTTPErrors: still the adapter's error."""
    import httpx

    from hibridge.errors import RobotError

    def handler(req: httpx.Request) -> httpx.Response:
        raise httpx.InvalidURL("the bridge rejected the URL")

    r = HTTPRobot("http://robot.local", transport=httpx.MockTransport(handler))
    with pytest.raises(RobotError, match=r"robot at http://robot\.local/api/led is unreachable "
                                         r"\(InvalidURL: the bridge rejected the URL\)"):
        r.set_light("listening")
    assert issubclass(RobotError, ServiceError)


def _mock(handler: Any, **kw: Any) -> HTTPRobot:
    import httpx

    return HTTPRobot("http://robot.local", transport=httpx.MockTransport(handler), **kw)


def test_a_misty_reply_that_says_failed_is_a_robot_error() -> None:
    import httpx

    from hibridge.errors import RobotError

    r = _mock(lambda req: httpx.Response(200, json={"status": "Failed",
                                                    "error": "Arms are\n busy"}))
    with pytest.raises(RobotError) as e:
        r.gesture("Question")
    assert str(e.value) == ("robot at http://robot.local/api/arms/set refused the command: "
                            "Arms are busy")
    _mock(lambda req: httpx.Response(200, json={"status": "Success", "result": True})).say(
        "Hi", "ALL", "Question")  # a success is one
    _mock(lambda req: httpx.Response(200, text="ok")).say("Hi", "ALL", "Question")


def test_an_html_error_page_is_one_line_in_the_robot_error() -> None:
    import httpx

    from hibridge.errors import RobotError

    r = _mock(lambda req: httpx.Response(502, text="<html>\n<body>\n  <h1>Bad   gateway</h1>"
                                                   "\n</body></html>"))
    with pytest.raises(RobotError) as e:
        r.set_light("speaking")
    assert str(e.value) == ("robot at http://robot.local/api/led answered HTTP 502: <html> "
                            "<body> <h1>Bad gateway</h1> </body></html>")


def test_a_robot_that_answers_too_slowly_is_a_timeout_not_unreachable() -> None:
    """A reply trickling in (each read within httpx's per-read timeout) is cut at the whole
    command's timeout (a fake clock: one second passes per chunk)."""
    import httpx

    from hibridge.errors import RobotError

    t = [0.0]

    def clock() -> float:
        t[0] += 1.0
        return t[0]

    def trickle(req: httpx.Request) -> httpx.Response:
        return httpx.Response(200, content=iter([b"{"] * 100))

    r = _mock(trickle, timeout=5.0, clock=clock)
    with pytest.raises(RobotError) as e:
        r.say("Hi", "ALL", "Question")
    late = ("robot at http://robot.local/api/tts/speak did not answer within 5 s; check that "
            "the robot is on and not busy")
    assert str(e.value) == late

    def hang(req: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("timed out", request=req)

    with pytest.raises(RobotError) as e:
        _mock(hang, timeout=5.0).say("Hi", "ALL", "Question")
    assert str(e.value) == late
    with pytest.raises(ConfigError, match="robot timeout must be a positive number of "
                                          "seconds, got 0"):
        HTTPRobot("http://robot.local", timeout=0)


def test_read_capped_stops_at_the_cap_and_at_the_deadline() -> None:
    """The one streamed read of the robot adapter and the LLM client: it takes chunks until
    at least ``limit`` bytes are in (the rest is never pulled), and the first chunk that
    arrives after ``t_end`` (one clock reading per chunk) raises Late."""
    from hibridge._http import Late, read_capped

    pulled: list[int] = []

    def chunks() -> Any:
        for k in range(5):
            pulled.append(k)
            yield b"abcd"

    assert read_capped(chunks(), limit=10, t_end=1e9, clock=lambda: 0.0) == b"abcd" * 3
    assert pulled == [0, 1, 2]  # 12 >= 10 after the third: no fourth is read
    assert read_capped(iter([b"ab", b"cd"]), limit=4, t_end=0.0, clock=lambda: 0.0) == b"abcd"
    assert read_capped(iter([]), limit=4, t_end=0.0, clock=lambda: 1.0) == b""
    t = [0.0]

    def clock() -> float:
        t[0] += 1.0
        return t[0]

    with pytest.raises(Late):  # readings 1, 2, 3 are within t_end=2.5: the third chunk is late
        read_capped(iter([b"a"] * 5), limit=100, t_end=2.5, clock=clock)
    assert t[0] == 3.0


def test_a_robot_reply_is_read_up_to_the_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the first MAX_REPLY_BYTES (or the chunk that crosses it) of a reply are read: a
    robot's status and error message fit, a runaway body is never read to its end."""
    import httpx

    from hibridge.errors import RobotError
    from hibridge.runtime import robots

    monkeypatch.setattr(robots, "MAX_REPLY_BYTES", 10)
    pulled: list[bytes] = []

    def body() -> Any:
        for part in (b"abcd", b"efgh", b"ijkl", b"mnop"):
            pulled.append(part)
            yield part

    r = _mock(lambda req: httpx.Response(500, content=body()))
    with pytest.raises(RobotError) as e:
        r.set_light("speaking")
    assert str(e.value) == "robot at http://robot.local/api/led answered HTTP 500: abcdefghijkl"
    assert pulled == [b"abcd", b"efgh", b"ijkl"]


def test_the_utterance_id_is_the_callers_or_the_adapters_own() -> None:
    """HTTPRobot.say takes the dialogue manager's id (unique in the conversation); alone it
    counts its own. ``robots.say`` gives the id only to an adapter that takes one."""
    import httpx

    from hibridge.runtime.robots import say

    ids: list[str] = []

    def handler(req: httpx.Request) -> httpx.Response:
        ids.append(json.loads(req.content)["UtteranceId"])
        return httpx.Response(200, json={})

    r = _mock(handler)
    r.say("Hi", "ALL", "Question")
    say(r, "Hi", "ALL", "Question", lambda: "hibridge-abc-7")
    r.say("Hi", "ALL", "Question")
    assert ids == ["hibridge-1", "hibridge-abc-7", "hibridge-2"]
    rec = RecordingRobot()  # the Robot protocol's say has no id
    asked: list[str] = []
    say(rec, "Hello", "left", "Question", lambda: asked.append("id") or "hibridge-abc-8")
    assert asked == []  # an adapter that takes no id never has one computed
    assert [c.to_dict() for c in rec.take()] == [
        {"kind": "say", "text": "Hello", "addressee": "left", "act": "Question"}]


def test_a_robot_urls_password_is_never_in_a_message() -> None:
    with pytest.raises(ConfigError) as e:
        HTTPRobot("http://misty:secret@192.168.1.2:99999")
    assert "secret" not in str(e.value) and "misty:***@192.168.1.2" in str(e.value)
    dead = HTTPRobot("http://misty:secret@127.0.0.1:9", timeout=0.5)
    with pytest.raises(ServiceError, match="is unreachable") as e:
        dead.set_light("listening")
    assert "secret" not in str(e.value)
    assert "robot at http://misty:***@127.0.0.1:9/" in str(e.value)
    dead.close()
