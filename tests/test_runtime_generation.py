"""Template and LLM utterance generation (paper Step 7)."""

from __future__ import annotations

import pytest
from _helpers_runtime import FakeChat

from hibridge.data.schema import Turn
from hibridge.errors import ConfigError, ServiceError
from hibridge.runtime.generation import (
    HOSPITAL_FACTS,
    SCENARIOS,
    GenerationRequest,
    LLMGenerator,
    TemplateGenerator,
    find_fact,
    group_phrase,
    pending_question,
    vocative,
)
from hibridge.taxonomy import FINE_TO_LEAF, LEAVES


def req(leaf: str = "Question", addressee: str = "Alice", scenario: str = "mall",
        speakers: tuple[str, ...] = ("Alice", "Bruno")) -> GenerationRequest:
    cls = "ALL" if addressee == "ALL" else "INDIVIDUAL"
    return GenerationRequest(leaf, cls, addressee, speakers, scenario=scenario)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("leaf", LEAVES)
def test_templates_name_the_addressee_and_perform_the_leaf(scenario: str, leaf: str) -> None:
    g = TemplateGenerator(scenario)
    one = g.generate(req(leaf, "Alice", scenario))
    assert "Alice" in one.text and "{" not in one.text
    assert FINE_TO_LEAF[one.dialogue_act] == leaf and one.addressee == "Alice"
    group = g.generate(req(leaf, "ALL", scenario))
    assert "Alice" not in group.text and "Bruno" not in group.text and "{" not in group.text
    assert group.addressee == "ALL" and FINE_TO_LEAF[group.dialogue_act] == leaf
    nameless = g.generate(req(leaf, "left", scenario, ("left", "right")))
    assert "left" not in nameless.text.lower() and nameless.text[:1].isupper()


def test_templates_rotate_and_group_phrase() -> None:
    g = TemplateGenerator("mall")
    texts = [g.generate(req("Question", "Bruno")).text for _ in range(5)]
    assert texts[0] == "Bruno, quiz time! What is the capital of Japan?"
    assert texts[1] == "What do you think about the new cinema, Bruno?"
    assert texts[4] == texts[0] and len(set(texts[:4])) == 4
    assert [group_phrase(n) for n in (1, 2, 3)] == ["everyone", "both of you", "all of you"]
    assert g.generate(req("Acknowledgement", "ALL")).text == "I see, thank you, both of you."
    with pytest.raises(ConfigError, match="unknown scenario 'zoo'"):
        TemplateGenerator("zoo")
    with pytest.raises(ConfigError, match="unknown dialogue act 'Joke'"):
        g.generate(req("Joke"))


def test_template_rotation_survives_a_json_round_trip() -> None:
    import json

    g = TemplateGenerator("mall")
    texts = [g.generate(req("Question", "Bruno")).text for _ in range(2)]
    g.generate(req("Acknowledgement", "ALL"))
    saved = json.loads(json.dumps(g.state()))  # as the session database keeps it
    assert sorted(saved["next"]) == [["mall", "Acknowledgement", 1], ["mall", "Question", 2]]
    fresh, restored = TemplateGenerator("mall"), TemplateGenerator("mall")
    restored.restore(saved)
    assert restored.state() == g.state()
    # the restored one goes on with the third question, a fresh one starts again at the first
    assert restored.generate(req("Question", "Bruno")).text == \
        g.generate(req("Question", "Bruno")).text != texts[0]
    assert fresh.generate(req("Question", "Bruno")).text == texts[0]
    restored.restore(None)
    assert restored.state() == {"next": [], "last": []}
    llm = LLMGenerator(FakeChat(), fallback=TemplateGenerator("mall"))
    llm.restore(saved)
    assert llm.state() == llm.fallback.state() == saved


@pytest.mark.parametrize(("name", "said"), [
    ("alice", "Alice"), ("Bruno", "Bruno"), ("Anne-Marie", "Anne-Marie"), ("com", None),
    ("Pat", None), ("left", None), ("part_2", None), ("P1", None), ("B", None), ("42", None),
    ("speaker 3", None)])
def test_vocative_only_for_real_names(name: str, said: str | None) -> None:
    assert vocative(name) == said


def test_facts_match_the_question_topic() -> None:
    def topic(q: str) -> str | None:
        f = find_fact(q, HOSPITAL_FACTS)
        return None if f is None else f.topic
    assert topic("Where is the cafeteria?") == "meals"
    assert topic("Is the cafeteria still open at 6 PM?") == "cafeteria hours"
    assert topic("Where are the toilets, please?") == "toilets"
    assert topic("What time is my appointment with the doctor?") == "appointment time"
    assert topic("How does it work here? Is there a schedule?") == "appointments"
    assert topic("Where can I get a hot chocolate?") == "drinks"
    assert topic("How do I get to the rheumatology department?") == "rheumatology"
    assert topic("What's on the menu today?") == "menu"
    assert topic("Is it going to rain?") is None


def _turn(i: int, speaker: str, addressee: str, act: str, text: str) -> Turn:
    return Turn(i, speaker, addressee, act, float(i), float(i) + 1.0, text)


def test_a_scripted_conversation_gets_fitting_robot_lines() -> None:
    """Each robot line is checked against its act, its addressee and what was asked."""
    g = TemplateGenerator("clinic")
    people = ("alice", "com")
    hist: list[Turn] = []

    def human(speaker: str, text: str, act: str, to: str = "robot") -> None:
        hist.append(_turn(len(hist), speaker, to, act, text))

    def robot(leaf: str, to: str) -> str:
        cls = "ALL" if to == "ALL" else "INDIVIDUAL"
        out = g.generate(GenerationRequest(leaf, cls, to, people, tuple(hist), "robot",
                                           "clinic"))
        assert FINE_TO_LEAF[out.dialogue_act] == leaf and out.addressee == to
        assert "{" not in out.text and "com" not in out.text.lower().split()
        assert "Yes, that is right" not in out.text or pending_question(hist, "robot") is None
        hist.append(_turn(len(hist), "robot", to, out.dialogue_act, out.text))
        return out.text

    human("com", "Where is the cafeteria?", "Factual Question")
    line = robot("Answer", "com")
    assert line.startswith("There's a cafeteria on the ground floor")  # no name: "com" is a role
    human("alice", "And is it open now?", "Follow Up")
    line = robot("Answer", "alice")
    assert line == "Alice, the cafeteria is open from 11 AM to 3 PM."
    human("alice", "Thank you.", "Comment")
    assert robot("Acknowledgement", "alice") == "I understand, thank you, Alice."
    human("alice", "Could you tell me where the toilets are?", "Factual Question")
    first = robot("Answer", "alice")
    assert "toilets" in first and first.startswith("Alice, ")
    human("alice", "Sorry, where are the toilets?", "Follow Up")
    second = robot("Answer", "alice")
    assert "toilets" in second and second != first  # never the same sentence twice in a row
    human("com", "Is there a coffee machine?", "Factual Question")
    assert robot("Answer", "ALL").startswith("Yes. There's a coffee machine")
    human("com", "Who won the football yesterday?", "Factual Question")
    unknown = robot("Answer", "com")
    assert "find out" in unknown and not unknown.startswith("Yes")
    human("alice", "How are you today?", "Small Talk")
    assert robot("Answer", "alice") == "I am very well, thank you, Alice."
    human("com", "I think it is at ten.", "Positive Answer", "alice")
    after_answer = robot("Answer", "com")  # nothing is pending: no answer "to" a question
    assert "let me answer" not in after_answer.lower()
    lines = [robot("Question", "alice") for _ in range(4)]
    assert all(a != b for a, b in zip(lines, lines[1:], strict=False))


def test_one_phrasing_is_never_said_twice_in_a_row() -> None:
    g = TemplateGenerator("generic")
    r = GenerationRequest("Statement", "ALL", "ALL", ("ann", "bob"))
    texts = [g.generate(r).text for _ in range(6)]
    assert all(a != b for a, b in zip(texts, texts[1:], strict=False))


def test_llm_prompt_has_act_addressee_and_speakers_and_resolves_individual() -> None:
    chat = FakeChat("ADDRESSEE: bruno\nUTTERANCE: Bruno, which shop are you looking for?")
    r = GenerationRequest("Question", "INDIVIDUAL", "Alice", ("Alice", "Bruno"),
                          history=(Turn(0, "Bruno", "robot", "Statement", 0, 1,
                                        "We want shoes."),), scenario="mall")
    out = LLMGenerator(chat).generate(r)
    assert out.text == "Bruno, which shop are you looking for?"
    assert out.addressee == "Bruno" and out.source == "llm"  # the LLM re-resolved the person
    assert out.dialogue_act == "Factual Question"
    user = chat.calls[0][1]["content"]
    assert "Current speakers: Alice, Bruno" in user
    assert "Dialogue act: Question" in user and "suggests Alice" in user
    assert "Bruno: We want shoes." in user


def test_llm_group_address_stays_group_and_unknown_names_are_ignored() -> None:
    out = LLMGenerator(FakeChat("ADDRESSEE: Zoe\nUTTERANCE: Hi both!")).generate(
        req("Question", "Alice"))
    assert out.addressee == "Alice"
    out = LLMGenerator(FakeChat("ADDRESSEE: Alice\nUTTERANCE: Hello all.")).generate(
        req("Statement", "ALL"))
    assert out.addressee == "ALL" and out.dialogue_act == "Statement"


@pytest.mark.parametrize("reply", [ServiceError("timed out"), "just some text"])
def test_llm_generation_falls_back_to_templates(reply: object) -> None:
    out = LLMGenerator(FakeChat(reply), TemplateGenerator("mall")).generate(req("Answer"))
    assert out.source == "templates"
    assert out.text == "Yes, that is right, Alice."  # nothing was asked
    assert out.fallback_reason is not None and out.fallback_reason.startswith(
        "LLM generation failed")


def test_the_service_accepts_exactly_the_generators_scenarios() -> None:
    import typing

    from hibridge.runtime.server import NewSessionIn

    ann = NewSessionIn.model_fields["scenario"].annotation
    literal = next(a for a in typing.get_args(ann) if typing.get_origin(a) is typing.Literal)
    assert set(typing.get_args(literal)) == set(SCENARIOS)


def test_the_cli_offers_the_generators_scenarios():
    """The ``--scenario`` help of shell and serve is built from the same list."""
    from hibridge.commands.runtime import SCENARIO_CHOICES

    assert SCENARIO_CHOICES == " | ".join(SCENARIOS)


@pytest.mark.parametrize("reply", [
    "UTTERANCE: Bruno, the toilets are on the ground floor.\nADDRESSEE: Bruno",
    "**ADDRESSEE:** Bruno\n**UTTERANCE:** Bruno, the toilets are on the ground floor.",
    "ADDRESSEE: Bruno.\nUTTERANCE: \"Bruno, the toilets are on the ground floor.\"\n\n"
    "Note: I chose Bruno because he asked.",
    "ADDRESSEE: Bruno\nUTTERANCE: Bruno, the toilets are\non the ground floor.\nReason: asked",
])
def test_llm_reply_in_any_order_or_markdown_speaks_only_the_utterance(reply: str) -> None:
    out = LLMGenerator(FakeChat(reply)).generate(req("Answer", "Alice"))
    assert out.source == "llm" and out.fallback_reason is None
    assert out.text == "Bruno, the toilets are on the ground floor."
    assert out.addressee == "Bruno"


def test_llm_utterance_to_a_stranger_or_too_long_falls_back_with_the_reason() -> None:
    out = LLMGenerator(FakeChat("ADDRESSEE: Paul\nUTTERANCE: Hello Paul, how are you?"),
                       TemplateGenerator("mall")).generate(req("Answer", "Alice"))
    assert out.source == "templates" and out.text == "Yes, that is right, Alice."
    assert out.fallback_reason == ("LLM generation failed (the utterance addresses 'Paul', "
                                   "who is not one of the current speakers (Alice, Bruno)); "
                                   "used the templates")
    out = LLMGenerator(FakeChat("ADDRESSEE: Alice\nUTTERANCE: " + "la " * 300),
                       TemplateGenerator("mall")).generate(req("Answer", "Alice"))
    assert out.source == "templates"
    assert out.fallback_reason == ("LLM generation failed (the utterance is 899 characters "
                                   "long (at most 600)); used the templates")
    # the utterance names the stranger by the perception's rule: "Will you ..." opening a
    # sentence is the verb, so a stray ADDRESSEE line "Will" is no reason to fall back
    out = LLMGenerator(FakeChat("ADDRESSEE: Will\nUTTERANCE: Will you follow me, Alice?"),
                       TemplateGenerator("mall")).generate(req("Answer", "Alice"))
    assert (out.source, out.addressee) == ("llm", "Alice")
    out = LLMGenerator(FakeChat("ADDRESSEE: Will\nUTTERANCE: Come with me, Will."),
                       TemplateGenerator("mall")).generate(req("Answer", "Alice"))
    assert out.source == "templates" and "addresses 'Will'" in (out.fallback_reason or "")


@pytest.mark.parametrize(("scenario", "words"), [("tutor", "study group"),
                                                 ("guide", "museum"),
                                                 ("mall", "shopping mall")])
def test_the_llm_is_told_where_the_robot_is(scenario: str, words: str) -> None:
    chat = FakeChat("ADDRESSEE: ALL\nUTTERANCE: Hello everyone.")
    LLMGenerator(chat).generate(GenerationRequest("Statement", "ALL", "ALL", ("Ann", "Bob"),
                                                  scenario=scenario))
    assert words in " ".join(m["content"] for m in chat.calls[0])
