"""The recurrent graph embedding H: GAT per history step, LSTM over time, MLP 16 -> 25 steps."""

from __future__ import annotations

import torch
from torch import nn

from granp.layers.gat import GraphEncoder

# Groups of targets by neighbour count in one GAT pass: attention costs V^2 per graph, and one dense
# scene's target would otherwise pad every graph of the batch to its size.
GAT_GROUPS = 4
GAT_GROUP_MIN = 32  # targets per group at least: below that the extra passes cost more than the padding


class RecurrentGraphEmbedding(nn.Module):
    """hist [B, 16, 4], nbr_hist [B, N, 16, 4], adj [B, 16, V, V] (normalised) -> H [B, 25, hidden].

    The LSTM reads the target node's GAT output together with the target's own
    features, so its kinematics reach the LSTM even when attention spreads over
    neighbours.
    """

    def __init__(self, in_dim: int, hidden: int, heads: int, hist_steps: int, fut_steps: int):
        super().__init__()
        self.gat = GraphEncoder(in_dim, hidden, heads)
        self.lstm = nn.LSTM(hidden + in_dim, hidden, batch_first=True)
        self.time_mlp = nn.Sequential(nn.Linear(hist_steps, fut_steps), nn.ReLU(), nn.Linear(fut_steps, fut_steps))

    def forward(self, hist, nbr_hist, adj, return_attention: bool = False, counts: torch.Tensor | None = None):
        """`counts` [B]: each target's number of neighbours (its real ones are the first): the GAT then runs
        on groups of targets with similar counts, each padded to its own largest, not the batch's."""
        b, t, f = hist.shape
        nodes = torch.cat([hist[:, None], nbr_hist], dim=1)  # [B, V, T, F]
        # Grouping by data-dependent counts is an eager-mode saving; a traced graph (granp export) pads the batch.
        groups = min(GAT_GROUPS, b // GAT_GROUP_MIN)
        if torch.compiler.is_compiling() or counts is None or return_attention or groups < 2:  # first: no guard on b
            target, attention = self._gat(nodes, adj)
        else:
            target = hist.new_empty(b, t, self.gat.layers[-1].out_dim)
            order = torch.argsort(counts)
            for group in order.tensor_split(groups):
                if len(group):
                    v = int(counts[group].max()) + 1
                    target[group] = self._gat(nodes[group, :v], adj[group, :, :v, :v])[0]
        seq, _ = self.lstm(torch.cat([target, hist], dim=-1))  # [B, T, hidden]
        # [B, T_future, hidden], laid out as read: the decoder and the scene attention read every target's
        # steps, and a transposed H makes each of their products slower than this one copy.
        out = self.time_mlp(seq.transpose(1, 2)).transpose(1, 2).contiguous()
        if return_attention:
            return out, attention
        return out

    def _gat(self, nodes: torch.Tensor, adj: torch.Tensor):
        """nodes [B, V, T, F], adj [B, T, V, V] -> target features [B, T, hidden], attention per layer [B, T, ...]."""
        b, v, t, f = nodes.shape
        x = nodes.permute(0, 2, 1, 3).reshape(b * t, v, f)
        target, attention = self.gat(x, adj.reshape(b * t, v, v))
        return target.view(b, t, -1), [a.view(b, t, *a.shape[1:]) for a in attention]
