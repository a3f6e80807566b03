"""Lightning data module over a prepared dataset folder.

With `model` set, its `make_loader` serves the batches (GRANP with scene context adds
each scene's context); without, plain sample batches. Under several processes (DDP)
each process serves its own share of every loader (loaders.shard_loader: training
batches of the (seed, epoch) order dealt round, evaluation batches without padding),
so the Trainer must not add a DistributedSampler: `use_distributed_sampler=False`.
"""

from __future__ import annotations

from pathlib import Path

import lightning

from granp.core.protocol import SPLITS, Protocol
from granp.data.loaders import make_loader, shard_loader
from granp.data.prepared import PreparedData


class PreparedDataModule(lightning.LightningDataModule):
    """Lightning data module over a prepared dataset folder; `trainer.predict` predicts `predict_split`."""

    def __init__(self, root: str | Path, batch_size: int = 128, seed: int = 0, num_workers: int = 0,
                 expect_protocol: Protocol | None = None, drop_last: bool = False, predict_split: str = "test"):  # fmt: skip
        super().__init__()
        self.drop_last, self.predict_split = drop_last, predict_split
        self.root, self.batch_size, self.seed, self.num_workers = Path(root), batch_size, seed, num_workers
        self.expect_protocol = expect_protocol
        self.data: PreparedData | None = None
        self.model = None

    def setup(self, stage: str | None = None) -> None:
        if self.data is None:
            self.data = PreparedData(self.root, self.expect_protocol)
            self.splits = {name: self.data.split(name) for name in SPLITS}

    def _loader(self, name: str, training: bool):
        split, drop_last = self.splits[name], training and self.drop_last
        if self.model is None:
            loader = make_loader(split, self.batch_size, training, self.seed, self.num_workers, drop_last)
        else:
            loader = self.model.make_loader(split, self.batch_size, training, self.seed, self.num_workers, drop_last)
        if self.trainer is None:
            return loader
        return shard_loader(loader, self.trainer.global_rank, self.trainer.world_size)

    def train_dataloader(self):
        return self._loader("train", True)

    def val_dataloader(self):
        return self._loader("val", False)

    def test_dataloader(self):
        return self._loader("test", False)

    def predict_dataloader(self):
        return self._loader(self.predict_split, False)
