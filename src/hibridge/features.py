"""The 158-feature conversation state (paper Sec. 4.1, Appendix A; DESIGN.md "Features").

Column names and order are part of every file format (features CSV, bundles, surrogates).
"""

from __future__ import annotations

from hibridge.taxonomy import FINE_ACTS

#: Window of the most recent turns (position 0 = oldest, WINDOW-1 = most recent).
WINDOW = 6
#: Participant slots: 0 = robot, 1..3 = humans by first appearance.
N_SLOTS = 4
SPEAKER_VALUES: tuple[str, ...] = ("ROBOT", "part_1", "part_2", "part_3")
ADDRESSEE_VALUES: tuple[str, ...] = ("ROBOT", "part_1", "part_2", "part_3", "ALL")


def _names() -> tuple[str, ...]:
    out: list[str] = []
    for k in range(WINDOW):
        out += [f"seq_chunk_speaker_{k}_{v}" for v in SPEAKER_VALUES]
        out += [f"seq_chunk_addressee_{k}_{v}" for v in ADDRESSEE_VALUES]
        out += [f"seq_chunk_utterance_type_{k}_{a}" for a in FINE_ACTS]
        out += [f"seq_chunk_present_{k}", f"seq_chunk_duration_{k}", f"seq_chunk_silence_{k}"]
    out += [f"global_time_edge_{i}_{j}" for i in range(N_SLOTS) for j in range(N_SLOTS) if i != j]
    out += [f"global_in_degree_{i}" for i in range(N_SLOTS)]
    out += [f"global_out_degree_{i}" for i in range(N_SLOTS)]
    return tuple(out)


#: The 158 feature names in their fixed order.
FEATURE_NAMES: tuple[str, ...] = _names()
N_FEATURES = len(FEATURE_NAMES)
FEATURE_INDEX: dict[str, int] = {n: i for i, n in enumerate(FEATURE_NAMES)}
#: Numeric (standardised) columns: durations, silences and the interaction graph (32 columns);
#: all others are one-hot / binary and are never standardised.
NUMERIC_FEATURES: tuple[str, ...] = tuple(
    n for n in FEATURE_NAMES
    if n.startswith(("seq_chunk_duration_", "seq_chunk_silence_", "global_"))
)
assert N_FEATURES == 158, N_FEATURES
