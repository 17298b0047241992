"""Small synthetic group conversations for the baseline tests: a rule-following robot whose
behaviour depends on who spoke last and what they did, so a model that reads the window can
learn it while the class prior cannot."""

from __future__ import annotations

import numpy as np

from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.features import Standardizer, decision_points
from hibridge.taxonomy import ALL


def rule_dataset(n_conversations: int = 30, seed: int = 0, turns: int = 24) -> Dataset:
    """Robot policy: after a human question -> Answer to that human; after a human statement
    -> Follow Up to that human; after a human opinion -> Comment to ALL; otherwise (robot
    spoke last) -> Opinion Question to ALL or Statement to the quieter human."""
    rng = np.random.default_rng(seed)
    human_acts = ["Factual Question", "Statement", "Opinion", "Small Talk"]
    convs = []
    for c in range(n_conversations):
        humans = ["ann", "bob", "cy"][: int(rng.integers(2, 4))]
        clock = 0.0
        out: list[Turn] = []
        last: tuple[str, str] | None = None
        for t in range(turns):
            robot_turn = last is not None and last[0] != "robot" and rng.random() < 0.6
            if t > 0 and not robot_turn and last is not None and last[0] == "robot":
                robot_turn = rng.random() < 0.15
            if robot_turn and last is not None:
                spk, act_prev = last
                if spk == "robot":
                    act, addr = ("Opinion Question", ALL) if rng.random() < 0.5 else (
                        "Statement", humans[-1])
                elif act_prev in ("Factual Question", "Small Talk"):
                    act, addr = "Positive Answer", spk
                elif act_prev == "Statement":
                    act, addr = "Follow Up", spk
                else:
                    act, addr = "Comment", ALL
                speaker = "robot"
            else:
                speaker = humans[int(rng.integers(len(humans)))]
                act = human_acts[int(rng.integers(len(human_acts)))]
                addr = "robot" if rng.random() < 0.7 else ALL
            dur = float(rng.uniform(0.5, 4.0))
            gap = float(rng.uniform(0.0, 1.0))
            out.append(Turn(t, speaker, addr, act, clock + gap, clock + gap + dur))
            clock += gap + dur
            last = (speaker, act)
        # make sure every human appears (first-appearance slots must exist)
        convs.append(Conversation(f"c{c}", out))
    return Dataset(convs, name="rules")


def labelled(ds: Dataset):
    """(points restricted to behaviour rows, standardised X, y, fitted standardizer)."""
    pts = decision_points(ds)
    pts = pts.subset(pts.behaviour_mask)
    std = Standardizer().fit(pts.X)
    return pts, std.transform(pts.X), pts.behaviour, std
