"""Classic baselines on the same 158 features: majority class, class prior, logistic regression
and histogram gradient boosting (paper Sec. 5.2 / DESIGN.md "Baselines"), a plain ensemble of
scikit-learn MLPs, plus a sparse (L1) logistic regression that is given the proposed nets' own
inputs instead.

They answer "is the proposed model better than something simple?". All score the 10 joint
classes even when a training fold lacks some (missing classes get probability 0). Learned state is
kept as plain arrays, so saving never pickles an estimator: logistic regression keeps its
coefficients, boosting its tree node tables (predicted by a vectorised traversal that reproduces
scikit-learn's ``predict_proba``).
"""

from __future__ import annotations

from typing import Any, ClassVar, Self

import numpy as np

from hibridge._seeds import sklearn_seed
from hibridge.baselines._base import (
    VAL_FRACTION,
    FlatBaseline,
    check_X,
    check_y,
    expand_columns,
)
from hibridge.errors import BundleError, DataError, HyperparameterError
from hibridge.features import N_FEATURES
from hibridge.models.training import stratified_split
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import JOINT_CLASSES

N_CLASSES = len(JOINT_CLASSES)


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _threads(n: int | None) -> Any:
    """Cap BLAS/OpenMP threads while fitting. These fits are small: on a busy 2-core machine
    one thread measured 3-9x faster than the default (thread contention). ``None`` = no cap."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(None if n is None else int(n))


def _class_counts(y: np.ndarray) -> np.ndarray:
    return np.bincount(y, minlength=N_CLASSES).astype(np.float64)


def _require_rows(y: np.ndarray, name: str) -> None:
    if len(y) == 0:
        raise DataError(f"baseline {name!r}: cannot fit on zero labelled decision points")


class MajorityBaseline(FlatBaseline):
    """Always the training majority class (one-hot; ties go to the earlier class)."""

    name: ClassVar[str] = "majority"

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None) -> Self:
        X = check_X(X)
        y = check_y(y, len(X))
        _require_rows(y, self.name)
        self.class_ = int(np.argmax(_class_counts(y)))  # argmax returns the first maximum
        self.fitted_ = True
        if progress:
            progress(f"baseline {self.name}", 1, 1)
        return self

    def _proba(self, X: np.ndarray) -> np.ndarray:
        out = np.zeros((len(X), N_CLASSES))
        out[:, self.class_] = 1.0
        return out

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"class": self.class_}, {}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.class_ = int(meta["class"])


class PriorBaseline(FlatBaseline):
    """The training class frequencies, the same distribution for every row."""

    name: ClassVar[str] = "prior"

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None) -> Self:
        X = check_X(X)
        y = check_y(y, len(X))
        _require_rows(y, self.name)
        counts = _class_counts(y)
        self.prior_ = counts / counts.sum()
        self.fitted_ = True
        if progress:
            progress(f"baseline {self.name}", 1, 1)
        return self

    def _proba(self, X: np.ndarray) -> np.ndarray:
        return np.tile(self.prior_, (len(X), 1))

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, {"prior": self.prior_}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.prior_ = np.asarray(arrays["prior"], dtype=np.float64)


class LogRegBaseline(FlatBaseline):
    """Multinomial logistic regression (L2, lbfgs) on the 158 standardised features.

    Params: ``C`` (inverse L2 strength, default 1.0), ``max_iter`` (default 2000),
    ``n_threads`` (default 1; see :func:`_threads`). Validation data is not needed (no early
    stopping) and is ignored."""

    name: ClassVar[str] = "logreg"
    defaults: ClassVar[dict[str, Any]] = {"C": 1.0, "max_iter": 2000, "n_threads": 1}
    #: Columns it is fitted on: the 158 features (None: any, as the estimator gives them).
    n_inputs: ClassVar[int | None] = N_FEATURES
    #: scikit-learn's penalty and solver (default: L2, lbfgs).
    penalty: ClassVar[dict[str, Any]] = {}

    def _input_width(self) -> int | None:
        return int(self.coef_.shape[1]) if getattr(self, "fitted_", False) else self.n_inputs

    def _classifier(self) -> Any:
        from sklearn.linear_model import LogisticRegression

        return LogisticRegression(C=float(self.params["C"]),
                                  max_iter=int(self.params["max_iter"]),
                                  random_state=sklearn_seed(self.seed), **self.penalty)

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None) -> Self:
        import warnings

        from sklearn.exceptions import ConvergenceWarning

        X = check_X(X, width=self.n_inputs)
        y = check_y(y, len(X))
        _require_rows(y, self.name)
        present = np.unique(y)
        if len(present) == 1:  # sklearn refuses one class; the answer is certain anyway
            self.present_ = present
            self.coef_ = np.zeros((1, X.shape[1]))
            self.intercept_ = np.zeros(1)
        else:
            clf = self._classifier()
            with warnings.catch_warnings(), _threads(self.params["n_threads"]):
                warnings.simplefilter("ignore", ConvergenceWarning)
                clf.fit(X, y)
            self.present_ = clf.classes_.astype(np.int64)
            # C order, as a loaded model has it (saga returns Fortran order; the product's
            # rounding depends on the layout, and a round trip must predict bit for bit)
            self.coef_ = np.ascontiguousarray(clf.coef_, dtype=np.float64)
            self.intercept_ = np.ascontiguousarray(clf.intercept_, dtype=np.float64)
        self.fitted_ = True
        if progress:
            progress(f"baseline {self.name}", 1, 1)
        return self

    def _proba(self, X: np.ndarray) -> np.ndarray:
        z = X @ self.coef_.T + self.intercept_
        if len(self.present_) == 1:
            p = np.ones((len(X), 1))
        elif self.coef_.shape[0] == 1:  # binary: sklearn keeps one coefficient row
            p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
            p = np.stack([1.0 - p1, p1], axis=1)
        else:
            p = _softmax(z)
        return expand_columns(p, self.present_, N_CLASSES)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, {"present": self.present_, "coef": self.coef_, "intercept": self.intercept_}

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.present_ = arrays["present"].astype(np.int64)
        self.coef_ = arrays["coef"].astype(np.float64)
        self.intercept_ = arrays["intercept"].astype(np.float64)


class SparseLogRegBaseline(LogRegBaseline):
    """Multinomial logistic regression with an L1 penalty (saga) on whatever inputs the
    estimator gives it: ``sparse-logreg`` sees the ``ours`` nets' own inputs (recency prior,
    participation summaries, last-turn flags, log seconds), so it answers "what do the
    networks add over a linear model of the same inputs?". Params: ``C`` (inverse L1
    strength, default 0.3), ``max_iter`` (3000), ``n_threads`` (1)."""

    name: ClassVar[str] = "sparse-logreg"
    defaults: ClassVar[dict[str, Any]] = {"C": 0.3, "max_iter": 3000, "n_threads": 1}
    n_inputs: ClassVar[int | None] = None
    penalty: ClassVar[dict[str, Any]] = {"l1_ratio": 1.0, "solver": "saga"}


class MLPEnsembleBaseline(FlatBaseline):
    """The average of ``members`` scikit-learn ``MLPClassifier((hidden,))`` fits with different
    seeds, on the 158 standardised features: the "plain MLP ensemble" issue 9 compares the
    proposed nets with (no recency prior, no summaries, no hierarchy, no Bayesian weights).

    Params: ``hidden`` (units of the one ReLU layer, 50), ``members`` (5), ``alpha``
    (scikit-learn's L2 term, its default 1e-4), ``max_iter`` (Adam epochs, its default 200),
    ``n_threads`` (1; see :func:`_threads`). Validation data is ignored: scikit-learn's
    defaults (no early stopping) are what the comparison is about. Saved as each member's
    weight matrices; prediction is a NumPy forward pass equal to scikit-learn's
    ``predict_proba`` (tested)."""

    name: ClassVar[str] = "mlp-ensemble"
    defaults: ClassVar[dict[str, Any]] = {"hidden": 50, "members": 5, "alpha": 1e-4,
                                          "max_iter": 200, "n_threads": 1}

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None) -> Self:
        import warnings

        from sklearn.exceptions import ConvergenceWarning
        from sklearn.neural_network import MLPClassifier

        X = check_X(X)
        y = check_y(y, len(X))
        _require_rows(y, self.name)
        k = int(self.params["members"])
        if k < 1 or int(self.params["hidden"]) < 1:
            raise HyperparameterError(f"baseline {self.name!r}: members and hidden must be >= 1")
        self.present_ = np.unique(y).astype(np.int64)
        self.layers_: list[list[tuple[np.ndarray, np.ndarray]]] = []
        for m in range(k):
            if len(self.present_) == 1:  # sklearn refuses one class; the answer is certain
                self.layers_.append([])
            else:
                clf = MLPClassifier((int(self.params["hidden"]),),
                                    alpha=float(self.params["alpha"]),
                                    max_iter=int(self.params["max_iter"]),
                                    random_state=sklearn_seed(self.seed * 1000 + m))
                with warnings.catch_warnings(), _threads(self.params["n_threads"]):
                    warnings.simplefilter("ignore", ConvergenceWarning)
                    clf.fit(X, y)
                self.layers_.append([(np.ascontiguousarray(w, dtype=np.float64),
                                      np.ascontiguousarray(b, dtype=np.float64))
                                     for w, b in zip(clf.coefs_, clf.intercepts_, strict=True)])
            if progress:
                progress(f"baseline {self.name}", m + 1, k)
        self.fitted_ = True
        return self

    def _member_proba(self, layers: list[tuple[np.ndarray, np.ndarray]],
                      X: np.ndarray) -> np.ndarray:
        if not layers:
            return np.ones((len(X), 1))
        h = X
        for w, b in layers[:-1]:
            h = np.maximum(h @ w + b, 0.0)
        w, b = layers[-1]
        z = h @ w + b
        if z.shape[1] == 1:  # two classes: sklearn's logistic output unit
            p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
            return np.stack([1.0 - p1, p1], axis=1)
        return _softmax(z)

    def _proba(self, X: np.ndarray) -> np.ndarray:
        p = np.mean([self._member_proba(layers, X) for layers in self.layers_], axis=0)
        return expand_columns(p, self.present_, N_CLASSES)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays: dict[str, np.ndarray] = {"present": self.present_}
        for m, layers in enumerate(self.layers_):
            for i, (w, b) in enumerate(layers):
                arrays[f"m{m}_w{i}"], arrays[f"m{m}_b{i}"] = w, b
        return {"n_layers": [len(layers) for layers in self.layers_]}, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.present_ = arrays["present"].astype(np.int64)
        try:
            self.layers_ = [[(arrays[f"m{m}_w{i}"].astype(np.float64),
                              arrays[f"m{m}_b{i}"].astype(np.float64)) for i in range(int(n))]
                            for m, n in enumerate(meta["n_layers"])]
        except (KeyError, TypeError, ValueError) as e:
            raise BundleError(f"baseline {self.name!r}: saved state is incomplete ({e})") from e


#: Node table columns kept from scikit-learn's TreePredictor (numeric splits only).
_NODE_FIELDS = ("value", "feature_idx", "num_threshold", "missing_go_to_left", "left", "right",
                "is_leaf")


class BoostingBaseline(FlatBaseline):
    """Histogram gradient boosting (scikit-learn), early stopping on a validation split.

    Params: ``learning_rate`` (0.1), ``max_iter`` (200), ``max_leaf_nodes`` (15),
    ``l2_regularization`` (1.0), ``n_iter_no_change`` (10), ``n_threads`` (1). Without
    ``X_val`` the class-stratified 80/20 split of :func:`stratified_split` is used for early
    stopping."""

    name: ClassVar[str] = "boosting"
    defaults: ClassVar[dict[str, Any]] = {
        "learning_rate": 0.1, "max_iter": 200, "max_leaf_nodes": 15,
        "l2_regularization": 1.0, "n_iter_no_change": 10, "n_threads": 1,
    }

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None) -> Self:
        from sklearn.ensemble import HistGradientBoostingClassifier

        X = check_X(X)
        y = check_y(y, len(X))
        _require_rows(y, self.name)
        if X_val is None or y_val is None:
            tr, va = stratified_split(y, VAL_FRACTION, self.seed)
            X, X_val, y, y_val = X[tr], X[va], y[tr], y[va]
        else:
            X_val = check_X(X_val, "X_val")
            y_val = check_y(y_val, len(X_val), "y_val")
        present = np.unique(y)
        self.present_ = present.astype(np.int64)
        if len(present) == 1:
            self._set_trees([], np.zeros((1, 1)), 1)
        else:
            keep = np.isin(y_val, present)  # validation rows of unseen classes cannot be scored
            use_val = int(keep.sum()) > 0
            clf = HistGradientBoostingClassifier(
                learning_rate=float(self.params["learning_rate"]),
                max_iter=int(self.params["max_iter"]),
                max_leaf_nodes=int(self.params["max_leaf_nodes"]),
                l2_regularization=float(self.params["l2_regularization"]),
                n_iter_no_change=int(self.params["n_iter_no_change"]),
                early_stopping=use_val, random_state=sklearn_seed(self.seed))
            with _threads(self.params["n_threads"]):
                if use_val:
                    clf.fit(X, y, X_val=X_val[keep], y_val=y_val[keep])
                else:
                    clf.fit(X, y)
            k = clf.n_trees_per_iteration_
            trees = [[pred.nodes for pred in it] for it in clf._predictors]
            self._set_trees(trees, np.asarray(clf._baseline_prediction, dtype=np.float64), k)
        self.fitted_ = True
        if progress:
            progress(f"baseline {self.name}", 1, 1)
        return self

    def _set_trees(self, trees: list[list[np.ndarray]], baseline: np.ndarray, k: int) -> None:
        """Flatten every tree's node table into one set of arrays with global child indices,
        so prediction traverses all trees at once."""
        self.k_ = int(k)
        self.baseline_ = baseline.reshape(1, k)
        cols: dict[str, list[np.ndarray]] = {f: [] for f in _NODE_FIELDS}
        roots, outs = [], []
        offset = 0
        for it in trees:
            for j, nodes in enumerate(it):
                roots.append(offset)
                outs.append(j)
                for f in _NODE_FIELDS:
                    v = nodes[f].astype(np.float64 if f in ("value", "num_threshold")
                                        else np.int64)
                    if f in ("left", "right"):
                        v = v + offset
                    cols[f].append(v)
                offset += len(nodes)
        self.nodes_ = {f: (np.concatenate(v) if v else np.zeros(0)) for f, v in cols.items()}
        self.roots_ = np.asarray(roots, dtype=np.int64)
        self.tree_out_ = np.asarray(outs, dtype=np.int64)

    def _raw(self, X: np.ndarray) -> np.ndarray:
        raw = np.repeat(self.baseline_, len(X), axis=0)
        if len(self.roots_) == 0:
            return raw
        nd = self.nodes_
        feat, thr = nd["feature_idx"].astype(np.int64), nd["num_threshold"]
        left, right = nd["left"].astype(np.int64), nd["right"].astype(np.int64)
        leaf = nd["is_leaf"].astype(bool)
        miss_left = nd["missing_go_to_left"].astype(bool)
        idx = np.tile(self.roots_, (len(X), 1))  # (n, trees)
        rows = np.arange(len(X))[:, None]
        while True:
            active = ~leaf[idx]
            if not active.any():
                break
            v = X[rows, feat[idx]]
            go_left = np.where(np.isnan(v), miss_left[idx], v <= thr[idx])
            idx = np.where(active, np.where(go_left, left[idx], right[idx]), idx)
        vals = nd["value"][idx]  # (n, trees)
        for j in range(self.k_):
            raw[:, j] += vals[:, self.tree_out_ == j].sum(axis=1)
        return raw

    def _proba(self, X: np.ndarray) -> np.ndarray:
        if len(self.present_) == 1:
            p = np.ones((len(X), 1))
        elif self.k_ == 1:  # binary: one tree per iteration, logistic link
            p1 = 1.0 / (1.0 + np.exp(-self._raw(X)[:, 0]))
            p = np.stack([1.0 - p1, p1], axis=1)
        else:
            p = _softmax(self._raw(X))
        return expand_columns(p, self.present_, N_CLASSES)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {f"node_{f}": v for f, v in self.nodes_.items()}
        arrays.update(present=self.present_, baseline=self.baseline_, roots=self.roots_,
                      tree_out=self.tree_out_)
        return {"k": self.k_}, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        try:
            self.k_ = int(meta["k"])
            self.present_ = arrays["present"].astype(np.int64)
            self.baseline_ = arrays["baseline"].astype(np.float64).reshape(1, self.k_)
            self.roots_ = arrays["roots"].astype(np.int64)
            self.tree_out_ = arrays["tree_out"].astype(np.int64)
            self.nodes_ = {f: arrays[f"node_{f}"] for f in _NODE_FIELDS}
        except KeyError as e:
            raise BundleError(f"saved boosting baseline is missing {e}") from e
