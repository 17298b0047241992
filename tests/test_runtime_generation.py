"""Template and LLM utterance generation (paper Step 7)."""

from __future__ import annotations

import pytest
from _helpers_runtime import FakeChat

from hibridge.data.schema import Turn
from hibridge.errors import ConfigError, ServiceError
from hibridge.runtime.generation import (
    SCENARIOS,
    GenerationRequest,
    LLMGenerator,
    TemplateGenerator,
    group_phrase,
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
    assert "both of you" in group.text.lower() and group.addressee == "ALL"


def test_templates_rotate_and_group_phrase() -> None:
    g = TemplateGenerator("mall")
    texts = [g.generate(req("Question", "Bruno")).text for _ in range(5)]
    assert texts[0] == "Bruno, quiz time! What is the capital of Japan?"
    assert texts[4] == texts[0] and len(set(texts[:4])) == 4
    assert [group_phrase(n) for n in (1, 2, 3)] == ["everyone", "both of you", "all of you"]
    with pytest.raises(ConfigError, match="unknown scenario 'zoo'"):
        TemplateGenerator("zoo")
    with pytest.raises(ConfigError, match="unknown dialogue act 'Joke'"):
        g.generate(req("Joke"))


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
    assert out.text == "Alice, it is on the first floor, next to the escalators."
    assert out.fallback_reason is not None and out.fallback_reason.startswith(
        "LLM generation failed")
