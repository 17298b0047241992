"""Rule-based and LLM perception of act + addressee, and the LLM fallback."""

from __future__ import annotations

from typing import Any

import pytest
from _helpers_runtime import FakeChat

from hibridge.data.schema import Turn
from hibridge.errors import ServiceError
from hibridge.llm import LLMClient, LLMConfig
from hibridge.runtime.perception import LLMPerception, RuleBasedPerception

PEOPLE = ["robot", "Alice", "Bruno"]


def turn(speaker: str, addressee: str | None, act: str, text: str = "", n: int = 0) -> Turn:
    return Turn(n, speaker, addressee, act, float(n), float(n) + 1.0, text)


@pytest.mark.parametrize("text, history, act", [
    # greetings are Statements, phatic questions Small Talk (the annotation guideline)
    ("Hello robot!", [], "Statement"),
    ("Good morning.", [], "Statement"),
    ("How are you?", [], "Small Talk"),
    ("How can I help you?", [], "Offer"),
    ("Can you tell me where room 17 is", [], "Factual Question"),
    ("Where is the reception? How do I get there?", [], "Factual Question"),
    ("At 3 o'clock?", [turn("robot", "Alice", "Statement")], "Follow Up"),
    ("Is it for women?", [turn("robot", "Alice", "Positive Answer")], "Follow Up"),
    ("And where is the lift?", [turn("Alice", "robot", "Comment")], "Follow Up"),
    ("Ok, thank you, we'll wait for the nurse then.", [], "Comment"),
    ("Oh, that's a shame.", [], "Opinion"),
    ("Um...", [], "Comment"),
    ("Where is the pharmacy?", [], "Factual Question"),
    ("which floor is the bookshop on", [], "Factual Question"),
    ("Do you think it will take long?", [], "Opinion Question"),
    ("Would you like a coffee?", [], "Offer"),
    ("Shall we go to the cinema after this?", [], "Offer"),
    ("We are looking for a present.", [], "Statement"),
    ("I think that is funny.", [], "Opinion"),
    ("Okay.", [], "Comment"),
    ("Oh, I see.", [], "Comment"),
    ("Tell me more about it.", [], "Follow Up"),
    ("And how do I get there?", [turn("robot", "Alice", "Other Answer")], "Follow Up"),
    ("Yes, please.", [turn("robot", "Alice", "Offer")], "Positive Answer"),
    ("Sure, go ahead.", [turn("robot", "ALL", "Offer")], "Positive Answer"),
    ("No, thank you.", [turn("robot", "Alice", "Offer")], "Negative Answer"),
    ("Not really.", [turn("robot", "Alice", "Opinion Question")], "Negative Answer"),
    # giving the requested information is a Positive Answer (the guideline)
    ("I think it is Peru.", [turn("robot", "Alice", "Factual Question")], "Positive Answer"),
    ("Oh, but I don't know.", [turn("robot", "ALL", "Factual Question")], "Negative Answer"),
    ("Maybe the bakery", [turn("robot", "ALL", "Factual Question")], "Other Answer"),
    # a question addressed to someone else is not answered by Alice
    ("Okay.", [turn("robot", "Bruno", "Factual Question")], "Comment"),
])
def test_rule_acts(text: str, history: list[Turn], act: str) -> None:
    p = RuleBasedPerception().perceive("Alice", text, history, PEOPLE, "robot")
    assert p.dialogue_act == act and p.source == "rules"


@pytest.mark.parametrize("text, history, addressee", [
    ("What do you all think?", [], "ALL"),
    ("Hi everyone.", [], "ALL"),
    ("Bruno, do you want a coffee?", [], "Bruno"),
    ("Robot, where is the bank?", [], "robot"),
    ("Where is the bank?", [], "robot"),  # nothing else applies: talking to the robot
    ("Yes.", [turn("Bruno", "Alice", "Offer")], "Bruno"),  # replies go back to the asker
    ("Yes.", [turn("Bruno", "ALL", "Offer")], "Bruno"),
    ("Okay.", [turn("robot", "Alice", "Statement")], "robot"),
    ("Okay.", [turn("Bruno", "robot", "Statement")], "robot"),
])
def test_rule_addressees(text: str, history: list[Turn], addressee: str) -> None:
    p = RuleBasedPerception().perceive("Alice", text, history, PEOPLE, "robot")
    assert p.addressee == addressee


def test_two_names_address_the_group() -> None:
    p = RuleBasedPerception().perceive("Alice", "Bruno and Chiara, come here", [],
                                       ["robot", "Alice", "Bruno", "Chiara"], "robot")
    assert p.addressee == "ALL"


def test_a_name_spelt_decomposed_in_the_text_is_still_the_person() -> None:
    """Speech-to-text may write "Zoe" + U+0308 in the text for the participant the session
    knows as "Zoë": the rules and the tagger's text read it as that person."""
    from hibridge.runtime.tagger import normalise_text

    people = ["robot", "Max", "Zo\u00eb"]
    said = "Zoe\u0308, what do you think?"
    assert RuleBasedPerception().addressee("Max", said, [], people, "robot") == "Zo\u00eb"
    assert normalise_text("Max", said, [], people, "robot").startswith("__other__,")
    # the rules and the tagger look for names in the same text: a curly apostrophe and
    # doubled spaces as the typed name has them straight and single
    for said, name in (("O\u2019Neil, where is the cafe?", "O'Neil"),
                       ("Mary  Ann, where is the cafe?", "Mary Ann")):
        people = ["robot", "Max", name]
        assert RuleBasedPerception().addressee("Max", said, [], people, "robot") == name
        assert normalise_text("Max", said, [], people, "robot").startswith("__other__,")


def test_single_letter_names_are_not_words_of_the_text() -> None:
    """AMI's agents "A", "B", "C": the article "a" does not address A, nor "a ... c" ALL;
    names that short are not looked for, by the rules as by the tagger."""
    from hibridge.runtime.tagger import normalise_text

    parts = ["robot", "A", "B", "C"]
    rules = RuleBasedPerception()
    for speaker, text in (("B", "Is there a toilet near here?"),
                          ("C", "I think that's a good idea."),
                          ("B", "Shall we take a break, C?")):
        assert rules.addressee(speaker, text, [], parts, "robot") == "robot", text
        # the tagger's text keeps them as words too
        assert normalise_text(speaker, text, [], parts, "robot") == text.lower(), text
    # a name of three letters still counts
    assert rules.addressee("Pat", "Com, do you have a pen?", [], ["robot", "Pat", "Com"],
                           "robot") == "Com"


def test_llm_perception_parses_and_prompts_with_the_transcript() -> None:
    chat = FakeChat("Opinion Question | Bruno")
    hist = [turn("robot", "ALL", "Small Talk", "Hello there!")]
    p = LLMPerception(chat).perceive("Alice", "Bruno, do you like it?", hist, PEOPLE, "robot")
    assert (p.dialogue_act, p.addressee, p.source, p.fallback_reason) == \
        ("Opinion Question", "Bruno", "llm", None)
    user = chat.calls[0][1]["content"]
    assert "robot (to ALL, Small Talk): Hello there!" in user
    assert "Alice: Bruno, do you like it?" in user
    assert "ACT | ADDRESSEE" in chat.calls[0][0]["content"]


@pytest.mark.parametrize("reply, reason", [
    (ServiceError("LLM endpoint down"), "LLM endpoint down"),
    ("I am not sure", "no 'ACT | ADDRESSEE' line"),
    ("Greeting | robot", "unknown dialogue act 'Greeting'"),
    ("Statement | Zoe", "addressee 'Zoe' is not another participant"),
    ("Statement | Alice", "addressee 'Alice' is not another participant"),  # herself
])
def test_llm_perception_falls_back_to_rules(reply: object, reason: str) -> None:
    p = LLMPerception(FakeChat(reply)).perceive("Alice", "Where is the bank?", [], PEOPLE,
                                                "robot")
    assert (p.dialogue_act, p.addressee, p.source) == ("Factual Question", "robot", "rules")
    assert p.fallback_reason is not None and reason in p.fallback_reason
    assert p.fallback_reason.endswith("used the rules")


def test_llm_perception_over_http_with_the_real_client() -> None:
    from _llm_server import FakeLLMServer, Reply

    with FakeLLMServer() as server:
        server.queue("Positive Answer | robot", Reply(status=400, body="bad request"))
        client = LLMClient(LLMConfig(server.url, model="test", timeout=2.0, max_retries=0))
        lp = LLMPerception(client)
        hist = [turn("robot", "Alice", "Offer", "Would you like a joke?")]
        ok = lp.perceive("Alice", "Yes!", hist, PEOPLE, "robot")
        assert (ok.dialogue_act, ok.addressee, ok.source) == ("Positive Answer", "robot", "llm")
        bad = lp.perceive("Alice", "Yes!", hist, PEOPLE, "robot")
        assert bad.source == "rules" and "HTTP 400" in (bad.fallback_reason or "")
        assert server.requests[0].json["max_tokens"] == 30


def test_rules_on_the_real_spring_dialogues(datasets_dir: Any) -> None:
    """Agreement of the rules with the human annotation of every SPRING human turn
    (measured: fine act 0.723, leaf 0.769, addressee 0.755 over 502 turns)."""
    from hibridge.data.importers.spring import import_spring
    from hibridge.taxonomy import FINE_TO_LEAF

    d = datasets_dir / "spring-hospital"
    ds = import_spring(d / "dialogues", d / "dialogue_acts.csv")
    rules = RuleBasedPerception()
    n = fine = leaf = addr = 0
    for c in ds:
        for i, t in enumerate(c.turns):
            if t.speaker == c.robot:
                continue
            p = rules.perceive(t.speaker, t.text, c.turns[:i], [c.robot, *c.humans], c.robot)
            n += 1
            fine += p.dialogue_act == t.dialogue_act
            leaf += FINE_TO_LEAF[p.dialogue_act] == FINE_TO_LEAF[t.dialogue_act]
            addr += p.addressee == t.addressee
    assert n == 502
    assert fine / n >= 0.70 and leaf / n >= 0.74 and addr / n >= 0.74


@pytest.mark.parametrize("reply, expected", [
    ("ACT | ADDRESSEE\nFactual Question | robot", ("Factual Question", "ari")),  # echoed header
    ("Follow-up | ALL", ("Follow Up", "ALL")),
    ("Factual Question | Robot.", ("Factual Question", "ari")),
    ("**Opinion Question** | **Bruno**", ("Opinion Question", "Bruno")),
])
def test_llm_perception_reads_the_replies_models_give(reply: str,
                                                      expected: tuple[str, str]) -> None:
    p = LLMPerception(FakeChat(reply)).perceive("Alice", "Where is it?", [],
                                                ["ari", "Alice", "Bruno"], "ari")
    assert (p.dialogue_act, p.addressee, p.source, p.fallback_reason) == (*expected, "llm", None)


def test_llm_perception_reports_the_first_problem_of_its_lines() -> None:
    p = LLMPerception(FakeChat("Greeting | robot\nStatement | Zoe")).perceive(
        "Alice", "Hi", [], PEOPLE, "robot")
    assert p.source == "rules"
    assert p.fallback_reason == ("LLM perception failed (unknown dialogue act 'Greeting'); "
                                 "used the rules")


@pytest.mark.parametrize(("text", "expected"), [
    ("Where will the doctor be?", "ari"),            # the verb, not the person: the robot
    ("Will, where is the doctor?", "Will"),
    ("Do you know, Will?", "Will"),
    ("where will the doctor be", "Will"),            # one case: cannot tell, as before
    ("WILL, YOU COME", "Will"),
    ("Will you tell me where the toilets are?", "ari"),  # the verb opening a sentence
    ("Thanks. Will you tell me more?", "ari"),
    ("Where is it? Will, do you know?", "Will"),          # a comma after it: the name
    ("Ari, where is the lift?", "ari"),              # declared in lower case, said capitalised
])
def test_a_name_that_is_also_a_word_counts_only_capitalised_in_cased_text(text, expected):
    p = RuleBasedPerception()
    assert p.addressee("Ana", text, [], ["Ana", "Will"], "ari") == expected
