"""What every trained model offers the harness (training, evaluation, benchmark, API).

A model is an nn.Module with:

- `Options`: a dataclass of its hyperparameters (defaults from its paper);
- `__init__(options, stats, protocol)`: stats are the training split's z-score
  statistics, protocol the prepared data's `Protocol`;
- `setup_training(train_split, seed)`: anything fitted on the training split before
  training (called once, never for a loaded checkpoint);
- `training_loss(batch, epoch) -> dict` with "loss" and further values to log
  (None for a batch with nothing to learn from: the step is skipped);
- `make_loader(split, batch_size, training, ...)` and `prediction_set(split)`: how
  batches are served (GRANP with scene context adds each scene's context to them);
- `predict(batch)`: a prediction with `.mean` [B, T, 2] (metres, travel frame),
  `.nll(y)` and `.inside(y)` (see granp.metrics.trajectory).

State beyond parameters and buffers (e.g. GRANP's context set) travels in the
checkpoint through nn.Module's get_extra_state / set_extra_state.
"""

from __future__ import annotations

import torch
from torch import nn


class TrajectoryModel(nn.Module):
    Options: type

    def register_history_stats(self, stats: dict) -> None:
        """The training split's history z-score statistics as buffers, so they travel in the checkpoint."""
        for name in ("hist_mean", "hist_std"):
            self.register_buffer(name, torch.tensor(stats[name], dtype=torch.float32))

    def loader_batch_size(self, batch_size: int) -> int:
        """Samples per training batch from the loader, for `batch_size` targets."""
        return batch_size

    def setup_training(self, train_split, seed: int) -> None:
        pass

    def make_loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = False):  # fmt: skip
        """Batches of `split`: shuffled with `seed` for training, in order otherwise."""
        from granp.datasets.prepared import make_loader

        return make_loader(split, batch_size, training, seed, num_workers, drop_last)

    def prediction_set(self, split):
        """A set whose `[indices]` are batches `predict` accepts."""
        return split

    def training_loss(self, batch: dict, epoch: int) -> dict:
        raise NotImplementedError

    def predict(self, batch: dict):
        raise NotImplementedError
