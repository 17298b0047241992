"""hibridge.runtime: the real-time dialogue manager for a live robot (paper Sec. 7).

Perception (act + addressee of each utterance) -> ``Session`` (incremental state, the
bundle's gate and behaviour model, a ``Decision``) -> generation (the robot's utterance) ->
a ``Robot`` adapter (speech, gaze, gesture, chest light), glued by ``DialogueManager`` with the
paper's silence windows (``TurnTaker``); served over HTTP/WebSocket by ``server.create_app``.
"""

from hibridge.runtime.generation import (
    Generated,
    GenerationRequest,
    Generator,
    LLMGenerator,
    TemplateGenerator,
)
from hibridge.runtime.manager import DialogueManager, Outcome, RobotTurn
from hibridge.runtime.perception import LLMPerception, Perceived, Perception, RuleBasedPerception
from hibridge.runtime.robots import (
    GESTURES,
    GROUP,
    ConsoleRobot,
    HTTPRobot,
    RecordingRobot,
    Robot,
    gaze_target,
    gesture_for,
)
from hibridge.runtime.session import Decision, Session
from hibridge.runtime.turn_taking import FloorOpen, TurnEnded, TurnTaker, Utterance

__all__ = [
    "GESTURES", "GROUP", "ConsoleRobot", "Decision", "DialogueManager", "FloorOpen", "Generated",
    "GenerationRequest", "Generator", "HTTPRobot", "LLMGenerator", "LLMPerception", "Outcome",
    "Perceived", "Perception", "RecordingRobot", "Robot", "RobotTurn", "RuleBasedPerception",
    "Session", "TemplateGenerator", "TurnEnded", "TurnTaker", "Utterance", "gaze_target",
    "gesture_for",
]
