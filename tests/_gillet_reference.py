"""The ``torch_geometric`` reference of Gillet's dense graph layer: a test oracle only.

``torch_geometric`` is a test extra (``pip install hibridge[test]``); the package itself never
imports it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile

import torch

from hibridge.baselines.gillet_graph import EDGES
from hibridge.baselines.gillet_nets import GraphLayer


def _drop_generated_source(cls: type) -> None:
    """Delete the module file ``torch_geometric`` rendered for ``cls`` into the temp dir: it
    is imported already and cached in ``sys.modules`` for the process, and each run left
    another one behind in /tmp (``torch_geometric.template.module_from_template`` writes it
    with ``delete=False``)."""
    module = sys.modules.get(f"{cls.__module__}_{cls.__name__}_propagate")
    path = getattr(module, "__file__", None)
    if path and os.path.dirname(os.path.abspath(path)) == os.path.abspath(tempfile.gettempdir()):
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)


class PygGraphLayer:
    """The reference implementation of :class:`GraphLayer` with ``torch_geometric``'s
    ``MessagePassing(aggr="max")`` on explicit sparse graphs of the present nodes, sharing the
    dense layer's weights. Slower; used to check the dense path."""

    def __init__(self, layer: GraphLayer):
        from torch_geometric.nn import MessagePassing

        class _Conv(MessagePassing):
            def __init__(self) -> None:
                super().__init__(aggr="max", flow="source_to_target")

            def forward(self, x: torch.Tensor, edge_index: torch.Tensor,
                        edge_attr: torch.Tensor, u_edge: torch.Tensor) -> torch.Tensor:
                return self.propagate(edge_index, x=x, edge_attr=edge_attr, u_edge=u_edge)

            def message(self, x_i: torch.Tensor, x_j: torch.Tensor, edge_attr: torch.Tensor,
                        u_edge: torch.Tensor) -> torch.Tensor:
                # x_j = source, x_i = target: [x_src, edge, x_dst, global]
                return layer.message(torch.cat([x_j, edge_attr, x_i, u_edge], dim=-1))

        self.layer = layer
        self.conv = _Conv()
        _drop_generated_source(_Conv)

    def __call__(self, x: torch.Tensor, e: torch.Tensor, u: torch.Tensor,
                 mask: torch.Tensor) -> torch.Tensor:
        """Same inputs/outputs as the dense layer (absent nodes' outputs are computed too but
        receive no messages and send none)."""
        from torch_geometric.data import Batch, Data

        graphs = []
        for g in range(x.shape[0]):
            keep = [(i, j) for i, j in EDGES.tolist() if bool(mask[g, i]) and bool(mask[g, j])]
            ei = torch.tensor(keep, dtype=torch.long).reshape(-1, 2).t().contiguous()
            ea = e[g, ei[0], ei[1]] if keep else e.new_zeros((0, e.shape[-1]))
            graphs.append(Data(x=x[g], edge_index=ei, edge_attr=ea, u=u[g][None, :]))
        batch = Batch.from_data_list(graphs)
        u_edge = batch.u[batch.batch[batch.edge_index[0]]]
        agg = self.conv(batch.x, batch.edge_index, batch.edge_attr, u_edge)
        out = self.layer.node(torch.cat([batch.x, agg, batch.u[batch.batch]], dim=-1))
        return out.reshape(x.shape[0], x.shape[1], -1)
