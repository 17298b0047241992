"""Functional network definitions shared by the deterministic and the Bayesian models.

A network is described by a ``NetSpec`` (shapes only) and evaluated by ``FunctionalNet`` from a
dictionary of parameter tensors. Keeping the parameters outside the module is what lets one code
path serve three uses:

* deterministic training: the parameters are ``nn.Parameter`` s in a ``ParameterDict``;
* Bayesian training: the parameters are Pyro samples drawn at every SVI step;
* Bayesian prediction: the parameters carry a leading *sample* dimension ``S`` and the whole
  posterior predictive over S weight draws is one batched pass (``baddbmm``), not a Python loop.

Architecture (paper Sec. 4.3): per hierarchy level ``k`` an embedding block
``h_k = f_k([x; h_{k-1}])`` made of hidden layers ``Linear -> ReLU -> dropout -> batch norm``,
and one linear head per internal node of that level over the node's children. The flat model is
the one-level case; the speak gate is a one-level net with a single logit. With
``turn_units`` > 0 (not in the paper) the six window turns are first read by one shared
``Linear -> ReLU`` turn encoder (the same weights for every turn, so what a question or an
address to the robot means is learnt once, not six times) and enter the first level as six
encodings in window order, beside the other inputs. Batch norm has no
affine parameters (the following linear layer absorbs scale and shift), so every weight and bias
of the model is a Linear weight or bias, and so gets a prior in the Bayesian version.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hibridge.errors import ConfigError
from hibridge.features import POSITION_WIDTH, WINDOW, WINDOW_WIDTH
from hibridge.taxonomy import Hierarchy

#: Head id of the speak gate's single logit.
GATE_HEAD = "GATE"
BN_EPS = 1e-5
BN_MOMENTUM = 0.1


@dataclass(frozen=True)
class NetSpec:
    """Shapes of a network: inputs, hidden blocks per level, and heads per level.

    ``heads[k]`` lists ``(head_id, n_outputs)`` for level ``k``.
    """

    n_inputs: int
    heads: tuple[tuple[tuple[str, int], ...], ...]
    hidden_layers: int = 1
    hidden_units: int = 50
    dropout: float = 0.2
    turn_units: int = 0
    batch_norm: bool = True

    def __post_init__(self) -> None:
        if self.hidden_layers < 1 or self.hidden_units < 1:
            raise ConfigError("hidden_layers and hidden_units must be >= 1")
        if self.turn_units < 0:
            raise ConfigError(f"turn_units must be >= 0, got {self.turn_units}")
        if self.turn_units and self.n_inputs < WINDOW_WIDTH:
            raise ConfigError(f"a turn encoder needs the {WINDOW_WIDTH} window columns first, "
                              f"got {self.n_inputs} inputs")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")

    @classmethod
    def from_hierarchy(cls, hierarchy: Hierarchy, n_inputs: int, hidden_layers: int = 1,
                       hidden_units: int = 50, dropout: float = 0.2,
                       turn_units: int = 0, batch_norm: bool = True) -> NetSpec:
        """One embedding level per hierarchy depth, one head per internal node."""
        heads = tuple(
            tuple((node, len(hierarchy.nodes[node].children)) for node in level)
            for level in hierarchy.levels
        )
        return cls(n_inputs, heads, hidden_layers, hidden_units, dropout, turn_units,
                   batch_norm)

    @classmethod
    def gate(cls, n_inputs: int, hidden_layers: int = 1, hidden_units: int = 75,
             dropout: float = 0.2, batch_norm: bool = True) -> NetSpec:
        """The speak-or-silence gate: one level, one logit."""
        return cls(n_inputs, (((GATE_HEAD, 1),),), hidden_layers, hidden_units, dropout,
                   batch_norm=batch_norm)

    @property
    def n_levels(self) -> int:
        return len(self.heads)

    @property
    def encoded_inputs(self) -> int:
        """Width of the inputs after the turn encoder (the inputs themselves without one)."""
        return encoded_width(self.n_inputs, self.turn_units)

    def level_input(self, level: int) -> int:
        return self.encoded_inputs + (self.hidden_units if level > 0 else 0)

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every parameter's name and shape, in a fixed order. Names end in ``.weight`` or
        ``.bias``; the Bayesian model uses that suffix to pick the prior's scale."""
        shapes: dict[str, tuple[int, ...]] = {}
        if self.turn_units:
            shapes["turn.weight"] = (self.turn_units, POSITION_WIDTH)
            shapes["turn.bias"] = (self.turn_units,)
        for k, level_heads in enumerate(self.heads):
            fan_in = self.level_input(k)
            for layer in range(self.hidden_layers):
                shapes[f"level{k}.layer{layer}.weight"] = (self.hidden_units, fan_in)
                shapes[f"level{k}.layer{layer}.bias"] = (self.hidden_units,)
                fan_in = self.hidden_units
            for head, n_out in level_heads:
                shapes[f"head.{head}.weight"] = (n_out, self.hidden_units)
                shapes[f"head.{head}.bias"] = (n_out,)
        return shapes

    def to_dict(self) -> dict:
        d = asdict(self)
        d["heads"] = [[[h, n] for h, n in level] for level in self.heads]
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> NetSpec:
        try:
            heads = tuple(tuple((str(h), int(n)) for h, n in level) for level in d["heads"])
            return cls(int(d["n_inputs"]), heads, int(d["hidden_layers"]),
                       int(d["hidden_units"]), float(d["dropout"]),
                       int(d.get("turn_units", 0)), bool(d.get("batch_norm", True)))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"bad network description: {e}") from e


def encoded_width(n_inputs: int, turn_units: int) -> int:
    """Inputs of the first layer: the window's ``WINDOW_WIDTH`` columns become ``WINDOW`` turn
    encodings of ``turn_units`` each (0 = no encoder: the inputs as they are)."""
    if not turn_units:
        return n_inputs
    return max(n_inputs - WINDOW_WIDTH, 0) + WINDOW * turn_units


def init_params(spec: NetSpec, generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """PyTorch's default ``nn.Linear`` initialisation (Kaiming-uniform), reproducible from
    ``generator``."""
    out: dict[str, Tensor] = {}
    shapes = spec.param_shapes()
    for name, shape in shapes.items():
        if name.endswith(".weight"):
            fan_in = shape[1]
        else:
            fan_in = shapes[name[: -len(".bias")] + ".weight"][1]
        bound = 1.0 / math.sqrt(fan_in)
        out[name] = (torch.rand(shape, generator=generator) * 2 - 1) * bound
    return out


def _linear(h: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """``h @ w.T + b`` for plain weights (out, in) or sampled weights (S, out, in)."""
    if w.dim() == 2:
        return F.linear(h, w, b)
    if h.dim() == 2:  # shared input, sampled weights
        h = h.unsqueeze(0).expand(w.shape[0], -1, -1)
    return torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))


def encode_turns(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """The window's six turn blocks (the first ``WINDOW_WIDTH`` inputs, ``POSITION_WIDTH``
    each) through one shared ``Linear -> ReLU``, concatenated in window order, then the other
    inputs. ``x`` (n, d) or (S, n, d); ``w`` (u, POSITION_WIDTH) or sampled (S, u,
    POSITION_WIDTH)."""
    turns = x[..., :WINDOW_WIDTH].reshape(*x.shape[:-1], WINDOW, POSITION_WIDTH)
    if w.dim() == 2:
        e = torch.relu(turns @ w.T + b)
    elif x.dim() == 2:  # shared input, sampled weights
        e = torch.relu(torch.einsum("npi,sui->snpu", turns, w) + b[:, None, None, :])
    else:
        e = torch.relu(torch.einsum("snpi,sui->snpu", turns, w) + b[:, None, None, :])
    rest = x[..., WINDOW_WIDTH:]
    if rest.dim() < e.dim() - 1:
        rest = rest.unsqueeze(0).expand(e.shape[0], -1, -1)
    return torch.cat([e.flatten(-2), rest], dim=-1)


class FunctionalNet(nn.Module):
    """Evaluates a ``NetSpec`` from external parameters. Holds only batch-norm running
    statistics (buffers), so ``state_dict`` is exactly those."""

    def __init__(self, spec: NetSpec):
        super().__init__()
        self.spec = spec
        for k in range(spec.n_levels):
            for layer in range(spec.hidden_layers):
                self.register_buffer(f"rm_{k}_{layer}", torch.zeros(spec.hidden_units))
                self.register_buffer(f"rv_{k}_{layer}", torch.ones(spec.hidden_units))

    def forward(self, params: Mapping[str, Tensor], x: Tensor, *,
                train: bool = False) -> dict[str, Tensor]:
        """Logits per head. ``x`` is (n, d) or (S, n, d); parameters may carry a leading sample
        dimension S. ``train=True`` applies dropout and updates the batch-norm statistics
        (only without a sample dimension, as in training)."""
        spec = self.spec
        out: dict[str, Tensor] = {}
        prev: Tensor | None = None
        if spec.turn_units:
            x = encode_turns(x, params["turn.weight"], params["turn.bias"])
        for k, level_heads in enumerate(spec.heads):
            h = x
            if prev is not None:
                if h.dim() < prev.dim():
                    h = h.unsqueeze(0).expand(prev.shape[0], -1, -1)
                h = torch.cat([h, prev], dim=-1)
            for layer in range(spec.hidden_layers):
                pre = f"level{k}.layer{layer}"
                h = _linear(h, params[pre + ".weight"], params[pre + ".bias"])
                h = torch.relu(h)
                h = F.dropout(h, spec.dropout, training=train)
                if not spec.batch_norm:
                    continue
                rm = getattr(self, f"rm_{k}_{layer}")
                rv = getattr(self, f"rv_{k}_{layer}")
                if train and h.dim() == 2 and h.shape[0] > 1:
                    h = F.batch_norm(h, rm, rv, None, None, training=True,
                                     momentum=BN_MOMENTUM, eps=BN_EPS)
                else:
                    h = (h - rm) * torch.rsqrt(rv + BN_EPS)
            for head, _ in level_heads:
                out[head] = _linear(h, params[f"head.{head}.weight"], params[f"head.{head}.bias"])
            prev = h
        return out


class PathIndex:
    """Maps per-head logits of a ``Hierarchy`` to log path probabilities of its classes.

    ``log p(class) = sum over the path's decisions of log softmax(head logits)[child]``, computed
    as one matrix product with a 0/1 (children x classes) incidence matrix."""

    def __init__(self, hierarchy: Hierarchy):
        self.hierarchy = hierarchy
        self.heads: tuple[str, ...] = hierarchy.internal_nodes
        offsets: dict[str, int] = {}
        total = 0
        for h in self.heads:
            offsets[h] = total
            total += len(hierarchy.nodes[h].children)
        incidence = torch.zeros(total, len(hierarchy.classes))
        for ci, c in enumerate(hierarchy.classes):
            for head, child in hierarchy.decisions(c):
                incidence[offsets[head] + child, ci] = 1.0
        # (children x heads): 1 where a head's decision for that child lies on the path from
        # the root to the node of another head, so ``cat @ reach`` is log p(reach that node)
        reach = torch.zeros(total, len(self.heads))
        column = {h: j for j, h in enumerate(self.heads)}
        for c in hierarchy.classes:
            path = hierarchy.path(c)
            for i, (head, child) in enumerate(hierarchy.decisions(c)):
                for below in path[i + 1:]:
                    if below in column:
                        reach[offsets[head] + child, column[below]] = 1.0
        self.offsets = offsets
        self.incidence = incidence
        self.reach = reach

    def head_log_softmax(self, logits: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return {h: torch.log_softmax(logits[h], dim=-1) for h in self.heads}

    def log_reach(self, cat: Tensor) -> Tensor:
        """(..., n, heads) log probability of reaching each head's node (0 at the root) from
        the concatenated per-head log-softmaxes ``cat`` (in ``heads`` order)."""
        return cat @ self.reach.to(cat.dtype)

    def log_proba(self, logits: Mapping[str, Tensor]) -> Tensor:
        """(..., n, C) log probabilities of the hierarchy's classes."""
        cat = torch.cat([torch.log_softmax(logits[h], dim=-1) for h in self.heads], dim=-1)
        return cat @ self.incidence.to(cat.dtype)


def expected_tree_distance(proba: Tensor, target: Tensor, distance: Tensor) -> Tensor:
    """Hierarchical penalty per row: ``E_p[d_H(pred, target)] = sum_c p_c * D[c, y]``."""
    return (proba * distance[target]).sum(dim=-1)
