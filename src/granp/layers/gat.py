"""Graph attention over the target and its neighbours, with RBF edge weights.

alpha_ij = softmax_j(LeakyReLU(a^T [W h_i || W h_j]) + log A_ij): the RBF weight A_ij
scales the attention (alpha_ij is proportional to A_ij exp(e_ij)), and A_ij = 0 (a
node outside the grid, or absent at that step) removes the edge. Heads are averaged,
as in the paper's equation: h'_i = mean_k sum_j alpha^k_ij W^k h_j.

For speed the layer never forms W^k h_j for every node and head: a^T W^k h is a
projection of h, and sum_j alpha_ij W^k h_j = W^k (sum_j alpha_ij h_j), so the
attention mixes the (small) inputs and one matmul applies all heads' W^k.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class GATLayer(nn.Module):
    def __init__(self, in_dim: int, out_dim: int, heads: int, negative_slope: float = 0.2):
        super().__init__()
        self.heads, self.in_dim, self.out_dim = heads, in_dim, out_dim
        self.weight = nn.Parameter(torch.empty(heads, out_dim, in_dim))  # W^k
        self.a_src = nn.Parameter(torch.empty(heads, out_dim))
        self.a_dst = nn.Parameter(torch.empty(heads, out_dim))
        self.negative_slope = negative_slope
        for p in (self.weight, self.a_src, self.a_dst):
            nn.init.xavier_uniform_(p)

    def forward(self, h: torch.Tensor, adj: torch.Tensor, first_only: bool = False, bias: torch.Tensor | None = None):
        """h [G, V, in], adj [G, V, V] -> (h' [G, V', out] before activation, alpha [G, heads, V', V]).

        With `first_only`, only node 0 (the target) is updated: V' = 1. `bias`: edge_bias(adj) transposed
        ([G, source j, receiver i]), when the caller shares it between layers.
        """
        bias = edge_bias(adj.transpose(1, 2)) if bias is None else bias
        # a_src^T W^k and a_dst^T W^k as projections of h, both in one product: [G, V, 2 K]
        u = torch.einsum("kdf,skd->fsk", self.weight, torch.stack([self.a_src, self.a_dst])).flatten(1)
        s = h @ u
        bq = bias[:, :, :1] if first_only else bias
        g, n, _ = h.shape
        k, v = self.heads, bq.shape[2]
        # Laid out [G, V (source j), K * V' (head, receiver i)]: the softmax runs over dim 1, not the last (a few
        # nodes wide, where PyTorch's CPU softmax costs about three times as much). Every operand is first
        # copied to that layout (expand and reshape, repeat), because a broadcast over a dimension a
        # few wide inside the layout costs several times a plain elementwise pass.
        src, dst = s[..., :k], s[:, :v, k:]
        e = src[..., None].expand(g, n, k, v).reshape(g, n, k * v) + dst.transpose(1, 2).reshape(g, 1, k * v)
        logits = F.leaky_relu(e, self.negative_slope).add_(bq.repeat(1, 1, k))
        alpha = torch.softmax(logits.view(g, n, k, v), dim=1)
        # A node with no edge at all (absent at this step) receives no message.
        alpha = alpha * ((bq > NO_EDGE).any(1).repeat(1, k).view(g, 1, k, v))
        # [G, V' * K, V] @ [G, V, in]: h is not copied per head, and the product comes out [G, V', K, in], the
        # order the heads' stacked weights read (h^T @ alpha, a batched product of a transposed operand, takes
        # several times as long on the CPU and its output needs a permuted copy).
        att = alpha.view(g, n, k).transpose(1, 2) if v == 1 else alpha.permute(0, 3, 2, 1).reshape(g, v * k, n)
        w = self.weight.permute(0, 2, 1).reshape(k * self.in_dim, self.out_dim) / k
        out = (att @ h).view(g * v, k * self.in_dim) @ w
        return out.view(g, v, self.out_dim), alpha.permute(0, 2, 3, 1)


NO_EDGE = -1e9  # the logit bias of a missing edge: exp underflows to exactly 0 beside any real edge


# Edge weights are clamped to this before the log: log(0) takes a slow path of the CPU's vectorised log (about
# 40 times the time per element), and most entries of a sparse graph are zeros. A weight below it is an edge
# exp(-69) strong, nothing beside a real one.
MIN_EDGE = 1e-30


def edge_bias(adj: torch.Tensor) -> torch.Tensor:
    """log A_ij where A_ij > 0, NO_EDGE elsewhere (the attention's additive bias)."""
    log = adj.clamp_min(MIN_EDGE).log()
    return (log + (adj <= 0).to(log.dtype) * NO_EDGE).clamp_min_(NO_EDGE)


class GraphEncoder(nn.Module):
    """Two GAT layers with ReLU (the paper's GAT module); returns the target node's features.

    The second layer only updates the target: it is the only node read afterwards.
    """

    def __init__(self, in_dim: int, hidden: int, heads: int):
        super().__init__()
        self.layers = nn.ModuleList([GATLayer(in_dim, hidden, heads), GATLayer(hidden, hidden, heads)])

    def forward(self, h: torch.Tensor, adj: torch.Tensor):
        """h [G, V, in], adj [G, V, V] -> (target features [G, hidden], [alpha of each layer])."""
        bias = edge_bias(adj.transpose(1, 2))
        h1, a1 = self.layers[0](h, adj, bias=bias)
        h2, a2 = self.layers[1](torch.relu(h1), adj, first_only=True, bias=bias)
        return torch.relu(h2[:, 0]), [a1, a2]
