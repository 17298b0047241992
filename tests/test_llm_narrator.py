"""The LLM narrator: the paper's Appendix B prompts, reply validation and fall back."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from _helpers_explain import NAMES
from _llm_server import FakeLLMServer, Reply

from hibridge.errors import ConfigError
from hibridge.explain.llm_narrator import (
    SYSTEM_PROMPT_TEMPLATE,
    USER_PROMPT_TEMPLATE,
    LLMNarrator,
    parse_narration,
    system_prompt,
    user_prompt,
)
from hibridge.explain.paths import (
    WHAT_HEADING,
    WHO_HEADING,
    Decision,
    DecisionPath,
    Explanation,
    Narration,
    PathStep,
)
from hibridge.llm import LLMClient, LLMConfig

PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "hibridge-paper.tex"


def words(text: str) -> str:
    return " ".join(text.split())


def paper_verbatim(after: str, index: int = 0) -> str:
    """The ``index``-th verbatim block after the line containing ``after`` in the paper."""
    if not PAPER.is_file():
        pytest.skip(f"paper not found at {PAPER}")
    tex = PAPER.read_text(encoding="utf-8")
    rest = tex[tex.index(after):]
    blocks = re.findall(r"\\begin\{verbatim\}\n(.*?)\\end\{verbatim\}", rest, flags=re.S)
    return blocks[index]


# -- the paper's Appendix C examples as Explanation objects ---------------------------------

def step(node, feature, value, threshold, left):
    return PathStep(node=node, feature=feature, value=value, threshold=threshold,
                    went_left=left,
                    numeric=feature.startswith(("global_", "seq_chunk_duration")))


FLAT_PATH = DecisionPath(
    head="SPEAK", predicted="FOLLOW UP/ALL", choice="Follow-up|ALL", leaf=32,
    leaf_class="FOLLOW UP/ALL", steps=(
        step(0, "seq_chunk_duration_1", 0.133, -2.528, False),
        step(2, "seq_chunk_utterance_type_4_Follow Up", 0.0, 0.5, True),
        step(3, "seq_chunk_addressee_4_ROBOT", 0.0, 0.5, True),
        step(4, "global_in_degree_1", 0.475, -1.0, False),
        step(10, "seq_chunk_addressee_4_ALL", 1.0, 0.5, False),
        step(30, "seq_chunk_utterance_type_4_Comment", 0.0, 0.5, True),
        step(31, "seq_chunk_duration_1", 0.133, 0.178, True),
    ))

HIER_PATHS = (
    DecisionPath("SPEAK", "ALL", "ALL", (
        step(0, "seq_chunk_speaker_3_ROBOT", 0.0, 0.5, True),
        step(1, "seq_chunk_addressee_2_ALL", 1.0, 0.5, False),
        step(35, "seq_chunk_utterance_type_4_Follow Up", 0.0, 0.5, True),
        step(36, "seq_chunk_utterance_type_3_Comment", 0.0, 0.5, True),
        step(37, "global_in_degree_2", 1.163, 1.065, False)), 45, "ALL"),
    DecisionPath("ALL-INDIVIDUAL", "RESPONSIVE", "RESPONSIVE", (
        step(0, "seq_chunk_addressee_4_ROBOT", 0.0, 0.5, True),
        step(1, "global_in_degree_0", 2.014, -0.904, False),
        step(5, "seq_chunk_addressee_1_part_3", 0.0, 0.5, True),
        step(6, "seq_chunk_utterance_type_2_Follow Up", 0.0, 0.5, True),
        step(7, "seq_chunk_utterance_type_4_Comment", 0.0, 0.5, True),
        step(8, "seq_chunk_addressee_1_ALL", 0.0, 0.5, True),
        step(9, "seq_chunk_speaker_3_part_2", 1.0, 0.5, False),
        step(15, "global_out_degree_2", 0.595, -0.009, False)), 17, "RESPONSIVE"),
    DecisionPath("RESPONSIVE", "FOLLOW UP", "Follow-up", (
        step(0, "seq_chunk_utterance_type_4_Follow Up", 0.0, 0.5, True),
        step(1, "seq_chunk_utterance_type_4_Factual Question", 0.0, 0.5, True),
        step(2, "seq_chunk_addressee_4_ROBOT", 0.0, 0.5, True),
        step(3, "seq_chunk_duration_4", 0.276, 0.302, True),
        step(4, "global_time_edge_0_2", -0.549, 0.093, True),
        step(5, "global_out_degree_1", 0.002, -0.451, False)), 7, "FOLLOW UP"),
)

DECISION = Decision(p_speak=0.9, speak=True, behaviour="Follow-up|ALL",
                    top=(("Follow-up|ALL", 0.6),), entropy=0.5, mutual_information=0.0)


def explanation(paths=(FLAT_PATH,), structure="flat") -> Explanation:
    return Explanation(decision=DECISION, structure=structure, paths=tuple(paths),
                       speaker_list=("left", "right", "robot"), participant_names=NAMES)


class FakeTemplate:
    def __init__(self):
        self.calls = 0

    def narrate(self, explanation):
        self.calls += 1
        return Narration(f"{WHO_HEADING}\nT1\n\n{WHAT_HEADING}\nT2", source="template")


GOOD = ("How the robot decided who to address?\nThe robot decided to address both participants "
        "because it had just spoken to both.\n\nHow the robot decided what to say?\nThe robot "
        "decided to ask a follow-up question because the topic was still going.")


@pytest.fixture
def llm_server():
    with FakeLLMServer(default=GOOD) as server:
        yield server


def client_for(server, timeout=2.0) -> LLMClient:
    return LLMClient(LLMConfig(server.url, model="gpt-5.4", timeout=timeout, max_retries=0),
                     sleep=lambda s: None)


# -- the prompts are the paper's ---------------------------------------------------------

def test_system_prompt_is_the_papers_word_for_word():
    paper = paper_verbatim(r"\subsection{System Prompt}")
    assert words(SYSTEM_PROMPT_TEMPLATE) == words(paper)
    # same blank-line-separated blocks, each with the same words
    blocks = [words(b) for b in re.split(r"\n\s*\n", SYSTEM_PROMPT_TEMPLATE)]
    assert blocks == [words(b) for b in re.split(r"\n\s*\n", paper.strip())]
    # line structure kept: headings and list items are their own lines
    lines = SYSTEM_PROMPT_TEMPLATE.splitlines()
    for line in ("FORMAT (MANDATORY -- must follow exactly)",
                 "How the robot decided who to address?", "How the robot decided what to say?",
                 "- Keep this exact order",
                 "- Speaker: seq_chunk_speaker_{turn}_{participant}"):
        assert line in lines
    sp = system_prompt(150)
    assert "- Exactly 150 words, divided equally between" in sp
    assert "{n_words}" not in sp and "{turn}_{participant}" in sp
    assert "Exactly 80 words" in system_prompt(80)


def test_user_prompt_is_the_papers():
    paper = paper_verbatim(r"\subsection{User Prompt}")
    assert words(USER_PROMPT_TEMPLATE) == words(paper)
    assert user_prompt("PATH {speaker_list}", ["left"]) == (
        "This is the model explanation: PATH {speaker_list} and this is the speaker list: "
        "['left']")


@pytest.mark.parametrize(("paths", "example"), [((FLAT_PATH,), "Example 2: Flat Decision Path"),
                                                (HIER_PATHS, "Example 1: Hierarchical")])
def test_user_prompt_reproduces_appendix_c_inputs(paths, example):
    """With plain numbers (units=False) the paths are the paper's Appendix C inputs; the
    narrator adds the decision and the facts the template narrator states."""
    narrator = LLMNarrator(None, fallback=FakeTemplate(), units=False)
    system, user = narrator.messages(explanation(paths))
    assert system["content"] == system_prompt(150)
    content = user["content"]
    added = re.search(r"\n\nThe robot's decision: .*?(?= and this is the speaker list)", content,
                      flags=re.S)
    assert added is not None
    assert added.group(0).startswith("\n\nThe robot's decision: address both participants "
                                     "and continue the current topic by asking a follow-up "
                                     "question.\nFacts that hold at this moment:\n- ")
    paper_part = content[:added.start()] + content[added.end():]
    assert words(paper_part) == words(paper_verbatim(example))


def test_sends_the_prompts_and_uses_a_good_reply(llm_server):
    fallback = FakeTemplate()
    narrator = LLMNarrator(client_for(llm_server), n_words=120, fallback=fallback)
    out = narrator.narrate(explanation())
    assert (out.text, out.source) == (
        f"{WHO_HEADING}\nThe robot decided to address both participants because it had just "
        f"spoken to both.\n\n{WHAT_HEADING}\nThe robot decided to ask a follow-up question "
        "because the topic was still going.", "llm")
    assert out.stated["behaviour"] == "Follow-up|ALL" and out.facts
    assert fallback.calls == 0
    (req,) = llm_server.requests
    assert req.json["messages"] == [
        {"role": "system", "content": system_prompt(120)},
        narrator.messages(explanation())[1]]
    assert narrator.messages(explanation())[1]["content"].startswith(
        "This is the model explanation: " + explanation().render_text(units=True))
    assert req.json["model"] == "gpt-5.4" and req.json["max_tokens"] >= 256


# -- fall back ------------------------------------------------------------------------------

def test_falls_back_on_timeout(llm_server):
    llm_server.queue(Reply(content=GOOD, delay=1.0))
    fallback = FakeTemplate()
    narrator = LLMNarrator(client_for(llm_server), timeout=0.2, max_retries=0, fallback=fallback)
    out = narrator.narrate(explanation())
    assert out.source == "template" and out.text.endswith("T2")
    assert out.fallback_reason.startswith("LLM request failed: LLM endpoint")
    assert "timed out after 0.2 s (1 attempt)" in out.fallback_reason


def test_falls_back_on_http_errors(llm_server):
    llm_server.queue(Reply(status=500), Reply(status=401))
    narrator = LLMNarrator(client_for(llm_server), max_retries=0, fallback=FakeTemplate())
    first, second = narrator.narrate(explanation()), narrator.narrate(explanation())
    assert first.source == second.source == "template"
    assert "answered HTTP 500" in first.fallback_reason
    assert "answered HTTP 401" in second.fallback_reason and "API key" in second.fallback_reason


def test_falls_back_on_malformed_body(llm_server):
    llm_server.queue(Reply(body="<html>gateway</html>"))
    out = LLMNarrator(client_for(llm_server), fallback=FakeTemplate()).narrate(explanation())
    assert out.source == "template" and "not JSON" in out.fallback_reason


@pytest.mark.parametrize(("reply", "reason"), [
    ("The robot spoke to both.", "missing heading 'How the robot decided who to address?'"),
    ("How the robot decided who to address?\nBecause.\n", "missing heading 'How the robot "
                                                          "decided what to say?'"),
    ("How the robot decided what to say?\nA.\nHow the robot decided who to address?\nB.",
     "the two headings are in the wrong order"),
    ("How the robot decided who to address?\n\nHow the robot decided what to say?\nB.",
     "no text under the 'who' heading"),
    ("How the robot decided who to address?\nThe SPEAK head chose ALL.\n"
     "How the robot decided what to say?\nB.",
     "the reply shows a model label or feature name (SPEAK)"),
    ("How the robot decided who to address?\nseq_chunk_speaker_3_ROBOT was 0.\n"
     "How the robot decided what to say?\nB.",
     "the reply shows a model label or feature name (seq_chunk_speaker_3_ROBOT)"),
    ("", "empty reply"),
])
def test_falls_back_on_malformed_replies(llm_server, reply, reason):
    llm_server.queue(reply)
    out = LLMNarrator(client_for(llm_server), fallback=FakeTemplate()).narrate(explanation())
    assert out.source == "template"
    assert out.fallback_reason == f"malformed LLM reply: {reason}"


def test_falls_back_without_an_endpoint():
    out = LLMNarrator(None, fallback=FakeTemplate()).narrate(explanation())
    assert out.source == "template"
    assert out.fallback_reason.startswith("no LLM endpoint configured")


def test_tolerates_markdown_and_the_did_form_of_headings():
    reply = ("## **How did the robot decide who to address?**\nIt chose the left participant.\n"
             "\n**How did the robot decide what to say?**\n\nIt decided to answer.\nBriefly.")
    assert parse_narration(reply) == ("It chose the left participant.",
                                      "It decided to answer. Briefly.")


def test_default_fallback_is_the_template_narrator():
    """Without an endpoint the default narrator says exactly what the offline default says
    (the person style, two features per part), and why it fell back."""
    from hibridge.explain.narrate import TemplateNarrator

    assert isinstance(LLMNarrator(None).fallback, TemplateNarrator)
    for e in (explanation(), explanation(HIER_PATHS, "addressee-first")):
        out = LLMNarrator(None).narrate(e)
        assert (out.text, out.source) == (TemplateNarrator().narrate(e).text, "template")
        assert out.fallback_reason.startswith("no LLM endpoint configured")


def test_bad_settings():
    with pytest.raises(ConfigError, match="n_words must be an integer >= 10"):
        LLMNarrator(None, n_words=0, fallback=FakeTemplate())
    with pytest.raises(ConfigError, match="timeout must be > 0"):
        LLMNarrator(None, timeout=0, fallback=FakeTemplate())


def test_falls_back_when_a_custom_backend_raises():
    class Broken:
        def chat(self, messages, temperature=1.0, top_p=1.0, max_tokens=40):
            raise ConnectionError("socket closed")

    out = LLMNarrator(Broken(), fallback=FakeTemplate()).narrate(explanation())
    assert out.source == "template"
    assert out.fallback_reason == "LLM backend error (ConnectionError: socket closed)"
