"""Robot adapters: one small ``Robot`` protocol, and the embodiment rules of the paper's
in-person study (Sec. 7, Misty II): gaze towards the addressed participant, or the midpoint
between the participants when addressing the group; one fixed arm gesture per dialogue act;
a chest light green while listening and red while speaking.

Adapters: ``RecordingRobot`` (records commands; tests, dry runs, the web service),
``ConsoleRobot`` (writes one line per command through a callable the CLI gives it) and
``HTTPRobot`` (posts JSON commands to a robot's REST API).

``HTTPRobot`` payloads (``dialect="misty"``, the Misty II REST API; ``base_url`` e.g.
``http://192.168.1.20``)::

    POST {base}/api/led        {"red": 0, "green": 255, "blue": 0}
    POST {base}/api/head       {"Pitch": 0, "Roll": 0, "Yaw": <deg>, "Velocity": 60,
                                "Units": "degrees"}
    POST {base}/api/arms/set   {"LeftArmPosition": <deg>, "RightArmPosition": <deg>,
                                "LeftArmVelocity": 60, "RightArmVelocity": 60,
                                "Units": "degrees"}
    POST {base}/api/tts/speak  {"Text": "...", "Flush": false,
                                "UtteranceId": "hibridge-<session>-<n>"}

(``<n>``: the robot's n-th utterance of the conversation, ``<session>`` the service's session
id: unique within a session across rebuilds and restarts, and a step that was refused and is
sent again reuses the id of the utterance that was not spoken; ``DialogueManager
.utterance_id``.)

``dialect="hibridge"`` (a neutral format for any robot bridge; one endpoint per command)::

    POST {base}/say      {"text": "...", "addressee": "left" | "ALL", "act": "Question"}
    POST {base}/look_at  {"target": "left" | "GROUP", "yaw": <deg or null>}
    POST {base}/gesture  {"act": "Question", "gesture": "raise_right_arm",
                          "left_arm": <deg>, "right_arm": <deg>}
    POST {base}/light    {"state": "listening" | "speaking", "rgb": [r, g, b]}

Yaw angles come from ``positions`` (participant name -> head yaw in degrees, e.g. the seat
layout ``{"left": 30, "right": -30}``); a participant without a position gets yaw null
(hibridge dialect) or 0 (Misty).
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import httpx

from hibridge._http import Late, read_capped
from hibridge._urls import redact
from hibridge.errors import ConfigError, RobotError
from hibridge.taxonomy import ALL, LEAVES

#: Gaze target meaning "the midpoint between the participants" (group address).
GROUP = "GROUP"
LISTENING = "listening"
SPEAKING = "speaking"
LIGHT_STATES: tuple[str, ...] = (LISTENING, SPEAKING)
#: Chest light colours (paper: green while listening, red while speaking).
LIGHT_RGB: dict[str, tuple[int, int, int]] = {LISTENING: (0, 255, 0), SPEAKING: (255, 0, 0)}


@dataclass(frozen=True)
class Gesture:
    """A fixed arm pose. Angles in the Misty convention: -90 = arm straight up, 0 = forward,
    90 = down along the body."""

    name: str
    left_arm: float
    right_arm: float


#: One gesture per dialogue act (leaf). As in the paper these only add movement; they are not
#: meant to be told apart by the participants.
GESTURES: dict[str, Gesture] = {
    "Question": Gesture("raise_right_arm", 90.0, -45.0),
    "Statement": Gesture("both_arms_forward", 0.0, 0.0),
    "Acknowledgement": Gesture("both_arms_low", 45.0, 45.0),
    "Follow-up": Gesture("raise_left_arm", -45.0, 90.0),
    "Answer": Gesture("both_arms_high", -60.0, -60.0),
}
assert set(GESTURES) == set(LEAVES)
REST_ARMS = Gesture("rest", 90.0, 90.0)


def gesture_for(act: str) -> Gesture:
    """The gesture of a leaf dialogue act (``Question`` ...); a fine act is mapped to its leaf."""
    from hibridge.taxonomy import FINE_TO_LEAF

    leaf = act if act in GESTURES else FINE_TO_LEAF.get(act)
    if leaf is None:
        raise ConfigError(f"no gesture for dialogue act {act!r}; expected one of "
                          f"{', '.join(LEAVES)}")
    return GESTURES[leaf]


def gaze_target(addressee: str) -> str:
    """Where the robot looks while speaking: the addressed person, or ``GROUP`` (the midpoint
    between the participants) for the whole group."""
    return GROUP if addressee == ALL else addressee


def group_yaw(positions: Mapping[str, float], participants: Sequence[str]) -> float | None:
    """Yaw of the midpoint between the participants that have a known position."""
    yaws = [float(positions[p]) for p in participants if p in positions]
    if not yaws:
        return None
    return (min(yaws) + max(yaws)) / 2.0


@runtime_checkable
class Robot(Protocol):
    """What the dialogue manager asks a robot to do."""

    def say(self, text: str, addressee: str, act: str) -> None: ...

    def look_at(self, target: str) -> None: ...

    def gesture(self, act: str) -> None: ...

    def set_light(self, state: str) -> None: ...


def say(robot: Robot, text: str, addressee: str, act: str,
        utterance_id: Callable[[], str]) -> None:
    """``robot.say``, with the utterance's id (``utterance_id()``: ``DialogueManager
    .utterance_id``, computed only when used) for an adapter whose ``say`` takes an
    ``utterance_id`` keyword (``HTTPRobot``: Misty's ``UtteranceId``); the ``Robot``
    protocol's ``say`` needs none."""
    if _takes_utterance_id(type(robot)):
        robot.say(text, addressee, act, utterance_id=utterance_id())  # type: ignore[call-arg]
    else:
        robot.say(text, addressee, act)


@functools.cache
def _takes_utterance_id(kind: type) -> bool:
    """Whether the ``say`` of robot class ``kind`` takes an ``utterance_id`` keyword (read
    once per class, not per utterance)."""
    try:
        return "utterance_id" in inspect.signature(kind.say).parameters
    except (AttributeError, TypeError, ValueError):  # no say on the class, or no signature
        return False


def _check_light(state: str) -> None:
    if state not in LIGHT_STATES:
        raise ConfigError(f"unknown light state {state!r}; expected one of "
                          f"{', '.join(LIGHT_STATES)}")


@dataclass(frozen=True)
class Command:
    """One recorded robot command (``kind`` in say / look_at / gesture / light)."""

    kind: str
    args: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.args}


@dataclass
class RecordingRobot:
    """Keeps every command in ``commands`` (thread-safe); used by tests, dry runs and the web
    service, which returns the commands of each robot turn to the client."""

    commands: list[Command] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def _add(self, kind: str, **args: Any) -> None:
        with self._lock:
            self.commands.append(Command(kind, args))

    def say(self, text: str, addressee: str, act: str) -> None:
        self._add("say", text=text, addressee=addressee, act=act)

    def look_at(self, target: str) -> None:
        self._add("look_at", target=target)

    def gesture(self, act: str) -> None:
        self._add("gesture", act=act, gesture=gesture_for(act).name)

    def set_light(self, state: str) -> None:
        _check_light(state)
        self._add("light", state=state)

    def take(self) -> list[Command]:
        """Return and forget the commands recorded so far."""
        with self._lock:
            out, self.commands = self.commands, []
        return out


class ConsoleRobot:
    """Writes each command as one line through ``write`` (the CLI passes a rich printer);
    library code never prints."""

    def __init__(self, write: Callable[[str], None]):
        self.write = write

    def say(self, text: str, addressee: str, act: str) -> None:
        self.write(f"robot -> {addressee} [{act}]: {text}")

    def look_at(self, target: str) -> None:
        self.write(f"(looks at {'the group' if target == GROUP else target})")

    def gesture(self, act: str) -> None:
        self.write(f"(gesture {gesture_for(act).name})")

    def set_light(self, state: str) -> None:
        _check_light(state)
        self.write(f"(light {'green' if state == LISTENING else 'red'})")


DIALECTS: tuple[str, ...] = ("misty", "hibridge")
#: Bytes of a robot's reply read (enough for a status and an error message).
MAX_REPLY_BYTES = 64 << 10


def check_robot_url(base_url: str) -> str:
    """``base_url`` without its trailing slash, checked with httpx's own parser (what every
    request will parse), so that a bad URL is refused at start-up, not at the first turn."""
    raw = str(base_url).strip()
    what = f"robot URL {redact(str(base_url))!r}"
    try:
        parsed = httpx.URL(raw)
        port = parsed.port
    except (httpx.InvalidURL, TypeError, ValueError) as e:
        raise ConfigError(f"{what} is not a valid URL ({e}); give e.g. "
                          f"http://192.168.1.20") from None
    if parsed.scheme not in ("http", "https") or "://" not in raw:
        raise ConfigError(f"{what} must start with http:// or https://, e.g. "
                          f"http://192.168.1.20")
    if not parsed.host:
        raise ConfigError(f"{what} has no host name or address after {parsed.scheme}://; "
                          f"give e.g. {parsed.scheme}://192.168.1.20")
    if port is not None and not 0 < port < 65536:
        raise ConfigError(f"{what} has port {port}; a port is 1 to 65535")
    if parsed.query or parsed.fragment:
        raise ConfigError(f"{what} has a query or a fragment; give the robot's base URL, "
                          f"e.g. http://192.168.1.20")
    return raw.rstrip("/")


def check_positions(positions: Mapping[str, Any]) -> dict[str, float]:
    """Participant name -> head yaw in degrees, each a finite number (NaN or infinity would
    fail every robot turn in the JSON encoder)."""
    out: dict[str, float] = {}
    for name, value in positions.items():
        try:
            yaw = float(value)
        except (TypeError, ValueError):
            yaw = math.nan
        if not math.isfinite(yaw):
            raise ConfigError(f"position of {name!r}: {value!r} is not a finite number of "
                              f"degrees")
        out[str(name)] = yaw
    return out


class HTTPRobot:
    """Posts JSON commands to a robot's REST endpoint (payloads in the module docstring).

    ``positions`` maps participant names to head yaw (degrees, finite) for the gaze rule. The
    URL is checked at once (``check_robot_url``); a failed request raises ``RobotError`` (a
    ``ServiceError``) naming the URL and status, so a live run shows what broke.
    """

    def __init__(self, base_url: str, *, dialect: str = "misty",
                 positions: Mapping[str, float] | None = None,
                 participants: Sequence[str] = (), timeout: float = 5.0,
                 transport: httpx.BaseTransport | None = None,
                 clock: Callable[[], float] = time.monotonic):
        url = check_robot_url(base_url)
        if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
            raise ConfigError(f"robot timeout must be a positive number of seconds, got "
                              f"{timeout!r}")
        if dialect not in DIALECTS:
            raise ConfigError(f"unknown robot dialect {dialect!r}; choose one of "
                              f"{', '.join(DIALECTS)}")
        self.base_url = url
        self.dialect = dialect
        self.positions = check_positions(positions or {})
        self.participants = list(participants) or list(self.positions)
        self.timeout = float(timeout)
        self._clock = clock
        self._http = httpx.Client(timeout=timeout, transport=transport)
        self._n_utterances = 0
        self._lock = threading.Lock()

    def close(self) -> None:
        self._http.close()

    def _post(self, path: str, payload: dict[str, Any]) -> None:
        """One command. The whole reply must arrive within ``timeout`` s (httpx's timeout is
        per read, which a robot sending a byte at a time never trips, and the session waits
        on every command): a reply still coming after that is refused at its next chunk, so
        the session waits at most about twice ``timeout`` (the last read's own timeout),
        where the LLM client, whose replies take seconds, reads in a worker thread to stop
        exactly at its deadline. A Misty reply ``{"status": "Failed"}`` is a failure too."""
        url = f"{self.base_url}{path}"
        t_end = self._clock() + self.timeout
        shown = redact(url)  # a URL's password never goes into a message
        late = RobotError(f"robot at {shown} did not answer within {self.timeout:g} s; check "
                          f"that the robot is on and not busy")
        try:
            with self._http.stream("POST", url, json=payload) as r:
                body = read_capped(r.iter_bytes(), limit=MAX_REPLY_BYTES, t_end=t_end,
                                   clock=self._clock)  # the first MAX_REPLY_BYTES, or more
                status = r.status_code
        except Late:
            raise late from None
        except httpx.TimeoutException as e:
            raise late from e
        # InvalidURL and StreamError are not HTTPErrors; a payload that JSON cannot encode
        # (ValueError) cannot come from the checked positions, but must not be a crash either
        except (httpx.HTTPError, httpx.InvalidURL, httpx.StreamError, ValueError) as e:
            raise RobotError(f"robot at {shown} is unreachable ({type(e).__name__}: {e}); "
                             f"check the robot URL and that the robot is on") from e
        text = body.decode("utf-8", "replace")
        snippet = " ".join(text.split())[:200]
        if status >= 400:
            raise RobotError(f"robot at {shown} answered HTTP {status}: {snippet}")
        if self.dialect == "misty":
            try:
                reply = json.loads(text)
            except ValueError:
                return  # not JSON: nothing says it failed
            if isinstance(reply, dict) and str(reply.get("status", "")).lower() == "failed":
                why = reply.get("error") or reply.get("errorMessage") or snippet
                raise RobotError(f"robot at {url} refused the command: "
                                 f"{' '.join(str(why).split())[:200]}")

    def yaw_of(self, target: str) -> float | None:
        if target == GROUP:
            return group_yaw(self.positions, self.participants)
        return self.positions.get(target)

    def say(self, text: str, addressee: str, act: str, utterance_id: str | None = None
            ) -> None:
        """Speak ``text``. ``utterance_id``: Misty's ``UtteranceId`` (the dialogue manager
        gives its own, unique in the conversation across rebuilds and restarts); without
        one, ``hibridge-<n>`` counted by this adapter object."""
        if utterance_id is None:
            with self._lock:
                self._n_utterances += 1
                utterance_id = f"hibridge-{self._n_utterances}"
        if self.dialect == "misty":
            self._post("/api/tts/speak", {"Text": text, "Flush": False,
                                          "UtteranceId": utterance_id})
        else:
            self._post("/say", {"text": text, "addressee": addressee, "act": act})

    def look_at(self, target: str) -> None:
        yaw = self.yaw_of(target)
        if self.dialect == "misty":
            self._post("/api/head", {"Pitch": 0, "Roll": 0, "Yaw": 0.0 if yaw is None else yaw,
                                     "Velocity": 60, "Units": "degrees"})
        else:
            self._post("/look_at", {"target": target, "yaw": yaw})

    def gesture(self, act: str) -> None:
        g = gesture_for(act)
        if self.dialect == "misty":
            self._post("/api/arms/set", {"LeftArmPosition": g.left_arm,
                                         "RightArmPosition": g.right_arm,
                                         "LeftArmVelocity": 60, "RightArmVelocity": 60,
                                         "Units": "degrees"})
        else:
            self._post("/gesture", {"act": act, "gesture": g.name, "left_arm": g.left_arm,
                                    "right_arm": g.right_arm})

    def set_light(self, state: str) -> None:
        _check_light(state)
        r, g, b = LIGHT_RGB[state]
        if self.dialect == "misty":
            self._post("/api/led", {"red": r, "green": g, "blue": b})
        else:
            self._post("/light", {"state": state, "rgb": [r, g, b]})
