"""Social pooling grids around the target: CS-LSTM's 13 x 3 lane grid and its convolutional pooling.

The lane grid (Deo & Trivedi 2018): 13 longitudinal cells of 15 ft, centred on the
target (cell 6 holds the target; cell 0 is 90 ft behind, cell 12 is 90 ft ahead), times
3 lanes (0 left, 1 the target's lane, 2 right). The original assigns lanes from lane
ids and keeps neighbours with |longitudinal offset| < 90 ft, in cell 1 + round((y + 90) / 15)
(1-based). Our batches carry no lane ids, so the lane is taken from the lateral offset:
round(lateral offset / lane width) in {-1, 0, 1} (lane width 3.75 m by default; the
prepared 35 ft wide area, +-5.33 m, never reaches two lanes away), and the longitudinal
cell is 6 + round(longitudinal offset / 15 ft) for |offset| < 90 ft, as in the original.
Several vehicles in one cell (overlapping boxes, which should not happen) are summed.
"""

from __future__ import annotations

import torch
from torch import nn

from granp.core.protocol import FT

LANE_WIDTH_M = 3.75
LON_CELLS, LANES = 13, 3
CELL_LENGTH_M = 15 * FT
LON_REACH_M = 90 * FT


def lane_grid_index(rel: torch.Tensor, lane_width_m: float = LANE_WIDTH_M) -> tuple[torch.Tensor, torch.Tensor]:
    """rel [..., 2] (lat, lon in metres, neighbour minus target) -> (cell index [...] in
    0..38 = lon_cell * 3 + lane, whether the vehicle lies in the grid [...])."""
    lane = torch.round(rel[..., 0] / lane_width_m)
    lon = torch.round(rel[..., 1] / CELL_LENGTH_M) + LON_CELLS // 2
    inside = (lane.abs() <= LANES // 2) & (rel[..., 1].abs() < LON_REACH_M)
    idx = (lon.clamp(0, LON_CELLS - 1) * LANES + (lane.clamp(-1, 1) + LANES // 2)).long()
    return torch.where(inside, idx, torch.zeros_like(idx)), inside


def scatter_grid(
    values: torch.Tensor, idx: torch.Tensor, valid: torch.Tensor, n_cells: int = LON_CELLS * LANES
) -> torch.Tensor:
    """values [B, N, D] into their cells (summed): [B, n_cells, D]; invalid entries add nothing."""
    b, _, d = values.shape
    out = values.new_zeros(b, n_cells, d)
    v = values * valid[..., None].to(values.dtype)
    return out.scatter_add(1, idx[..., None].expand(-1, -1, d), v)


def social_tensor(
    enc: torch.Tensor, rel: torch.Tensor, valid: torch.Tensor, lane_width_m: float = LANE_WIDTH_M
) -> torch.Tensor:
    """Neighbour encodings enc [B, N, D] at relative positions rel [B, N, 2] -> [B, D, 13, 3]."""
    idx, inside = lane_grid_index(rel, lane_width_m)
    grid = scatter_grid(enc, idx, valid & inside)
    return grid.reshape(len(enc), LON_CELLS, LANES, -1).permute(0, 3, 1, 2)


class ConvSocialPooling(nn.Module):
    """CS-LSTM's convolutional social pooling: 3x3 conv (64), 3x1 conv (16), 2x1 max-pool."""

    def __init__(self, in_channels: int = 64, conv1: int = 64, conv2: int = 16):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, conv1, 3)
        self.conv2 = nn.Conv2d(conv1, conv2, (3, 1))
        self.pool = nn.MaxPool2d((2, 1), padding=(1, 0))
        self.act = nn.LeakyReLU(0.1)
        self.out_dim = conv2 * ((LON_CELLS - 4) // 2 + 1)  # 16 * 5 = 80

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        """grid [B, C, 13, 3] -> [B, out_dim]."""
        return self.pool(self.act(self.conv2(self.act(self.conv1(grid))))).flatten(1)
