"""Lightning data module over a prepared dataset folder.

With `model` set, its `make_loader` serves the batches (GRANP with scene context adds
each scene's context); without, plain sample batches.
"""

from __future__ import annotations

from pathlib import Path

import lightning

from granp.datasets.prepared import PreparedData, make_loader
from granp.datasets.protocol import SPLITS, Protocol


class PreparedDataModule(lightning.LightningDataModule):
    """Lightning data module over a prepared dataset folder."""

    def __init__(self, root: str | Path, batch_size: int = 128, seed: int = 0, num_workers: int = 0,
                 expect_protocol: Protocol | None = None, drop_last: bool = False):  # fmt: skip
        super().__init__()
        self.drop_last = drop_last
        self.root, self.batch_size, self.seed, self.num_workers = Path(root), batch_size, seed, num_workers
        self.expect_protocol = expect_protocol
        self.data: PreparedData | None = None
        self.model = None

    def setup(self, stage: str | None = None) -> None:
        if self.data is None:
            self.data = PreparedData(self.root, self.expect_protocol)
            self.splits = {name: self.data.split(name) for name in SPLITS}

    def _loader(self, name: str, training: bool):
        split = self.splits[name]
        if self.model is None:
            return make_loader(split, self.batch_size, training, self.seed, self.num_workers, training and self.drop_last)
        return self.model.make_loader(split, self.batch_size, training, self.seed, self.num_workers, training and self.drop_last)

    def train_dataloader(self):
        return self._loader("train", True)

    def val_dataloader(self):
        return self._loader("val", False)

    def test_dataloader(self):
        return self._loader("test", False)
