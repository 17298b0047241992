"""Builders of tiny SPRING and AMI corpora for importer and CLI tests (no real data needed)."""

from __future__ import annotations

from pathlib import Path

NS = 'xmlns:nite="http://nite.sourceforge.net/"'
HEAD = '<?xml version="1.0" encoding="ISO-8859-1" standalone="yes"?>\n'

DA_TYPES = HEAD + f"""<da-type nite:id="cmrda" name="da-type" {NS}>
 <da-type nite:id="c0" name="minor"><da-type nite:id="ami_da_1" name="bck"/>
  <da-type nite:id="ami_da_2" name="stl"/><da-type nite:id="ami_da_3" name="fra"/></da-type>
 <da-type nite:id="c1" name="task"><da-type nite:id="ami_da_4" name="inf"/>
  <da-type nite:id="ami_da_6" name="sug"/><da-type nite:id="ami_da_9" name="ass"/></da-type>
 <da-type nite:id="c2" name="elicit"><da-type nite:id="ami_da_5" name="el.inf"/>
  <da-type nite:id="ami_da_8" name="el.sug"/><da-type nite:id="ami_da_11" name="el.ass"/>
  <da-type nite:id="ami_da_13" name="el.und"/></da-type>
 <da-type nite:id="c3" name="other"><da-type nite:id="ami_da_7" name="off"/>
  <da-type nite:id="ami_da_12" name="und"/><da-type nite:id="ami_da_14" name="be.pos"/>
  <da-type nite:id="ami_da_15" name="be.neg"/><da-type nite:id="ami_da_16" name="oth"/></da-type>
 <da-type nite:id="ami_daclass_4" name="unlab"/>
</da-type>
"""
AP_TYPES = HEAD + f"""<ap-type nite:id="apt_0" name="root" {NS}>
 <ap-type nite:id="apt_1" name="POS"/><ap-type nite:id="apt_2" name="NEG"/>
 <ap-type nite:id="apt_3" name="UNC"/><ap-type nite:id="apt_4" name="PART"/>
 <ap-type nite:id="apt_5" name="ELA"/>
</ap-type>
"""
TYPE_ID = {"bck": 1, "stl": 2, "fra": 3, "inf": 4, "el.inf": 5, "sug": 6, "off": 7, "el.sug": 8,
           "ass": 9, "el.ass": 11, "und": 12, "el.und": 13, "be.pos": 14, "be.neg": 15, "oth": 16}
AP_ID = {"POS": 1, "NEG": 2, "UNC": 3, "PART": 4, "ELA": 5}

M = "XX0001a"
#: (agent, act id, AMI type or None, addressee attr or None, [(token, start, end)])
#: start/end None = an untimed word.
_Word = tuple[str, float | None, float | None]
ACTS: list[tuple[str, str, str | None, str | None, list[_Word]]] = [
    ("A", "a1", "inf", "D,C,B", [("Hello", 0.0, 1.0), ("team", 1.0, 2.0), (".", 2.0, 2.0)]),
    ("B", "b0", "bck", None, [("mm-hmm", 1.0, 1.2)]),
    ("A", "a2", "el.inf", "B", [("What", 2.1, 2.5), ("now", 2.5, 3.0), ("?", 3.0, 3.0)]),
    ("B", "b1", "inf", "A", [("Yes", 3.5, 5.0)]),
    ("C", "c0", "fra", None, [("I", 5.2, 5.4)]),
    ("D", "d1", "sug", "A,B", [("Let's", 5.5, 5.8), ("go", 5.8, 6.0)]),
    ("C", "c1", "bck", None, [("yeah", 6.5, 6.7)]),
    ("A", "a3", "inf", "C", [("Fine", 7.0, 8.0)]),
    ("B", "b2", "el.ass", "A", [("Good", 8.5, 9.0), ("?", 9.0, 9.0)]),
    ("A", "a4", "inf", "B", [("No", 9.2, 10.0)]),
    ("D", "d2", None, "A", [("hmm", 10.5, 11.0)]),
    ("C", "c2", "inf", "A", [("lost", None, None)]),
]
#: (type, source act, target act)
PAIRS = [("POS", "a2", "b1"), ("POS", "d1", "a3"), ("NEG", "b2", "a4")]
ROLES = {"A": "PM", "B": "ID", "C": "UI", "D": "ME"}


def build_ami(root: Path, acts=ACTS, pairs=PAIRS, roles=ROLES, meeting: str = M) -> Path:
    """Write a one-meeting NXT annotation folder and return it."""
    for sub in ("words", "dialogueActs", "ontologies", "corpusResources"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    (root / "ontologies" / "da-types.xml").write_text(DA_TYPES, encoding="latin-1")
    (root / "ontologies" / "ap-types.xml").write_text(AP_TYPES, encoding="latin-1")
    speakers = "".join(f'<speaker nite:id="{meeting}_{i}" nxt_agent="{a}" role="{r}"/>'
                       for i, (a, r) in enumerate(roles.items()))
    (root / "corpusResources" / "meetings.xml").write_text(
        HEAD + f'<meetings {NS}><meeting nite:id="m1" observation="{meeting}">{speakers}'
        f"</meeting></meetings>\n", encoding="latin-1")
    words: dict[str, list[str]] = {a: [] for a in roles}
    dacts: dict[str, list[str]] = {a: [] for a in roles}
    for agent, aid, typ, addr, toks in acts:
        ids = []
        for tok, s, e in toks:
            wid = f"{meeting}.{agent}.words{len(words[agent])}"
            ids.append(wid)
            times = "" if s is None else f' starttime="{s}" endtime="{e}"'
            punc = ' punc="true"' if tok in ".?," else ""
            words[agent].append(f'<w nite:id="{wid}"{times}{punc}>{tok}</w>')
        rng = f"id({ids[0]})" + (f"..id({ids[-1]})" if len(ids) > 1 else "")
        ptr = ("" if typ is None else
               f'<nite:pointer role="da-aspect" href="da-types.xml#id(ami_da_{TYPE_ID[typ]})"/>')
        attr = "" if addr is None else f' addressee="{addr}"'
        dacts[agent].append(
            f'<dact nite:id="{meeting}.{agent}.dialog-act.{aid}"{attr}>{ptr}'
            f'<nite:child href="{meeting}.{agent}.words.xml#{rng}"/></dact>')
    for a in roles:
        (root / "words" / f"{meeting}.{a}.words.xml").write_text(
            HEAD + f'<nite:root nite:id="{meeting}.{a}.words" {NS}>' + "\n".join(words[a])
            + "</nite:root>\n", encoding="latin-1")
        (root / "dialogueActs" / f"{meeting}.{a}.dialog-act.xml").write_text(
            HEAD + f'<nite:root nite:id="{meeting}.{a}.dialog-act" {NS}>' + "\n".join(dacts[a])
            + "</nite:root>\n", encoding="latin-1")
    agent_of = {aid: agent for agent, aid, *_ in acts}

    def ref(aid: str) -> str:
        ag = agent_of[aid]
        return f"{meeting}.{ag}.dialog-act.xml#id({meeting}.{ag}.dialog-act.{aid})"

    aps = "".join(
        f'<adjacency-pair nite:id="ap{i}">'
        f'<nite:pointer role="type" href="ap-types.xml#id(apt_{AP_ID[t]})"/>'
        f'<nite:pointer role="source" href="{ref(s)}"/>'
        f'<nite:pointer role="target" href="{ref(g)}"/></adjacency-pair>'
        for i, (t, s, g) in enumerate(pairs))
    (root / "dialogueActs" / f"{meeting}.adjacency-pairs.xml").write_text(
        HEAD + f'<nite:root nite:id="{meeting}.adjacency-pairs" {NS}>{aps}</nite:root>\n',
        encoding="latin-1")
    return root


SPRING_DIALOGUES = {
    "dialogue_01": [
        "01 ARI->Pat+Com: Hello, my name is ARI. How can I help you? @-$",
        "02 Pat->ARI: Where is the cafeteria: near here? @G(Pat, get-info(cafeteria))$",
        "03 ARI->Pat: On the ground floor. @AGP(Pat, get-info(cafeteria))$",
        "04 Com->Pat: Ok. @-$",
    ],
    "dialogue_02": [
        "01 Com->ARI: Hello ARI. @-$",
        "02 ARI->Com: Hello! @-$",
    ],
}
SPRING_ACTS = [
    "dialogue,turn,speaker,addressee,dialogue_act",
    "01,01,ARI,Pat+Com,Offer",
    "01,02,Pat,ARI,Factual Question",
    "01,03,ARI,Pat,Positive Answer",
    "01,04,Com,Pat,Comment",
    "02,01,Com,ARI,Statement",
    "02,02,ARI,Com,statement",
    "09,01,ARI,Pat,Comment",
]


def build_spring(root: Path, dialogues=None, acts=None) -> tuple[Path, Path]:
    """Write a tiny SPRING-format corpus; returns (dialogue dir, acts csv)."""
    ddir = root / "dialogues"
    ddir.mkdir(parents=True, exist_ok=True)
    for stem, lines in (SPRING_DIALOGUES if dialogues is None else dialogues).items():
        (ddir / f"{stem}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    acts_csv = root / "dialogue_acts.csv"
    acts_csv.write_text("\n".join(SPRING_ACTS if acts is None else acts) + "\n", encoding="utf-8")
    return ddir, acts_csv
