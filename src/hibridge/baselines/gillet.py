"""Gillet et al.'s graph-network baseline (paper Sec. 5.2, Appendix table ``tab:hparams-gillet``).

The authors' code is not available here, so this re-implements the published description:

* **Graph per decision point**: 4 nodes (robot = slot 0, ``part_1..3``). Node features = time the
  participant spoke and time they were addressed (``global_out_degree_i``,
  ``global_in_degree_i``); edge i -> j carries the time i addressed j (``global_time_edge_i_j``);
  everything else is global: the 138 window features (speaker / addressee / act one-hots,
  presence, durations, silences) plus the robot's speaking and addressed times.
  Each node also carries its slot one-hot (``node_identity``, default on): the global features
  name participants by slot ("part_2 spoke last"), and without its identity a node cannot tell
  that such a feature is about itself. Measured on 60 simulated mall conversations: ALL vs
  INDIVIDUAL accuracy 0.49 without it (below the 0.69 majority rate), 0.74 with it.
* **Graph-network layer**: message MLP on ``[x_src, edge, x_dst, global]``, max aggregation over
  incoming edges, node MLP on ``[x, message, global]``. Layer sizes are the MLP widths of the
  table: message ``8-16``, node ``8-16-4``; the addressee network adds a second layer (message
  ``8-16``, node ``4-2``) whose 2 outputs per node are the "not addressed / addressed" logits.
  ReLU + dropout follow every message layer and every hidden node layer; a node MLP's last layer
  is linear (embedding or logits). A ReLU there left 4-wide embeddings half dead and near equal
  across nodes in our runs (Hit@1 0.44 -> 0.55 on 60 simulated mall conversations without it).
* **Addressee model** (who): per-participant binary, cross-entropy over the present humans.
  The paper converts an ALL instance into one copy per present human, each marking that human
  as addressed; a copy supervises only its own human, so the copies together say "everyone is
  addressed" instead of contradicting each other. Summed, the copies' loss is the loss of one
  instance with every present human marked addressed, which is what is computed (one graph pass
  instead of one per copy, same weight per supervised node). Inference follows
  Gillet et al.: ALL when every present human is predicted addressed, else INDIVIDUAL, addressed
  to the most probable human.
* **Act model** (what): its own one-layer graph network; an MLP on ``[addressee node embedding;
  group embedding; ALL flag]`` predicts the 5 leaves. The addressee embedding is the addressed
  human's node (ALL: the mean of the present humans' nodes); the group embedding is the max over
  all present nodes. The ALL flag lets the act head tell the two addressee classes apart, as the
  original second network is conditioned on the first's output.

**Joint probability** (ranking, Hit@k): ``p(leaf, ALL) = p(ALL) p(leaf | ALL)`` and
``p(leaf, INDIVIDUAL) = (1 - p(ALL)) p(leaf | the most probable human)``. p(ALL) comes from the
per-human p(addressed) (:func:`all_probability`, param ``p_all``): by default the per-human
outputs are read as marginals of "everyone, or exactly one human, is addressed", which gives
``p(ALL) = (sum_i p_i - 1) / (k - 1)`` over the k present humans. The alternative ``min``
(p(ALL) = the least likely human's p_i, so that p(ALL) > 0.5 exactly when the hard rule says
ALL) over-states ALL whenever the network is unsure which individual is meant; measured on 40
simulated mall conversations (seeds 3 and 5) it fell below the class prior (Hit@1 0.28 and 0.26
vs prior 0.33 and 0.32) where ``marginal`` gave 0.51 and 0.48. The hard decision of Gillet et
al. is :meth:`GilletGNN.predict_addressee`. (A product over humans would assume independence
and almost never give ALL for three people.)

**Who is present** (the features are standardised; raw seconds are recovered with the fitted
``Standardizer`` the factory receives): human slot s is present when it appears as speaker or
addressee anywhere in the window, or has a nonzero raw speaking/addressed time (> 1 ms). A group
has at least two people, so when fewer than two humans are observed the next unobserved slots are
added up to two. Without a Standardizer, X's numeric columns are taken as raw seconds.

**Which human an INDIVIDUAL turn addressed** is not part of the joint labels ``y``. Pass
``addressee=`` (slot 1..3 per row, e.g. from :func:`addressee_slots`) to ``fit`` for the exact
targets; without it the most recent human speaker in the window is used (the robot mostly answers
whoever spoke last), then the most recent human addressee, then ``part_1``.

Layout: the graph view of the features is :mod:`hibridge.baselines.gillet_graph`, the dense
graph networks (4 nodes, 12 directed edges, masked max) :mod:`hibridge.baselines.gillet_nets`,
and this module the estimator engine. The ``torch_geometric`` ``MessagePassing(aggr="max")``
reference of the dense layer is a test oracle only (``tests/_gillet_reference.py``), so
torch-geometric is a test extra, not a dependency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar, Self

import numpy as np
import torch
from torch import nn

from hibridge.baselines._base import VAL_FRACTION, FlatBaseline, check_X, check_y
from hibridge.baselines.gillet_graph import (
    NUMERIC_COLUMNS,
    NUMERIC_PRESENT,
    addressee_slots,
    graph_arrays,
    last_human,
    present_humans,
)
from hibridge.baselines.gillet_nets import ActNet, AddresseeNet
from hibridge.errors import BundleError, DataError, HyperparameterError
from hibridge.features import N_SLOTS, SPEAKER_VALUES, Standardizer
from hibridge.models.params import MAX_SIZES, coerce_value
from hibridge.models.training import stratified_split
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import ALL, JOINT_CLASSES, LEAVES, joint_class, split_joint

__all__ = ["P_ALL_RULES", "GilletGNN", "addressee_slots", "all_probability"]


#: How p(ALL) is derived from the per-human p(addressed); see :func:`all_probability`.
P_ALL_RULES: tuple[str, ...] = ("marginal", "min")


def all_probability(p: np.ndarray, humans: np.ndarray, rule: str = "marginal") -> np.ndarray:
    """p(ALL) per row from per-slot p(addressed) ``p`` (n, 4) over the present ``humans``.

    ``marginal`` (default): the network's per-human outputs are marginals of "everyone is
    addressed (ALL) or exactly one human is", so p_i = p(ALL) + p(INDIVIDUAL to i) and
    sum_i p_i = k p(ALL) + 1 - p(ALL): p(ALL) = (sum_i p_i - 1) / (k - 1), clipped to [0, 1]
    (k present humans). ``min``: the least likely human's p_i, so p(ALL) > 0.5 exactly when
    every human is predicted addressed (the hard rule) -- but it over-states ALL whenever the
    network is unsure which individual is meant (each p_i then stays high)."""
    p = np.asarray(p, dtype=np.float64)
    humans = np.asarray(humans, dtype=bool)
    if rule == "min":
        return np.where(humans, p, np.inf).min(axis=1)
    if rule != "marginal":
        raise HyperparameterError(f"gillet p_all must be one of {', '.join(P_ALL_RULES)}; got "
                                  f"{rule!r}")
    k = humans.sum(axis=1)
    total = np.where(humans, p, 0.0).sum(axis=1)
    return np.clip((total - 1.0) / np.maximum(k - 1, 1), 0.0, 1.0)



def _is_all(y: np.ndarray) -> np.ndarray:
    return np.array([split_joint(JOINT_CLASSES[int(c)])[1] == ALL for c in y], dtype=bool)


def _leaf(y: np.ndarray) -> np.ndarray:
    return np.array([LEAVES.index(split_joint(JOINT_CLASSES[int(c)])[0]) for c in y],
                    dtype=np.int64)


#: The widest layer a width may ask for: the nets' ``hidden_units`` bound (a typo, not a
#: network).
_MAX_WIDTH = MAX_SIZES["hidden_units"]


def _to_list(v: Any, name: str) -> list[int]:
    """Layer widths read as the scalar settings are (``coerce_value``): 16.0 is 16, but 16.7,
    True and "16" are refused."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    out = [coerce_value(w, int) for w in v] if isinstance(v, list | tuple) else [None]
    if any(w is None for w in out):
        raise HyperparameterError(f"gillet parameter {name!r} must be a list of layer widths, got "
                                  f"{v!r}")
    if any(w > _MAX_WIDTH for w in out):
        raise HyperparameterError(f"gillet parameter {name!r}: a layer width must be <= "
                                  f"{_MAX_WIDTH:,}, got {v!r}")
    if not out or min(out) < 1:
        raise HyperparameterError(f"gillet parameter {name!r} must be non-empty positive widths")
    return out


class GilletGNN(FlatBaseline):
    """Gillet et al.'s two graph networks (who, then what) as one BehaviourModel.

    Params (defaults = the paper's table; widths are lists): ``batch_size`` 64,
    ``replications`` 2 (noisy copies added to the original training rows), ``noise`` 0.4 (std
    of Gaussian noise on standardised numeric features), ``max_epochs`` 1000, ``patience`` 15,
    ``addressee_message`` [8, 16], ``addressee_node`` [8, 16, 4], ``addressee_second_layer``
    True, ``addressee_message2`` [8, 16], ``addressee_node2`` [4, 2], ``addressee_dropout`` 0.5,
    ``addressee_lr`` 0.0004, ``act_message`` [8, 16], ``act_node`` [8, 16, 4],
    ``act_second_layer`` False, ``act_message2`` [8, 16], ``act_node2`` [4, 2], ``act_dropout``
    0.2, ``act_lr`` 0.0008, ``act_head`` [16] (hidden widths of the act MLP; not in the table),
    ``node_identity`` True (append the slot one-hot to the node features; see the module
    docstring; False = the literal two node features), ``p_all`` "marginal" (how p(ALL) is
    derived for ranking: "marginal" or "min", see :func:`all_probability`).
    """

    name: ClassVar[str] = "gillet"
    defaults: ClassVar[dict[str, Any]] = {
        "batch_size": 64, "replications": 2, "noise": 0.4, "max_epochs": 1000, "patience": 15,
        "addressee_message": [8, 16], "addressee_node": [8, 16, 4],
        "addressee_second_layer": True, "addressee_message2": [8, 16],
        "addressee_node2": [4, 2], "addressee_dropout": 0.5, "addressee_lr": 0.0004,
        "act_message": [8, 16], "act_node": [8, 16, 4], "act_second_layer": False,
        "act_message2": [8, 16], "act_node2": [4, 2], "act_dropout": 0.2, "act_lr": 0.0008,
        "act_head": [16], "node_identity": True, "p_all": "marginal",
    }
    _WIDTHS: ClassVar[tuple[str, ...]] = (
        "addressee_message", "addressee_node", "addressee_message2", "addressee_node2",
        "act_message", "act_node", "act_message2", "act_node2", "act_head")

    def __init__(self, *, seed: int = 0, params: dict[str, Any] | None = None,
                 standardizer: Standardizer | None = None):
        super().__init__(seed=seed, params=params)
        for k in self._WIDTHS:
            self.params[k] = _to_list(self.params[k], k)
        for k in ("batch_size", "replications", "max_epochs", "patience"):
            v = coerce_value(self.params[k], int)
            if v is None or v < (0 if k == "replications" else 1):
                raise HyperparameterError(f"gillet parameter {k!r} must be a positive integer")
            self.params[k] = v
        for k, lo, hi in (("noise", 0.0, None), ("addressee_dropout", 0.0, 1.0),
                          ("act_dropout", 0.0, 1.0), ("addressee_lr", 0.0, None),
                          ("act_lr", 0.0, None)):
            v = coerce_value(self.params[k], float)
            ok = v is not None and math.isfinite(v) and v >= lo and (hi is None or v < hi) \
                and (k not in ("addressee_lr", "act_lr") or v > 0)
            if not ok:
                bound = f"in [{lo:g}, {hi:g})" if hi is not None else (
                    "> 0" if k.endswith("_lr") else f">= {lo:g}")
                raise HyperparameterError(f"gillet parameter {k!r} must be a number {bound}; got "
                                          f"{self.params[k]!r}")
            self.params[k] = v
        for k in ("addressee_second_layer", "act_second_layer", "node_identity"):
            v = coerce_value(self.params[k], bool)
            if v is None:
                raise HyperparameterError(f"gillet parameter {k!r} must be true or false; got "
                                          f"{self.params[k]!r}")
            self.params[k] = v
        if self.params["p_all"] not in P_ALL_RULES:
            raise HyperparameterError(f"gillet parameter 'p_all' must be one of "
                                      f"{', '.join(P_ALL_RULES)}; got {self.params['p_all']!r}")
        self.standardizer = standardizer
        self.addressee_net_ = AddresseeNet(self.params)
        self.act_net_ = ActNet(self.params)
        self.history_: dict[str, list[float]] = {"addressee": [], "act": []}

    # -- data preparation ---------------------------------------------------------------

    def _tensors(self, X: np.ndarray) -> tuple[torch.Tensor, ...]:
        nodes, edges, glob = graph_arrays(X, bool(self.params["node_identity"]))
        mask = present_humans(X, self.standardizer)
        return (torch.from_numpy(nodes), torch.from_numpy(edges), torch.from_numpy(glob),
                torch.from_numpy(mask))

    def _augment(self, X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The original rows plus ``replications`` copies with Gaussian noise on the numeric
        columns (window positions that are absent stay 0, as the Standardizer leaves them)."""
        copies = [X]
        win = NUMERIC_PRESENT >= 0
        for _ in range(self.params["replications"]):
            Xc = X.copy()
            noise = rng.normal(0.0, float(self.params["noise"]),
                               size=(len(X), len(NUMERIC_COLUMNS)))
            noise[:, win] *= X[:, NUMERIC_PRESENT[win]] > 0.5
            Xc[:, NUMERIC_COLUMNS] += noise
            copies.append(Xc)
        return np.concatenate(copies)

    def _targets(self, X: np.ndarray, y: np.ndarray, addressee: np.ndarray | None,
                 mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per row: present mask (4,) (the addressed human always counts as present), node
        targets (4,), node loss mask (4,) and the act model's addressee (0 = ALL, else slot).

        The paper duplicates an ALL instance once per present human, each copy marking that
        human as addressed. Summed over the copies this is exactly the loss of one instance in
        which every present human is marked addressed, which is what is computed (one graph
        pass instead of one per copy; the mean is taken over supervised nodes, so the copies'
        weight is kept)."""
        is_all = _is_all(y)
        slot = last_human(X)
        if addressee is not None:
            given = (addressee >= 1) & (addressee < N_SLOTS)
            slot = np.where(given & ~is_all, addressee, slot)
        act_target = np.where(is_all, 0, slot).astype(np.int64)
        present = mask.copy()
        rows = np.arange(len(X))
        present[rows[~is_all], slot[~is_all]] = True
        humans = present.copy()
        humans[:, 0] = False
        target = np.where(is_all[:, None], humans, False).astype(np.int64)
        target[rows[~is_all], slot[~is_all]] = 1
        return present, target, humans, act_target

    # -- training -----------------------------------------------------------------------

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None,
            addressee: np.ndarray | None = None,
            addressee_val: np.ndarray | None = None) -> Self:
        """Train the addressee and act networks, each with its own learning rate and early
        stopping on the validation rows (the class-stratified 80/20 split when ``X_val`` is not
        given). Both share the batches of one loop (cheaper than two loops; the networks share
        no weights, so this is the same as training them one after the other).

        ``addressee``/``addressee_val``: optional (n,) slot 1..3 of the addressed human per
        row (-1 = unknown); see :func:`addressee_slots`."""
        X = check_X(X)
        y = check_y(y, len(X))
        if len(y) < 2:
            raise DataError("gillet: needs at least 2 labelled decision points to train")
        if addressee is not None:
            addressee = np.asarray(addressee, dtype=np.int64).reshape(-1)
            if addressee.shape != (len(X),):
                raise DataError(f"addressee must have shape ({len(X)},); got {addressee.shape}")
        if X_val is None or y_val is None:
            tr, va = stratified_split(y, VAL_FRACTION, self.seed)
            X_val, y_val = X[va], y[va]
            addressee_val = addressee[va] if addressee is not None else None
            X, y = X[tr], y[tr]
            addressee = addressee[tr] if addressee is not None else None
        else:
            X_val = check_X(X_val, "X_val")
            y_val = check_y(y_val, len(X_val), "y_val")
            if addressee_val is not None:
                addressee_val = np.asarray(addressee_val, dtype=np.int64).reshape(-1)
        with torch.random.fork_rng(devices=[]):  # (threads: the estimator's n_threads)
            torch.manual_seed(self.seed)
            rng = np.random.default_rng(self.seed)
            self.addressee_net_ = AddresseeNet(self.params)
            self.act_net_ = ActNet(self.params)
            n0 = len(X)
            Xa = self._augment(X, rng)
            reps = len(Xa) // n0
            # presence and fallback targets come from the clean rows: noise must not invent
            # or remove participants
            mask_clean = present_humans(X, self.standardizer)
            train = self._prepared(Xa, np.tile(y, reps),
                                   np.tile(addressee, reps) if addressee is not None else None,
                                   np.tile(mask_clean, (reps, 1)), X_clean=np.tile(X, (reps, 1)))
            val = self._prepared(X_val, y_val, addressee_val,
                                 present_humans(X_val, self.standardizer))
            self._train(train, val, rng, progress)
        self.fitted_ = True
        return self

    def _prepared(self, X: np.ndarray, y: np.ndarray, addressee: np.ndarray | None,
                  mask: np.ndarray, X_clean: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        present, target, lmask, act_target = self._targets(
            X if X_clean is None else X_clean, y, addressee, mask)
        nodes, edges, glob = graph_arrays(X, bool(self.params["node_identity"]))
        return {"x": torch.from_numpy(nodes), "e": torch.from_numpy(edges),
                "u": torch.from_numpy(glob), "mask": torch.from_numpy(present),
                "node_target": torch.from_numpy(target), "node_mask": torch.from_numpy(lmask),
                "act_target": torch.from_numpy(act_target), "leaf": torch.from_numpy(_leaf(y))}

    def _losses(self, d: dict[str, torch.Tensor], idx: torch.Tensor,
                which: Sequence[str]) -> dict[str, torch.Tensor]:
        """Mean cross-entropy of each network in ``which`` on rows ``idx``: the addressee
        model's over the supervised (present human) nodes, the act model's over rows."""
        x, e, u, mask = d["x"][idx], d["e"][idx], d["u"][idx], d["mask"][idx]
        out: dict[str, torch.Tensor] = {}
        if "addressee" in which:
            logits = self.addressee_net_(x, e, u, mask)
            sel = d["node_mask"][idx]
            out["addressee"] = nn.functional.cross_entropy(
                logits[sel], d["node_target"][idx][sel], reduction="sum") / sel.sum().clamp_min(1)
        if "act" in which:
            h = self.act_net_.embed(x, e, u, mask)
            logits = self.act_net_.logits(h, mask, d["act_target"][idx])
            out["act"] = nn.functional.cross_entropy(logits, d["leaf"][idx])
        return out

    def _train(self, train: dict[str, torch.Tensor], val: dict[str, torch.Tensor],
               rng: np.random.Generator, progress: ProgressCallback | None) -> None:
        """Adam (one learning rate per network), batch 64, early stopping per network on its
        validation loss; each keeps its best weights."""
        nets = {"addressee": self.addressee_net_, "act": self.act_net_}
        opts = {k: torch.optim.Adam(net.parameters(), lr=float(self.params[f"{k}_lr"]))
                for k, net in nets.items()}
        n_train, n_val = len(train["leaf"]), len(val["leaf"])
        check = val if n_val else train
        bs, max_epochs, patience = (self.params["batch_size"], self.params["max_epochs"],
                                    self.params["patience"])
        best = {k: float("inf") for k in nets}
        best_state: dict[str, dict[str, torch.Tensor]] = {}
        wait = {k: 0 for k in nets}
        active = list(nets)
        self.history_ = {k: [] for k in nets}
        for epoch in range(max_epochs):
            for k in active:
                nets[k].train()
            order = torch.from_numpy(rng.permutation(n_train))
            for start in range(0, n_train, bs):
                losses = self._losses(train, order[start:start + bs], active)
                for k in active:
                    opts[k].zero_grad(set_to_none=True)
                sum(losses.values()).backward()  # type: ignore[union-attr]
                for k in active:
                    opts[k].step()
            for net in nets.values():
                net.eval()
            with torch.no_grad():
                vl = self._losses(check, torch.arange(len(check["leaf"])), active)
            for k in list(active):
                v = float(vl[k])
                self.history_[k].append(v)
                if v < best[k] - 1e-7:
                    best[k], wait[k] = v, 0
                    best_state[k] = {n: t.detach().clone()
                                     for n, t in nets[k].state_dict().items()}
                else:
                    wait[k] += 1
                    if wait[k] >= patience:
                        active.remove(k)
            if progress is not None:
                progress("gillet", epoch + 1, max_epochs)
            if not active:
                break
        for k, state in best_state.items():
            nets[k].load_state_dict(state)
        for net in nets.values():
            net.eval()
        if progress is not None:
            progress("gillet", max_epochs, max_epochs)

    # -- prediction ---------------------------------------------------------------------

    @torch.no_grad()
    def addressee_proba(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p(addressed) per slot (n, 4), present mask (n, 4)); the robot's entry is 0."""
        self._check_fitted()
        X = check_X(X)
        x, e, u, mask = self._tensors(X)
        self.addressee_net_.eval()
        p = torch.softmax(self.addressee_net_(x, e, u, mask), dim=-1)[..., 1].double().numpy()
        p[:, 0] = 0.0
        return p, mask.numpy()

    def predict_addressee(self, X: np.ndarray) -> list[str]:
        """Gillet et al.'s rule: ``"ALL"`` when every present human is predicted addressed
        (p > 0.5), else the most probable human's slot name (``part_k``)."""
        p, mask = self.addressee_proba(X)
        out = []
        for r in range(len(p)):
            humans = np.flatnonzero(mask[r, 1:]) + 1
            if (p[r, humans] > 0.5).all():
                out.append(ALL)
            else:
                out.append(SPEAKER_VALUES[int(humans[np.argmax(p[r, humans])])])
        return out

    def _proba(self, X: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self._joint(X)

    def _joint(self, X: np.ndarray) -> np.ndarray:
        x, e, u, mask = self._tensors(X)
        self.addressee_net_.eval()
        self.act_net_.eval()
        p = torch.softmax(self.addressee_net_(x, e, u, mask), dim=-1)[..., 1].double()
        humans = mask.clone()
        humans[:, 0] = False
        p_all = torch.from_numpy(all_probability(p.numpy(), humans.numpy(),
                                                 str(self.params["p_all"])))
        best = p.masked_fill(~humans, float("-inf")).argmax(dim=1)
        h = self.act_net_.embed(x, e, u, mask)
        leaf_all = torch.softmax(
            self.act_net_.logits(h, mask, torch.zeros_like(best)), dim=-1).double()
        leaf_one = torch.softmax(self.act_net_.logits(h, mask, best), dim=-1).double()
        out = np.zeros((len(X), len(JOINT_CLASSES)))
        pa = p_all.numpy()[:, None]
        for li, leaf in enumerate(LEAVES):
            out[:, JOINT_CLASSES.index(joint_class(leaf, ALL))] = pa[:, 0] * leaf_all[:, li].numpy()
            out[:, JOINT_CLASSES.index(joint_class(leaf, "INDIVIDUAL"))] = (
                (1.0 - pa[:, 0]) * leaf_one[:, li].numpy())
        return out

    # -- persistence --------------------------------------------------------------------

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {f"addressee.{k}": v.detach().cpu().numpy()
                  for k, v in self.addressee_net_.state_dict().items()}
        arrays.update({f"act.{k}": v.detach().cpu().numpy()
                       for k, v in self.act_net_.state_dict().items()})
        meta = {"standardizer": self.standardizer.to_dict() if self.standardizer else None,
                "history": self.history_}
        return meta, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        std = meta.get("standardizer")
        self.standardizer = Standardizer.from_dict(std) if std else None
        self.history_ = meta.get("history", {"addressee": [], "act": []})
        for prefix, net in (("addressee.", self.addressee_net_), ("act.", self.act_net_)):
            sd = {k[len(prefix):]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
                  if k.startswith(prefix)}
            try:
                net.load_state_dict(sd, strict=True)
            except RuntimeError as e:
                raise BundleError(f"saved gillet weights do not match its config: {e}") from e
            net.eval()
