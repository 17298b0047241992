"""Gillet et al.'s graph networks, dense and batched over the 4-node complete graph.

The graph-network layer (message MLP on ``[x_src, edge, x_dst, global]``, max aggregation over
incoming edges, node MLP on ``[x, message, global]``), the addressee network (who) and the act
network (what); see :mod:`hibridge.baselines.gillet`. A ``torch_geometric`` reference of
:class:`GraphLayer` lives in the tests, which check that both agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from hibridge.baselines.gillet_graph import N_EDGE_FEATURES, N_GLOBAL_FEATURES, N_NODE_FEATURES
from hibridge.features import N_SLOTS
from hibridge.taxonomy import LEAVES


def mlp(in_dim: int, sizes: Sequence[int], dropout: float, final_activation: bool) -> nn.Sequential:
    """Linear layers of the given widths with ReLU + dropout between them (and after the last
    one when ``final_activation``: message MLPs; node MLPs end linear)."""
    layers: list[nn.Module] = []
    d = in_dim
    for k, w in enumerate(sizes):
        layers.append(nn.Linear(d, int(w)))
        if k < len(sizes) - 1 or final_activation:
            layers += [nn.ReLU(), nn.Dropout(dropout)]
        d = int(w)
    return nn.Sequential(*layers)


class GraphLayer(nn.Module):
    """One graph-network layer, dense over the 4-node complete graph (the fast path).

    Message for edge i -> j: ``msg([x_i, e_ij, x_j, u])``; node j aggregates the max over its
    present senders (0 when it has none, like PyG); update ``node([x_j, m_j, u])``."""

    def __init__(self, node_in: int, edge_in: int, global_in: int, message: Sequence[int],
                 node: Sequence[int], dropout: float, final_activation: bool = False):
        super().__init__()
        self.message = mlp(2 * node_in + edge_in + global_in, message, dropout, True)
        self.node = mlp(node_in + int(message[-1]) + global_in, node, dropout, final_activation)
        self.out_dim = int(node[-1])

    def forward(self, x: torch.Tensor, e: torch.Tensor, u: torch.Tensor,
                mask: torch.Tensor) -> torch.Tensor:
        """x (B, N, F), e (B, N, N, Fe) with e[:, i, j] = edge i -> j, u (B, G), mask (B, N).

        The first Linear of each MLP is applied part by part (W [a; b] = W_a a + W_b b), so
        the global vector is projected once per graph instead of once per edge: the same
        numbers as concatenating, ~10x less work."""
        n, f = x.shape[1], x.shape[2]
        fe = e.shape[-1]
        first = self.message[0]
        w, bias = first.weight, first.bias
        pre = (nn.functional.linear(x, w[:, :f])[:, :, None, :]            # source
               + nn.functional.linear(e, w[:, f:f + fe])                   # edge
               + nn.functional.linear(x, w[:, f + fe:2 * f + fe])[:, None, :, :]  # target
               + nn.functional.linear(u, w[:, 2 * f + fe:], bias)[:, None, None, :])
        m = self.message[1:](pre)  # (B, src, dst, H)
        eye = torch.eye(n, dtype=torch.bool, device=x.device)
        valid = mask[:, :, None] & mask[:, None, :] & ~eye  # (B, src, dst)
        m = m.masked_fill(~valid[..., None], float("-inf"))
        agg = m.amax(dim=1)  # over senders -> (B, dst, H)
        agg = torch.where(valid.any(dim=1)[..., None], agg, torch.zeros_like(agg))
        first = self.node[0]
        w, bias = first.weight, first.bias
        h = agg.shape[-1]
        pre = (nn.functional.linear(x, w[:, :f]) + nn.functional.linear(agg, w[:, f:f + h])
               + nn.functional.linear(u, w[:, f + h:], bias)[:, None, :])
        return self.node[1:](pre)


def _node_in(p: dict[str, Any]) -> int:
    return N_NODE_FEATURES + (N_SLOTS if p["node_identity"] else 0)


class AddresseeNet(nn.Module):
    """Who: graph network whose last layer gives (not addressed, addressed) logits per node."""

    def __init__(self, p: dict[str, Any]):
        super().__init__()
        d = float(p["addressee_dropout"])
        self.layer1 = GraphLayer(_node_in(p), N_EDGE_FEATURES, N_GLOBAL_FEATURES,
                                 p["addressee_message"], p["addressee_node"], d)
        self.second = bool(p["addressee_second_layer"])
        if self.second:
            self.layer2 = GraphLayer(self.layer1.out_dim, N_EDGE_FEATURES, N_GLOBAL_FEATURES,
                                     p["addressee_message2"], p["addressee_node2"], d,
                                     final_activation=False)
            last = self.layer2.out_dim
        else:
            last = self.layer1.out_dim
        # the table's node widths end in 2 logits when the second layer is used
        self.out = nn.Identity() if last == 2 and self.second else nn.Linear(last, 2)

    def forward(self, x: torch.Tensor, e: torch.Tensor, u: torch.Tensor,
                mask: torch.Tensor) -> torch.Tensor:
        h = self.layer1(x, e, u, mask)
        if self.second:
            h = self.layer2(h, e, u, mask)
        return self.out(h)


class ActNet(nn.Module):
    """What: graph network embeddings + MLP on [addressee embedding; group embedding; ALL]."""

    def __init__(self, p: dict[str, Any]):
        super().__init__()
        d = float(p["act_dropout"])
        self.layer1 = GraphLayer(_node_in(p), N_EDGE_FEATURES, N_GLOBAL_FEATURES,
                                 p["act_message"], p["act_node"], d)
        self.second = bool(p["act_second_layer"])
        emb = self.layer1.out_dim
        if self.second:
            self.layer2 = GraphLayer(emb, N_EDGE_FEATURES, N_GLOBAL_FEATURES,
                                     p["act_message2"], p["act_node2"], d)
            emb = self.layer2.out_dim
        self.head = mlp(2 * emb + 1, [*p["act_head"], len(LEAVES)], d, False)

    def embed(self, x: torch.Tensor, e: torch.Tensor, u: torch.Tensor,
              mask: torch.Tensor) -> torch.Tensor:
        h = self.layer1(x, e, u, mask)
        return self.layer2(h, e, u, mask) if self.second else h

    def logits(self, h: torch.Tensor, mask: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Leaf logits for addressee ``target`` per row (slot 1..3, or 0 = ALL)."""
        humans = mask.clone()
        humans[:, 0] = False
        w = humans.to(h.dtype)[..., None]
        group_all = (h * w).sum(dim=1) / w.sum(dim=1).clamp_min(1.0)
        idx = target.clamp_min(1)
        one = h[torch.arange(len(h)), idx]
        is_all = (target == 0)[:, None]
        addressee = torch.where(is_all, group_all, one)
        group = h.masked_fill(~mask[..., None], float("-inf")).amax(dim=1)
        return self.head(torch.cat([addressee, group, is_all.to(h.dtype)], dim=-1))

