"""Scenario content: names, group sizes, lengths, human behaviour and utterance templates.

Three scenarios modelled on the paper's datasets (Sec. 5.1): ``mall`` (an entertainer robot in a
shopping mall: quizzes, jokes, directions, small talk; 2-3 people), ``clinic`` (an information
robot in a memory clinic, mostly answering; 2 people) and ``moderator`` (a robot moderating a
group negotiation about subletting rooms: initiative, balancing participation; 2-3 people).
A fourth, ``tutor`` (a robot tutoring a study group of 2-3 students), has a policy that combines
features (``hibridge.simulation.policy.INTERACTION_FEATURES``), which the other three do not.
A fifth, ``guide`` (a museum guide with a visiting group of 2-3 who talk among themselves more
than to the robot), has a decision-list policy (``hibridge.simulation.policy.RulePolicy``) and
is held out from choosing any default: it is only for the final check.
This module is data only; the robot's policy is in ``policy`` and the sampling in ``generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

from hibridge.taxonomy import LEAVES

SCENARIOS: tuple[str, ...] = ("mall", "clinic", "moderator", "tutor", "guide")
#: Scenarios no default may be chosen on (``benchmarks/defaults.py`` runs them with --final only).
HELD_OUT: tuple[str, ...] = ("guide",)


@dataclass(frozen=True)
class Scenario:
    """What a scenario looks like: who takes part, how long, what the robot and humans say."""

    names: tuple[str, ...]
    group_sizes: tuple[int, ...]
    length: tuple[int, int]              # turns, inclusive range
    robot_acts: dict[str, dict[str, float]]   # leaf -> fine act -> weight
    templates: dict[str, tuple[str, ...]]     # "robot:<act>" / "human:<act>" -> templates
    fills: dict[str, tuple[str, ...]]
    human_to_robot: float                # p(a human's initiative addresses the robot)
    least_active: float                  # p(robot's INDIVIDUAL addressee = least active)


_MALL_FILLS = {
    "shop": ("pharmacy", "bookshop", "food court", "cinema", "shoe shop", "supermarket",
             "electronics store", "toy shop", "bakery", "bank"),
    "floor": ("ground", "first", "second", "third"),
    "place": ("escalators", "main entrance", "fountain", "car park lift", "information desk"),
    "country": ("Portugal", "Japan", "Kenya", "Canada", "Norway", "Peru", "Egypt"),
    "thing": ("the weather", "the weekend", "the new cinema", "shopping", "football"),
}
_CLINIC_FILLS = {
    "place": ("radiology department", "waiting room", "pharmacy", "cafeteria", "toilets",
              "reception", "memory assessment room", "blood test room"),
    "person": ("the doctor", "the nurse", "Dr. Rossi", "the psychologist", "the receptionist"),
    "time": ("ten minutes", "half an hour", "twenty minutes", "an hour"),
    "floor": ("ground", "first", "second"),
    "thing": ("the appointment", "the memory test", "the parking ticket", "the blood test"),
}
_MOD_FILLS = {
    "room": ("the big room", "the small room", "the room with the balcony",
             "the room next to the kitchen"),
    "price": ("300", "350", "400", "450", "500", "550"),
    "item": ("the rent", "the cleaning rota", "the deposit", "the bills", "the balcony"),
    "person": ("a student", "a nurse", "a young couple", "a musician"),
}

_MALL_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("Quiz time! What is the capital of {country}?",
                               "Here is a quiz: which country has more lakes, {country} or "
                               "Canada?", "Do you know on which floor the {shop} is?"),
    "robot:Opinion Question": ("What do you think about {thing}?",
                               "Which do you prefer, the {shop} or the {shop2}?"),
    "robot:Offer": ("Would you like to hear a joke?", "Shall I tell you today's news?",
                    "Do you want me to show you the way to the {shop}?"),
    "robot:Small Talk": ("How is your day going?", "Are you enjoying your visit to the mall?",
                         "Hello there! Nice to see you."),
    "robot:Statement": ("Here is a joke: why did the robot go shopping? It needed new bytes.",
                        "Today the {shop} has a special offer on everything.",
                        "I am the mall robot, I can give directions, quizzes and jokes."),
    "robot:Opinion": ("I love that answer!", "That sounds like a great idea.",
                      "I think the {shop} is the best place in the mall."),
    "robot:Comment": ("Okay.", "Interesting.", "I see, thank you."),
    "robot:Follow Up": ("Can you tell me more about that?", "Why do you say that?",
                        "And what about you?"),
    "robot:Positive Answer": ("Yes, that is correct!", "Yes, the {shop} is open today."),
    "robot:Negative Answer": ("No, sorry, that is not right.", "No, the {shop} is closed."),
    "robot:Other Answer": ("The {shop} is on the {floor} floor, next to the {place}.",
                           "Go past the {place} and the {shop} is on your left.",
                           "The answer was {country}."),
    "human:Factual Question": ("Where is the {shop}?", "Which floor is the {shop} on?",
                               "Is the {shop} in this mall?"),
    "human:Opinion Question": ("What do you think about {thing}?", "Do you like it here?"),
    "human:Offer": ("Shall we go to the {shop} after this?", "Do you want a coffee?"),
    "human:Small Talk": ("Hello robot!", "Hi, what is your name?", "Nice weather today."),
    "human:Statement": ("We are looking for a present.", "I came here for the {shop}.",
                        "I have been to {country} once."),
    "human:Opinion": ("I think that is funny.", "That was a good one.", "I do not agree."),
    "human:Comment": ("Okay.", "Ha ha.", "Right.", "Oh, I see."),
    "human:Follow Up": ("And how do I get there?", "What else can you do?",
                        "Can you say that again?"),
    "human:Positive Answer": ("Yes!", "Yes, please.", "Sure, go ahead."),
    "human:Negative Answer": ("No.", "No, thank you.", "Not really."),
    "human:Other Answer": ("I think it is {country}.", "Maybe the {shop}?", "I do not know."),
}
_CLINIC_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("Do you have your appointment letter with you?",
                               "What time is your appointment?"),
    "robot:Opinion Question": ("How are you feeling today?", "Was the waiting time okay?"),
    "robot:Offer": ("Would you like me to call {person}?",
                    "Shall I show you where the {place} is?"),
    "robot:Small Talk": ("Good morning, welcome to the memory clinic.",
                         "Hello, I am the clinic robot."),
    "robot:Statement": ("{person} will see you in about {time}.",
                        "Please remember to bring {thing} next time.",
                        "I can answer questions about the clinic and your appointment."),
    "robot:Opinion": ("That is a good question.", "I am glad to hear that."),
    "robot:Comment": ("Okay.", "I understand.", "Thank you."),
    "robot:Follow Up": ("Is there anything else I can help you with?",
                        "Did you find the {place}?"),
    "robot:Positive Answer": ("Yes, {person} is here today.", "Yes, you can wait here."),
    "robot:Negative Answer": ("No, the {place} is closed at the moment.",
                              "No, you do not need to pay for {thing}."),
    "robot:Other Answer": ("The {place} is on the {floor} floor.",
                           "It takes about {time}.", "{person} is in room twelve."),
    "human:Factual Question": ("Where is the {place}?", "How long will we wait?",
                               "When do we see {person}?", "Do I need {thing}?"),
    "human:Opinion Question": ("Do you think it will take long?", "Is it a good idea to wait?"),
    "human:Offer": ("Shall I get you a coffee?", "Do you want to sit down?"),
    "human:Small Talk": ("Hello.", "Good morning.", "It is busy today."),
    "human:Statement": ("We have an appointment with {person}.", "My mother is here for "
                        "{thing}.", "We came by bus."),
    "human:Opinion": ("That is very helpful.", "I think we are early."),
    "human:Comment": ("Okay.", "Thank you.", "Right."),
    "human:Follow Up": ("And after that?", "Sorry, which floor?", "What do we do next?"),
    "human:Positive Answer": ("Yes.", "Yes, I have it here."),
    "human:Negative Answer": ("No.", "No, I forgot it."),
    "human:Other Answer": ("At ten o'clock.", "I am not sure.", "About {time}."),
}
_MOD_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("How much should we ask for {room}?",
                               "Who should take care of {item}?"),
    "robot:Opinion Question": ("What does everyone think about renting {room} to {person}?",
                               "Do you agree with that price?", "What is your view on {item}?"),
    "robot:Offer": ("Shall we move on to {item}?", "Would you like me to summarise?"),
    "robot:Small Talk": ("Welcome everyone, let us get started.", "Hello, nice to meet you."),
    "robot:Statement": ("Let me summarise: {room} goes for {price} euros.",
                        "We still have to decide about {item}.",
                        "Your task is to agree how and at what price to sublet the rooms."),
    "robot:Opinion": ("That sounds like a fair compromise.", "Good point."),
    "robot:Comment": ("Okay.", "Thank you for sharing.", "I see."),
    "robot:Follow Up": ("Can you explain why?", "And what would you offer instead?"),
    "robot:Positive Answer": ("Yes, that is allowed.", "Yes, we agreed on that."),
    "robot:Negative Answer": ("No, that was not decided yet.", "No, the rules do not allow it."),
    "robot:Other Answer": ("The budget is {price} euros per month.",
                           "You have ten minutes left."),
    "human:Factual Question": ("How much is {room}?", "Who pays for {item}?"),
    "human:Opinion Question": ("What do you think about {price} euros?",
                               "Should we give {room} to {person}?"),
    "human:Offer": ("I can take care of {item}.", "What if we ask {price} for {room}?"),
    "human:Small Talk": ("Hi everyone.", "This is fun."),
    "human:Statement": ("I think {room} is worth at least {price} euros.",
                        "{person} would be a good tenant.", "We need to split {item} fairly."),
    "human:Opinion": ("I like that idea.", "That is too expensive.", "That seems fair."),
    "human:Comment": ("Okay.", "Hmm.", "Right."),
    "human:Follow Up": ("Why {price}?", "And what about {item}?"),
    "human:Positive Answer": ("Yes, I agree.", "Yes, fine by me."),
    "human:Negative Answer": ("No, I do not agree.", "No, that is too much."),
    "human:Other Answer": ("Maybe {price} euros.", "I am not sure yet."),
}

_TUTOR_FILLS = {
    "topic": ("fractions", "photosynthesis", "the water cycle", "prime numbers",
              "the solar system", "electric circuits"),
    "number": ("7", "12", "36", "48", "100"),
    "step": ("the first step", "the second step", "the last step", "this part"),
}
_TUTOR_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("What is {number} divided by 4?",
                               "Who can tell me what {topic} is about?",
                               "What comes after {step}?"),
    "robot:Opinion Question": ("What did you find hardest about {topic}?",
                               "Which way of solving it do you prefer?"),
    "robot:Offer": ("Shall I show you another example?", "Would you like a hint?"),
    "robot:Small Talk": ("Hello everyone, ready to study?", "Good to see you all again."),
    "robot:Statement": ("Let me explain {step} again.", "Today we are working on {topic}.",
                        "Remember: check your answer by working backwards."),
    "robot:Opinion": ("Good thinking!", "That is a nice way to put it."),
    "robot:Comment": ("Okay.", "I see.", "Thank you."),
    "robot:Follow Up": ("Can you say why?", "How did you get that?",
                        "And what would happen with {number}?"),
    "robot:Positive Answer": ("Yes, exactly.", "Yes, that is right."),
    "robot:Negative Answer": ("No, not quite.", "No, that step is missing."),
    "robot:Other Answer": ("It is {number}.", "{step} is where you divide.",
                           "It depends on {topic}."),
    "human:Factual Question": ("How do we do {step}?", "Is the answer {number}?",
                               "What does {topic} mean?"),
    "human:Opinion Question": ("Do you think this is right?", "Should we start again?"),
    "human:Offer": ("Shall I write it down?", "Do you want to try the next one?"),
    "human:Small Talk": ("Hi.", "Hello robot.", "This is hard today."),
    "human:Statement": ("I did {step} already.", "We learned {topic} last week.",
                        "I think I have it."),
    "human:Opinion": ("That makes sense.", "I find {topic} confusing."),
    "human:Comment": ("Okay.", "Hmm.", "Right."),
    "human:Follow Up": ("And then?", "Why {number}?", "Can you explain {step} again?"),
    "human:Positive Answer": ("Yes.", "Yes, I think so."),
    "human:Negative Answer": ("No.", "No, I do not think so."),
    "human:Other Answer": ("It is {number}.", "I think it is {number}, because we divide.",
                           "Maybe {topic}?", "I do not know."),
}

_GUIDE_FILLS = {
    "work": ("the blue vase", "this portrait", "the old map", "the bronze horse",
             "the tapestry", "the painting by the window"),
    "century": ("fifteenth", "sixteenth", "eighteenth", "nineteenth"),
    "room": ("the next room", "the sculpture hall", "the east wing", "the garden room"),
    "artist": ("a Flemish painter", "a local potter", "an unknown weaver", "a court painter"),
}
_GUIDE_TEMPLATES: dict[str, tuple[str, ...]] = {
    "robot:Factual Question": ("Who can guess in which century {work} was made?",
                               "Do you know what {work} is made of?",
                               "Can anyone spot the signature on {work}?"),
    "robot:Opinion Question": ("What do you think of {work}?",
                               "Which do you like more, {work} or {work2}?"),
    "robot:Offer": ("Shall we move on to {room}?", "Would you like to hear a story about {work}?"),
    "robot:Small Talk": ("Welcome to the museum!", "Is this your first visit here?"),
    "robot:Statement": ("{work} was made by {artist} in the {century} century.",
                        "In {room} you can see more works like this one.",
                        "This collection was given to the museum a hundred years ago."),
    "robot:Opinion": ("I like that way of seeing it.", "That is a lovely thought."),
    "robot:Comment": ("Okay.", "I see.", "Thank you."),
    "robot:Follow Up": ("What makes you say that?", "And what do you notice in the colours?",
                        "Can you tell us more?"),
    "robot:Positive Answer": ("Yes, exactly.", "Yes, it is from the {century} century."),
    "robot:Negative Answer": ("No, not quite.", "No, it is older than that."),
    "robot:Other Answer": ("It is in {room}.", "{work} was made by {artist}.",
                           "It was restored in the {century} century."),
    "human:Factual Question": ("How old is {work}?", "Who made {work}?",
                               "Where is {room}?"),
    "human:Opinion Question": ("Do you like it?", "Isn't {work} beautiful?"),
    "human:Offer": ("Shall we take a photo?", "Do you want to sit down for a moment?"),
    "human:Small Talk": ("Hello.", "Hi robot.", "It is busy today."),
    "human:Statement": ("I saw {work} in a book once.", "My grandmother had a vase like that.",
                        "The colours are brighter than I thought."),
    "human:Opinion": ("I love it.", "It is a bit dark for me."),
    "human:Comment": ("Okay.", "Hmm.", "Right."),
    "human:Follow Up": ("And then?", "Why is that?", "What happened to {artist}?"),
    "human:Positive Answer": ("Yes.", "Yes, I think so."),
    "human:Negative Answer": ("No.", "No, I do not think so."),
    "human:Other Answer": ("The {century} century?", "Maybe bronze?", "I have no idea.",
                           "I think it was {artist}."),
}

_NAMES = ("Alice", "Bruno", "Chiara", "Daniel", "Elena", "Farid", "Greta", "Hugo", "Ines",
          "Jonas", "Kai", "Lucia", "Marco", "Nadia", "Omar", "Paula", "Quentin", "Rosa",
          "Sven", "Tariq")

SCENARIO_CONTENT: dict[str, Scenario] = {
    "mall": Scenario(
        _NAMES, (2, 3), (20, 60),
        robot_acts={"Question": {"Factual Question": 0.45, "Opinion Question": 0.2,
                                 "Offer": 0.15, "Small Talk": 0.2},
                    "Acknowledgement": {"Opinion": 0.45, "Comment": 0.55},
                    "Answer": {"Positive Answer": 0.3, "Negative Answer": 0.15,
                               "Other Answer": 0.55}},
        templates=_MALL_TEMPLATES, fills=_MALL_FILLS, human_to_robot=0.75, least_active=0.3),
    "clinic": Scenario(
        _NAMES, (2,), (16, 40),
        robot_acts={"Question": {"Factual Question": 0.35, "Opinion Question": 0.25,
                                 "Offer": 0.3, "Small Talk": 0.1},
                    "Acknowledgement": {"Opinion": 0.3, "Comment": 0.7},
                    "Answer": {"Positive Answer": 0.3, "Negative Answer": 0.15,
                               "Other Answer": 0.55}},
        templates=_CLINIC_TEMPLATES, fills=_CLINIC_FILLS, human_to_robot=0.85,
        least_active=0.2),
    "moderator": Scenario(
        _NAMES, (2, 3), (30, 70),
        robot_acts={"Question": {"Factual Question": 0.25, "Opinion Question": 0.55,
                                 "Offer": 0.15, "Small Talk": 0.05},
                    "Acknowledgement": {"Opinion": 0.5, "Comment": 0.5},
                    "Answer": {"Positive Answer": 0.35, "Negative Answer": 0.25,
                               "Other Answer": 0.4}},
        templates=_MOD_TEMPLATES, fills=_MOD_FILLS, human_to_robot=0.3, least_active=0.75),
    "tutor": Scenario(
        _NAMES, (2, 3), (30, 60),
        robot_acts={"Question": {"Factual Question": 0.5, "Opinion Question": 0.3,
                                 "Offer": 0.1, "Small Talk": 0.1},
                    "Acknowledgement": {"Opinion": 0.4, "Comment": 0.6},
                    "Answer": {"Positive Answer": 0.3, "Negative Answer": 0.2,
                               "Other Answer": 0.5}},
        templates=_TUTOR_TEMPLATES, fills=_TUTOR_FILLS, human_to_robot=0.55, least_active=0.7),
    "guide": Scenario(
        _NAMES, (2, 3), (24, 60),
        robot_acts={"Question": {"Factual Question": 0.4, "Opinion Question": 0.35,
                                 "Offer": 0.15, "Small Talk": 0.1},
                    "Acknowledgement": {"Opinion": 0.5, "Comment": 0.5},
                    "Answer": {"Positive Answer": 0.2, "Negative Answer": 0.1,
                               "Other Answer": 0.7}},
        templates=_GUIDE_TEMPLATES, fills=_GUIDE_FILLS, human_to_robot=0.35, least_active=0.6),
}

#: Human act distributions by context (what the last turn was), per scenario.
HUMAN_ACTS: dict[str, dict[str, dict[str, float]]] = {
    "mall": {
        "start": {"Small Talk": 0.5, "Factual Question": 0.4, "Statement": 0.1},
        "asked": {"Positive Answer": 0.3, "Negative Answer": 0.15, "Other Answer": 0.4,
                  "Opinion": 0.15},
        "robot_statement": {"Comment": 0.3, "Opinion": 0.2, "Factual Question": 0.25,
                            "Follow Up": 0.1, "Small Talk": 0.15},
        "robot_answer": {"Comment": 0.35, "Follow Up": 0.25, "Factual Question": 0.25,
                         "Positive Answer": 0.15},
        "robot_other": {"Other Answer": 0.3, "Opinion": 0.3, "Statement": 0.2,
                        "Factual Question": 0.2},
        "human": {"Comment": 0.2, "Opinion": 0.2, "Factual Question": 0.3,
                  "Opinion Question": 0.1, "Small Talk": 0.1, "Statement": 0.1},
    },
    "clinic": {
        "start": {"Small Talk": 0.4, "Factual Question": 0.5, "Statement": 0.1},
        "asked": {"Positive Answer": 0.35, "Negative Answer": 0.2, "Other Answer": 0.45},
        "robot_statement": {"Comment": 0.3, "Factual Question": 0.5, "Follow Up": 0.2},
        "robot_answer": {"Comment": 0.3, "Follow Up": 0.3, "Factual Question": 0.4},
        "robot_other": {"Other Answer": 0.3, "Factual Question": 0.5, "Comment": 0.2},
        "human": {"Factual Question": 0.45, "Opinion Question": 0.1, "Comment": 0.15,
                  "Statement": 0.2, "Opinion": 0.1},
    },
    "moderator": {
        "start": {"Small Talk": 0.6, "Statement": 0.4},
        "asked": {"Opinion": 0.35, "Positive Answer": 0.2, "Negative Answer": 0.2,
                  "Other Answer": 0.25},
        "robot_statement": {"Opinion": 0.35, "Statement": 0.35, "Offer": 0.15,
                            "Comment": 0.15},
        "robot_answer": {"Comment": 0.4, "Statement": 0.3, "Opinion": 0.3},
        "robot_other": {"Statement": 0.4, "Opinion": 0.4, "Offer": 0.2},
        "human": {"Opinion": 0.25, "Statement": 0.25, "Offer": 0.15, "Opinion Question": 0.1,
                  "Positive Answer": 0.1, "Negative Answer": 0.1, "Comment": 0.05},
    },
    "tutor": {
        "start": {"Small Talk": 0.5, "Factual Question": 0.3, "Statement": 0.2},
        "asked": {"Other Answer": 0.45, "Positive Answer": 0.15, "Negative Answer": 0.1,
                  "Opinion": 0.15, "Factual Question": 0.15},
        "robot_statement": {"Comment": 0.3, "Factual Question": 0.3, "Follow Up": 0.2,
                            "Opinion": 0.2},
        "robot_answer": {"Comment": 0.4, "Follow Up": 0.3, "Factual Question": 0.3},
        "robot_other": {"Other Answer": 0.3, "Comment": 0.3, "Opinion": 0.2,
                        "Factual Question": 0.2},
        "human": {"Factual Question": 0.3, "Other Answer": 0.2, "Comment": 0.2, "Opinion": 0.15,
                  "Statement": 0.15},
    },
    "guide": {
        "start": {"Small Talk": 0.5, "Factual Question": 0.3, "Statement": 0.2},
        "asked": {"Other Answer": 0.4, "Opinion": 0.25, "Positive Answer": 0.15,
                  "Negative Answer": 0.1, "Factual Question": 0.1},
        "robot_statement": {"Comment": 0.25, "Opinion": 0.25, "Factual Question": 0.3,
                            "Statement": 0.2},
        "robot_answer": {"Comment": 0.35, "Follow Up": 0.3, "Opinion": 0.2,
                         "Factual Question": 0.15},
        "robot_other": {"Opinion": 0.3, "Statement": 0.3, "Other Answer": 0.2, "Comment": 0.2},
        "human": {"Opinion": 0.25, "Statement": 0.25, "Opinion Question": 0.15,
                  "Factual Question": 0.15, "Comment": 0.1, "Offer": 0.1},
    },
}


#: Replies to offers and small talk (any scenario), instead of the generic "asked" table.
REPLIES: dict[str, dict[str, float]] = {
    "Offer": {"Positive Answer": 0.6, "Negative Answer": 0.3, "Comment": 0.1},
    "Small Talk": {"Small Talk": 0.35, "Other Answer": 0.25, "Positive Answer": 0.15,
                   "Comment": 0.25},
}

#: Fine act of the single-act leaves.
LEAF_ACT: dict[str, str] = {"Statement": "Statement", "Follow-up": "Follow Up"}
assert set(LEAF_ACT) | {"Question", "Acknowledgement", "Answer"} == set(LEAVES)
