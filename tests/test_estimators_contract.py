"""The estimator contract, checked on every registered estimator (in the spirit of
scikit-learn's ``parametrize_with_checks``): clone, fit on string labels, ``classes_``,
probability rows summing to 1, seeded determinism, save/load round trip, NaN refused, and use
inside ``cross_val_score`` with ``GroupKFold``. Real SPRING data where it exists."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.model_selection import GroupKFold, cross_val_score

from hibridge.errors import ConfigError, DataError
from hibridge.estimators import (
    REGISTRY,
    DecisionBatch,
    NotFittedError,
    behaviour_frame,
    gate_frame,
    load_estimator,
    make_estimator,
)
from hibridge.taxonomy import GATE, GATE_CLASSES, JOINT_CLASSES

#: Tiny budgets: the contract, not the quality, is under test.
SMALL: dict[str, dict] = {
    "gate": {"max_epochs": 3, "aug_copies": 0},
    "gillet": {"max_epochs": 2},
    **{n: {"max_epochs": 3, "aug_copies": 0, "predictive_samples": 8}
       for n in REGISTRY if n.endswith("-bayesian")},
    **{n: {"max_epochs": 3, "aug_copies": 0}
       for n in REGISTRY if n.endswith("-deterministic")},
    "boosting": {"max_iter": 10},
}
NAMES = [n for n in REGISTRY if n != "llm"]


@pytest.fixture(scope="module")
def spring_frames(spring_dataset):
    return behaviour_frame(spring_dataset), gate_frame(spring_dataset)


def _data(name, frames):
    (Xb, yb, gb), (Xg, yg, gg) = frames
    return (Xg, yg, gg) if name == GATE else (Xb, yb, gb)


@pytest.mark.parametrize("name", NAMES)
def test_contract(name, spring_frames, tmp_path):
    X, y, groups = _data(name, spring_frames)
    est = make_estimator(name, **SMALL.get(name, {}))
    # clone: same class and hyperparameters, unfitted
    c = clone(est)
    assert type(c) is type(est) and c.get_params() == est.get_params()
    with pytest.raises(NotFittedError):
        c.predict(X[:2])
    est.fit(X, y)
    assert not hasattr(c, "engine_")
    classes = GATE_CLASSES if name == GATE else JOINT_CLASSES
    assert list(est.classes_) == list(classes)
    proba = est.predict_proba(X[:40])
    assert proba.shape == (40, len(classes))
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-9)
    assert (proba >= 0).all()
    pred = est.predict(X[:40])
    assert set(pred) <= set(est.classes_)
    if name != GATE:  # the gate decides at its threshold, the others by argmax
        np.testing.assert_array_equal(pred, est.classes_[proba.argmax(axis=1)])
    unc = est.predict_uncertainty(X[:40])
    np.testing.assert_allclose(unc.proba, proba)
    assert unc.entropy.shape == (40,) and (unc.mutual_information >= 0).all()
    single = getattr(est, "params_", {}).get("n_members", 1) == 1
    if not est.hibridge_tags().bayesian and single:
        assert (unc.mutual_information == 0).all()
    if est.hibridge_tags().has_heads:  # heads are the conditionals of the joint
        h = est.hierarchy
        root = unc.head_proba[h.root]
        for j, kid in enumerate(h.nodes[h.root].children):
            cols = [i for i, c in enumerate(est.classes_) if kid in h.path(c)]
            np.testing.assert_allclose(root[:, j], proba[:, cols].sum(axis=1), atol=1e-6)
    # the same seed gives the same model
    again = clone(est).fit(X, y)
    np.testing.assert_allclose(again.predict_proba(X[:40]), proba, atol=1e-12)
    # save / load round trip predicts exactly the same
    est.save(tmp_path / "m")
    back = load_estimator(tmp_path / "m")
    assert type(back) is type(est) and back.get_params() == est.get_params()
    np.testing.assert_array_equal(back.predict_proba(X[:40]), proba)
    # NaN input is refused with a clear error, before anything is trained
    bad = X.iloc[:10].copy()
    bad.iloc[3, 5] = np.nan
    with pytest.raises(DataError, match="NaN or infinite"):
        clone(est).fit(bad, y[:10])
    with pytest.raises(DataError, match="NaN or infinite"):
        est.predict(bad)


@pytest.mark.parametrize("name", NAMES)
def test_cross_val_score_with_groups(name, spring_frames):
    X, y, groups = _data(name, spring_frames)
    scores = cross_val_score(make_estimator(name, **SMALL.get(name, {})), X, y, groups=groups,
                             cv=GroupKFold(3))
    assert scores.shape == (3,) and np.isfinite(scores).all()
    assert ((scores >= 0) & (scores <= 1)).all()


def test_frames_are_raw_and_grouped(spring_dataset):
    X, y, groups = behaviour_frame(spring_dataset)
    assert X.shape == (288, 158) and len(y) == len(groups) == 288
    assert set(y) <= set(JOINT_CLASSES)
    assert list(X.index.names) == ["conversation_id", "after_turn"]
    assert (X.index.get_level_values("conversation_id") == groups).all()
    # raw seconds, not z-scores: durations are >= 0 and the graph totals only grow
    assert (X.filter(like="seq_chunk_duration_").to_numpy() >= 0).all()
    Xg, yg, _ = gate_frame(spring_dataset)
    assert set(yg) == set(GATE_CLASSES) and (yg == "SPEAK").sum() >= 288


def test_early_stopping_split_is_grouped(spring_frames):
    (X, y, groups), _ = spring_frames
    est = make_estimator("flat-deterministic", max_epochs=2, n_members=1).fit(X, y)
    v = est.validation_
    assert v["unit"] == "conversation" and v["rows"] + v["train_rows"] == len(y)
    # the same estimator on a plain array has no conversation key: split by turn
    est2 = make_estimator("flat-deterministic", max_epochs=2, n_members=1).fit(X.to_numpy(), y)
    assert est2.validation_["unit"] == "turn"
    # an ensemble: every member held out on its own grouped fold; members' validation rows
    # are disjoint conversations, so together they cover the data once
    from hibridge.estimators.ensemble import member_splits

    codes = np.asarray(groups)
    splits = member_splits(np.unique(y, return_inverse=True)[1], codes, 5, 0)
    held = [set(codes[va]) for _, va in splits]
    assert all(not (h & set(codes[tr])) for h, (tr, _) in zip(held, splits, strict=True))
    assert sum(len(h) for h in held) == len(set(codes))
    ens = make_estimator("flat-deterministic", max_epochs=2, n_members=5).fit(X, y)
    assert ens.validation_["members"] == 5 and ens.validation_["rows"] == len(y)


def test_member_splits_of_a_table_too_small_to_stratify():
    """Six conversations whose every class has fewer rows than the five folds: scikit-learn's
    stratified group k-fold refuses (a raw ValueError); the folds are then grouped only,
    each conversation held out by exactly one member."""
    from hibridge.estimators.ensemble import member_splits

    y = np.array([0, 1, 2, 3, 0, 1, 2, 3, 4, 5, 6, 7])
    groups = np.repeat([f"c{i}" for i in range(6)], 2)
    splits = member_splits(y, groups, 5, 0)
    held = [set(groups[va]) for _, va in splits]
    assert all(h and not (h & set(groups[tr])) for h, (tr, _) in zip(held, splits, strict=True))
    assert sorted(c for h in held for c in h) == sorted(set(groups))


def test_bad_labels_and_hyperparameters(spring_frames):
    (X, y, _), _ = spring_frames
    with pytest.raises(DataError, match="is not one of the classes"):
        make_estimator("logreg").fit(X[:5], ["Answer|ALL", "nope", "Answer|ALL",
                                             "Answer|ALL", "Answer|ALL"])
    with pytest.raises(ConfigError, match="unexpected hyperparameter"):
        make_estimator("flat-bayesian", hiden_units=3)
    with pytest.raises(ConfigError, match="unknown model"):
        make_estimator("deep-forest")
    with pytest.raises(ConfigError, match="dropout must be in"):
        make_estimator("flat-deterministic", dropout=1.5).fit(X, y)


def test_tags_replace_names(spring_frames):
    assert make_estimator("gate").hibridge_tags().task == "gate"
    assert make_estimator("addressee-first-bayesian").hibridge_tags().bayesian
    assert make_estimator("addressee-first-bayesian").hibridge_tags().has_heads
    assert not make_estimator("flat-deterministic").hibridge_tags().has_heads
    assert make_estimator("llm").hibridge_tags().needs_text
    (X, y, _), _ = spring_frames
    with pytest.raises(DataError, match="reads the conversations"):
        make_estimator("llm").fit(X, y)
    assert isinstance(DecisionBatch(X.to_numpy())[np.arange(3)], DecisionBatch)


def test_aug_permute_trains_on_standardised_renumbered_rows(spring_frames, monkeypatch):
    """Each member's engine gets, as views, its own training rows standardised after the
    humans were renumbered (view 0 = the rows as they are), and recency travels with the
    standardiser into the saved estimator."""
    from hibridge.features import HUMAN_PERMUTATIONS
    from hibridge.models.deterministic import DeterministicModel

    (X, y, _), _ = spring_frames
    seen = []
    real_fit = DeterministicModel.fit

    def spy(self, Xs, yy, **kw):
        seen.append((np.array(Xs), kw.get("views")))
        return real_fit(self, Xs, yy, **kw)

    monkeypatch.setattr(DeterministicModel, "fit", spy)
    est = make_estimator("flat-deterministic", max_epochs=2, n_members=2, aug_permute=True,
                         recency=0.5).fit(X, y)
    assert len(seen) == 2 and est.standardizer_.recency == 0.5
    raw = X.to_numpy(dtype=np.float64)
    for Xs, views in seen:
        assert views.shape == (6, *Xs.shape)
        np.testing.assert_array_equal(views[0], Xs)
        # find the member's rows in the full frame and check one renumbered view exactly
        rows = [int(np.flatnonzero((est.standardizer_.transform(raw) == r).all(axis=1))[0])
                for r in Xs[:5]]
        np.testing.assert_allclose(
            views[3][:5], est.standardizer_.transform(raw[rows][:, HUMAN_PERMUTATIONS[3]]))
    seen.clear()
    make_estimator("flat-deterministic", preset="paper", max_epochs=2).fit(X, y)
    assert seen[0][1] is None  # the paper trains on the rows as they are
    assert make_estimator("flat-deterministic").resolved_params()["aug_permute"] is True


def test_presets_set_the_recency_prior_of_gate_and_models(spring_frames):
    """`ours` weights older window turns 0.35**age in the gate and in every behaviour model;
    `paper` weights all turns alike (its Appendix tables), so its bundles stay format 1."""
    (Xb, yb, _), (Xg, yg, _) = spring_frames
    for name, X, y in (("gate", Xg, yg), ("flat-bayesian", Xb, yb)):
        ours = make_estimator(name, max_epochs=1, n_members=1, predictive_samples=4) \
            if name != "gate" else make_estimator(name, max_epochs=1)
        assert ours.resolved_params()["recency"] == 0.35
        assert ours.fit(X, y).standardizer_.to_dict()["recency"] == 0.35
        paper = make_estimator(name, preset="paper")
        assert paper.resolved_params()["recency"] == 1.0
        # the participation summaries are model inputs of `ours` behaviour models only
        assert ours.standardizer_.participation is (name != "gate")
        assert paper.resolved_params()["participation"] is False
        # seconds after a log1p and the last turn's flags: `ours` gate and models alike
        assert ours.standardizer_.log_seconds and ours.standardizer_.last_turn
        assert ours.standardizer_.to_dict()["version"] == 4
        assert not (paper.resolved_params()["log_seconds"] or paper.resolved_params()["last_turn"])
    paper_gate = make_estimator("gate", preset="paper", max_epochs=1).fit(Xg, yg)
    assert paper_gate.standardizer_.to_dict()["version"] == 1


def _random_frame(n: int = 12):
    """A small raw feature frame with two behaviour classes (input checks, not learning)."""
    import pandas as pd

    from hibridge.features import FEATURE_NAMES

    X = pd.DataFrame(np.random.default_rng(0).random((n, len(FEATURE_NAMES))),
                     columns=list(FEATURE_NAMES))
    return X, np.array([JOINT_CLASSES[i % 2] for i in range(n)], dtype=object)


@pytest.mark.parametrize("name", NAMES)
def test_bad_input_is_a_value_error(name):
    """scikit-learn's convention (its check_estimator expects it): bad input to fit or
    predict_proba raises ValueError. Ours is a DataError, which is one, with our message."""
    X, y = _random_frame()
    with pytest.raises(ValueError, match="lacks 1 of the 158 feature columns") as got:
        make_estimator(name, **SMALL.get(name, {})).fit(X.iloc[:, 1:], y)
    assert isinstance(got.value, DataError)


def test_predict_proba_on_bad_input_is_a_value_error():
    X, y = _random_frame()
    est = make_estimator("logreg").fit(X, y)
    bad = X.copy()
    bad.iloc[2, 3] = np.inf
    with pytest.raises(ValueError, match="1 row\\(s\\) of the features contain NaN or infinite"):
        est.predict_proba(bad)


def test_sparse_input_says_how_to_make_it_dense():
    """A scipy.sparse matrix (what a scikit-learn pipeline may hand over) is refused by fit,
    predict and predict_proba with a DataError saying to densify it, not numpy's "setting an
    array element with a sequence"."""
    from scipy import sparse

    X, y = _random_frame()
    est = make_estimator("logreg")
    for kind in (sparse.csr_matrix, sparse.csr_array):
        with pytest.raises(DataError, match=r"need a dense feature frame or array, got a "
                                            r"scipy\.sparse csr_.*X\.toarray\(\)"):
            est.fit(kind(X.to_numpy()), y)
    est.fit(X, y)
    for method in (est.predict, est.predict_proba):
        with pytest.raises(DataError, match=r"X\.toarray\(\)"):
            method(sparse.csr_matrix(X.to_numpy()))
    # the dense array it asks for works
    np.testing.assert_allclose(est.predict_proba(sparse.csr_matrix(X.to_numpy()).toarray()),
                               est.predict_proba(X))


def test_a_hierarchy_listing_its_leaves_in_another_order_trains_the_classes_it_names(
        spring_frames, tmp_path):
    """Labels are indices into JOINT_CLASSES; a tree listing its leaves INDIVIDUAL first used
    to read index 0 (Question|ALL) as its own first leaf (Question|INDIVIDUAL), so
    p(Question|ALL) came out as the Question|INDIVIDUAL path's probability. Every column must
    be the product of the head probabilities along the path of the class it names."""
    from hibridge.estimators import BehaviourNet
    from hibridge.taxonomy import LEAVES, Hierarchy, joint_class

    (X, y, _), _ = spring_frames
    spec = {"SPEAK": {a: {leaf: joint_class(leaf, a) for leaf in LEAVES}
                      for a in ("INDIVIDUAL", "ALL")}}
    mine = Hierarchy.from_spec("addr2", spec)
    assert mine.classes[0] == "Question|INDIVIDUAL"
    est = BehaviourNet(structure=mine, max_epochs=3, aug_copies=0, n_members=1,
                       prior_mix=False, linear_mix=False, tail_keep=0).fit(X, y)
    proba, heads = est.predict_proba(X[:40]), est.head_proba(X[:40])
    assert set(heads) == {"SPEAK", "INDIVIDUAL", "ALL"}
    for col, c in enumerate(est.classes_):
        along = np.prod([heads[h][:, k] for h, k in mine.decisions(c)], axis=0)
        np.testing.assert_allclose(proba[:, col], along, atol=1e-6, err_msg=c)
    # trained in the order of the columns; the argument itself is kept as given (clone)
    assert est.hierarchy.classes == JOINT_CLASSES and est.get_params()["structure"] is mine
    est.save(tmp_path / "m")
    back = load_estimator(tmp_path / "m")
    # the children keep their order through the file (it was written with sorted keys, so
    # the reloaded tree read the SPEAK head's INDIVIDUAL column as ALL)
    assert back.hierarchy.nodes["SPEAK"].children == ("INDIVIDUAL", "ALL")
    np.testing.assert_array_equal(back.predict_proba(X[:40]), proba)
    for h, p in back.head_proba(X[:40]).items():
        np.testing.assert_array_equal(p, heads[h])
    unc = back.predict_uncertainty(X[:40])
    np.testing.assert_array_equal(unc.head_proba["ALL"], heads["ALL"])


def test_a_loaded_engine_gives_the_estimator_its_trained_hierarchy():
    """The engine's hierarchy is the one it was trained with: a structure saved beside it
    with the same tree's children in another order (files before this version sorted them)
    is replaced by it; another tree, or classes out of the columns' order, are refused."""
    from types import SimpleNamespace

    from hibridge.errors import BundleError
    from hibridge.estimators.base import adopt_engine_hierarchy
    from hibridge.taxonomy import builtin_hierarchy

    h = builtin_hierarchy("addressee-first")
    from hibridge.estimators import BehaviourNet

    est = BehaviourNet(structure=h)
    adopt_engine_hierarchy(est, SimpleNamespace(hierarchy=h), "m")
    assert est.structure is h
    old = SimpleNamespace(hierarchy=type(h)(h.name, h.to_dict()["spec"]))  # the leaves' order
    with pytest.raises(BundleError, match=r"^m: its engine's classes \(Question\|ALL, "
                                          r"Statement\|ALL, .*retrain it$"):
        adopt_engine_hierarchy(est, SimpleNamespace(members=[old]), "m")
    spec = h.to_dict()["spec"]
    swapped = type(h)(h.name, {"SPEAK": dict(reversed(spec["SPEAK"].items()))}, JOINT_CLASSES)
    adopt_engine_hierarchy(est, SimpleNamespace(hierarchy=swapped), "m")  # INDIVIDUAL first
    assert est.structure is swapped and est.hierarchy.nodes["SPEAK"].children == (
        "INDIVIDUAL", "ALL")
    other = builtin_hierarchy("dialogue-act-first")
    with pytest.raises(BundleError, match=r"^m: its engine's hierarchy 'dialogue-act-first' is "
                                          r"another tree than the structure saved with it"):
        adopt_engine_hierarchy(est, SimpleNamespace(hierarchy=other), "m")


def test_a_hierarchy_without_the_joint_classes_says_which_leaves_it_needs(spring_frames):
    from hibridge.estimators import BehaviourNet
    from hibridge.taxonomy import participant_hierarchy

    (X, y, _), _ = spring_frames
    est = BehaviourNet(structure=participant_hierarchy())
    assert est.name == "participant-first-deterministic" and est.hibridge_tags().has_heads
    with pytest.raises(ConfigError, match=(
            r"^hierarchy 'participant-first' must have the 10 joint classes as leaves, each "
            r"once, in any tree and any order \(Question\|ALL, Question\|INDIVIDUAL, .*"
            r"Answer\|INDIVIDUAL\); it lacks Question\|INDIVIDUAL, Statement\|INDIVIDUAL, "
            r"Acknowledgement\|INDIVIDUAL and 2 more and has Question\|part_1, "
            r"Statement\|part_1, Acknowledgement\|part_1 and 12 more$")):
        est.fit(X, y)


def test_integer_labels_say_what_works_instead(spring_frames):
    """scikit-learn's meta-estimators LabelEncode y before fitting; the integers cannot be
    mapped back to the class names, so the error says so and names what works."""
    from sklearn.ensemble import BaggingClassifier, VotingClassifier
    from sklearn.model_selection import cross_val_predict

    (X, y, groups), _ = spring_frames
    est, cv = make_estimator("logreg"), GroupKFold(3)
    says = (r"y\[0\] = \d+ is an integer, but the estimators need the class names "
            r"\(Question\|ALL, \.\.\.\), which scikit-learn's integer labels cannot give back: "
            r"cross_val_predict\(\.\.\., method=\"predict\"\) works; for out-of-fold "
            r"probabilities loop over cv\.split\(X, y, groups\) and call predict_proba "
            r"\(columns in est\.classes_ order\)$")
    with pytest.raises(DataError, match=says):
        cross_val_predict(est, X, y, groups=groups, cv=cv, method="predict_proba")
    for meta in (VotingClassifier([("a", est), ("b", make_estimator("prior"))], voting="soft"),
                 BaggingClassifier(est, n_estimators=2)):
        with pytest.raises(DataError, match=says):
            meta.fit(X, y)
    with pytest.raises(DataError, match=says):
        clone(est).fit(X, np.arange(len(y)) % 10)
    # what it names works
    assert set(cross_val_predict(est, X, y, groups=groups, cv=cv)) <= set(JOINT_CLASSES)
    oof = np.zeros((len(y), len(JOINT_CLASSES)))
    for tr, te in cv.split(X, y, groups):
        oof[te] = clone(est).fit(X.iloc[tr], y[tr]).predict_proba(X.iloc[te])
    np.testing.assert_allclose(oof.sum(axis=1), 1.0)


def test_too_few_rows_for_an_ensemble_counts_the_rows_passed(spring_frames):
    (X, y, _), _ = spring_frames
    mixed = np.asarray(["Answer|ALL", "Question|ALL", "Answer|ALL"], dtype=object)
    for n in (2, 3):
        with pytest.raises(DataError, match=(
                rf"flat-deterministic: each of its 2 ensemble members holds out rows for "
                rf"validation, so it needs at least 4 training rows, got {n} "
                rf"\(n_members=1 trains on all\)$")):
            make_estimator("flat-deterministic", max_epochs=1, n_members=2).fit(X[:n],
                                                                                mixed[:n])
    make_estimator("flat-deterministic", max_epochs=1, n_members=2).fit(X[:4], y[:4])
    make_estimator("flat-deterministic", max_epochs=1, n_members=1).fit(X[:2], y[:2])


def test_register_estimator_refuses_what_would_fail_later(monkeypatch):
    """A non-callable factory and a blank name were registered and failed only when used,
    and a built-in name was silently replaced."""
    import hibridge.estimators as E
    from hibridge.estimators import PriorClassifier, register_estimator

    monkeypatch.setattr(E, "REGISTRY", dict(E.REGISTRY))
    monkeypatch.setattr(E, "_CLASSES", dict(E._CLASSES))
    with pytest.raises(ConfigError, match=r"register_estimator\('x2'\): the factory must be "
                                          r"callable .*got int 5"):
        register_estimator("x2", 5)
    for blank in ("", "  ", "a,b", "my model", None, "none", "All", "offline"):
        with pytest.raises(ConfigError, match="the name must be a non-blank string"):
            register_estimator(blank, PriorClassifier)
    with pytest.raises(ConfigError, match=r"'logreg' is a built-in estimator; choose another "
                                          r"name, or pass replace=True"):
        register_estimator("logreg", PriorClassifier)

    class LogRegClassifier(PriorClassifier):  # load_estimator tells classes by name
        pass

    with pytest.raises(ConfigError, match="the class name LogRegClassifier is a built-in"):
        register_estimator("mine", LogRegClassifier)
    assert "x2" not in E.REGISTRY and "" not in E.REGISTRY and "mine" not in E.REGISTRY
    assert E.REGISTRY["logreg"] is E.LogRegClassifier
    register_estimator("logreg", PriorClassifier, replace=True)  # on purpose
    assert type(make_estimator("logreg")) is PriorClassifier
    register_estimator("prior2", PriorClassifier)  # a built-in class under a new name
    register_estimator("prior2", E.MajorityClassifier)  # an extension's name: replaced
    assert type(make_estimator("prior2")) is E.MajorityClassifier


def test_a_broken_plugin_is_a_config_error_naming_its_entry_point(install_estimator_plugin):
    import hibridge.estimators as E

    install_estimator_plugin("hibridge_broken_plugin", "import hibridge_missing_dependency\n",
                             {"broken": "hibridge_broken_plugin:Broken"})
    assert type(make_estimator("logreg")).__name__ == "LogRegClassifier"  # built-ins: no load
    with pytest.raises(ConfigError, match=(
            r"^entry point broken = hibridge_broken_plugin:Broken \(group hibridge\.estimators, "
            r"from hibridge-broken-plugin\) failed to import \(ModuleNotFoundError: No module "
            r"named 'hibridge_missing_dependency'\); install what it needs, fix it, or "
            r"uninstall hibridge-broken-plugin$")):
        make_estimator("broken")
    with pytest.raises(ConfigError, match="failed to import"):  # again, not half-loaded
        make_estimator("broken")
    # listing names reads the entry points only: a broken plugin fails where it is used,
    # not every params file or --baselines check (which list the names)
    assert "broken" in E.baseline_names() and "broken" not in E.REGISTRY
    with pytest.raises(ConfigError, match="failed to import"):  # loading them all: loud
        E.load_plugins()


@pytest.mark.parametrize(("entry", "source", "message"), [
    ("logreg", "class LogReg:\n    pass\n",
     r"^entry point logreg = hibridge_odd_plugin:LogReg \(group hibridge\.estimators, from "
     r"hibridge-odd-plugin\) names the built-in estimator 'logreg', which a plugin may not "
     r"replace; rename it in that package's pyproject\.toml, or uninstall it$"),
    ("five", "five = 5\n",
     r"^entry point five = hibridge_odd_plugin:five .*: register_estimator\('five'\): the "
     r"factory must be callable"),
])
def test_a_plugin_may_not_replace_a_built_in_or_be_no_factory(install_estimator_plugin, entry,
                                                              source, message):
    import hibridge.estimators as E

    obj = "LogReg" if entry == "logreg" else entry
    install_estimator_plugin("hibridge_odd_plugin", source,
                             {entry: f"hibridge_odd_plugin:{obj}"})
    with pytest.raises(ConfigError, match=message):
        E.load_plugins()
    if entry == "five":
        with pytest.raises(ConfigError, match=message):
            make_estimator("five")
    else:  # listed once, and the name is the built-in's
        assert E.estimator_names().count("logreg") == 1
        assert type(make_estimator("logreg")) is E.LogRegClassifier
    assert E.REGISTRY["logreg"] is E.LogRegClassifier and "five" not in E.REGISTRY


def test_a_saved_plugin_estimator_loads_beside_a_broken_plugin(install_estimator_plugin,
                                                               spring_frames, tmp_path):
    """load_estimator imports the entry point of the saved class, not every plugin: another
    plugin that fails to import does not stop it (README: a broken plugin fails only where
    it is used)."""
    from conftest import PLUGIN_ESTIMATOR

    from hibridge.estimators import load_estimator

    (X, y, _), _ = spring_frames
    install_estimator_plugin("hibridge_mine_plugin", PLUGIN_ESTIMATOR,
                             {"broken": "hibridge_no_such_module:X",
                              "mine": "hibridge_mine_plugin:MineClassifier"})
    est = make_estimator("mine").fit(X[:60], y[:60])
    est.save(tmp_path / "m")
    install_estimator_plugin.fresh()
    back = load_estimator(tmp_path / "m")
    np.testing.assert_array_equal(back.predict_proba(X[:5]), est.predict_proba(X[:5]))
    with pytest.raises(ConfigError, match="entry point broken .* failed to import"):
        make_estimator("broken")


def test_a_bad_structure_is_a_value_error():
    """A bad ``structure`` is a bad hyperparameter value like any other: a ValueError too."""
    from hibridge.errors import HyperparameterError
    from hibridge.estimators import BehaviourNet
    from hibridge.taxonomy import Hierarchy

    with pytest.raises(HyperparameterError, match="unknown structure 'nope'"):
        BehaviourNet(structure="nope").resolved_params()
    nine = Hierarchy.from_spec("nine", {"SPEAK": {c: c for c in JOINT_CLASSES[:9]}})
    with pytest.raises(ValueError, match="must have the 10 joint classes"):
        BehaviourNet(structure=nine).resolved_params()


@pytest.mark.parametrize("name", ["gate", "flat-deterministic", "flat-bayesian", "gillet"])
@pytest.mark.parametrize("n_threads, expected", [(1, 1), (2, 2), (None, 3)])
def test_n_threads_is_the_thread_count_training_runs_with(name, n_threads, expected,
                                                          spring_frames):
    """``n_threads`` is what the epochs run with (the deterministic nets and Gillet's forced
    one thread whatever was asked; None is no bound: the caller's count), and the caller's
    count is back afterwards."""
    import torch

    X, y, _ = _data(name, spring_frames)
    seen: set[int] = set()
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        est = make_estimator(name, **SMALL.get(name, {}), n_members=1, n_threads=n_threads) \
            if name != "gillet" else make_estimator(name, **SMALL[name], n_threads=n_threads)
        est.fit(X, y, progress=lambda *_: seen.add(torch.get_num_threads()))
        assert torch.get_num_threads() == 3
    finally:
        torch.set_num_threads(before)
    assert seen == {expected}


def test_a_frame_with_text_in_a_feature_column_is_refused_naming_the_column_and_row(
        spring_frames):
    """It was numpy's bare "could not convert string to float: 'a'"."""
    X, y, _ = _data("majority", spring_frames)
    est = make_estimator("majority").fit(X, y)
    bad = X.astype(object)
    bad.iloc[3, 7] = "a"
    row = ", ".join(map(str, X.index[3])) if isinstance(X.index[3], tuple) else str(X.index[3])
    with pytest.raises(DataError, match=f"feature column '{X.columns[7]}' holds 'a' "
                                        f"\\(row {row}\\), not a number$"):
        est.predict(bad)
