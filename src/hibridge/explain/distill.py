"""Distillation points: many more labelled points than the data holds, drawn around real ones.

A surrogate tree fitted on a few hundred real decision points imitates the network badly where
the data is thin. The network can label any feature vector, so we query it on points drawn
*around* the real ones, all of them physically valid conversation states (each is the state of
an edited real conversation, encoded by the same feature code as the data):

- **re-timed**: every turn's duration and the pause before it are scaled by a random factor
  (log-normal), and the conversation re-encoded, so the window's seconds and the interaction
  graph's running totals stay consistent (seconds >= 0, in-degree = sum of the edges into a
  person, out-degree >= the edges out of them);
- **re-sampled turns**: a few turns get another dialogue act (drawn from the acts that kind of
  speaker uses in the data) or another valid addressee (the robot, the group or a person who has
  already taken part, never the speaker), then the conversation is re-encoded;
- **continuations**: from a real prefix, one or two more turns (for a hierarchical model's
  trees four continuations of one to three turns) drawn from the data's own turns (speaker
  role, act, whom they address, duration, pause; with :data:`MARKOV` only turns that
  followed a turn like the last one) are played through
  :class:`~hibridge.features.ConversationState`, the live robot's incremental state.

Every synthetic point records the real decision point it was drawn around (``seed``), so the
caller can keep the held-out real points (and everything drawn around them) out of the fit.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hibridge.data.schema import Conversation, Turn
from hibridge.features import N_FEATURES, ConversationState, FeatureEncoder, silences
from hibridge.taxonomy import ALL, FINE_TO_LEAF

#: Kinds of synthetic point (``Synthetic.kind``).
RETIMED, RESAMPLED, CONTINUED = 1, 2, 3
#: Spread of the log-normal re-timing factors, share of re-sampled turns, continuations per
#: point and the longest continuation (each has 1..that many turns) (measured on SPRING and
#: simulated data; docs/decisions.md, "Surrogate fidelity").
SIGMA = 0.4
RESAMPLE_P = 0.15
CONTINUATIONS = 1
CONTINUATION_TURNS = 2
#: The same for a hierarchical model's trees: its lower heads decide in contexts the real
#: prefixes rarely reach, which longer and more continuations supply (benchmarks/fidelity.py:
#: +0.05 to +0.11 joint fidelity on the simulator's Bayesian bundles; a flat model's single
#: tree loses 0.01-0.05 with them, so it keeps the defaults above).
HIER_CONTINUATIONS = 4
HIER_CONTINUATION_TURNS = 3
#: Continuation turns that follow the data's own sequences: each drawn from the turns that
#: came after a turn like the last one (same speaker kind, act leaf and addressee kind; else
#: the same speaker kind and act leaf; else any turn). Off by default: measured with
#: benchmarks/fidelity.py it lowers SPRING's fidelity (5 -> 3 of 6 bundles meeting every bar;
#: Flat BNN 0.92 -> 0.86) and leaves the simulator's within -0.02..+0.01 (docs/decisions.md).
MARKOV = False
#: Fewest turns that must have followed a kind of turn for the draw to use them.
_MIN_FOLLOWERS = 3


@dataclass
class Synthetic:
    """Raw synthetic rows ``X`` (m, 158), the index of the real decision point each was drawn
    around (``seed``, a row of the real decision-point matrix) and its ``kind``."""

    X: np.ndarray
    seed: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return int(len(self.seed))


@dataclass(frozen=True)
class _Template:
    robot_speaks: bool
    to: str  # "robot", "all", "human", "none"
    act: str
    duration: float
    silence: float


def _to(t: Turn, conv: Conversation) -> str:
    if t.addressee is None:
        return "none"
    if t.addressee == ALL:
        return "all"
    return "robot" if t.addressee == conv.robot else "human"


def _key(t: Turn, conv: Conversation) -> tuple[bool, str, str]:
    """What kind of turn ``t`` is: (the robot speaks, act leaf, addressee kind)."""
    return t.speaker == conv.robot, FINE_TO_LEAF.get(t.dialogue_act, t.dialogue_act), _to(t, conv)


def _templates(convs: Sequence[Conversation]) -> list[_Template]:
    return _templates_and_followers(convs)[0]


def _templates_and_followers(convs: Sequence[Conversation]
                             ) -> tuple[list[_Template], dict[Any, list[int]]]:
    """Every turn of the data as a template, and for each kind of turn (:func:`_key`, and its
    coarser (robot speaks, act leaf) form) the templates of the turns that followed one."""
    out: list[_Template] = []
    followers: dict[Any, list[int]] = {}
    for c in convs:
        prev: Turn | None = None
        gaps = _gaps(c.turns)
        for t, sil in zip(c.turns, gaps, strict=True):
            if prev is not None:
                k = _key(prev, c)
                followers.setdefault(k, []).append(len(out))
                followers.setdefault(k[:2], []).append(len(out))
            out.append(_Template(t.speaker == c.robot, _to(t, c), t.dialogue_act,
                                 max(0.0, t.duration), float(sil)))
            prev = t
    return out, followers


def _gaps(turns: Sequence[Turn]) -> np.ndarray:
    """The silence before each turn, as the features measure it."""
    return silences(np.fromiter((t.start for t in turns), np.float64, len(turns)),
                    np.fromiter((t.end for t in turns), np.float64, len(turns)))


def _draw(tpls: Sequence[_Template], followers: Mapping[Any, list[int]] | None,
          last: tuple[bool, str, str] | None, rng: np.random.Generator) -> _Template:
    """A template for the next turn after a turn of kind ``last`` (any turn without one)."""
    if followers is not None and last is not None:
        for k in (last, last[:2]):
            pool = followers.get(k, ())
            if len(pool) >= _MIN_FOLLOWERS:
                return tpls[pool[int(rng.integers(len(pool)))]]
    return tpls[int(rng.integers(len(tpls)))]


def _retime(conv: Conversation, rng: np.random.Generator, sigma: float) -> list[Turn]:
    """The turns with durations and pauses scaled by log-normal factors (pauses of 0 stay 0)."""
    turns = conv.turns
    n = len(turns)
    fd = rng.lognormal(0.0, sigma, n)
    fs = rng.lognormal(0.0, sigma, n)
    out: list[Turn] = []
    clock = turns[0].start if n else 0.0
    for i, (t, gap) in enumerate(zip(turns, _gaps(turns), strict=True)):
        start = clock + gap * fs[i]
        end = start + max(0.0, t.duration) * fd[i]
        clock = end
        out.append(replace(t, start=float(start), end=float(end)))
    return out


def _resample(turns: list[Turn], robot: str, rng: np.random.Generator, p: float,
              acts: dict[bool, list[str]]) -> list[Turn]:
    """Give about a fraction ``p`` of the turns another act or another valid addressee."""
    seen: list[str] = []
    out: list[Turn] = []
    for t in turns:
        if t.speaker != robot and t.speaker not in seen:
            seen.append(t.speaker)
        if rng.random() < p:
            if rng.random() < 0.5:
                pool = acts[t.speaker == robot]
                t = replace(t, dialogue_act=pool[int(rng.integers(len(pool)))])
            else:
                options = [ALL] + [h for h in seen if h != t.speaker]
                if t.speaker != robot:
                    options.append(robot)
                t = replace(t, addressee=options[int(rng.integers(len(options)))])
        if t.addressee not in (None, ALL, robot) and t.addressee not in seen:
            seen.append(t.addressee)
        out.append(t)
    return out


def _continue_turn(tpl: _Template, conv: Conversation, humans: Sequence[str], n: int,
                   prev_end: float, rng: np.random.Generator) -> Turn:
    robot = conv.robot
    speaker = robot if tpl.robot_speaks or not humans else humans[int(rng.integers(len(humans)))]
    others = [h for h in humans if h != speaker]
    if tpl.to == "none":
        addressee: str | None = None
    elif tpl.to == "all" or (tpl.to == "robot" and speaker == robot) or \
            (tpl.to == "human" and not others):
        addressee = ALL
    elif tpl.to == "robot":
        addressee = robot
    else:
        addressee = others[int(rng.integers(len(others)))]
    start = prev_end + tpl.silence
    return Turn(n, speaker, addressee, tpl.act, float(start), float(start + tpl.duration))


def synthesize(convs: Sequence[Conversation], offsets: np.ndarray, seeds: np.ndarray, *,
               n_target: int, rng: np.random.Generator, sigma: float | None = None,
               resample_p: float | None = None, continuations: int | None = None,
               continuation_turns: int | None = None,
               markov: bool | None = None) -> Synthetic:
    """About ``n_target`` synthetic rows drawn around the real decision points ``seeds``.

    ``offsets[k]`` is the row of conversation ``k``'s first decision point in the real matrix
    (its point ``t`` = the state after ``t`` turns is row ``offsets[k] + t``); only points in
    ``seeds`` (row indices) are drawn around."""
    sigma = SIGMA if sigma is None else sigma
    resample_p = RESAMPLE_P if resample_p is None else resample_p
    continuations = CONTINUATIONS if continuations is None else continuations
    turns_max = CONTINUATION_TURNS if continuation_turns is None else continuation_turns
    seeds = np.unique(np.asarray(seeds, dtype=np.int64))
    empty = Synthetic(np.zeros((0, N_FEATURES)), np.zeros(0, dtype=np.int64),
                      np.zeros(0, dtype=np.int8))
    if len(seeds) == 0 or n_target <= 0:
        return empty
    per_conv: dict[int, np.ndarray] = {}
    conv_of = np.searchsorted(offsets, seeds, side="right") - 1
    for k in np.unique(conv_of):
        per_conv[int(k)] = seeds[conv_of == k] - offsets[k]
    markov = MARKOV if markov is None else markov
    tpls, followers = _templates_and_followers(convs)
    if not markov:
        followers = {}
    acts = {True: [tp.act for tp in tpls if tp.robot_speaks],
            False: [tp.act for tp in tpls if not tp.robot_speaks]}
    for key in (True, False):
        if not acts[key]:
            acts[key] = [tp.act for tp in tpls]
    n_cont = continuations * len(seeds) * turns_max  # up to that many turns each
    copies = max(1, int(np.ceil(max(0, n_target - n_cont) / len(seeds))))
    enc = FeatureEncoder()
    X: list[np.ndarray] = []
    seed_out: list[np.ndarray] = []
    kind_out: list[np.ndarray] = []
    for k, ts in per_conv.items():
        conv = convs[k]
        base = offsets[k]
        for c in range(copies):
            turns = _retime(conv, rng, sigma)
            kind = RETIMED
            if c % 2 == 1:
                turns = _resample(turns, conv.robot, rng, resample_p, acts)
                kind = RESAMPLED
            edited = Conversation(conv.conversation_id, turns, conv.robot, conv.timing)
            if edited.humans != conv.humans:  # an edit changed the slots: not this copy
                continue
            rows = enc.encode_conversation(edited)
            X.append(rows[ts])
            seed_out.append(base + ts)
            kind_out.append(np.full(len(ts), kind, dtype=np.int8))
        # continuations through the live incremental state
        humans = conv.humans
        state = ConversationState(conv.robot, humans)
        want = set(int(t) for t in ts)
        cont_rows: list[np.ndarray] = []
        cont_seed: list[int] = []
        for t in range(len(conv.turns) + 1):
            if t in want:
                for _ in range(continuations):
                    s = copy.deepcopy(state)
                    last = _key(conv.turns[t - 1], conv) if t > 0 else None
                    for j in range(int(rng.integers(1, turns_max + 1))):
                        tpl = _draw(tpls, followers, last, rng)
                        turn = _continue_turn(tpl, conv, humans, t + j,
                                              s.floor_free_at or 0.0, rng)
                        s.update(turn)
                        last = _key(turn, conv)
                        cont_rows.append(s.features())
                        cont_seed.append(base + t)
            if t < len(conv.turns):
                state.update(conv.turns[t])
        if cont_rows:
            X.append(np.asarray(cont_rows))
            seed_out.append(np.asarray(cont_seed, dtype=np.int64))
            kind_out.append(np.full(len(cont_rows), CONTINUED, dtype=np.int8))
    if not X:
        return empty
    return Synthetic(np.concatenate(X).astype(np.float64), np.concatenate(seed_out),
                     np.concatenate(kind_out))
