"""Examples shown at the end of every command's ``--help`` (one place, so that a test can
parse each of them against the command's real options)."""

from __future__ import annotations

from typing import Any

#: command path (``"import spring"``) -> example command lines (each starts with ``hibridge``).
EXAMPLES: dict[str, tuple[str, ...]] = {
    "validate": ("hibridge validate data.csv",),
    "stats": ("hibridge stats data.csv",
              "hibridge stats data.csv --truth truth.jsonl --json"),
    "simulate": ("hibridge simulate --scenario mall --conversations 60 --out data.csv",
                 "hibridge simulate --seed 1 --out data.csv --truth truth.jsonl"),
    "features": ("hibridge features data.csv --out features.csv",
                 "hibridge features data.csv --out raw.csv --raw"),
    "train": ("hibridge train data.csv --out bundle/",
              "hibridge train data.csv --structure flat --bayesian --out b-flat/",
              "hibridge train data.csv --set lr=3e-4 --out b-lr/",
              "hibridge train data.csv --params best.yaml --preset paper --out b-paper/"),
    "predict": ("hibridge predict bundle/ data.csv --out predictions.csv",
                "hibridge predict bundle/ data.csv --limit 5",
                "hibridge predict bundle/ data.csv --json"),
    "evaluate": ("hibridge evaluate data.csv --out results/",
                 "hibridge evaluate data.csv --out results-paper/ --split turn --preset paper",
                 "hibridge evaluate data.csv --out res-bnn/ --inference bayesian --folds 5",
                 "hibridge evaluate data.csv --out res/ --baselines logreg,sparse-logreg"),
    "report": ("hibridge report results/",),
    "surrogates": ("hibridge surrogates bundle/ data.csv",
                   "hibridge surrogates bundle/ data.csv --max-depth 4 --no-plots --json"),
    "explain": ("hibridge explain bundle/ data.csv --conversation mall-00003 --after-turn 7",
                "hibridge explain b/ d.csv --conversation c1 --after-turn 7 --gate-path",
                "hibridge explain b/ d.csv --conversation c1 --after-turn 7 --format paper",
                "hibridge explain b/ d.csv --conversation c1 --after-turn 7 --contrastive",
                "hibridge explain b/ d.csv --conversation c1 --after-turn 3 --names a,b,c"),
    "demo": ("hibridge demo",
             "hibridge demo --scenario clinic --conversations 20 --folds 2 --out small"),
    "serve": ("hibridge serve bundle/ --port 5005 --names left,right",
              "hibridge serve bundle/ --perception tagger/ --scenario clinic",
              "hibridge serve bundle/ --db postgresql://u:p@db/hb --host 0.0.0.0 --token T"),
    "shell": ("hibridge shell bundle/ --names left,right",
              "hibridge shell bundle/ --names marie,jean --scenario clinic",
              "hibridge shell bundle/ --perception tagger/ --record session.csv"),
    "tune": ("hibridge tune data.csv --model flat-bayesian --trials 75 --out best.yaml",
             "hibridge tune data.csv --model gate --trials 20 --max-epochs 50 --out g.yaml",
             "hibridge tune d.csv -m flat-deterministic --set n_members=2 --out f.yaml",
             "hibridge tune d.csv -m gate --workers 2 --storage journal:s.log --out b.yaml"),
    "replay": ("hibridge replay bundle/ data.csv --perception rules --out replay.csv",
               "hibridge replay bundle/ data.csv --conversation c1 --perception tagger/"),
    "train-tagger": ("hibridge train-tagger data.csv --out tagger/",
                     "hibridge train-tagger data.csv --out tagger/ --folds 0 --force"),
    "import": ("hibridge import spring DIALOGUES/ --acts acts.csv --out spring.csv",
               "hibridge import ami ANNOTATION_DIR --robot-role PM --out ami.csv"),
    "import spring": ("hibridge import spring dialogues/ --acts dialogue_acts.csv "
                      "--out spring.csv",
                      "hibridge import spring d/ --acts acts.csv --words-per-second 3 --out s.csv"),
    "import ami": ("hibridge import ami ami_public_manual/ --robot-role PM --out ami.csv",
                   "hibridge import ami ami_public_manual/ --act-map acts.json --out ami.csv"),
}


def epilog(path: str) -> str:
    """The ``--help`` epilog of the command ``path``: its examples, one per line."""
    lines = EXAMPLES[path]
    return "Examples:\n" + "\n".join(lines)


def add_examples(app: Any, prefix: str = "") -> None:
    """Give every command (and group) registered on the Typer ``app`` its examples epilog;
    a command without examples is an error, so none is forgotten."""
    for info in app.registered_commands:
        path = f"{prefix}{info.name}"
        info.epilog = epilog(path)
    for group in app.registered_groups:
        path = f"{prefix}{group.name}"
        group.epilog = epilog(path)
        add_examples(group.typer_instance, prefix=f"{path} ")
