"""Bayesian behaviour models (paper Sec. 4.3, "Bayesian formulation"; Algorithm 1).

One class, ``BayesianModel``, serves every hierarchy (flat, addressee-first, dialogue-act-first
or user-defined): the network is the shared ``FunctionalNet`` and the hierarchy only decides the
heads. Design decisions, and why:

* **Pyro model.** Every weight and bias tensor is one ``pyro.sample`` site with a zero-mean
  Gaussian prior (``prior_std_weight`` / ``prior_std_bias`` chosen by the name suffix,
  ``.to_event`` over the tensor). The sampled dictionary runs through ``FunctionalNet`` in
  training mode (dropout and batch norm, the paper's configuration). Inside
  ``pyro.plate("data", size=N, subsample=idx)`` the categorical likelihood of the observed path
  is scaled by ``ce_weight`` (times the capped inverse-frequency class weight of the row when
  ``class_weighted``) with ``poutine.scale`` (a real ``obs`` site, so Pyro's
  ``Predictive`` can also draw behaviours), and the hierarchical penalty
  ``lambda_h * E_p[d_H(pred, y)]`` enters as ``pyro.factor(-penalty)``: the ELBO loss grows by
  exactly the penalty. The plate scales both terms by ``N / batch`` so a minibatch is an
  unbiased estimate of the full-data objective. N is the number of ORIGINAL training rows:
  the paper's ELBO (Sec. 4.3) is written for the training data, and its noise augmentation
  (Sec. 5.3) says nothing of the KL, so its noisy copies (``aug_copies``) are treated as
  draws of the same rows, not as new evidence: the data term averages over a row's copies
  and the KL keeps the weight it has without them.
* **Guide.** A hand-written mean-field Normal, not ``AutoNormal``: its ``loc``/``rho`` tensors
  are plain attributes of the model object (never ``pyro.param``), so nothing is ever written to
  Pyro's global parameter store and two models fitted in one process cannot interfere; it is also
  cheaper per step than an autoguide and gives direct access to ``loc``/``scale`` for the batched
  predictive. Means start at PyTorch's default initialisation, ``scale = softplus(rho)`` at
  ``init_scale`` = 0.03. The scales move slowly from their start, so this is the main knob of
  how "Bayesian" the fit is. Measured on simulator data (mall, ~1,000 training points, capped
  budgets): 0.01 behaves like an unregularised point estimate (validation NLL turns up after
  ~12 epochs, mutual information ~0.01 nats); AutoNormal's 0.1 is too noisy for the 2-layer,
  3-level hierarchical nets (noise of 6 stacked layers swamps the signal: addressee-first
  expected Hit@1 0.37 vs 0.52 at 0.03); 0.03 was best or close to best for all three.
* **Fused SVI step** (``svi = "fused"``, the default; ``"pyro"`` runs the Pyro model/guide
  above through ``Trace_ELBO``). Pyro traces 2 x 26 sample sites per step for addressee-first,
  and that bookkeeping, not arithmetic, dominated training. The fused step keeps ALL
  variational parameters in one flat ``loc`` and one flat ``rho`` vector (``loc_``/``rho_``
  hold per-tensor views of them), draws one ``eps``, forms ``w = loc + softplus(rho) * eps``,
  splits it into views and runs the same ``FunctionalNet``/``PathIndex`` code. Its loss is
  *exactly* ``TraceMeanField_ELBO().differentiable_loss(model, guide)`` (tested, values and
  gradients, same random draws): the same scaled likelihood and penalty, and the closed-form
  KL between the mean-field Normal and the zero-mean Normal prior (registered below for
  ``ZeroMeanNormal``) instead of ``Trace_ELBO``'s single-sample ``log q - log p``: exact
  rather than estimated, and measured to train as well (learning test budget, seeds 0 and 1,
  mean expected Hit@1 closed-form vs Monte-Carlo KL: flat 0.548 / 0.557, addressee-first
  0.505 / 0.502, dialogue-act-first 0.510 / 0.530, Pyro Trace_ELBO 0.552 / 0.497 / 0.513 -
  all within seed noise; the Monte-Carlo KL's gradient noise is negligible next to the
  likelihood's: the total gradient variance of the two agrees to 4 significant digits).
  The Pyro model and guide stay the definition of the model (equivalence tested in
  ``tests/test_models_bayesian_fused.py``).
* **Optimisation.** The ELBO loss divided by N, the original training rows (so
  ``lr`` and ``grad_clip`` mean the same as for the deterministic models), Adam with gradient
  L2-norm clipping and a per-epoch learning-rate decay. Early stopping watches the validation
  NLL of the posterior-predictive mean with a few weight samples drawn with fixed random numbers
  (comparable across epochs), keeping the best variational parameters and batch-norm statistics.
  Training runs inside ``torch.random.fork_rng`` seeded from ``seed``: identical results for a
  seed, and the caller's global RNG is left untouched.
* **Prediction.** The batched posterior predictive (two exact samplers: whole weight draws, or
  the local reparameterisation for small batches; chunked; entropy and mutual information) is
  its own concern: ``hibridge.models.predictive.PosteriorPredictive``, which this class
  inherits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch
import torch.nn.functional as F
from pyro import poutine
from pyro.infer import Trace_ELBO, TraceMeanField_ELBO
from torch import Tensor
from torch.distributions import constraints

from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.models import persistence, training
from hibridge.models.base import BehaviourModel
from hibridge.models.nets import (
    FunctionalNet,
    NetSpec,
    PathIndex,
    expected_tree_distance,
    init_params,
)
from hibridge.models.params import KEYS, resolve_params
from hibridge.models.predictive import PosteriorPredictive
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import STRUCTURES, Hierarchy, builtin_hierarchy

#: Weight samples used for the early-stopping validation NLL (cheap, common random numbers).
VAL_SAMPLES = 8
#: Initial posterior std of every weight (softplus of the initial ``rho``).
DEFAULT_INIT_SCALE = 0.03
#: ``kind`` recorded in a saved model directory.
KIND = "bayesian"
#: The ELBO estimator of ``svi="pyro"`` (Pyro's Trace_ELBO: Monte-Carlo KL, one particle).
ELBO_CLASS = Trace_ELBO
#: The Pyro ELBO the fused step equals exactly (closed-form KL, one particle for the data).
FUSED_ELBO_CLASS = TraceMeanField_ELBO
#: Hyperparameters of this model that the paper's table does not cover (ours).
_EXTRA_DEFAULTS: dict[str, Any] = {"sample_seed": 0, "init_scale": DEFAULT_INIT_SCALE}


def _softplus_inv(y: float) -> float:
    return y + math.log(-math.expm1(-y))


class ZeroMeanNormal(dist.TorchDistribution):
    """``Normal(0, std)`` over a whole parameter tensor (all dimensions are event dims).

    Exactly ``dist.Normal(zeros(shape), std).to_event(len(shape))`` but its ``log_prob`` is
    ``-sum(w^2) / (2 std^2) + const`` (2 tensor ops instead of ~8 on a broadcast scale
    tensor): the priors are evaluated at every SVI step for every site, and this makes a step
    of the 26-site addressee-first model ~35% faster."""

    arg_constraints: dict = {}
    support = constraints.real
    has_rsample = True

    def __init__(self, shape: tuple[int, ...], std: float):
        self.std = float(std)
        self._dims = tuple(range(-len(shape), 0))
        self._const = -math.prod(shape) * (math.log(self.std) + 0.5 * math.log(2 * math.pi))
        self._half_precision = 0.5 / self.std ** 2
        super().__init__(torch.Size(), torch.Size(shape), validate_args=False)

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> Tensor:
        return torch.randn(self.shape(sample_shape)) * self.std

    def log_prob(self, value: Tensor) -> Tensor:
        return value.square().sum(self._dims) * -self._half_precision + self._const


@torch.distributions.kl.register_kl(dist.Independent, ZeroMeanNormal)
def _kl_normal_zero_mean(q: dist.Independent, p: ZeroMeanNormal) -> Tensor:
    """Closed-form ``KL(N(loc, s) || N(0, std))`` summed over the tensor: what Pyro's
    ``TraceMeanField_ELBO`` uses for the guide/prior pair (the fused step's definition)."""
    base = q.base_dist
    loc, scale = base.loc, base.scale
    dims = tuple(range(-len(p.event_shape), 0))
    per = (math.log(p.std) - scale.log() + (scale.square() + loc.square()) * (0.5 / p.std ** 2)
           - 0.5)
    return per.sum(dims)


class BayesianModel(PosteriorPredictive, BehaviourModel):
    """Mean-field Bayesian network over any ``Hierarchy``, trained with Pyro SVI.

    ``params`` overrides the paper's defaults for the structure (``models.params``); a
    user-defined hierarchy gets the hierarchical defaults. Learned state (attributes ending in
    ``_``): ``spec_``, ``net_`` (batch-norm statistics), ``loc_``/``rho_`` (variational
    parameters), ``history_`` (a ``TrainingHistory``: per-epoch ELBO loss per row, validation
    NLL, best epoch), ``n_train_``.
    """

    def __init__(self, hierarchy: Hierarchy | str = "flat",
                 params: Mapping[str, Any] | None = None, seed: int = 0):
        if isinstance(hierarchy, str):
            hierarchy = builtin_hierarchy(hierarchy)
        self.hierarchy = hierarchy
        self.seed = int(seed)
        self.name = f"{hierarchy.name}-bayesian"
        overrides = dict(params or {})
        # keys params.py may not know (yet): taken out before its validation
        extra = {k: overrides.pop(k) for k in list(overrides)
                 if k in _EXTRA_DEFAULTS and k not in KEYS}
        structure = hierarchy.name if hierarchy.name in STRUCTURES else None
        self.params: dict[str, Any] = resolve_params("behaviour", structure, "bayesian",
                                                     overrides)
        for key, default in _EXTRA_DEFAULTS.items():
            value = extra.get(key, self.params.get(key, default))
            if key == "sample_seed":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ConfigError(f"sample_seed must be an integer, got {value!r}")
            elif not isinstance(value, int | float) or isinstance(value, bool) or value <= 0:
                raise ConfigError(f"{key} must be a number > 0, got {value!r}")
            self.params[key] = type(default)(value)
        self._path = PathIndex(hierarchy)
        self._head_sizes = [len(hierarchy.nodes[h].children) for h in self._path.heads]
        self._segments = torch.zeros(sum(self._head_sizes), len(self._head_sizes))
        for j, head in enumerate(self._path.heads):
            lo = self._path.offsets[head]
            self._segments[lo:lo + self._head_sizes[j], j] = 1.0
        self._distance = torch.as_tensor(hierarchy.distance_matrix, dtype=torch.float32)
        self._class_weights: Tensor | None = None
        self.fitted_ = False

    # ------------------------------------------------------------------------------------
    # Pyro model and guide
    # ------------------------------------------------------------------------------------

    def _build(self, n_inputs: int) -> None:
        p = self.params
        self.spec_ = NetSpec.from_hierarchy(self.hierarchy, n_inputs, p["hidden_layers"],
                                            p["hidden_units"], p["dropout"], p["turn_units"],
                                            bool(p["batch_norm"]))
        self.net_ = FunctionalNet(self.spec_)
        self._shapes = self.spec_.param_shapes()
        self._priors = {}
        self._slices: dict[str, tuple[int, int, tuple[int, ...]]] = {}
        stds = []
        start = 0
        for name, shape in self._shapes.items():
            std = p["prior_std_weight"] if name.endswith(".weight") else p["prior_std_bias"]
            self._priors[name] = ZeroMeanNormal(shape, std)
            size = math.prod(shape)
            self._slices[name] = (start, start + size, shape)
            stds.append(torch.full((size,), float(std)))
            start += size
        self._n_flat = start
        prior_std = torch.cat(stds)
        # per-element constants of the closed-form KL (fused step)
        self._half_prior_precision = 0.5 / prior_std.square()
        self._kl_const = float(prior_std.log().sum()) - 0.5 * start

    def _views(self, flat: Tensor) -> dict[str, Tensor]:
        """Per-tensor views (no copies) of a flat parameter vector, in ``param_shapes`` order."""
        return {name: flat[a:b].view(shape) for name, (a, b, shape) in self._slices.items()}

    def _flatten(self, tensors: Mapping[str, Tensor]) -> Tensor:
        return torch.cat([tensors[name].reshape(-1) for name in self._slices])

    def fused_loss(self, loc: Tensor, rho: Tensor, X: Tensor, y: Tensor, idx: Tensor,
                   size: int, eps: Tensor | None = None) -> Tensor:
        """Negative ELBO (+ penalty) of rows ``idx`` from flat ``loc``/``rho`` in one pass.

        Equals ``TraceMeanField_ELBO().differentiable_loss(self.model, self.guide, X, y, idx,
        size, True)`` when the guide draws ``loc + softplus(rho) * eps`` (tested): the
        minibatch likelihood (x ``ce_weight``, x class weight) and penalty scaled by
        ``size / batch`` (``size``: the rows of evidence, the original training rows in
        ``fit``), plus the closed-form KL to the prior. ``eps`` defaults to a fresh
        standard-normal draw from the global RNG."""
        scale = F.softplus(rho)
        if eps is None:
            eps = torch.randn(self._n_flat)
        w = torch.addcmul(loc, scale, eps)
        logits = self.net_(self._views(w), X[idx], train=True)
        log_p = self._path.log_proba(logits)
        target = y[idx]
        ll = log_p.gather(1, target[:, None]).squeeze(1)
        p = self.params
        if self._class_weights is not None:
            data = -(self._class_weights[target] * ll).sum() * p["ce_weight"]
        else:
            data = -ll.sum() * p["ce_weight"]
        if p["lambda_h"] > 0:
            data = data + p["lambda_h"] * expected_tree_distance(
                log_p.exp(), target, self._distance).sum()
        kl = ((scale.square() + loc.square()) * self._half_prior_precision).sum() \
            - scale.log().sum() + self._kl_const
        return data * (size / len(idx)) + kl

    def model(self, X: Tensor, y: Tensor | None, idx: Tensor, size: int,
              train: bool = True) -> Tensor:
        """Priors -> network -> path likelihood (+ penalty) for rows ``idx`` of ``X``.

        ``size`` is the number of rows of evidence (``fit``: the original training rows, not
        their noisy copies): the plate rescales the minibatch to it. Without
        ``y`` nothing is observed (posterior predictive use); the path probabilities are
        recorded as the deterministic site ``path_proba``."""
        params = {name: pyro.sample(name, prior) for name, prior in self._priors.items()}
        with pyro.plate("data", size=size, subsample=idx):
            logits = self.net_(params, X[idx], train=train)
            log_p = self._path.log_proba(logits)
            pyro.deterministic("path_proba", log_p.exp(), event_dim=1)
            target = None if y is None else y[idx]
            scale: float | Tensor = self.params["ce_weight"]
            if target is not None and self._class_weights is not None:
                scale = scale * self._class_weights[target]   # per-row weights
            if target is None or self.params["ce_weight"] > 0:  # (Pyro refuses a scale of 0)
                with poutine.scale(scale=scale):
                    pyro.sample("obs", dist.Categorical(logits=log_p), obs=target)
            if target is not None and self.params["lambda_h"] > 0:
                penalty = expected_tree_distance(log_p.exp(), target, self._distance)
                pyro.factor("hier_penalty", -self.params["lambda_h"] * penalty)
        return log_p

    def guide(self, X: Tensor, y: Tensor | None, idx: Tensor, size: int,
              train: bool = True) -> None:
        """Mean-field Normal over every parameter tensor, from module-local ``loc_``/``rho_``."""
        for name, shape in self._shapes.items():
            pyro.sample(name, dist.Normal(self.loc_[name], F.softplus(self.rho_[name]))
                        .to_event(len(shape)))

    # ------------------------------------------------------------------------------------
    # Training
    # ------------------------------------------------------------------------------------

    def fit(self, X: np.ndarray, y: np.ndarray, *, X_val: np.ndarray | None = None,
            y_val: np.ndarray | None = None, progress: ProgressCallback | None = None,
            views: np.ndarray | None = None) -> BayesianModel:
        """SVI on the ELBO (+ hierarchical penalty) with early stopping on validation NLL;
        ``views`` (V, n, d): alternative encodings of X's rows, one drawn per row and epoch."""
        X, y = self._check_xy(X, y, "training")
        if X_val is not None and y_val is not None:
            X_val, y_val = self._check_xy(X_val, y_val, "validation")
        p = self.params
        data = training.prepare_data(X, y, X_val, y_val, p, self.seed, views=views)
        Xt, yt, Xv, yv = data.X_train, data.y_train, data.X_val, data.y_val
        rows = [Xt]  # this epoch's encoding of the training rows (see epoch_rows)
        n = len(Xt)
        # The ELBO's data term is a sum over the evidence: the ORIGINAL training rows. Noisy
        # copies (aug_copies) are draws of the same rows, not new evidence, so a minibatch of
        # the augmented rows is scaled to the original count and the KL keeps its weight
        # against the data (dividing by len(Xt) weakened the prior with every copy).
        evidence = data.n_train_original
        self._class_weights = None
        if p["class_weighted"]:
            self._class_weights = torch.as_tensor(training.class_weights(
                data.y_train.numpy(), len(self.classes), p["max_class_weight"]),
                dtype=torch.float32)
        # Pyro's argument validation costs ~30% of a step and checks nothing our own input
        # checks do not; it is switched off for this fit only.
        with torch.random.fork_rng(devices=[]), pyro.validation_enabled(False):
            gen = training.seed_everything(self.seed)
            self._build(Xt.shape[1])
            init = init_params(self.spec_, gen)
            rho0 = _softplus_inv(p["init_scale"])
            fused = p.get("svi", "fused") == "fused"
            if fused:
                loc_flat = self._flatten(init).requires_grad_(True)
                rho_flat = torch.full_like(loc_flat, rho0).requires_grad_(True)
                # views sharing the flat leaves' storage: always the current parameters
                self.loc_ = self._views(loc_flat.detach())
                self.rho_ = self._views(rho_flat.detach())
                leaves = [loc_flat, rho_flat]
            else:
                self.loc_ = {k: v.clone().requires_grad_(True) for k, v in init.items()}
                self.rho_ = {k: torch.full_like(v, rho0).requires_grad_(True)
                             for k, v in init.items()}
                leaves = list(self.loc_.values()) + list(self.rho_.values())
            opt = training.make_optimizer(leaves, p["lr"])
            sched = training.make_scheduler(opt, p["lr_decay"])
            elbo = ELBO_CLASS()

            def step_loss(idx: Tensor) -> Tensor:
                if fused:
                    return self.fused_loss(loc_flat, rho_flat, rows[0], yt, idx, evidence)
                return elbo.differentiable_loss(self.model, self.guide, rows[0], yt, idx,
                                                evidence, True)

            def train_epoch(epoch: int) -> float:
                total = 0.0
                rows[0] = data.epoch_rows(gen)
                for idx in training.minibatches(n, p["batch_size"], gen):
                    # ELBO loss per row of evidence: lr and grad_clip as for the other
                    # models (= the batch's mean NLL + KL / evidence).
                    loss = step_loss(idx) / evidence
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    training.clip_gradients(leaves, p["grad_clip"])
                    opt.step()
                    total += float(loss.detach()) * len(idx)
                sched.step()
                return total / n

            self.history_ = training.run_epochs(
                train_epoch, lambda: self._val_criterion(Xv, yv), self._state, self._set_state,
                max_epochs=p["max_epochs"], patience=p["patience"], progress=progress,
                task=f"train {self.name}", stop_early=bool(p.get("stop_early", True)))
        self.n_train_ = data.n_train_original
        self.fitted_ = True
        return self

    def _state(self) -> dict[str, Tensor]:
        """Every learned tensor under one flat namespace (early stopping, persistence)."""
        out = {f"loc.{k}": v for k, v in self.loc_.items()}
        out.update({f"rho.{k}": v for k, v in self.rho_.items()})
        out.update({f"bn.{k}": v for k, v in self.net_.state_dict().items()})
        return out

    def _set_state(self, state: Mapping[str, Tensor]) -> None:
        self.loc_ = {k: state[f"loc.{k}"].detach().clone() for k in self._shapes}
        self.rho_ = {k: state[f"rho.{k}"].detach().clone() for k in self._shapes}
        self.net_.load_state_dict({k[3:]: v for k, v in state.items() if k.startswith("bn.")})
        self._prepare()

    def _val_criterion(self, Xv: Tensor, yv: Tensor) -> float:
        """Early-stopping value of the posterior-predictive mean on the validation rows
        (common random numbers), lower is better. ``early_stopping="accuracy"`` (default): the
        top-1 error plus 0.01 x NLL as a tie-breaker; ``"nll"``: the NLL. Measured on SPRING's
        10 grouped folds (addressee-first, the paper's lr 1e-4): with NLL the best epoch was
        sometimes the first (the near-uniform initial predictive has a low NLL on a small,
        shifted validation split) and a fold ended at Hit@1 0.0; with accuracy mean Hit@1
        rose from 0.48 to 0.57 and no fold collapsed."""
        with torch.no_grad():
            self._prepare()
            gen = torch.Generator().manual_seed(self.seed + 7919)
            log_p = self._log_path_weights(Xv, VAL_SAMPLES, gen)
            lp = torch.logsumexp(log_p, dim=0) - math.log(VAL_SAMPLES)
            nll = float(-lp.gather(1, yv[:, None]).mean())
            if self.params.get("early_stopping", "accuracy") == "nll":
                return nll
            error = float((lp.argmax(dim=1) != yv).float().mean())
            return error + 0.01 * nll

    # ------------------------------------------------------------------------------------
    # Validation helpers
    # ------------------------------------------------------------------------------------
    def _check_xy(self, X: np.ndarray, y: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        if X.ndim != 2:
            raise DataError(f"{self.name}: {what} X must be a 2-D matrix, got shape {X.shape}")
        if len(X) != len(y):
            raise DataError(f"{self.name}: {what} X has {len(X)} rows but y has {len(y)}")
        if len(X) < 2:
            raise DataError(f"{self.name}: {what} data needs at least 2 rows, got {len(X)}")
        if not np.isfinite(X).all():
            raise DataError(f"{self.name}: {what} X contains NaN or infinite values")
        if not np.issubdtype(y.dtype, np.integer) or y.min() < 0 or y.max() >= len(self.classes):
            raise DataError(f"{self.name}: {what} labels must be integers in "
                            f"0..{len(self.classes) - 1} (indices into classes)")
        return X, y.astype(np.int64)

    # ------------------------------------------------------------------------------------
    # Persistence
    # ------------------------------------------------------------------------------------

    def save(self, directory: str | Path) -> None:
        """Variational parameters + batch-norm statistics (safetensors) and a checksummed
        JSON config (``models.persistence``); a reload predicts exactly the same."""
        self._check_fitted()
        config = {
            "name": self.name,
            "hierarchy": self.hierarchy.to_dict(),
            "params": dict(self.params),
            "seed": self.seed,
            "spec": self.spec_.to_dict(),
            "n_train": int(self.n_train_),
            "history": self.history_.to_dict(),
        }
        persistence.save_model_dir(directory, KIND, config, self._state())

    @classmethod
    def load(cls, directory: str | Path) -> BayesianModel:
        """Read a directory written by ``save``; anything else is a BundleError."""
        _, config, tensors = persistence.load_model_dir(directory, KIND)
        where = str(directory)
        try:
            hierarchy = Hierarchy.from_dict(config["hierarchy"])
            model = cls(hierarchy, config["params"], int(config["seed"]))
            spec = NetSpec.from_dict(config["spec"])
            model.history_ = training.TrainingHistory.from_dict(config.get("history", {}))
            model.n_train_ = int(config.get("n_train", 0))
        except (KeyError, TypeError, ValueError, ConfigError) as e:
            raise BundleError(f"{where}: the Bayesian model config is damaged: {e}") from e
        model._build(spec.n_inputs)
        if model.spec_ != spec:
            raise BundleError(f"{where}: the network description does not match its "
                              "hyperparameters")
        shapes = {f"{kind}.{k}": v for kind in ("loc", "rho") for k, v in model._shapes.items()}
        shapes.update({f"bn.{k}": tuple(v.shape) for k, v in model.net_.state_dict().items()})
        persistence.check_tensors(tensors, shapes, where)
        model._set_state(persistence.to_float32(tensors))
        model.fitted_ = True
        return model
