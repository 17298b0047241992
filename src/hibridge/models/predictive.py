"""The batched posterior predictive of a mean-field Bayesian network: prediction apart from
training (``hibridge.models.bayesian`` fits the variational posterior, this module draws from it).

The posterior predictive mean of the *path* probabilities over ``S`` weight samples in one
batched pass; two exact samplers:

- ``"weights"``: draw all weights at once (``loc + scale * eps`` with a leading ``S``
  dimension) and run ``FunctionalNet`` once with the sampled dictionary. Rows share weight
  draws, so a row's result does not depend on the other rows of the batch.
- ``"local"``: the local reparameterisation. For a fixed layer input ``h`` the pre-activation
  ``W h + b`` under a mean-field Normal posterior is exactly Normal with mean
  ``mu_W h + mu_b`` and variance ``sigma_W^2 h^2 + sigma_b^2``, and layers are independent,
  so drawing pre-activations instead of weights gives every row exactly the same predictive
  distribution (hence the same mean, entropy and mutual information) at the cost of
  ``S x units`` instead of ``S x weights`` random numbers: what makes a live decision with
  ``S = 100`` take well under a millisecond.
- ``"auto"`` (default): the local sampler wherever it applies (not with a turn encoder,
  whose first-layer input differs per weight draw: the weight sampler there). Never chosen by
  the batch size: both samplers are exact but draw different noise, so a row predicted alone
  (the live session, an explanation) and in a table (``hibridge predict``, the protocol, the
  surrogates' labels) would differ by Monte-Carlo error, and a near-tie decision with it.

Each call uses its own generator seeded with ``seed`` (default: the ``sample_seed`` given at
construction) so predictions are reproducible; a live runtime passes a fresh seed per
decision to sample fresh weights.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from hibridge.errors import ConfigError, DataError
from hibridge.models.base import Prediction
from hibridge.models.nets import BN_EPS, FunctionalNet, NetSpec, PathIndex
from hibridge.taxonomy import top_k

SAMPLERS: tuple[str, ...] = ("auto", "weights", "local")


class _RowNoise:
    """Standard-normal draws of the local sampler, (S, n, k) per call, with row i's draws
    from its own generator seeded by the call's ``base`` (one per call, whatever the chunk)
    and the row's bytes: a row's prediction is then the same alone or in any batch (the live
    service batches the turns of many sessions into one pass and must decide each as if
    alone). Equal rows have equal
    generators, so their draws are made once (the live session pads a lone decision to 16
    copies of its row)."""

    def __init__(self, X: Tensor, S: int, base: int):
        rows = np.ascontiguousarray(X.detach().cpu().numpy())
        self.S = S
        seeds = [(base ^ int.from_bytes(hashlib.blake2b(r.tobytes(), digest_size=8).digest(),
                                        "little")) % 2**63 for r in rows]
        unique = list(dict.fromkeys(seeds))
        self.gens = [torch.Generator().manual_seed(s) for s in unique]
        position = {s: i for i, s in enumerate(unique)}
        self.rows = None if len(unique) == len(seeds) else \
            torch.tensor([position[s] for s in seeds], dtype=torch.long)

    def __call__(self, k: int) -> Tensor:
        draws = torch.stack([torch.randn((self.S, k), generator=g) for g in self.gens], dim=1)
        return draws if self.rows is None else draws[:, self.rows]
#: Floats of one chunk's largest activation (S x rows x units): bounds prediction memory.
CHUNK_ELEMENTS = 1 << 22


class PosteriorPredictive:
    """Posterior-predictive methods of a model with a mean-field Normal posterior.

    The inheriting model provides: ``spec_`` (``NetSpec``), ``net_`` (``FunctionalNet``, its
    batch-norm statistics), ``loc_``/``rho_`` (per-tensor variational parameters),
    ``_path`` (``PathIndex``), ``_head_sizes`` and ``_segments`` (children x heads 0/1),
    ``params`` (``predictive_samples``, ``sample_seed``), ``classes``, ``name`` and
    ``fitted_``; it calls ``_prepare()`` whenever ``loc_``/``rho_`` change."""

    spec_: NetSpec
    net_: FunctionalNet
    loc_: dict[str, Tensor]
    rho_: dict[str, Tensor]
    _path: PathIndex
    _head_sizes: list[int]
    _segments: Tensor
    params: dict[str, Any]
    classes: tuple[str, ...]
    name: str
    fitted_: bool

    def _prepare(self) -> None:
        """Cache posterior means, scales and variances (not samples) for fast prediction:
        per layer the transposed mean and variance matrices (x part and parent part split),
        per level the heads stacked into one matrix, and the batch-norm affine maps."""
        spec = self.spec_
        with torch.no_grad():
            self.scale_ = {k: F.softplus(v.detach()) for k, v in self.rho_.items()}
            loc = {k: v.detach() for k, v in self.loc_.items()}
            var = {k: s.square() for k, s in self.scale_.items()}
            d = spec.n_inputs
            levels = []
            # a net with a turn encoder never uses the local sampler (see _choose)
            for k, level_heads in enumerate(() if spec.turn_units else spec.heads):
                layers = []
                for layer in range(spec.hidden_layers):
                    pre = f"level{k}.layer{layer}"
                    w, wv = loc[pre + ".weight"], var[pre + ".weight"]
                    split = d if layer == 0 else 0
                    rv = getattr(self.net_, f"rv_{k}_{layer}")
                    # without batch norm the affine map is the identity
                    inv = torch.rsqrt(rv + BN_EPS) if spec.batch_norm else torch.ones_like(rv)
                    rm = getattr(self.net_, f"rm_{k}_{layer}") if spec.batch_norm \
                        else torch.zeros_like(rv)
                    layers.append((
                        w[:, :split].T.contiguous() if split else None,   # x part, mean
                        wv[:, :split].T.contiguous() if split else None,  # x part, variance
                        w[:, split:].T.contiguous() if w.shape[1] > split else None,
                        wv[:, split:].T.contiguous() if w.shape[1] > split else None,
                        loc[pre + ".bias"], var[pre + ".bias"],
                        rm * inv, inv))
                heads = [h for h, _ in level_heads]
                hw = torch.cat([loc[f"head.{h}.weight"] for h in heads]).T.contiguous()
                hwv = torch.cat([var[f"head.{h}.weight"] for h in heads]).T.contiguous()
                hb = torch.cat([loc[f"head.{h}.bias"] for h in heads])
                hbv = torch.cat([var[f"head.{h}.bias"] for h in heads])
                sizes = [n for _, n in level_heads]
                levels.append((layers, hw, hwv, hb, hbv, heads, sizes))
            self._fast = levels
        # the weight draws of the last (S, seed): every call with the model's own seed draws
        # the same weights, so they are drawn once (a live decision then costs one forward pass)
        self._drawn: tuple[int, int, dict[str, Tensor]] | None = None

    def _sample_weights(self, S: int, gen: torch.Generator) -> dict[str, Tensor]:
        out = {}
        for name, loc in self.loc_.items():
            eps = torch.randn((S, *loc.shape), generator=gen)
            out[name] = torch.addcmul(loc.detach(), self.scale_[name], eps)
        return out

    def _weights_for(self, S: int, seed: int | None) -> dict[str, Tensor]:
        """The S weight draws of a call seeded with ``seed`` (default: ``sample_seed``): the
        first draws of that generator, as a call always drew them; cached for the last
        (S, seed)."""
        key = int(self.params["sample_seed"] if seed is None else seed)
        drawn = self._drawn
        if drawn is not None and drawn[0] == S and drawn[1] == key:
            return drawn[2]
        weights = self._sample_weights(S, torch.Generator().manual_seed(key))
        self._drawn = (S, key, weights)
        return weights

    def _logits_weights(self, X: Tensor, S: int, gen: torch.Generator) -> dict[str, Tensor]:
        return self.net_(self._sample_weights(S, gen), X, train=False)

    def _log_path_weights(self, X: Tensor, S: int, gen: torch.Generator) -> Tensor:
        return self._path.log_proba(self._logits_weights(X, S, gen))

    def _logits_local(self, X: Tensor, S: int, base: int) -> dict[str, Tensor]:
        """Per-head logits (S, n, k) by the local reparameterisation (see module docstring):
        per layer one mean and one variance matrix product and one Normal draw for all S
        samples; the heads of a level are stacked into one product."""
        n = X.shape[0]
        if n == 0:
            return {h: torch.zeros(S, 0, k) for level in self.spec_.heads for h, k in level}
        noise = _RowNoise(X, S, base)
        X2 = X.square()
        out: dict[str, Tensor] = {}
        prev: Tensor | None = None  # (S*n, H) embedding of the parent level
        for layers, hw, hwv, hb, hbv, heads, sizes in self._fast:
            h: Tensor | None = None
            for li, (wx, wvx, wh, wvh, b, bv, shift, inv) in enumerate(layers):
                if li == 0:
                    # the x part is shared by all samples: (n, H), broadcast over S
                    m = torch.addmm(b, X, wx)
                    v = torch.addmm(bv, X2, wvx)
                    if prev is None:
                        z = torch.addcmul(m, v.sqrt_(), noise(m.shape[-1])).view(S * n, -1)
                    else:
                        m = (m.unsqueeze(0) + (prev @ wh).view(S, n, -1)).view(S * n, -1)
                        v = (v.unsqueeze(0) + (prev.square() @ wvh).view(S, n, -1)
                             ).view(S * n, -1)
                        z = torch.addcmul(m, v.sqrt_(), noise(m.shape[-1]).view(S * n, -1))
                else:
                    assert h is not None
                    m = torch.addmm(b, h, wh)
                    v = torch.addmm(bv, h.square(), wvh)
                    z = torch.addcmul(m, v.sqrt_(), noise(m.shape[-1]).view(S * n, -1))
                h = torch.relu_(z).mul_(inv).sub_(shift)   # eval batch norm: (h - rm) / sd
            assert h is not None
            m = torch.addmm(hb, h, hw)
            v = torch.addmm(hbv, h.square(), hwv)
            z = torch.addcmul(m, v.sqrt_(), noise(m.shape[-1]).view(S * n, -1)).view(S, n, -1)
            for head, part in zip(heads, z.split(sizes, dim=-1), strict=True):
                out[head] = part
            prev = h
        return out

    def _choose(self, sampler: str) -> str:
        if sampler not in SAMPLERS:
            raise ConfigError(f"unknown sampler {sampler!r}; choose one of {', '.join(SAMPLERS)}")
        if self.spec_.turn_units:
            # the turn encoder's output differs per weight sample, so the first layer's input
            # is not shared and the local reparameterisation does not apply
            if sampler == "local":
                raise ConfigError("the local sampler does not apply to a net with a turn "
                                  "encoder; use weights")
            return "weights"
        return "local" if sampler == "auto" else sampler

    def _map_chunks(self, X: np.ndarray | Tensor, n_samples: int | None, seed: int | None,
                    sampler: str, fn: Callable[[dict[str, Tensor]], Any]) -> list[Any]:
        """Apply ``fn`` to the per-head logits (S, rows, k) of consecutive row chunks.

        One pass per chunk; chunks only bound memory (S x rows x units floats) for large
        inputs. With the weight sampler every chunk uses the same weight draws, so results do
        not depend on the chunking."""
        self._check_fitted()
        Xt = self._as_tensor(X)
        S = self._n_samples(n_samples)
        gen = torch.Generator().manual_seed(self.params["sample_seed"] if seed is None
                                            else int(seed))
        n = len(Xt)
        width = max(self.spec_.hidden_units, len(self.classes))
        rows = max(1, CHUNK_ELEMENTS // (S * width))
        out = []
        with torch.inference_mode():
            weights = self._weights_for(S, seed) if self._choose(sampler) == "weights" \
                else None
            base = int(torch.randint(0, 2**62, (1,), generator=gen))  # one per call
            for start in range(0, max(n, 1), rows):
                xc = Xt[start:start + rows]
                if weights is not None:
                    logits = self.net_(weights, xc, train=False)
                else:
                    logits = self._logits_local(xc, S, base)
                out.append(fn(logits))
        return out

    def sample_logits(self, X: np.ndarray | Tensor, n_samples: int | None = None,
                      seed: int | None = None, sampler: str = "auto") -> dict[str, Tensor]:
        """Per-head logits (S, n, k) under S posterior weight draws (batched passes)."""
        parts = self._map_chunks(X, n_samples, seed, sampler, lambda lg: lg)
        return {h: torch.cat([p[h] for p in parts], dim=1) for h in self._path.heads}

    def predict_proba(self, X: np.ndarray, n_samples: int | None = None,
                      seed: int | None = None, sampler: str = "auto") -> np.ndarray:
        """Posterior-predictive mean of the path probabilities, (n, C), rows sum to 1."""
        parts = self._map_chunks(X, n_samples, seed, sampler,
                                 lambda lg: self._path.log_proba(lg).exp().mean(0))
        return _normalise(torch.cat(parts).double().numpy())

    def head_proba(self, X: np.ndarray, n_samples: int | None = None,
                   seed: int | None = None, sampler: str = "auto") -> dict[str, np.ndarray]:
        """Each head's conditional distribution implied by the posterior-predictive joint,
        p(child | node) = p(node, child) / p(node) (see ``predict``)."""
        return self.predict(X, n_samples, seed, sampler).head_proba

    def predict(self, X: np.ndarray, n_samples: int | None = None,
                seed: int | None = None, sampler: str = "auto") -> Prediction:
        """Probabilities plus predictive entropy and mutual information (H[E p] - E H[p]),
        overall and per head, from one set of S weight draws. A head's probabilities are the
        ones the joint implies (the draws weighted by how likely each reaches the head's
        node), so they agree with ``proba`` as the ensembles' and the explanations' do; its
        entropy and MI are those of the decision at the node given the node is reached."""
        parts = self._map_chunks(X, n_samples, seed, sampler, self._chunk_stats)
        proba, ent, mi, mean, h_mean, mi_heads = (
            np.concatenate([p[i] for p in parts]) for i in range(6))
        path = self._path
        hp, he, hm = {}, {}, {}
        for j, head in enumerate(path.heads):
            lo = path.offsets[head]
            part = mean[:, lo:lo + self._head_sizes[j]]
            hp[head] = part / part.sum(axis=1, keepdims=True)
            he[head] = h_mean[:, j]
            hm[head] = mi_heads[:, j]
        return Prediction(proba=proba, entropy=ent, mutual_information=mi, head_proba=hp,
                          head_entropy=he, head_mutual_information=hm)

    def _chunk_stats(self, logits: Mapping[str, Tensor]) -> tuple[np.ndarray, ...]:
        path = self._path
        cat = torch.cat([torch.log_softmax(logits[h], dim=-1) for h in path.heads], dim=-1)
        proba, ent, mi = _uncertainty(cat @ path.incidence)
        # Each head as the joint implies it: draw s weighted by its probability of reaching the
        # head's node, w_s = p_s(node) / sum_s p_s(node) (uniform at the root), so that
        # sum_s w_s p_s(child | node) = p(node, child) / p(node) of the predictive joint (an
        # unweighted mean of the conditionals is not: draws that seldom reach a node would
        # count as much as those that do). The head's MI is then that of its decision given
        # the node is reached. All heads at once: the (children x heads) 0/1 matrix sums
        # within each head.
        w = torch.softmax(path.log_reach(cat).double(), dim=0)  # (S, n, heads)
        seg = self._segments.double()
        p = cat.exp().double()
        mean = (p * (w @ seg.T)).sum(0)
        h_each = ((p * cat.double()) @ seg).mul_(w).sum(0).neg_()
        h_mean = ((mean * torch.log(mean.clamp_min(1e-300))) @ seg).neg_()
        mi_heads = (h_mean - h_each).clamp_min_(0.0)
        return proba, ent, mi, mean.numpy(), h_mean.numpy(), mi_heads.numpy()

    def top_k(self, X: np.ndarray, k: int = 3, n_samples: int | None = None,
              seed: int | None = None) -> list[list[tuple[str, float]]]:
        return top_k(self.predict_proba(X, n_samples, seed), self.classes, k)

    # -- input checks ------------------------------------------------------------------

    def _n_samples(self, n_samples: int | None) -> int:
        S = self.params["predictive_samples"] if n_samples is None else int(n_samples)
        if S < 1:
            raise ConfigError(f"n_samples must be >= 1, got {S}")
        return S

    def _check_fitted(self) -> None:
        if not self.fitted_:
            raise ConfigError(f"{self.name} is not fitted; call fit() or load() first")

    def _as_tensor(self, X: np.ndarray | Tensor) -> Tensor:
        if isinstance(X, Tensor):
            Xt = X.to(torch.float32)
        else:
            Xt = torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32))
        if Xt.dim() == 1:
            Xt = Xt.unsqueeze(0)
        if Xt.dim() != 2 or Xt.shape[1] != self.spec_.n_inputs:
            raise DataError(f"{self.name}: expected a feature matrix with "
                            f"{self.spec_.n_inputs} columns, got shape {tuple(Xt.shape)}")
        return Xt


def _normalise(p: np.ndarray) -> np.ndarray:
    return p / p.sum(axis=-1, keepdims=True)


def _uncertainty(log_p: Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean distribution, predictive entropy and mutual information from (S, n, k) log probs."""
    p = log_p.exp()
    mean = p.mean(0).double()
    mean = mean / mean.sum(-1, keepdim=True)
    h_mean = -(mean * torch.log(mean.clamp_min(1e-300))).sum(-1)
    h_each = -(p * log_p).sum(-1).double().mean(0)
    mi = (h_mean - h_each).clamp_min(0.0)
    return mean.numpy(), h_mean.numpy(), mi.numpy()
