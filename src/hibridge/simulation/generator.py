"""The generator of conversations: humans follow scenario logic with hidden state, the robot
samples its behaviour from the feature-only policy at every turn.

The fine act inside the robot's chosen leaf and the person addressed by an INDIVIDUAL behaviour
follow fixed rules. Everything is drawn from one ``numpy.random.Generator``: a seed fixes the
output bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hibridge._seeds import check_seed
from hibridge.data.schema import DEFAULT_ROBOT, Conversation, Dataset, Turn
from hibridge.errors import ConfigError
from hibridge.features import ConversationState
from hibridge.progress import ProgressCallback
from hibridge.simulation.policy import POLICIES, scenario_policy
from hibridge.simulation.scenarios import (
    HUMAN_ACTS,
    LEAF_ACT,
    REPLIES,
    SCENARIO_CONTENT,
    Scenario,
)
from hibridge.simulation.truth import TruthRow
from hibridge.taxonomy import ALL, FINE_TO_LEAF, JOINT_CLASSES, split_joint


def _sample(rng: np.random.Generator, p: Sequence[float]) -> int:
    """Index drawn with probabilities proportional to ``p`` (one uniform draw)."""
    r = rng.random() * sum(p)
    acc = 0.0
    for i, w in enumerate(p):
        acc += w
        if r < acc:
            return i
    return max(i for i, w in enumerate(p) if w > 0)


def _choice(rng: np.random.Generator, weights: Mapping[str, float]) -> str:
    keys = list(weights)
    return keys[_sample(rng, list(weights.values()))]


def _pick(rng: np.random.Generator, seq: Sequence[str]) -> str:
    return seq[int(rng.integers(len(seq)))]


class _Fills(dict):  # type: ignore[type-arg]
    """Template slots drawn on first use (``{shop}``, and ``{shop2}`` for a second draw)."""

    def __init__(self, fills: Mapping[str, Sequence[str]], rng: np.random.Generator) -> None:
        super().__init__()
        self._fills, self._rng = fills, rng

    def __missing__(self, key: str) -> str:
        value = _pick(self._rng, self._fills[key.rstrip("2")])
        self[key] = value
        return value


def _text(scn: Scenario, who: str, act: str, rng: np.random.Generator,
          name: str | None) -> str:
    tpl = _pick(rng, scn.templates[f"{who}:{act}"])
    text = tpl.format_map(_Fills(scn.fills, rng))
    if name is not None and who == "robot" and rng.random() < 0.5:
        text = f"{name}, {text[0].lower()}{text[1:]}"
    return text


def _duration(text: str, rng: np.random.Generator, robot: bool) -> float:
    words = len(text.split())
    rate = 2.3 if robot else float(np.clip(rng.normal(2.6, 0.35), 1.5, 4.0))
    noise = float(rng.lognormal(0.0, 0.05 if robot else 0.2))
    return max(0.3, words / rate * noise)


def _gap(rng: np.random.Generator, robot: bool) -> float:
    if robot:
        return float(rng.uniform(0.2, 1.2)) + (float(rng.exponential(1.0))
                                                if rng.random() < 0.1 else 0.0)
    if rng.random() < 0.12:
        return -float(rng.uniform(0.05, 0.6))        # overlap: starts before the last ended
    return float(rng.lognormal(np.log(0.4), 0.7))


@dataclass
class _Ctx:
    humans: list[str]                 # in planned slot order
    appeared: int = 0                 # humans[:appeared] have taken part
    last: Turn | None = None
    talk: np.ndarray | None = None    # seconds spoken per human

    def mark(self, name: str | None) -> None:
        if name is not None and name in self.humans[self.appeared:]:
            # slot order = first appearance, so only the next newcomer may appear
            assert name == self.humans[self.appeared], (name, self.humans, self.appeared)
            self.appeared += 1


def _robot_addressee(scn: Scenario, ctx: _Ctx, rng: np.random.Generator) -> str:
    if ctx.appeared == 0:
        return ctx.humans[0]
    present = ctx.humans[:ctx.appeared]
    last = ctx.last
    if rng.random() < scn.least_active or last is None or last.speaker not in present:
        assert ctx.talk is not None
        talk = ctx.talk[:ctx.appeared]
        if ctx.appeared < len(ctx.humans) and rng.random() < 0.5:
            return ctx.humans[ctx.appeared]            # invite the newcomer
        return present[int(np.argmin(talk))]
    return last.speaker


def _human_move(scenario: str, scn: Scenario, ctx: _Ctx, rng: np.random.Generator,
                must_join: bool) -> tuple[str, str | None, str]:
    last = ctx.last
    present = ctx.humans[:ctx.appeared]
    newcomer = ctx.humans[ctx.appeared] if ctx.appeared < len(ctx.humans) else None
    # who speaks
    if newcomer is not None and (not present or must_join or rng.random() < 0.3):
        speaker = newcomer
    elif last is not None and last.addressee in present and rng.random() < 0.85:
        speaker = last.addressee
    elif last is not None and last.speaker in present and len(present) > 1 \
            and rng.random() < 0.6:
        speaker = _pick(rng, [p for p in present if p != last.speaker])
    else:
        speaker = _pick(rng, present)
    # what
    acts = HUMAN_ACTS[scenario]
    if last is None:
        ctx_key = "start"
    elif FINE_TO_LEAF[last.dialogue_act] == "Question" and last.addressee in (speaker, ALL):
        ctx_key = "asked"
    elif last.speaker == DEFAULT_ROBOT:
        leaf = FINE_TO_LEAF[last.dialogue_act]
        ctx_key = {"Statement": "robot_statement", "Answer": "robot_answer"}.get(
            leaf, "robot_other")
    else:
        ctx_key = "human"
    table = acts[ctx_key]
    if ctx_key == "asked" and last is not None and last.dialogue_act in REPLIES:
        table = REPLIES[last.dialogue_act]       # yes/no to an offer, chat back to small talk
    act = _choice(rng, table)
    # to whom
    others = [p for p in present if p != speaker]
    if rng.random() < 0.04:
        addressee: str | None = None
    elif ctx_key == "asked" and last is not None:
        addressee = last.speaker if rng.random() < 0.8 else ALL
    elif FINE_TO_LEAF[act] == "Question":
        r = rng.random()
        addressee = (DEFAULT_ROBOT if r < scn.human_to_robot or not others
                     else ALL if r < scn.human_to_robot + 0.15 else _pick(rng, others))
    else:
        r = rng.random()
        if last is not None and last.speaker != speaker and r < 0.55:
            addressee = last.speaker
        elif r < 0.75:
            addressee = ALL
        elif others and r < 0.9:
            addressee = _pick(rng, others)
        else:
            addressee = DEFAULT_ROBOT
    if addressee == speaker:
        addressee = DEFAULT_ROBOT
    return speaker, addressee, act


def _conversation(scenario: str, index: int, rng: np.random.Generator,
                  ) -> tuple[Conversation, list[TruthRow]]:
    scn = SCENARIO_CONTENT[scenario]
    policy = POLICIES[scenario]
    cid = f"{scenario}-{index:05d}"
    size = int(scn.group_sizes[int(rng.integers(len(scn.group_sizes)))])
    humans = [str(n) for n in rng.choice(scn.names, size=size, replace=False)]
    length = int(rng.integers(scn.length[0], scn.length[1] + 1))
    ctx = _Ctx(humans, talk=np.zeros(size))
    state = ConversationState(DEFAULT_ROBOT, humans)
    turns: list[Turn] = []
    truth: list[TruthRow] = []
    clock = 0.0
    t = 0
    while t < length or ctx.appeared < size:
        x = state.features()
        p_speak, p_class = policy.row(x)
        if rng.random() < p_speak:
            probs = p_class.tolist()
            b = _sample(rng, probs)
            leaf, addr_class = split_joint(JOINT_CLASSES[b])
            acts = scn.robot_acts[leaf] if leaf in scn.robot_acts else {LEAF_ACT[leaf]: 1.0}
            act = _choice(rng, acts)
            addressee = ALL if addr_class == ALL else _robot_addressee(scn, ctx, rng)
            speaker = DEFAULT_ROBOT
            text = _text(scn, "robot", act, rng, None if addressee == ALL else addressee)
            truth.append(TruthRow(cid, t, p_speak, tuple(probs), 1, b))
        else:
            speaker, addressee, act = _human_move(scenario, scn, ctx, rng,
                                                  must_join=t >= length - 2)
            text = _text(scn, "human", act, rng, None)
            truth.append(TruthRow(cid, t, p_speak, tuple(p_class.tolist()), 0, -1))
        robot = speaker == DEFAULT_ROBOT
        ctx.mark(speaker)
        ctx.mark(addressee)
        # an overlap starts before the previous turn ends, never before it starts
        start = round(max(turns[-1].start, clock + _gap(rng, robot)), 3) if turns else 0.0
        end = round(start + _duration(text, rng, robot), 3)
        turn = Turn(t, speaker, addressee, act, start, end, text)
        if not robot:
            ctx.talk[humans.index(speaker)] += turn.duration  # type: ignore[index]
        state.update(turn)
        turns.append(turn)
        ctx.last = turn
        clock = max(clock, end)
        t += 1
    conv = Conversation(cid, turns, DEFAULT_ROBOT, timing="recorded")
    assert conv.humans == tuple(humans), (conv.humans, humans)
    return conv, truth


def simulate(scenario: str, n_conversations: int, seed: int = 0,
             progress: ProgressCallback | None = None) -> tuple[Dataset, list[TruthRow]]:
    """Generate ``n_conversations`` of ``scenario`` and the exact policy at every decision
    point. A fixed seed gives identical conversations and truth."""
    scenario_policy(scenario)
    if n_conversations < 1:
        raise ConfigError("--conversations must be at least 1")
    rng = np.random.default_rng(check_seed(seed))
    convs: list[Conversation] = []
    truth: list[TruthRow] = []
    for i in range(n_conversations):
        conv, rows = _conversation(scenario, i, rng)
        convs.append(conv)
        truth.extend(rows)
        if progress is not None:
            progress("simulate", i + 1, n_conversations)
    notes = [f"simulated by hibridge: scenario={scenario}, conversations={n_conversations}, "
             f"seed={seed}; the robot policy depends only on the 158 features"]
    return Dataset(convs, name=f"sim-{scenario}", source="hibridge simulate", notes=notes), truth

