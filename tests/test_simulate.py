"""Simulator: determinism, exact truth, feature-only policy, model-free frequency checks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hibridge.cli import main
from hibridge.data.io import read_dataset, write_dataset
from hibridge.errors import ConfigError, DataError
from hibridge.features import FEATURE_NAMES, decision_points
from hibridge.simulation import (
    SCENARIOS,
    TruthRow,
    bayes_optimal_hits,
    policy_probabilities,
    read_truth,
    simulate,
    write_truth,
)
from hibridge.taxonomy import JOINT_CLASSES


@pytest.fixture(scope="module")
def mall() -> tuple:
    ds, truth = simulate("mall", 150, seed=7)
    return ds, truth, decision_points(ds)


def test_fixed_seed_gives_identical_bytes(tmp_path: Path) -> None:
    outs = []
    for k, seed in enumerate((5, 5, 6)):
        ds, truth = simulate("moderator", 8, seed=seed)
        write_dataset(ds, tmp_path / f"d{k}.csv")
        write_truth(truth, tmp_path / f"t{k}.jsonl")
        outs.append(((tmp_path / f"d{k}.csv").read_bytes(),
                     (tmp_path / f"t{k}.jsonl").read_bytes()))
    assert outs[0] == outs[1]
    assert outs[0][0] != outs[2][0] and outs[0][1] != outs[2][1]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_truth_rows_are_distributions_for_every_decision_point(scenario: str) -> None:
    ds, truth = simulate(scenario, 12, seed=1)
    dp = decision_points(ds)
    assert [(r.conversation_id, r.after_turn) for r in truth] == \
        list(zip(dp.conversation_id, dp.after_turn, strict=True))
    P = np.array([r.p_behaviour for r in truth])
    ps = np.array([r.p_speak for r in truth])
    assert P.shape == (len(dp), 10)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)
    assert P.min() >= 0 and P.max() <= 1 and ps.min() >= 0 and ps.max() <= 1
    # the sampled labels recorded in the truth are the dataset's labels
    assert [r.speak for r in truth] == dp.speak.tolist()
    assert [r.behaviour for r in truth] == dp.behaviour.tolist()
    # group sizes as the scenario says
    sizes = {len(c.humans) for c in ds}
    assert sizes <= ({2} if scenario == "clinic" else {2, 3})


def test_policy_depends_only_on_features(tmp_path: Path, mall: tuple) -> None:
    """Recomputing the policy from the features of the file READ BACK gives the truth, so equal
    feature vectors necessarily get equal truth rows."""
    ds, truth, _ = mall
    write_dataset(ds, tmp_path / "m.jsonl")
    dp = decision_points(read_dataset(tmp_path / "m.jsonl"))
    ps, pc = policy_probabilities("mall", dp.X)
    np.testing.assert_allclose(ps, [r.p_speak for r in truth], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pc, [r.p_behaviour for r in truth], rtol=0, atol=1e-12)
    # explicit check on repeated states (every conversation's empty start, and more)
    seen: dict[bytes, TruthRow] = {}
    repeats = 0
    for x, r in zip(dp.X, truth, strict=True):
        key = x.tobytes()
        if key in seen:
            repeats += 1
            assert seen[key].p_speak == r.p_speak and seen[key].p_behaviour == r.p_behaviour
        seen[key] = r
    assert repeats >= 149


def test_empirical_frequencies_match_truth(mall: tuple) -> None:
    """Model-free: given the visited states, each label is a draw from the truth, so
    count - sum(p) has standard deviation sqrt(sum p(1-p)); we allow 4 of them."""
    _, truth, dp = mall
    ps = np.array([r.p_speak for r in truth])
    sd = math.sqrt(float((ps * (1 - ps)).sum()))
    assert abs(dp.speak.sum() - ps.sum()) <= 4 * sd
    speak = dp.speak == 1
    P = np.array([r.p_behaviour for r in truth])[speak]
    counts = np.bincount(dp.behaviour[speak], minlength=10)
    for c in range(10):
        p = P[:, c]
        sd = math.sqrt(float((p * (1 - p)).sum()))
        assert abs(counts[c] - p.sum()) <= 4 * sd + 1, (JOINT_CLASSES[c], counts[c], p.sum())


def test_mall_is_varied_and_not_trivial(mall: tuple) -> None:
    ds, truth, dp = mall
    counts = np.bincount(dp.behaviour[dp.behaviour_mask], minlength=10)
    assert counts.min() > 0                      # all 10 joint classes occur
    assert counts.max() / counts.sum() < 0.36     # none dominates
    hits = bayes_optimal_hits(truth, ds)
    assert 0.5 <= hits["hit@1"] <= 0.7
    assert hits["hit@1"] < hits["hit@3"] < hits["hit@5"] <= 1
    assert abs(hits["empirical_hit@1"] - hits["hit@1"]) < 0.05
    # the truth alone (its sampled labels) gives the same expected figures
    alone = bayes_optimal_hits(truth)
    assert alone["hit@1"] == pytest.approx(hits["hit@1"], abs=1e-12)
    assert "empirical_hit@1" not in alone


def test_bayes_optimal_hits_by_hand() -> None:
    p1 = (0.5, 0.3, 0.2) + (0.0,) * 7
    p2 = (0.1,) * 10
    rows = [TruthRow("c", 0, 0.9, p1, 1, 1), TruthRow("c", 1, 0.2, p2, 0, -1),
            TruthRow("c", 2, 0.8, p2, 1, 4)]
    hits = bayes_optimal_hits(rows, ks=(1, 3))
    assert hits["hit@1"] == pytest.approx((0.5 + 0.1) / 2)
    assert hits["hit@3"] == pytest.approx((1.0 + 0.3) / 2)
    with pytest.raises(DataError, match="pass the dataset"):
        bayes_optimal_hits([TruthRow("c", 0, 0.5, p2, -1, -1)])


def test_a_truth_of_another_simulation_is_refused() -> None:
    """Seeds 1 and 2 share conversation ids and turn numbers; before, seed 2's truth scored
    seed 1's data (Bayes-optimal Hit@1 0.48 where the truth gives 0.62)."""
    ds1, truth1 = simulate("mall", 3, seed=1)
    _, truth2 = simulate("mall", 3, seed=2)
    assert bayes_optimal_hits(truth1, ds1)["hit@1"] > 0
    with pytest.raises(DataError, match=r"the truth disagrees with the dataset at \d+ of "
                       r"\d+ decision points .*was it written for this dataset"):
        bayes_optimal_hits(truth2, ds1)
    # rows without sampled labels cannot be checked, and are used as before
    bare = [TruthRow(r.conversation_id, r.after_turn, r.p_speak, r.p_behaviour, -1, -1)
            for r in truth1]
    assert bayes_optimal_hits(bare, ds1) == bayes_optimal_hits(truth1, ds1)


def test_truth_file_round_trip_and_errors(tmp_path: Path) -> None:
    _, truth = simulate("clinic", 3, seed=2)
    path = tmp_path / "t.jsonl"
    write_truth(truth, path)
    assert read_truth(path) == truth
    first = json.loads(path.read_text().splitlines()[0])
    assert list(first["p_behaviour"]) == list(JOINT_CLASSES)
    # the list form is accepted too
    first["p_behaviour"] = list(first["p_behaviour"].values())
    (tmp_path / "list.jsonl").write_text(json.dumps(first) + "\n")
    assert read_truth(tmp_path / "list.jsonl")[0] == truth[0]
    bad = dict(first, p_behaviour=[0.5] * 10)
    (tmp_path / "bad.jsonl").write_text(json.dumps(first) + "\n" + json.dumps(bad) + "\n")
    with pytest.raises(DataError, match=r"bad\.jsonl:2: bad truth row: probabilities must lie "
                                        r"in \[0, 1\] and p_behaviour sum to 1"):
        read_truth(tmp_path / "bad.jsonl")
    (tmp_path / "miss.jsonl").write_text('{"conversation_id": "x"}\n')
    with pytest.raises(DataError, match=r"miss\.jsonl:1: bad truth row: missing field"):
        read_truth(tmp_path / "miss.jsonl")


def test_truth_must_cover_the_dataset() -> None:
    ds, truth = simulate("mall", 3, seed=3)
    with pytest.raises(DataError, match="the truth has no row for decision point"):
        bayes_optimal_hits(truth[:-1], ds)


def test_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="unknown scenario 'zoo'; choose one of mall, clinic, "
                                          "moderator"):
        simulate("zoo", 3)
    with pytest.raises(ConfigError, match="at least 1"):
        simulate("mall", 0)


def test_cli_simulate_then_features(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data, truth, table = tmp_path / "d.csv", tmp_path / "t.jsonl", tmp_path / "f.csv"
    assert main(["simulate", "--scenario", "mall", "--conversations", "6", "--seed", "4",
                 "--out", str(data), "--truth", str(truth)]) == 0
    ds = read_dataset(data)
    assert len(ds) == 6 and len(read_truth(truth)) == ds.n_turns
    assert main(["features", str(data), "--out", str(table), "--raw"]) == 0
    lines = table.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:4] == ["conversation_id", "after_turn", "speak", "behaviour"]
    assert tuple(header[4:]) == FEATURE_NAMES
    dp = decision_points(ds)
    assert len(lines) == len(dp) + 1
    for i in (0, 1, len(dp) - 1):
        cells = lines[i + 1].split(",")
        assert cells[0] == dp.conversation_id[i] and int(cells[1]) == dp.after_turn[i]
        assert int(cells[2]) == dp.speak[i] and cells[3] == dp.behaviour_label(i)
        np.testing.assert_array_equal(np.array(cells[4:], dtype=float), dp.X[i])  # exact
    assert main(["features", str(data), "--out", str(table)]) == 0
    Z = np.loadtxt(table, delimiter=",", skiprows=1, usecols=range(4, 162))
    from hibridge.features import FEATURE_INDEX, Standardizer
    np.testing.assert_array_equal(Z.astype(np.float32), Standardizer().fit_transform(dp.X))
    d = FEATURE_INDEX["global_out_degree_0"]
    assert abs(Z[:, d].mean()) < 1e-6 and Z[:, d].std() == pytest.approx(1, abs=1e-5)
    assert main(["simulate", "--scenario", "zoo", "--out", str(tmp_path / "z.csv")]) == 1
    assert "unknown scenario 'zoo'" in capsys.readouterr().err
    assert not (tmp_path / "z.csv").exists()


def test_progress_callback() -> None:
    calls: list[tuple[str, int, int]] = []
    simulate("clinic", 3, seed=0, progress=lambda *a: calls.append(a))
    assert calls == [("simulate", 1, 3), ("simulate", 2, 3), ("simulate", 3, 3)]


def _state_after(turns: list[tuple[str, str, str]]) -> np.ndarray:
    """Raw features after (speaker, addressee, act) turns of 1.5 s each, 0.5 s apart."""
    from hibridge.data.schema import Turn
    from hibridge.features import ConversationState

    state = ConversationState("robot", ["Ann", "Ben"])
    for k, (who, to, act) in enumerate(turns):
        state.update(Turn(k, who, to, act, 2.0 * k, 2.0 * k + 1.5))
    return state.features()


def test_tutor_interaction_features_by_hand() -> None:
    from hibridge.simulation import INTERACTION_FEATURES
    from hibridge.simulation.policy import interaction_features

    col = {n: i for i, n in enumerate(INTERACTION_FEATURES)}
    # the robot asks the group; Ann answers the group, Ben comments to Ann: nobody answered it
    X = np.stack([
        _state_after([("Ann", "ALL", "Statement"), ("robot", "ALL", "Factual Question"),
                      ("Ann", "ALL", "Other Answer"), ("Ben", "Ann", "Comment")]),
        # ... but here Ben replies to the robot: answered
        _state_after([("Ann", "ALL", "Statement"), ("robot", "ALL", "Factual Question"),
                      ("Ann", "ALL", "Other Answer"), ("Ben", "robot", "Comment")]),
        # Ann asks the robot; before that the robot had addressed Ben alone
        _state_after([("robot", "Ben", "Opinion Question"), ("Ben", "robot", "Opinion"),
                      ("Ann", "robot", "Factual Question")]),
        # the robot asked Ben; Ben answers it
        _state_after([("Ann", "ALL", "Small Talk"), ("robot", "Ben", "Factual Question"),
                      ("Ben", "robot", "Positive Answer")]),
        # Ann asks Ben
        _state_after([("Ann", "Ben", "Factual Question")]),
    ])
    F = interaction_features(X)
    assert F[0, col["unanswered"]] == 1.0 and F[1, col["unanswered"]] == 0.0
    assert F[2, col["asked_robot"]] == 1.0 and F[2, col["asked_peer"]] == 0.0
    assert F[2, col["robot_named"]] == 1.0 and F[0, col["robot_named"]] == 0.0
    assert F[3, col["answered_robot"]] == 1.0 and F[2, col["answered_robot"]] == 0.0
    assert F[3, col["robot_named"]] == 1.0  # the robot's question two turns ago was Ben's
    assert F[4, col["asked_peer"]] == 1.0 and F[4, col["asked_robot"]] == 0.0
    # 1.5 s answer: long_answer = min(1.5, 10) / 10
    assert F[3, col["long_answer"]] == pytest.approx(0.15)


def test_tutor_policy_row_equals_vectorised_and_is_varied() -> None:
    from hibridge.simulation import POLICIES

    ds, truth = simulate("tutor", 150, seed=3)
    dp = decision_points(ds)
    policy = POLICIES["tutor"]
    assert policy.interactions and policy.class_w.shape == (10, 26)
    ps, pc = policy_probabilities("tutor", dp.X)
    np.testing.assert_allclose(ps, [r.p_speak for r in truth], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pc, [r.p_behaviour for r in truth], rtol=0, atol=1e-12)
    counts = np.bincount(dp.behaviour[dp.behaviour_mask], minlength=10)
    assert counts.min() > 0 and counts.max() / counts.sum() < 0.36
    hits = bayes_optimal_hits(truth, ds)
    assert 0.5 <= hits["hit@1"] <= 0.75
    # the other scenarios' policies read the 19 simple inputs only
    assert all(not POLICIES[s].interactions and POLICIES[s].class_w.shape == (10, 19)
               for s in ("mall", "clinic", "moderator"))


def test_guide_policy_is_a_decision_list_equal_row_by_row_and_vectorised() -> None:
    """The held-out ``guide`` scenario: the first rule that holds decides, with every class
    keeping RULE_FLOOR / 10; the simulator's per-turn path equals the vectorised policy."""
    from hibridge.simulation import POLICIES
    from hibridge.simulation.policy import RULE_FLOOR

    policy = POLICIES["guide"]
    ds, truth = simulate("guide", 40, seed=4)
    dp = decision_points(ds)
    ps, pc = policy_probabilities("guide", dp.X)
    np.testing.assert_allclose(ps, [r.p_speak for r in truth], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pc, [r.p_behaviour for r in truth], rtol=0, atol=1e-12)
    # the first decision point (no turn yet): rule 1, "start", by hand
    first = int(np.flatnonzero(dp.after_turn == 0)[0])
    assert ps[first] == pytest.approx(0.9)
    by_hand = {c: RULE_FLOOR / 10 for c in JOINT_CLASSES}
    for c, w in {"Statement|ALL": 5, "Question|ALL": 3, "Question|INDIVIDUAL": 1}.items():
        by_hand[c] += (1 - RULE_FLOOR) * w / 9
    np.testing.assert_allclose(pc[first], [by_hand[c] for c in JOINT_CLASSES], atol=1e-12)
    # piecewise constant: as many distinct rows as rules that fired, each a rule's own
    fired = {tuple(np.round(row, 12)) for row in pc}
    assert 8 <= len(fired) <= len(policy.rules)
    hits = bayes_optimal_hits(truth, ds)
    assert 0.45 <= hits["hit@1"] <= 0.7


def test_rule_policy_refuses_unknown_classes_and_a_list_that_may_not_decide() -> None:
    from hibridge.simulation import Rule, RulePolicy

    with pytest.raises(ConfigError, match="Question|EVERYONE"):
        RulePolicy((Rule(lambda f: True, 0.5, {"Question|EVERYONE": 1.0}),))
    with pytest.raises(ConfigError, match="speak 1.5"):
        RulePolicy((Rule(lambda f: True, 1.5, {"Question|ALL": 1.0}),))
    gappy = RulePolicy((Rule(lambda f: f["start"] > 0, 0.5, {"Question|ALL": 1.0}),))
    ds, _ = simulate("mall", 2, seed=0)
    with pytest.raises(ConfigError, match="last rule must always hold"):
        gappy.probabilities(decision_points(ds).X)


def test_empirical_bayes_optimal_hits_share_a_tie_as_the_models_metrics_do() -> None:
    # the guide's rules give every class they do not name the same probability, so a sampled
    # behaviour is often tied with others at the k-th place: it scores its share, not 0 or 1
    # by the order of JOINT_CLASSES
    ds, truth = simulate("guide", 20, seed=5)
    dp = decision_points(ds)
    hits = bayes_optimal_hits(truth, ds)
    P = np.array([r.p_behaviour for r in truth])[dp.speak == 1]
    y = dp.behaviour[dp.speak == 1]
    mine = P[np.arange(len(y)), y][:, None]
    above, level = (P > mine).sum(axis=1), (P == mine).sum(axis=1)
    for k in (1, 3, 5):
        assert hits[f"empirical_hit@{k}"] == pytest.approx(
            np.clip((k - above) / level, 0, 1).mean(), abs=1e-12)
    assert (level > 1).any()  # ties do occur here
