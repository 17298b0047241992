"""Hyperparameter defaults (paper Appendix tables), params files and CLI overrides."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hibridge.errors import ConfigError
from hibridge.models.params import (
    coerce_value,
    default_params,
    load_params,
    parse_set,
    resolve_params,
)


def test_defaults_are_the_papers_best():
    g = default_params("gate")
    assert (g["hidden_layers"], g["hidden_units"], g["dropout"], g["weight_decay"],
            g["aug_copies"], g["aug_noise"]) == (1, 75, 0.2, 0.1, 3, 0.05)
    f = default_params("behaviour", "flat", "deterministic")
    assert (f["hidden_units"], f["dropout"], f["weight_decay"], f["ce_weight"],
            f["max_class_weight"], f["lambda_h"], f["patience"], f["max_epochs"]) == (
        25, 0.6, 0.1, 0.5, 2.0, 0.0, 15, 1000)
    a = default_params("behaviour", "addressee-first", "deterministic")
    assert (a["hidden_units"], a["dropout"], a["weight_decay"], a["aug_noise"]) == (
        50, 0.4, 1e-4, 0.02)
    b = default_params("behaviour", "addressee-first", "bayesian")
    assert (b["hidden_layers"], b["hidden_units"], b["lr"], b["prior_std_weight"],
            b["prior_std_bias"], b["ce_weight"], b["lambda_h"], b["patience"]) == (
        2, 75, 1e-4, 3.0, 5.0, 0.5, 8.0, 100)
    d = default_params("behaviour", "dialogue-act-first", "bayesian")
    assert (d["hidden_units"], d["lr"], d["aug_copies"], d["predictive_samples"]) == (
        25, 2e-4, 2, 100)
    assert "weight_decay" not in b and "prior_std_weight" not in f
    # user-defined hierarchies get the hierarchical defaults
    assert default_params("behaviour", "participant-first") == a


def test_defaults_are_copies():
    default_params("gate")["hidden_units"] = 1
    assert default_params("gate")["hidden_units"] == 75


def test_flat_and_sectioned_files(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("hidden_units: 64\nlr: 1e-3\n")
    secs = load_params(p)
    assert secs == {"behaviour": {"hidden_units": 64, "lr": 0.001}}
    r = resolve_params("behaviour", "flat", "deterministic", secs)
    assert r["hidden_units"] == 64 and r["dropout"] == 0.6
    assert resolve_params("gate", overrides=secs)["hidden_units"] == 75

    q = tmp_path / "q.json"
    q.write_text(json.dumps({"gate": {"dropout": 0.1}, "behaviour": {"hidden_units": 10},
                             "flat-deterministic": {"hidden_units": 12}}))
    secs = load_params(q)
    assert resolve_params("gate", overrides=secs)["dropout"] == 0.1
    assert resolve_params("behaviour", "flat", "deterministic", secs)["hidden_units"] == 12
    assert resolve_params("behaviour", "addressee-first", "deterministic",
                          secs)["hidden_units"] == 10


def test_unknown_key_names_allowed_ones(tmp_path):
    p = tmp_path / "p.json"
    p.write_text('{"hiden_units": 3}')
    with pytest.raises(ConfigError, match=r"unknown hyperparameter 'hiden_units'; allowed: "
                       r"hidden_layers, hidden_units"):
        load_params(p)
    with pytest.raises(ConfigError, match="unknown hyperparameter 'weight_decay'"):
        resolve_params("behaviour", "flat", "bayesian", {"weight_decay": 0.1})
    with pytest.raises(ConfigError, match=r"\[gate\]: unknown hyperparameter 'lambda_h'"):
        load_params_from(tmp_path, {"gate": {"lambda_h": 1.0}})


def load_params_from(tmp_path, obj):
    p = tmp_path / "x.json"
    p.write_text(json.dumps(obj))
    return load_params(p)


def test_wrong_types_and_ranges(tmp_path):
    with pytest.raises(ConfigError, match="hidden_units must be int, got 'many'"):
        load_params_from(tmp_path, {"hidden_units": "many"})
    with pytest.raises(ConfigError, match="class_weighted must be bool, got 1"):
        load_params_from(tmp_path, {"class_weighted": 1})
    with pytest.raises(ConfigError, match=r"dropout must be in \[0, 1\), got 1.5"):
        load_params_from(tmp_path, {"dropout": 1.5})
    with pytest.raises(ConfigError, match="mixes sections and plain keys"):
        load_params_from(tmp_path, {"gate": {}, "lr": 0.1})
    bad = tmp_path / "bad.json"
    bad.write_text('{"lr": 0.1,,}')
    with pytest.raises(ConfigError, match=r"bad.json:1: invalid JSON"):
        load_params(bad)
    with pytest.raises(ConfigError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")


@pytest.mark.parametrize(("name", "text"), [("p.yaml", ""), ("p.yaml", "# none yet\n"),
                                          ("p.json", "  \n")])
def test_an_empty_params_file_is_refused(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_params(p)
    assert str(e.value) == (f"{p}: params file is empty; give hyperparameters (e.g. "
                            "'hidden_units: 64') or leave out --params")


def test_train_with_an_empty_params_file_fails_and_writes_nothing(tmp_path, capsys):
    from hibridge.cli import main

    data = tmp_path / "d.csv"
    data.write_text("conversation_id,turn,speaker,addressee,dialogue_act\n"
                    "c,1,robot,ALL,Offer\nc,2,Ann,robot,Comment\n")
    p = tmp_path / "p.yaml"
    p.write_text("")
    out = tmp_path / "x"
    assert main(["train", str(data), "--structure", "flat", "--params", str(p),
                 "--out", str(out)]) == 1
    assert capsys.readouterr().err == (f"error: {p}: params file is empty; give "
                                       "hyperparameters (e.g. 'hidden_units: 64') or leave "
                                       "out --params\n")
    assert not out.exists()


def test_a_bad_key_is_named_on_its_line(tmp_path):
    allowed = "allowed: hidden_layers, hidden_units, "
    cases = [("p2.yaml", "behaviour:\n  lrr: 0.01\n", 2, "[behaviour]: unknown "
              f"hyperparameter 'lrr'; {allowed}"),
             ("flat.yaml", "# tuned\nhidden_units: 64\n\nlr: .nan\n", 4,
              "[behaviour]: lr must be a finite number, got nan"),
             ("q.json", '{\n  "gate": {"dropout": 0.1},\n  "behaviour": {\n    '
              '"hidden_units": 10,\n    "lrr": 0.01\n  }\n}\n', 5,
              f"[behaviour]: unknown hyperparameter 'lrr'; {allowed}"),
             ("g.json", '{"behaviour": {"lambda_h": 1.0},\n "gate": {"lambda_h": 1.0}}', 2,
              "[gate]: unknown hyperparameter 'lambda_h'; allowed: hidden_layers, "),
             ("m.yaml", "gate: {}\nlr: 0.1\n", 2, "mixes sections and plain keys (lr)"),
             ("s.json", '{\n"gate": 3}', 2, "section 'gate' must be a mapping")]
    for name, text, line, problem in cases:
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(ConfigError) as e:
            load_params(p)
        assert str(e.value).startswith(f"{p}:{line}: {problem}"), (name, str(e.value))


def test_parse_set():
    assert parse_set(["hidden_units=64", "class_weighted=true", "lr=1e-4"]) == {
        "hidden_units": 64, "class_weighted": True, "lr": 1e-4}
    with pytest.raises(ConfigError, match="--set expects key=value"):
        parse_set(["hidden_units"])
    with pytest.raises(ConfigError, match="unknown hyperparameter 'foo'"):
        parse_set(["foo=1"])


def test_baseline_sections_pass_through_to_the_baseline(tmp_path):
    """A `gillet:` section (as `hibridge tune --model gillet` writes) is accepted by
    load_params and reaches the baseline, which checks its own keys."""
    from hibridge.errors import ConfigError
    from hibridge.estimators import hyperparameters_for, make_estimator
    from hibridge.models.params import load_params

    p = tmp_path / "best.yaml"
    p.write_text("gillet:\n  max_epochs: 7\nflat-bayesian:\n  max_epochs: 5\n")
    sections = load_params(p)
    assert sections["gillet"] == {"max_epochs": 7}
    assert hyperparameters_for("gillet", sections) == {"max_epochs": 7}
    assert hyperparameters_for("flat-bayesian", sections) == {"max_epochs": 5}
    assert make_estimator("gillet", **hyperparameters_for("gillet", sections)
                          ).get_params()["max_epochs"] == 7
    with pytest.raises(ConfigError, match=r"^gillet: GilletClassifier\(\) got unexpected "
                                          r"hyperparameter\(s\) no_such_key; allowed: seed, "):
        make_estimator("gillet", no_such_key=1)


def test_train_help_names_every_hyperparameter_key():
    """`hibridge train --help` lists the keys --set accepts; none may be missing."""
    import re

    from hibridge.commands.models import train_cmd
    from hibridge.models.params import KEYS

    doc = train_cmd.__doc__ or ""
    listed = set(re.findall(r"[a-z_]+", doc[doc.index("Hyperparameter keys:"):]))
    assert set(KEYS) <= listed, sorted(set(KEYS) - listed)


@pytest.mark.parametrize(("value", "typ", "read"), [
    (300, int, 300), (300.0, int, 300), (np.int64(300), int, 300), (np.float32(8.0), int, 8),
    (2.5, int, None), (True, int, None), ("300", int, None), (math.inf, int, None),
    (1, float, 1.0), ("1e-3", float, 1e-3), (np.float32(0.5), float, 0.5),
    (np.int64(2), float, 2.0), (False, float, None), ("x", float, None), (None, float, None),
    (True, bool, True), (np.bool_(False), bool, False), (1, bool, None), ("true", bool, None),
    ("fused", str, "fused"), (1, str, None),
])
def test_coerce_value_by_hand(value, typ, read):
    got = coerce_value(value, typ)
    assert got == read and (read is None or type(got) is typ)


def test_coerce_value_leaves_non_finite_floats_to_the_caller():
    assert math.isnan(coerce_value("nan", float)) and coerce_value(math.inf, float) == math.inf


def test_nets_baselines_and_gillet_read_hyperparameter_types_alike():
    """The nets' params (KEYS), the baseline estimators (each key as its default's type) and
    Gillet's baseline read a value the same way: all accept it as the same value, or all
    refuse it (Gillet used to truncate 2.5 to 2 and the nets refused numpy integers)."""
    from hibridge.baselines.gillet import GilletGNN
    from hibridge.estimators import make_estimator

    def net(key):
        return lambda v: resolve_params("behaviour", "flat", "deterministic", {key: v})[key]

    def baseline(name, key):
        return lambda v: make_estimator(name, **{key: v})._engine_params()[key]

    def gillet(key):
        return lambda v: GilletGNN(params={key: v}).params[key]

    readers = {
        int: (net("max_epochs"), baseline("logreg", "max_iter"), gillet("max_epochs")),
        float: (net("lr"), baseline("logreg", "C"), gillet("act_lr")),
        bool: (net("class_weighted"), baseline("gillet", "node_identity"),
               gillet("node_identity")),
    }
    good = {int: [(300, 300), (300.0, 300), (np.int64(300), 300)],
            float: [("1e-3", 1e-3), (1, 1.0), (np.float32(0.5), 0.5)],
            bool: [(True, True), (np.bool_(False), False)]}
    bad = {int: [2.5, True, "300", math.nan], float: ["x", True, math.inf],
           bool: [1, "true"]}
    for typ, read in readers.items():
        for value, expected in good[typ]:
            for r in read:
                got = r(value)
                assert got == expected and type(got) is typ, (typ, value, got)
        for value in bad[typ]:
            for r in read:
                with pytest.raises(ConfigError):
                    r(value)



def test_an_integer_too_large_for_a_float_is_refused_in_words_not_a_traceback() -> None:
    """``--set lr=1000...0`` (400 digits) cannot be a float: the same ConfigError as any other
    value of the wrong type (it was an OverflowError and a crash report)."""
    from hibridge.models.params import coerce_value, validate_params

    huge = 10 ** 400
    assert coerce_value(huge, float) is None and coerce_value(huge, int) == huge
    with pytest.raises(ConfigError, match=r"--set: lr must be float, got 1000"):
        validate_params({"lr": huge}, ["lr"], "--set")


@pytest.mark.parametrize(("name", "text", "message"), [
    ("p.yaml", "hidden_units: 64\nhidden_units: 32\n",
     "p.yaml:2: duplicate key 'hidden_units' (first at line 1); keep only one of them"),
    ("p.json", '{"hidden_units": 64,\n "hidden_units": 16}',
     "p.json:2: duplicate key 'hidden_units' (first at line 1); keep only one of them"),
    ("s.yaml", "gate:\n  dropout: 0.1\nbehaviour:\n  lr: 0.1\n  lr: 0.2\n",
     "s.yaml:5: duplicate key 'lr' in section 'behaviour' (first at line 4)"),
    ("s.json", '{"behaviour": {"lr": 0.1},\n "gate": {"dropout": 0.1},\n'
               ' "behaviour": {"lr": 0.2}}',
     "s.json:3: duplicate key 'behaviour' (first at line 1)"),
])
def test_duplicate_keys_are_refused_with_both_lines(tmp_path, name, text, message):
    """safe_load and json.loads keep the last of two equal keys: a silent override."""
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_params(p)
    assert str(e.value).startswith(str(tmp_path / message.split(":")[0]) + ":")
    assert message.split(":", 1)[1] in str(e.value)
