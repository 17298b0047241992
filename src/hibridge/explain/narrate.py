"""The offline template narrator: explanations a person reads, and the paper's two-part form.

Two styles, the same facts:

- ``person`` (the default): names instead of slots, act names in words, seconds, no feature
  identifiers, one short paragraph per question::

      Who? ... The robot speaks to Chiara on their own. Chiara asked the question the robot
      answers, two turns (3.1 s) ago (a factual question). ...
      What? It will respond with an answer. Its model chose this because the last turn was ...
      Why not the runner-up? The next most likely choice, at 21% against 54%, was to ...

- ``paper``: the paper's Appendix C output, under its two headings
  (``How did the robot decide who to address?`` / ``... what to say?``).

Faithfulness rules (tested on SPRING and simulated decisions): the stated decision is the
network's (argmax joint class; the person an INDIVIDUAL decision addresses is resolved by the
runtime's rule, :mod:`hibridge.runtime.addressee`); every reason is a condition that holds on
the decision point's raw features (a split on the shown path that the point meets, or a fact
about the addressed person's slot); where a head's surrogate disagrees with the network the
text says so for that head and reasons only from the nearest agreeing path. Each sentence's
conditions are returned as structured :class:`~hibridge.explain.paths.Fact` objects.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from hibridge.explain.explanation import WHAT_HEADING, WHO_HEADING, Explanation, Narration
from hibridge.explain.inputs import distinct_pair, format_pair, format_seconds, value_of
from hibridge.explain.paths import Condition, DecisionPath, Fact, PathStep
from hibridge.features import SPEAKER_VALUES, WINDOW
from hibridge.taxonomy import ALL, INDIVIDUAL, INITIATIVE, LEAVES, LEVEL1, RESPONSIVE

STYLES = ("person", "paper")
#: Names that are positions, said as "the left participant".
_POSITIONS = frozenset({"left", "right", "middle", "centre", "center", "front", "back"})
_NUMBER_WORDS = ("one", "two", "three", "four", "five", "six", "seven")
_ORDINAL = {1: "first", 2: "second", 3: "third"}

_ACT_NOUN = {
    "Statement": "a statement",
    "Factual Question": "a factual question",
    "Opinion Question": "a question asking for an opinion",
    "Offer": "an offer",
    "Small Talk": "small talk",
    "Opinion": "an opinion",
    "Comment": "a comment",
    "Follow Up": "a follow-up question",
    "Positive Answer": "a positive answer",
    "Negative Answer": "a negative answer",
    "Other Answer": "an answer other than yes or no",
}

#: What the robot does, for each dialogue-act decision (leaves and first-level classes).
ACT_PHRASE = {
    "Question": "start a new topic by asking a question",
    "Statement": "start a new topic by making a statement",
    "Acknowledgement": "respond to what was just said without changing the topic",
    "Follow-up": "continue the current topic by asking a follow-up question",
    "Answer": "respond with an answer",
    INITIATIVE: "start a new topic",
    RESPONSIVE: "continue the current topic",
}

#: How the text names the choice a head makes (its children, in words).
_CHOICE_WORDS = {
    frozenset({ALL, INDIVIDUAL}): "whether to address the group or one person",
    frozenset({INITIATIVE, RESPONSIVE}): "whether to start a new topic or continue the "
                                         "current one",
    frozenset({"Question", "Statement"}): "whether to ask a question or make a statement",
    frozenset({"Acknowledgement", "Follow-up", "Answer"}): "whether to acknowledge, follow "
                                                           "up or answer",
}

_ACT_LABELS = frozenset(LEAVES) | frozenset(LEVEL1)
#: "... always do so when it {...}" for each dialogue-act leaf.
_ACT_WHEN = {"Question": "asks a question", "Statement": "makes a statement",
             "Acknowledgement": "acknowledges what was just said",
             "Follow-up": "asks a follow-up question", "Answer": "gives an answer"}


# --------------------------------------------------------------------------------------
# Words for people, turns and amounts
# --------------------------------------------------------------------------------------


def person(slot: str, names: Mapping[str, str] | None) -> str:
    """How the text calls the participant in feature slot ``slot``."""
    if slot == SPEAKER_VALUES[0]:
        return "the robot"
    name = (names or {}).get(slot)
    if name is None:
        k = int(slot.rsplit("_", 1)[1]) if slot.startswith("part_") else 0
        return f"the {_ORDINAL.get(k, 'other')} participant"
    if name.casefold() in _POSITIONS:
        return f"the {name} participant"
    return name


#: Sentence starts that _cap capitalises (a participant's name is left as it was given).
_GENERIC_STARTS = ("the ", "nobody", "it ", "everyone", "fewer", "only ", "there ")


def _cap(s: str) -> str:
    return s[:1].upper() + s[1:] if s.startswith(_GENERIC_STARTS) else s


def _turns_ago(k: int) -> int:
    """Window position k (0 = oldest .. WINDOW-1 = most recent) -> turns ago (1 = the last)."""
    return WINDOW - k


def _turn_ref(k: int) -> str:
    n = _turns_ago(k)
    return "the last turn" if n == 1 else f"the turn {_NUMBER_WORDS[n - 1]} turns ago"


def _when(k: int) -> str:
    n = _turns_ago(k)
    return "in the last turn" if n == 1 else f"{_NUMBER_WORDS[n - 1]} turns ago"


#: The participation summaries' families (hibridge.features.PARTICIPATION_FEATURES).
_RANKS = {"first": 0, "second": 1, "third": 2}
_RANK_WORDS = ("the person who has spoken most", "the person who has spoken second most",
               "the person who has spoken third most")


def _parse(feature: str) -> tuple[str, list[str]]:
    """(family, arguments) of a feature name."""
    for fam in ("share_spoken_", "share_addressed_", "human_share_", "group_speaker_human_",
                "group_addressee_human_"):
        if feature.startswith(fam):
            return fam.rstrip("_"), [feature[len(fam):]]
    if feature.startswith("group_act_"):
        k, _, leaf = feature[len("group_act_"):].partition("_")
        return "group_act", [k, leaf]
    if feature == "humans_spoken" or feature in _WHOLE:
        return feature, []
    for fam in ("seq_chunk_utterance_type_", "seq_chunk_speaker_", "seq_chunk_addressee_"):
        if feature.startswith(fam):
            k, _, rest = feature[len(fam):].partition("_")
            return fam[len("seq_chunk_"):-1], [k, rest]
    for fam in ("seq_chunk_present_", "seq_chunk_duration_", "seq_chunk_silence_",
                "global_time_edge_", "global_in_degree_", "global_out_degree_"):
        if feature.startswith(fam):
            name = fam.replace("seq_chunk_", "").replace("global_", "").rstrip("_")
            return name, feature[len(fam):].split("_")
    return "unknown", [feature]


#: Feature families that are about whom people address or who holds the floor (used for "who"
#: in a flat model).
ADDRESSEE_FAMILIES = frozenset({"addressee", "time_edge", "in_degree", "share_spoken",
                                "share_addressed", "human_share", "humans_spoken",
                                "human_spread", "group_addressee_human"})
#: The leaves a grouped act flag stands for, in words (hibridge.features.GROUP_LEAVES).
#: "Question" is the leaf that starts a new topic; "not a question (other than a follow-up)"
#: read as a contradiction beside "it was a follow-up question", so it is named for what it is.
_GROUP_NOUN = {"Question": "an opening question, offer or small talk",
               "Answer": "an answer",
               "Acknowledgement": "an opinion or a comment"}


def _human_at(x: Sequence[float] | None, family_: str, k: int) -> str | None:
    """The human slot that spoke (``speaker``) / was addressed (``addressee``) at window
    position ``k`` of the raw point ``x``."""
    if x is None:
        return None
    for s in SPEAKER_VALUES[1:]:
        if _flag(x, f"seq_chunk_{family_}_{k}_{s}"):
            return s
    return None


def _only_one(x: Sequence[float] | None) -> bool:
    """Whether exactly one human has spoken so far at the raw point ``x``."""
    return x is not None and value_of(x, "humans_spoken") == 1


def _percent(v: float, d: int) -> str:
    """``v`` as a percentage at ``d`` decimals, or one or two more where that would round a
    probability strictly between 0 and 1 to 0% or 100% ("its model gives 100% for speaking"
    was 0.997: "99.7%")."""
    text = f"{v:.{d}%}"
    if 0 < v < 1 and float(text[:-1]) in (0.0, 100.0):
        for more in (d + 1, d + 2):
            text = f"{v:.{more}%}"
            if float(text[:-1]) not in (0.0, 100.0):
                return text
        return f">{100 - 10 ** -(d + 2):.{d + 2}f}%" if v > 0.5 else f"<{10 ** -(d + 2):.{d + 2}f}%"
    return text


def percent_pair(a: float, b: float) -> tuple[str, str]:
    """Two probabilities as percentages, with a decimal more while different values would
    print the same ("at 20% against 20%" was 0.199 against 0.203: "19.9% against 20.3%")."""
    return distinct_pair(_percent, a, b, 0, 3)


def _people(n: int) -> str:
    return "nobody" if n == 0 else "1 person" if n == 1 else f"{n} people"


def _ranked_slot(x: Sequence[float], rank: int) -> str | None:
    """The human slot holding rank ``rank`` (0 = most) of the seconds spoken, when exactly one
    human has that share and it is not 0."""
    shares = [value_of(x, f"share_spoken_{k}") for k in range(1, len(SPEAKER_VALUES))]
    r = value_of(x, ("human_share_first", "human_share_second", "human_share_third")[rank])
    holders = [k for k, v in enumerate(shares, start=1) if v == r]
    return SPEAKER_VALUES[holders[0]] if r > 0 and len(holders) == 1 else None


def step_fact(step: PathStep, names: Mapping[str, str] | None = None,
              present: Sequence[float] | None = None,
              x: Sequence[float] | None = None) -> Fact:
    """A split on the path as one stated fact: its words (:func:`phrase`) and every
    condition they claim (the split; for the participation summaries also the value stated
    and, for a rank named after a person, that the person holds it)."""
    text = phrase(step, names, present, x)
    conds = [step.condition()]
    fam, args = _parse(step.feature)
    if text == _NOTHING_YET and _no_turn_yet(present):
        conds.append(Condition((f"seq_chunk_present_{WINDOW - 1}",), "<=", 0.5))
    elif _absent(step, present) is not None:
        conds.append(Condition((f"seq_chunk_present_{_window_k(fam, args)}",), "<=", 0.5))
    elif step.value == 0 and fam in _NONE_YET:
        conds.append(Condition((step.feature,), "==", 0.0))
        if text == "nobody has been spoken to yet":
            conds.append(Condition(tuple(f"global_in_degree_{i}"
                                         for i in range(len(SPEAKER_VALUES))), "==", 0.0))
    elif fam == "human_spread" and text.startswith(("nobody", "only one")):
        conds.append(Condition(("humans_spoken",), "<", 2.0))
    if fam == "humans_spoken":
        conds.append(Condition((step.feature,), "==", float(round(step.value))))
    if fam == "group_speaker_human" and step.went_left and text.startswith("the robot itself"):
        conds.append(Condition((f"seq_chunk_present_{args[0]}",), ">", 0.5))
    if fam in ("group_speaker_human", "group_addressee_human") and not step.went_left:
        slot = _human_at(x, fam.split("_")[1], int(args[0]))
        if slot is not None:
            conds.append(Condition((f"seq_chunk_{fam.split('_')[1]}_{args[0]}_{slot}",), ">",
                                   0.5))
    if fam == "human_share" and step.value == 0:
        # "fewer than k people", or (below two) "nobody" / "only one person": that count
        said = 1 if text.startswith("nobody") else 2 if text.startswith("only one") else \
            _RANKS[args[0]] + 1
        conds.append(Condition(("humans_spoken",), "<", float(said)))
        if said == 2:
            conds.append(Condition(("humans_spoken",), ">=", 1.0))
    elif fam == "human_share" and x is not None:
        if text.startswith("only one person"):
            conds.append(Condition(("humans_spoken",), "==", 1.0))
        slot = _ranked_slot(x, _RANKS[args[0]])
        if slot is not None:
            own = f"share_spoken_{SPEAKER_VALUES.index(slot)}"
            conds += [Condition((own,), ">=", other=(step.feature,)),
                      Condition((own,), "<=", other=(step.feature,))]
    return Fact(text, tuple(conds))


def family(feature: str) -> str:
    return _parse(feature)[0]


# --------------------------------------------------------------------------------------
# Feature phrases (every phrase states a condition that holds at the point)
# --------------------------------------------------------------------------------------

#: A turn to the whole group counts towards every edge from its speaker and every in-degree
#: (hibridge.features): "spoken to Greta" alone would claim turns that never addressed her.
_WITH_GROUP = ", alone or with the group,"
#: Sentences about one participant's numeric input, as it is (:func:`phrase`; ``bound``: the
#: split's side, e.g. "at most 20%") and as it would have had to be
#: (:func:`condition_phrase`; ``bound``: "at most" / "more than", ``t`` the threshold), with
#: ``who`` the person and ``v`` the value.
_ONE_SLOT: dict[str, tuple[str, str]] = {
    "share_spoken": ("{who} has had {v} of the speaking time so far ({bound})",
                     "{who} had had {bound} {t} of the speaking time (it is {v})"),
    "share_addressed": ("{who} has been spoken to, alone or with the group, for {v} of the "
                        "time anyone was addressed ({bound})",
                        "{who} had been spoken to, alone or with the group, for {bound} {t} "
                        "of the time anyone was "
                        "addressed (it is {v})"),
    "in_degree": ("{who} has been spoken to, alone or with the group, for {v} in all "
                  "({bound})",
                  "{who} had been spoken to, alone or with the group, for {bound} {t} in all "
                  "(it was {v})"),
    "out_degree": ("{who} has spoken for {v} in all ({bound})",
                   "{who} had spoken for {bound} {t} in all (it was {v})"),
}
#: The same for the inputs about the whole conversation (no person), in both tenses.
_WHOLE: dict[str, tuple[str, str]] = {
    # participation_features: (most - least of those who spoke) / (their seconds + 1 s)
    "human_spread": ("the most and the least active person's speaking times differ by {v} of "
                     "the people's speaking time plus one second ({bound})",
                     "the most and the least active person's speaking times had differed by "
                     "{bound} {t} of the people's speaking time plus one second (it is {v})"),
    "seconds_spoken": ("everyone together has spoken for {v} so far ({bound})",
                       "everyone together had spoken for {bound} {t} (it is {v})"),
    "last_turn_share": ("the last turn took {v} of all the speaking time so far ({bound})",
                        "the last turn had taken {bound} {t} of all the speaking time so far "
                        "(it took {v})"),
    "last_turn_vs_recent": ("the last turn lasted {v} as long as the recent turns on average "
                            "({bound})",
                            "the last turn had lasted {bound} {t} as long as the recent turns "
                            "on average (it lasted {v})"),
}


#: Families whose one-hot flags describe the turn at a window position (absent turns too).
_TURN_FAMILIES = frozenset({"speaker", "addressee", "utterance_type", "group_speaker_human",
                            "group_addressee_human", "group_act"})
#: Families whose value 0 means "not yet" (said so, not as "0.0 s in all").
_NONE_YET = frozenset({"in_degree", "out_degree", "time_edge", "share_spoken",
                       "share_addressed", "seconds_spoken"})


def _window_k(fam: str, args: Sequence[str]) -> int | None:
    if fam in _TURN_FAMILIES or fam in ("duration", "silence"):
        return int(args[0])
    return None


def _absent(step: PathStep, present: Sequence[float] | None) -> str | None:
    """Words for a split on a window turn the conversation has not had yet (its flags are 0,
    so "the last turn was not a comment" is true but says nothing)."""
    fam, args = _parse(step.feature)
    k = _window_k(fam, args)
    if k is None or present is None or k >= len(present) or present[k] >= 0.5:
        return None
    n = _turns_ago(k)
    return (_NOTHING_YET if n == 1
            else f"there have not been {_NUMBER_WORDS[n - 1]} turns yet")


#: Before the first turn, every amount that is 0 and every turn not had is this one reason.
_NOTHING_YET = "nobody has spoken yet"


def _no_turn_yet(present: Sequence[float] | None) -> bool:
    """Whether the conversation has had no turn at all (its last window turn is absent)."""
    return present is not None and len(present) > 0 and present[-1] < 0.5


def _zero_yet(step: PathStep) -> bool:
    """A split whose words at the first decision would be another "not yet" (an amount that
    is 0, "fewer than three turns"), which "nobody has spoken yet" implies."""
    fam, _ = _parse(step.feature)
    if fam == "present" or fam.startswith("last_turn_"):
        return step.went_left or fam != "present"
    return step.value == 0 and (fam in _NONE_YET or fam in (
        "humans_spoken", "human_share", "human_spread"))


def _none_yet(fam: str, args: Sequence[str], names: Mapping[str, str] | None,
              x: Sequence[float] | None) -> str:
    """An amount that is 0 because it has not happened yet, in words."""
    if fam == "humans_spoken":
        n = int(round(value_of(x, "humans_spoken"))) if x is not None else 0
        return "nobody has spoken yet" if n == 0 else "only one person has spoken so far"
    if fam == "seconds_spoken":
        return "nobody has spoken yet"
    if fam == "time_edge":
        i, j = (person(SPEAKER_VALUES[int(a)], names) for a in args)
        return f"{i} has not spoken to {j} yet"
    who = person(SPEAKER_VALUES[int(args[0])], names)
    if fam == "share_addressed" and x is not None and sum(
            value_of(x, f"global_in_degree_{i}") for i in range(len(SPEAKER_VALUES))) == 0:
        return "nobody has been spoken to yet"
    if fam in ("in_degree", "share_addressed"):
        return f"nobody has spoken to {who} yet"
    return f"{who} has not spoken yet"


def _was(on: bool, counterfactual: bool) -> str:
    """The verb of a turn's flag: "was (not)", or in a counterfactual's if-clause "had (not)
    been" ("would have chosen it if the last turn had been an answer"), as the numeric
    conditions beside it are said."""
    if counterfactual:
        return "had been" if on else "had not been"
    return "was" if on else "was not"


def phrase(step: PathStep, names: Mapping[str, str] | None = None,
           present: Sequence[float] | None = None, x: Sequence[float] | None = None, *,
           counterfactual: bool = False) -> str:
    """Plain words for a split on the path, as it is true of this moment (``step.holds``).
    With the point's raw features ``x``, a rank of the speaking time names its holder.
    ``counterfactual``: the words of a flag for the if-clause of "would have chosen it if ..."
    (:func:`condition_phrase`), in the past perfect like every other condition there."""
    fam, args = _parse(step.feature)
    on = not step.went_left  # one-hot flags split at 0.5: right = the flag is set
    was = _was(on, counterfactual)
    absent = _absent(step, present)
    if _no_turn_yet(present) and (absent is not None or _zero_yet(step)):
        return _NOTHING_YET  # implies every other "not yet": said once, in those words
    if absent is not None:
        return absent
    if fam == "speaker":
        k, slot = int(args[0]), args[1]
        who = person(slot, names)
        if who == "the robot":
            who = "the robot itself"
        if _turns_ago(k) == 1:
            return f"{who} had just spoken" if on else f"{who} had not just spoken"
        if counterfactual:
            return f"{who} had {'' if on else 'not '}spoken {_when(k)}"
        return f"{who} spoke {_when(k)}" if on else f"{who} did not speak {_when(k)}"
    if fam == "addressee":
        k, target = int(args[0]), args[1]
        to = "the whole group" if target == ALL else person(target, names)
        return f"{_turn_ref(k)} {was} addressed to {to}"
    if fam == "utterance_type":
        k, act = int(args[0]), args[1]
        noun = _ACT_NOUN.get(act, "that kind of utterance")
        return f"{_turn_ref(k)} {was} {noun}"
    if fam == "group_speaker_human":
        k = int(args[0])
        if not on and present is not None and k < len(present):  # a turn, not by a person
            return ("the robot itself had just spoken" if _turns_ago(k) == 1
                    else f"the robot itself spoke {_when(k)}")
        if not on:
            return f"{_turn_ref(k)} {was} by one of the people"
        slot = _human_at(x, "speaker", k)
        who = person(slot, names) if slot is not None else "one of the people"
        if _turns_ago(k) == 1:
            return f"{who} had just spoken"
        return f"{who} {'had spoken' if counterfactual else 'spoke'} {_when(k)}"
    if fam == "group_addressee_human":
        k = int(args[0])
        if not on:
            return f"{_turn_ref(k)} {was} addressed to one of the people alone"
        slot = _human_at(x, "addressee", k)
        to = person(slot, names) if slot is not None else "one of the people"
        return f"{_turn_ref(k)} {was} addressed to {to} alone"
    if fam == "group_act":
        k, noun = int(args[0]), _GROUP_NOUN.get(args[1], "that kind of utterance")
        return f"{_turn_ref(k)} {was} {noun}"
    if fam == "present":
        n = _turns_ago(int(args[0]))
        return (f"the conversation had already had at least {_NUMBER_WORDS[n - 1]} turns"
                if on else f"the conversation had had fewer than {_NUMBER_WORDS[n - 1]} turns")
    if fam == "humans_spoken":
        n = int(round(step.value))
        return ("nobody has spoken yet" if n == 0 else
                f"{_people(n)} {'has' if n == 1 else 'have'} spoken so far")
    if step.value == 0 and fam in _NONE_YET:  # "0.0 s in all" / "0.0% of the time"
        return _none_yet(fam, args, names, x)
    v, t = format_pair(step.feature, step.value, step.threshold)
    bound = f"at most {t}" if step.went_left else f"more than {t}"
    if fam in _ONE_SLOT:
        who = person(SPEAKER_VALUES[int(args[0])], names)
        return _ONE_SLOT[fam][0].format(who=who, v=v, bound=bound)
    if fam == "human_share" and step.value == 0:  # fewer than rank + 1 humans have spoken
        if x is not None and value_of(x, "humans_spoken") < 2:
            return _none_yet("humans_spoken", [], names, x)
        return f"fewer than {_NUMBER_WORDS[_RANKS[args[0]]]} people have spoken so far"
    if fam == "human_share" and _only_one(x) and _ranked_slot(x, 0) is not None:
        # "the person who has spoken most" of one person (README: "only one person ...")
        return (f"only one person has spoken so far, {person(_ranked_slot(x, 0), names)}, "
                f"with {v} of the speaking time ({bound})")
    if fam == "human_share":
        rank = _RANKS[args[0]]
        slot = _ranked_slot(x, rank) if x is not None else None
        who = _RANK_WORDS[rank] if slot is None else \
            f"{person(slot, names)}, {_RANK_WORDS[rank]},"
        return f"{who} has had {v} of the speaking time so far ({bound})"
    if fam.startswith("last_turn_") and present is not None and present[-1] < 0.5:
        return _NOTHING_YET
    if fam == "human_spread" and x is not None and value_of(x, "humans_spoken") < 2:
        return _none_yet("humans_spoken", [], names, x)
    if fam in _WHOLE:
        return _WHOLE[fam][0].format(v=v, bound=bound)
    if fam in ("duration", "silence"):  # an absent turn was said above (_absent)
        k = int(args[0])
        if fam == "duration":
            return f"{_turn_ref(k)} lasted {v} ({bound})"
        return f"the pause before {_turn_ref(k)} was {v} ({bound})"
    if fam == "time_edge":
        i, j = (SPEAKER_VALUES[int(a)] for a in args)
        return (f"{person(i, names)} has spoken to {person(j, names)}{_WITH_GROUP} for {v} in "
                f"all ({bound})")
    return "of the recent course of the conversation"


def condition_phrase(step: PathStep, go_left: bool,
                     names: Mapping[str, str] | None = None) -> str:
    """A hypothetical: what would have had to be true to go ``left``/``right`` at this split
    (contrastive explanations), with the value it has now."""
    fam, args = _parse(step.feature)
    if not step.numeric:
        hypo = PathStep(step.node, step.feature, 0.0 if go_left else 1.0, step.threshold,
                        go_left, False)
        return phrase(hypo, names, counterfactual=True)
    bound = "at most" if go_left else "more than"
    if fam == "humans_spoken":
        k = int(step.threshold)  # counts split at k + 0.5
        now = int(round(step.value))
        need = f"at most {_people(k)}" if go_left else f"at least {_people(k + 1)}"
        return f"{need} had spoken so far ({_people(now)} {'has' if now == 1 else 'have'})"
    v, t = format_pair(step.feature, step.value, step.threshold)
    if fam in _ONE_SLOT:
        who = person(SPEAKER_VALUES[int(args[0])], names)
        return _ONE_SLOT[fam][1].format(who=who, bound=bound, t=t, v=v)
    if fam == "human_share":
        return (f"{_RANK_WORDS[_RANKS[args[0]]]} had had {bound} {t} of the speaking time "
                f"(it is {v})")
    if fam in _WHOLE:
        return _WHOLE[fam][1].format(bound=bound, t=t, v=v)
    if fam == "duration":
        return f"{_turn_ref(int(args[0]))} had lasted {bound} {t} (it lasted {v})"
    if fam == "silence":
        return f"the pause before {_turn_ref(int(args[0]))} had been {bound} {t} (it was {v})"
    if fam == "time_edge":
        i, j = (person(SPEAKER_VALUES[int(a)], names) for a in args)
        return f"{i} had spoken to {j}{_WITH_GROUP} for {bound} {t} in all (it was {v})"
    return f"the conversation had been different ({bound} {t})"


#: How :func:`feature_label` calls the slots when no names are given: people in order of
#: first appearance, as the tree drawings' key says.
SLOT_LABELS: dict[str, str] = {s: f"person {k}" for k, s in enumerate(SPEAKER_VALUES) if k}


def _turn_label(k: int) -> str:
    """Window position ``k`` as a short noun: "last turn", "two turns ago" (:func:`_when`)."""
    return _when(k).removeprefix("in the ")


def feature_label(name: str, names: Mapping[str, str] | None = None) -> str:
    """A short noun phrase for tree input ``name``, in the words of :func:`phrase`, for a
    box of a tree drawing: a quantity as what is measured ("length of the last turn", "the
    robot's share of the speaking time", "time person 1 spoke to the robot"), a 0/1 flag as
    what it says when set ("last turn: an opinion or a comment", "two turns ago: by person
    2"). ``names``: slot -> name (default :data:`SLOT_LABELS`: "person 1" ...)."""
    fam, args = _parse(name)
    names = SLOT_LABELS if names is None else names

    def who(i: str) -> str:
        return person(SPEAKER_VALUES[int(i)], names)

    def own(i: str) -> str:  # "the robot's", "person 1's"
        return f"{who(i)}'s"

    if fam in _TURN_FAMILIES:
        turn = _turn_label(int(args[0]))
        if fam == "speaker":
            return f"{turn}: by {person(args[1], names)}"
        if fam == "addressee":
            to = "the whole group" if args[1] == ALL else person(args[1], names)
            return f"{turn}: to {to}"
        if fam == "utterance_type":
            return f"{turn}: {_ACT_NOUN.get(args[1], args[1])}"
        if fam == "group_act":
            return f"{turn}: {_GROUP_NOUN.get(args[1], args[1])}"
        if fam == "group_speaker_human":
            return f"{turn}: by one of the people"
        return f"{turn}: to one of the people alone"
    if fam == "present":
        n = _turns_ago(int(args[0]))
        return f"at least {_NUMBER_WORDS[n - 1]} turn{'s' if n > 1 else ''} so far"
    if fam == "human_share":
        rank = ("most", "second most", "third most")[_RANKS[args[0]]]
        return f"share of the speaking time of the person who spoke {rank}"
    if fam not in _QUANTITY_LABELS:
        return name
    template, roles = _QUANTITY_LABELS[fam]
    shown = {"turn": lambda a: _turn_ref(int(a)), "who": who, "own": own}
    return template.format(*(shown[r](a) for r, a in zip(roles, args, strict=False)))


#: The label of each quantity family: a template and what each argument of the feature's
#: name is in it (a window position as "the last turn", a slot as a person, or their own).
_QUANTITY_LABELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "duration": ("length of {}", ("turn",)),
    "silence": ("pause before {}", ("turn",)),
    "share_spoken": ("{} share of the speaking time", ("own",)),
    "share_addressed": ("{} share of the time anyone was spoken to", ("own",)),
    "in_degree": ("time {} was spoken to in all", ("who",)),
    "out_degree": ("time {} spoke in all", ("who",)),
    "time_edge": ("time {} spoke to {}", ("who", "who")),
    "humans_spoken": ("people who have spoken", ()),
    "human_spread": ("gap between the most and the least active person", ()),
    "seconds_spoken": ("time everyone has spoken in all", ()),
    "last_turn_share": ("last turn's share of all the speaking time", ()),
    "last_turn_vs_recent": ("length of the last turn against the recent turns' mean", ()),
}


# --------------------------------------------------------------------------------------
# Decisions
# --------------------------------------------------------------------------------------


def _humans(names: Mapping[str, str] | None) -> list[str]:
    return [s for s in (names or {}) if s != SPEAKER_VALUES[0]]


def addressee_phrase(addressee: str, names: Mapping[str, str] | None = None,
                     slot: str | None = None) -> str:
    """``ALL`` -> "address both participants"; INDIVIDUAL with a resolved ``slot`` -> "address
    Chiara on their own"."""
    if addressee == ALL:
        n = len(_humans(names))
        if n == 2:
            return "address both participants"
        if n == 3:
            return "address all three participants"
        return "address the whole group"
    if addressee == INDIVIDUAL:
        if slot is not None:
            return f"address {person(slot, names)} on their own"
        return "address one participant on their own"
    if addressee.startswith("part_"):
        return f"address {person(addressee, names)}"
    return f"address {addressee}"


def act_phrase(act: str) -> str:
    """A dialogue-act decision in natural words ("ask a question", "respond", ...)."""
    return ACT_PHRASE.get(act, "say something")


def decision_parts(behaviour: str) -> tuple[str, str]:
    """(act, addressee) of a joint class name ``Leaf|ADDRESSEE``."""
    act, _, addr = behaviour.partition("|")
    return act, addr


def is_addressee_head(path: DecisionPath, explanation: Explanation) -> bool:
    """A head that chooses whom to address (not a dialogue act)."""
    labels = set()
    head_p = explanation.extras.get("head_proba", {}) if explanation.extras else {}
    if path.head in head_p:
        labels = set(head_p[path.head])
    labels.add(path.choice)
    return not (labels & _ACT_LABELS)


def choice_words(path: DecisionPath, explanation: Explanation) -> str:
    """What a head decides, in words ("whether to address the group or one person")."""
    head_p = explanation.extras.get("head_proba", {}) if explanation.extras else {}
    labels = frozenset(head_p.get(path.head, {})) or frozenset({path.choice})
    if path.choice in ("SPEAK", "SILENT") and path.head == "GATE":
        return "whether to speak now"
    if "|" in path.choice:
        return "whom to address and what to say"
    return _CHOICE_WORDS.get(labels, "its choice here")


# --------------------------------------------------------------------------------------
# Facts about the addressed person (consistent with that person's slot features)
# --------------------------------------------------------------------------------------


def _x(explanation: Explanation) -> list[float] | None:
    return (explanation.extras or {}).get("x")


def _flag(x: Sequence[float], name: str) -> bool:
    from hibridge.features import FEATURE_INDEX
    return x[FEATURE_INDEX[name]] > 0.5


def _value(x: Sequence[float], name: str) -> float:
    from hibridge.features import FEATURE_INDEX
    return float(x[FEATURE_INDEX[name]])


def _act_at(x: Sequence[float], k: int) -> str | None:
    from hibridge.taxonomy import FINE_ACTS
    for a in FINE_ACTS:
        if _flag(x, f"seq_chunk_utterance_type_{k}_{a}"):
            return a
    return None


def _addressee_at(x: Sequence[float], k: int) -> str | None:
    from hibridge.features import ADDRESSEE_VALUES
    for a in ADDRESSEE_VALUES:
        if _flag(x, f"seq_chunk_addressee_{k}_{a}"):
            return a
    return None


#: The acts said as "asked the question the robot answers" (the runtime also answers small
#: talk and offers, :data:`hibridge.runtime.generation.QUESTION_ACTS`, which ask nothing).
_ASKING_ACTS = frozenset({"Factual Question", "Opinion Question", "Follow Up"})


def whom_facts(explanation: Explanation) -> list[Fact]:
    """Why this person (INDIVIDUAL decisions): the runtime's rule and the addressed person's
    own features (their last turn, whom they addressed, how long since they spoke)."""
    slot, rule = explanation.addressee_slot, explanation.addressee_rule
    x = _x(explanation)
    if slot is None or x is None:
        return []
    from hibridge.runtime.addressee import ADDRESSED_ROBOT, ANSWERED
    from hibridge.runtime.generation import QUESTION_ACTS

    names = dict(explanation.participant_names)
    who = person(slot, names)
    facts: list[Fact] = []
    mine = [k for k in range(WINDOW) if _flag(x, f"seq_chunk_speaker_{k}_{slot}")]
    last = max(mine) if mine else None
    if rule == ADDRESSED_ROBOT or (rule == ANSWERED and mine):
        answers = ""
        if rule == ANSWERED:
            # the question answered: their latest question in the window (a turn ending in
            # "?" counts too, which the features do not show: then their latest turn)
            k = max([j for j in mine if _act_at(x, j) in QUESTION_ACTS] or mine)
            conds = [Condition((f"seq_chunk_speaker_{k}_{slot}",), ">", 0.5)]
            conds_t, when = _when_since(x, k) if k == last else ([], _when(k))
            if _act_at(x, k) in _ASKING_ACTS:
                text = f"{who} asked the question the robot answers, {when}"
            else:
                # small talk, an offer (or a turn ending in "?"): what the runtime answers
                # (generation.pending_question) is a turn to the robot, the group or nobody
                to = _addressee_at(x, k)
                if to in ("ROBOT", ALL):
                    conds.append(Condition((f"seq_chunk_addressee_{k}_{to}",), ">", 0.5))
                target = {"ROBOT": " to the robot", ALL: " to the whole group"}.get(to, "")
                text = f"{who} spoke{target} {when}"
                answers = ", and the robot answers that turn"
        else:
            k = max(k for k in mine if _flag(x, f"seq_chunk_addressee_{k}_ROBOT"))
            conds = [Condition((f"seq_chunk_speaker_{k}_{slot}",), ">", 0.5),
                     Condition((f"seq_chunk_addressee_{k}_ROBOT",), ">", 0.5)]
            conds_t, when = _when_since(x, k) if k == last else ([], _when(k))
            text = f"{who} was the last person to speak to the robot, {when}"
        act = _act_at(x, k)
        if act is not None:
            conds.append(Condition((f"seq_chunk_utterance_type_{k}_{act}",), ">", 0.5))
            text += f" ({_ACT_NOUN.get(act, 'a turn')})"
        if k == last:
            conds += conds_t
            last = None  # said already
        facts.append(Fact(text + answers, tuple(conds), "whom"))
    else:
        out_col = f"global_out_degree_{SPEAKER_VALUES.index(slot)}"
        mine_s = _value(x, out_col)
        others = [s for s in _humans(names) if s != slot]
        conds = [Condition((out_col,), "==", round(mine_s, 1))]
        parts = []
        for o in others:
            o_col = f"global_out_degree_{SPEAKER_VALUES.index(o)}"
            conds.append(Condition((out_col,), "<=", other=(o_col,)))
            parts.append(f"{format_seconds(_value(x, o_col))} for {person(o, names)}")
        if mine_s == 0.0:
            text = f"nobody has spoken to the robot recently and {who} has not spoken yet"
        else:
            text = (f"nobody has spoken to the robot recently and {who} has spoken least so far "
                    f"({format_seconds(mine_s)}")
            text += (", against " + _join(parts) + ")") if parts else ")"
        facts.append(Fact(text, tuple(conds), "whom"))
    if last is not None:
        k = last
        to = _addressee_at(x, k)
        conds_t, when = _when_since(x, k)
        conds = [Condition((f"seq_chunk_speaker_{k}_{slot}",), ">", 0.5), *conds_t]
        text = f"they last spoke {when}"
        if to is not None:
            conds.append(Condition((f"seq_chunk_addressee_{k}_{to}",), ">", 0.5))
            target = ("the whole group" if to == ALL else "the robot" if to == "ROBOT"
                      else person(to, names))
            text += f", to {target}"
        facts.append(_and_they(facts, text, conds))
    elif not mine and rule != ADDRESSED_ROBOT and _value(
            x, f"global_out_degree_{SPEAKER_VALUES.index(slot)}") > 0:
        conds = tuple(Condition((f"seq_chunk_speaker_{k}_{slot}",), "<=", 0.5)
                      for k in range(WINDOW))
        facts.append(_and_they(facts, f"they have not spoken in the last "
                                      f"{_NUMBER_WORDS[WINDOW - 1]} turns", conds))
    return facts


def _since(x: Sequence[float], k: int) -> tuple[list[Condition], str]:
    """How long ago the turn at window position ``k`` ended: the pauses and turns after it.

    That sum is the elapsed time only if the floor was free before each of those turns and
    before turn ``k`` itself (a pause above 0). A pause of 0 may be an overlap (a turn inside
    another one, whose end the features do not keep) or turns laid end to end (SPRING's
    estimated timings), so the time is then given as "about"."""
    cols = tuple(c for j in range(k + 1, WINDOW)
                 for c in (f"seq_chunk_silence_{j}", f"seq_chunk_duration_{j}"))
    if not cols:
        return [], ""
    ago = sum(_value(x, c) for c in cols)
    pauses = [f"seq_chunk_silence_{j}" for j in range(k + 1, WINDOW)]
    if k == 0 or _value(x, f"seq_chunk_present_{k - 1}") > 0.5:  # not the first turn
        pauses.append(f"seq_chunk_silence_{k}")
    about = "" if all(_value(x, c) > 0 for c in pauses) else "about "
    return [Condition(cols, "==", round(ago, 1))], f", {about}{format_seconds(ago)} ago"


def _and_they(facts: list[Fact], text: str, conds: Sequence[Condition]) -> Fact:
    """A second fact about the addressed person, said after the first without their name again
    ("Greta was the last person to speak to the robot, ...; they last spoke ..."): one fact,
    both conditions (the first is taken off ``facts``)."""
    first = facts.pop()
    return Fact(f"{first.text}; {text}", (*first.conditions, *conds), "whom")


def _when_since(x: Sequence[float], k: int) -> tuple[list[Condition], str]:
    """When the turn at window position ``k`` was, in turns and seconds with one "ago": "in
    the last turn", "two turns (2.7 s) ago", "three turns (about 3.8 s) ago"."""
    conds, ago = _since(x, k)
    if not ago:
        return conds, _when(k)
    n = _turns_ago(k)
    return conds, f"{_NUMBER_WORDS[n - 1]} turns ({ago[2:-len(' ago')]}) ago"


# --------------------------------------------------------------------------------------
# The narrator
# --------------------------------------------------------------------------------------


def _ranked(steps: Iterable[PathStep]) -> list[PathStep]:
    """The steps that move the path towards its class most first (``contribution``), then,
    if none does, by how much they split (a path whose class is less common at its leaf than
    at the root, the common case of the gate, still has its most telling conditions). A split
    near the root separates much and decides little: it is on the paths of both outcomes, so
    "the last turn was addressed to the robot" was given as the reason for speaking and for
    staying silent alike."""
    steps = list(steps)
    toward = [s for s in steps if s.contribution > 0]
    if toward:
        return sorted(toward, key=lambda s: (-s.contribution, s.depth, s.node))
    return sorted(steps, key=lambda s: (-s.impurity_decrease, s.depth, s.node))


def _top(steps: Iterable[PathStep], k: int, used: Sequence[PathStep] = (),
         words: Callable[[PathStep], str] | None = None) -> list[PathStep]:
    """The ``k`` steps that hold and lead most towards the path's class (:func:`_ranked`),
    none on a feature of ``used`` or of another one chosen, and (with ``words``, how each is
    said) none said in the same words: splits on different columns of a turn not had yet are
    all "nobody has spoken yet", which is one reason, not two."""
    out: list[PathStep] = []
    seen = {s.feature for s in used}
    said = {words(s) for s in used} if words is not None else set()
    for s in _ranked(s for s in steps if s.holds):
        if s.feature in seen:
            continue
        if words is not None:
            text = words(s)
            if text in said:
                continue
            said.add(text)
        seen.add(s.feature)
        out.append(s)
        if len(out) == k:
            break
    return out


def _join(parts: Sequence[str]) -> str:
    if not parts:
        return ""
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " and " + parts[-1]


#: Subjects a run of reasons may share ("the last turn was X and was Y", not "... and the
#: last turn was Y").
_SUBJECTS = tuple(f"the turn {w} turns ago " for w in _NUMBER_WORDS[1:]) + ("the last turn ",)


def _merge_addressees(facts: Sequence[Fact], x: Sequence[float] | None) -> list[Fact]:
    """"The last turn was not addressed to the whole group and was not addressed to one of
    the people alone" as what the turn was (the data tells): "was addressed to the robot" or
    "was addressed to nobody in particular", one fact with both conditions and that one."""
    if x is None:
        return list(facts)
    out = list(facts)
    for k in range(WINDOW):
        pair = (f"seq_chunk_addressee_{k}_{ALL}", f"group_addressee_human_{k}")
        at = [next((i for i, f in enumerate(out) if f.conditions
                    and f.conditions[0].features == (col,) and f.conditions[0].op == "<="
                    and " was not addressed to " in f.text), None) for col in pair]
        if None in at:
            continue
        to = _addressee_at(x, k)
        if to == "ROBOT":
            words = "was addressed to the robot"
            extra: tuple[Condition, ...] = (Condition((f"seq_chunk_addressee_{k}_ROBOT",), ">",
                                                      0.5),)
        elif to is None:
            from hibridge.features import ADDRESSEE_VALUES
            words = "was addressed to nobody in particular"
            extra = tuple(Condition((f"seq_chunk_addressee_{k}_{a}",), "<=", 0.5)
                          for a in ADDRESSEE_VALUES)
        else:
            continue
        first, second = sorted(at)  # type: ignore[type-var]
        a_f, b_f = out[first], out[second]
        merged = Fact(f"{_turn_ref(k)} {words}", (*a_f.conditions, *b_f.conditions, *extra),
                      a_f.kind)
        out[first] = merged
        del out[second]
    return out


def _merge_subjects(facts: Sequence[Fact]) -> list[Fact]:
    """Consecutive reasons about the same turn as one fact: "the last turn was X and was Y",
    not "the last turn was X and the last turn was Y" (their conditions together)."""
    out: list[Fact] = []
    prev = None
    for f in facts:
        subject = next((sub for sub in _SUBJECTS if f.text.startswith(sub)), None)
        if out and subject is not None and subject == prev:
            last = out.pop()
            f = Fact(f"{last.text} and {f.text[len(subject):]}",
                     (*last.conditions, *f.conditions), last.kind)
        out.append(f)
        prev = subject
    return out


#: What? of a flat model when its one tree's reasons were all given under Who? (the same
#: tree decides both: "no reason that holds" was said right after those reasons).
_FLAT_BOTH = ("The same simplified rules decide what it says and whom it addresses, for the "
              "reasons given above")


class TemplateNarrator:
    """Offline narrator (the default): deterministic, instant, no network.

    ``max_features`` is the number of splits per part (the paper's prompt: at most 2);
    ``style`` is ``person`` (default) or ``paper``."""

    source = "template"

    def __init__(self, max_features: int = 2, style: str = "person"):
        if max_features < 1:
            raise ValueError("max_features must be at least 1")
        if style not in STYLES:
            raise ValueError(f"style must be one of {STYLES}, got {style!r}")
        self.max_features = max_features
        self.style = style

    def _who_paths(self, e: Explanation) -> list[DecisionPath]:
        if e.flat:
            return list(e.paths)
        return [p for p in e.paths if is_addressee_head(p, e)]

    def _what_paths(self, e: Explanation) -> list[DecisionPath]:
        if e.flat:
            return list(e.paths)
        return [p for p in e.paths if not is_addressee_head(p, e)]

    def select(self, e: Explanation) -> tuple[list[PathStep], list[PathStep]]:
        """The splits the two parts will mention (who, what): only steps that hold here, of
        paths whose surrogate agrees with the model (on a disagreeing path the steps that
        hold lead the point to the other choice: they are no reason for this one)."""
        k = self.max_features
        words = self._words(e)
        if e.flat:
            steps = [s for s in e.paths[0].steps if s.holds and e.paths[0].agrees]
            who = _top([s for s in steps if family(s.feature) in ADDRESSEE_FAMILIES], k,
                       words=words)
            if len(who) < k:
                who += _top([s for s in steps if s not in who], k - len(who), who, words)
            what = _top([s for s in steps if family(s.feature) not in ADDRESSEE_FAMILIES], k,
                        who, words)
            if len(what) < k:
                what += _top(steps, k - len(what), who + what, words)
            return who, what
        who_steps = [s for p in self._who_paths(e) if p.agrees for s in p.steps]
        what_steps = [s for p in self._what_paths(e) if p.agrees for s in p.steps]
        who = _top(who_steps, k, words=words)
        return who, _top(what_steps, k, who, words)

    def _words(self, e: Explanation) -> Callable[[PathStep], str]:
        """How a reason from a step of ``e`` is said (the text of its :func:`step_fact`)."""
        names = dict(e.participant_names)
        present = (e.extras or {}).get("present")
        x = _x(e)
        return lambda s: phrase(s, names, present, x)

    def _reason_facts(self, steps: Sequence[PathStep], e: Explanation) -> list[Fact]:
        names = dict(e.participant_names)
        present = (e.extras or {}).get("present")
        return _merge_subjects(_merge_addressees(
            [step_fact(s, names, present, _x(e)) for s in steps], _x(e)))

    def _disagreement(self, paths: Sequence[DecisionPath], e: Explanation) -> tuple[str,
                                                                                 list[Fact]]:
        """For each head whose surrogate disagrees with the model: says so, and what the
        nearest rule that makes the model's choice needs that does not hold here."""
        names = dict(e.participant_names)
        text, facts = "", []
        for p in paths:
            if p.agrees:
                continue
            lead = f" On {choice_words(p, e)}, its simplified rules disagree with its model here"
            if p.leaf < 0:
                text += lead + ": none of them makes the model's choice."
                continue
            unmet = [s for s in p.steps if not s.holds]
            conds = [condition_phrase(s, s.went_left, names) for s in unmet]
            # as the contrast's facts: the conditions checked are the point's own side of each
            # split ("(it is 0.0%)"), which is what makes the hypothetical a hypothetical
            facts += [Fact(c, (Condition((s.feature,), ">" if s.went_left else "<=",
                                         float(s.threshold)),), "counterfactual")
                      for c, s in zip(conds, unmet, strict=True)]
            text += lead + (f": they would make its choice only if {_join(conds)}."
                            if conds else ".")
        return text, facts

    def facts(self, e: Explanation) -> dict[str, list[Fact]]:
        """The facts of each part: ``whom`` (the addressed person), ``who`` and ``what``
        (reasons from the shown paths)."""
        who_steps, what_steps = self.select(e)
        return {"whom": whom_facts(e), "who": self._reason_facts(who_steps, e),
                "what": self._reason_facts(what_steps, e),
                "disagree": self._disagreement(e.paths, e)[1]}

    def stated(self, e: Explanation) -> dict[str, Any]:
        """The decision the narration states (always the model's)."""
        act, addr = decision_parts(e.decision.behaviour)
        name = None
        if addr == INDIVIDUAL and e.addressee_slot is not None:
            name = e.participant_names.get(e.addressee_slot, e.addressee_slot)
        return {"behaviour": e.decision.behaviour, "speak": e.decision.speak, "act": act,
                "addressee": ALL if addr == ALL else name}

    def narrate(self, explanation: Explanation, contrast: Any | None = None) -> Narration:
        e = explanation
        facts = self.facts(e)
        if self.style == "paper":
            text = self._paper(e, facts)
            extra: list[Fact] = []
        else:
            text, extra = self._person(e, facts, contrast)
        all_facts = (*facts["whom"], *facts["who"], *facts["what"], *facts["disagree"],
                     *extra)
        return Narration(text=text, source=self.source, facts=tuple(all_facts),
                         stated=self.stated(e))

    # -- the paper's two-part form ------------------------------------------------------

    def _paper(self, e: Explanation, facts: Mapping[str, list[Fact]]) -> str:
        act, addr = decision_parts(e.decision.behaviour)
        names = dict(e.participant_names)
        d = e.decision
        spoke = d.speak or d.p_speak != d.p_speak  # NaN p_speak = no gate: narrate the decision
        lead = "The robot decided to" if spoke else "Had it spoken, the robot would have decided to"

        def sentence(decision: str, fs: Sequence[Fact], paths: Sequence[DecisionPath]) -> str:
            because = _join([f.text for f in fs])
            said = (f"{lead} {decision} because {because}." if because else
                    f"{lead} {decision}; its simplified rules give no condition for this that "
                    f"holds here.")
            return said + self._disagreement(paths, e)[0]

        who_paths = self._who_paths(e)
        # a flat model's one tree decides both: its disagreement is said once
        what_paths = [] if e.flat else self._what_paths(e)
        who = sentence(addressee_phrase(addr, names, e.addressee_slot),
                       [*facts["whom"], *facts["who"]], who_paths)
        same = [] if facts["what"] else self._same_reasons(e, facts["who"])
        what = (f"{lead} {act_phrase(act)} for the same reason: {_join(same)}."
                + self._disagreement(what_paths, e)[0] if same and not facts["what"] else
                f"{lead} {act_phrase(act)}. {_FLAT_BOTH}."
                if e.flat and e.paths[0].agrees and facts["who"] and not facts["what"] else
                sentence(act_phrase(act), facts["what"], what_paths))
        return f"{WHO_HEADING}\n{who}\n\n{WHAT_HEADING}\n{what}"

    # -- for a person ---------------------------------------------------------------------

    def _person(self, e: Explanation, facts: Mapping[str, list[Fact]],
                contrast: Any | None) -> tuple[str, list[Fact]]:
        act, addr = decision_parts(e.decision.behaviour)
        names = dict(e.participant_names)
        d = e.decision
        no_gate = d.p_speak != d.p_speak
        p_s, thr = ("", "") if no_gate else percent_pair(d.p_speak, d.threshold)
        if no_gate or d.speak:
            opening = "" if no_gate else (f"The robot speaks now (its model gives "
                                          f"{p_s} for speaking; it speaks at "
                                          f"{thr} or more). ")
            subject, would = "The robot speaks to", False
        else:
            opening = (f"The robot stays silent now (its model gives {p_s} for "
                       f"speaking; it speaks at {thr} or more). ")
            subject, would = "If it spoke, the robot would speak to", True
        verb = "would address" if would else "addresses"
        who_paths = self._who_paths(e)
        if addr == ALL:
            humans = [person(s, names) for s in _humans(names)]
            whom = "everyone" + (f" ({_join(humans)})" if humans else "")
            why_group = f"It {verb} the group rather than one person"
        elif addr == INDIVIDUAL and e.addressee_slot is not None:
            whom = f"{person(e.addressee_slot, names)} on their own"
            why_group = f"It {verb} one person rather than the group"
        else:
            whom = "one person on their own"
            why_group = f"It {verb} one person rather than the group"
        who = f"Who? {opening}{subject} {whom}."
        if facts["whom"]:
            who += " " + _cap(_join([f.text for f in facts["whom"]])) + "."
        reasons = _join([f.text for f in facts["who"]])
        if reasons:
            who += f" {why_group} because {reasons}."
        elif self._always(e):
            # below an act head (dialogue act first): the choice is always made for that act
            below = all(p is not e.paths[0] for p in who_paths)
            when = _ACT_WHEN.get(act) if below else None
            who += (f" {why_group}: its simplified rules always do so"
                    + (f" when it {when}." if when else "."))
        elif all(p.agrees for p in who_paths):
            who += f" {why_group}; the simplified rules give no reason that holds at this moment."
        else:
            who += f" {why_group}."
        who += self._disagreement(who_paths, e)[0]
        what = f"What? {'It would' if would else 'It will'} {act_phrase(act)}."
        reasons = _join([f.text for f in facts["what"]])
        what_paths = [] if e.flat else self._what_paths(e)  # a flat tree: said under Who?
        same = [] if reasons else self._same_reasons(e, facts["who"])
        if reasons:
            what += f" Its model chose this because {reasons}."
        elif same:
            what += f" Its model chose this for the same reason: {_join(same)}."
        elif e.flat and e.paths[0].agrees and facts["who"]:
            what += f" {_FLAT_BOTH}."
        elif all(p.agrees for p in what_paths) and (not e.flat or e.paths[0].agrees):
            what += " The simplified rules give no reason that holds at this moment."
        what += self._disagreement(what_paths, e)[0]
        text = f"{who}\n{what}"
        extra: list[Fact] = []
        if len(d.top) >= 2:
            runner, extra = self._runner_up(e, contrast)
            text += f"\n{runner}"
        return text, extra

    def why_now(self, e: Explanation) -> Narration:
        """"Why now?": the speak gate's surrogate path in words (``hibridge explain
        --gate-path``), the reasons it gives for speaking or staying silent at this moment."""
        gp, d = e.gate_path, e.decision
        verb = "speaks" if d.speak else "stays silent"
        facts: list[Fact] = []
        if gp is None:
            text = "Why now? This bundle's surrogates have no tree for when to speak."
        elif not gp.agrees:
            text, facts = self._disagreement([gp], e)
            text = f"Why now? The robot {verb} now.{text}"
        else:
            facts = self._reason_facts(_top(gp.steps, self.max_features,
                                            words=self._words(e)), e)
            text = (f"Why now? The robot {verb} now because {_join([f.text for f in facts])}."
                    if facts else f"Why now? The robot {verb} now; its simplified rules give "
                                  f"no reason that holds at this moment.")
        return Narration(text=text, source=self.source, facts=tuple(facts),
                         stated=self.stated(e))

    def _same_reasons(self, e: Explanation, who_facts: Sequence[Fact]) -> list[str]:
        """The reasons of Who? (``who_facts``, the narration's own) that the (agreeing) paths
        deciding what to say give too, in the same words ("nobody has spoken yet" at a first
        decision): said again as "the same reason" rather than "no reason"."""
        if e.flat:
            return []
        who = {f.text for f in who_facts}
        words = self._words(e)
        return list(dict.fromkeys(
            t for p in self._what_paths(e) if p.agrees for st in p.steps
            if st.holds and (t := words(st)) in who))

    def _always(self, e: Explanation) -> bool:
        """Whether every tree deciding whom is a single leaf that makes the decision's choice
        (it makes that choice in every situation: there is no split to state)."""
        paths = self._who_paths(e)
        return (not e.flat and bool(paths)
                and all(p.agrees and not p.steps and p.leaf >= 0 for p in paths))

    def _runner_up(self, e: Explanation, c: Any | None) -> tuple[str, list[Fact]]:
        names = dict(e.participant_names)
        d = e.decision
        alt, p_alt = d.top[1]
        act, addr = decision_parts(alt)
        alt_slot = (e.extras or {}).get("individual_slot") if addr == INDIVIDUAL else None
        alt_words = f"{addressee_phrase(addr, names, alt_slot)} and {act_phrase(act)}"
        alt_p, top_p = percent_pair(p_alt, d.top[0][1])
        text = (f"Why not the runner-up? The next most likely choice, at {alt_p} against "
                f"{top_p}, was to {alt_words}.")
        facts: list[Fact] = []
        if c is not None and c.alternative == alt:
            if c.target_leaf is None:
                # no combination of the head trees' leaves reaches it (contrastive.py)
                text += " No change of the situation makes the robot's simplified rules choose it."
            elif c.splits:
                conds = [condition_phrase(s.step, s.needed == "left", names) for s in c.splits]
                text += f" Its simplified rules would have chosen it if {_join(conds)}."
                facts = [Fact(condition_phrase(s.step, s.needed == "left", names),
                              (s.step.condition(),), "counterfactual") for s in c.splits]
            else:
                text += " The simplified rules already lean that way here; the model does not."
        return text, facts
