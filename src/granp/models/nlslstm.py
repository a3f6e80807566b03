"""NLS-LSTM: Non-local Social Pooling (Messaoud, Yahiaoui, Verroust-Blondet & Nashashibi, IV 2019).

Follows the paper: the CS-LSTM pipeline (shared LSTM encoders, the 13 x 3 lane grid of
neighbour encodings, the manoeuvre-based LSTM decoder giving a 6-component mixture of
Gaussians, trained with teacher-forced manoeuvres, MSE pre-training then NLL and
cross-entropy) with the convolutional pooling replaced by non-local social pooling:
local features of every grid cell from a 3x3 convolution over the social tensor, and
multi-head attention in which the target's own encoding is the query and every cell's
local feature the keys and values, so that all cells, near or far, contribute directly
with learnt weights (the non-local operation), whatever their distance.

Our choices (the paper's text leaves them open or we could not confirm them): the
attention is masked to the cells that hold a neighbour (an empty cell's local feature
comes from its neighbouring cells and the bias, not from a vehicle), and a target with
no neighbour in the grid gets a zero social vector; 64
filters in the local 3x3 convolution, padded so each of the 39 cells keeps a feature;
a learnt embedding of each cell's position added to its keys and values (attention is
otherwise blind to where a cell is); 4 heads over a 64-dimensional attention space;
the context for the decoder is the target's dynamics embedding (32) and the attention
output (64). Sizes, grid, decoder, losses and training schedule as CS-LSTM
(granp.models.cslstm), including its input normalisation, `decoding` and lane mapping.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from granp.core.options import require
from granp.layers.social_pooling import LANE_WIDTH_M, LANES, LON_CELLS
from granp.models.cslstm import GridLSTM, GridLSTMOptions


@dataclass
class NLSLSTMOptions(GridLSTMOptions):
    local_filters: int = 64  # 3x3 convolution giving each cell's local feature
    attention_dim: int = 64
    heads: int = 4
    lane_width_m: float = LANE_WIDTH_M

    SIZES = ("local_filters", "attention_dim", "heads")

    def __post_init__(self):
        super().__post_init__()
        require(
            self, "heads", self.attention_dim % self.heads == 0, f"a divisor of attention_dim ({self.attention_dim})"
        )


class NLSLSTM(GridLSTM):
    Options = NLSLSTMOptions

    def build_social(self) -> None:
        o = self.options
        self.local = nn.Conv2d(o.encoder_size, o.local_filters, 3, padding=1)
        self.cell_pos = nn.Parameter(torch.zeros(LON_CELLS * LANES, o.local_filters))
        nn.init.normal_(self.cell_pos, std=0.1)
        self.query = nn.Linear(o.encoder_size, o.attention_dim)
        self.attention = nn.MultiheadAttention(
            o.attention_dim, o.heads, kdim=o.local_filters, vdim=o.local_filters, batch_first=True
        )
        self.social_dim = o.attention_dim

    def social(
        self, target_enc: torch.Tensor, grid: torch.Tensor, occupied: torch.Tensor, return_attention: bool = False
    ):
        """Attention over the occupied cells only; a target without a neighbour in the grid gets zeros."""
        cells = self.act(self.local(grid)).flatten(2).transpose(1, 2) + self.cell_pos  # [B, 39, C]
        empty = ~occupied.flatten(1)  # [B, 39], lateral-minor as the cells
        alone = empty.all(1)
        # A fully masked row would give NaN; it is unmasked here and its output zeroed below.
        empty = empty & ~alone[:, None]
        out, weights = self.attention(self.query(target_enc)[:, None], cells, cells, key_padding_mask=empty,
                                      need_weights=return_attention)  # fmt: skip
        out = self.act(out[:, 0]).masked_fill(alone[:, None], 0.0)
        return (out, weights) if return_attention else out
