"""Data loaders over a prepared split: shuffled per epoch with the seed, resumable mid-epoch, sharded over processes."""

from __future__ import annotations

import itertools

import numpy as np
import torch

from granp.core.errors import GranpError
from granp.data.prepared import PreparedSplit


class ContextSampler:
    """Draws context pairs (history, future) for the neural process, from the training split only."""

    def __init__(self, train: PreparedSplit, size: int, seed: int):
        if train.name != "train":
            raise GranpError(f"context pairs must come from the training split, not '{train.name}'")
        if len(train) == 0:
            raise GranpError("the training split is empty: no context pairs to draw")
        self.train, self.size = train, size
        self.rng = np.random.default_rng(seed)

    def draw(self) -> dict[str, torch.Tensor]:
        idx = self.rng.choice(len(self.train), size=min(self.size, len(self.train)), replace=False)
        return self.train.batch(np.sort(idx))


def identity_collate(batch):
    return batch


def make_loader(split: PreparedSplit, batch_size: int, shuffle: bool, seed: int = 0, num_workers: int = 0,
                drop_last: bool = False):  # fmt: skip
    """Shuffled batches (a ResumableLoader over EpochShuffle) or batches in order."""
    if shuffle:
        return ResumableLoader(split, EpochShuffle(len(split), batch_size, seed, drop_last), num_workers)
    sampler = torch.utils.data.BatchSampler(torch.utils.data.SequentialSampler(split), batch_size, drop_last)
    return torch.utils.data.DataLoader(
        split, sampler=sampler, batch_size=None, collate_fn=identity_collate, num_workers=num_workers
    )


class EpochShuffle:
    """Batch order of one epoch: a permutation that is a function of (seed, epoch) alone."""

    def __init__(self, n: int, batch_size: int, seed: int, drop_last: bool):
        self.n, self.batch_size, self.seed, self.drop_last = n, batch_size, seed, drop_last

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def batches(self, epoch: int) -> list[np.ndarray]:
        perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        return [perm[i * self.batch_size : (i + 1) * self.batch_size] for i in range(len(self))]


class _EpochSampler(torch.utils.data.Sampler):
    """Serves this process's share of `order.batches(epoch)` from batch `skip` on; Lightning sets the epoch
    (set_epoch). Of `world` processes, process `rank` takes every world-th batch from batch `rank`, and each
    the same number (len(order) // world), so the processes step together and one state resumes them all."""

    def __init__(self, order):
        self.order, self.epoch, self.skip = order, 0, 0
        self.rank, self.world = 0, 1

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch, self.skip = epoch, 0

    def __len__(self) -> int:
        return len(self.order) // self.world

    def __iter__(self):
        skip, self.skip = self.skip, 0
        yield from self.order.batches(self.epoch)[self.rank :: self.world][skip : len(self)]


class ResumableLoader(torch.utils.data.DataLoader):
    """A training loader whose whole state is (epoch, batches served): Lightning stores it in
    each checkpoint (state_dict) and a resumed run continues mid-epoch with the very batches
    an uninterrupted run would have seen. `order` is any object with `__len__` and
    `batches(epoch)` that depends on its seed and the epoch only."""

    def __init__(self, dataset, order, num_workers: int = 0):
        self.order_sampler = _EpochSampler(order)
        self.served = 0
        # Its own generator: creating an iterator then draws no number from the global RNG.
        super().__init__(dataset, sampler=self.order_sampler, batch_size=None, collate_fn=identity_collate,
                         num_workers=num_workers, generator=torch.Generator().manual_seed(0))  # fmt: skip

    def __iter__(self):
        self.served = self.order_sampler.skip
        for batch in super().__iter__():
            self.served += 1
            yield batch

    def state_dict(self) -> dict:
        return {"epoch": self.order_sampler.epoch, "served": self.served}

    def load_state_dict(self, state: dict) -> None:
        self.order_sampler.epoch, self.order_sampler.skip = int(state["epoch"]), int(state["served"])
        self.served = self.order_sampler.skip

    def shard(self, rank: int, world: int) -> ResumableLoader:
        """Serve process `rank`'s share of every epoch (of `world` processes; see _EpochSampler)."""
        if len(self.order_sampler.order) < world:
            raise GranpError(f"{len(self.order_sampler.order)} training batches per epoch for {world} processes: "
                             "every process needs one; use a smaller batch or fewer devices")  # fmt: skip
        self.order_sampler.rank, self.order_sampler.world = rank, world
        return self


class BatchShard(torch.utils.data.Sampler):
    """Process `rank`'s share of the batches of `batches` (a sampler that yields batches): every world-th
    from batch `rank`. Nothing is padded or repeated, so metrics gathered over the processes count every
    sample once."""

    def __init__(self, batches, rank: int, world: int):
        self.batches, self.rank, self.world = batches, rank, world

    def __len__(self) -> int:
        return len(range(self.rank, len(self.batches), self.world))

    def __iter__(self):
        yield from itertools.islice(self.batches, self.rank, None, self.world)


def shard_loader(loader, rank: int, world: int):
    """This process's share of a loader from `make_loader` or a model's `make_loader` (training: a
    ResumableLoader; evaluation: a DataLoader whose sampler yields batches), `world` processes in all."""
    if world == 1:
        return loader
    if isinstance(loader, ResumableLoader):
        return loader.shard(rank, world)
    if len(loader.sampler) < world:
        raise GranpError(f"{len(loader.sampler)} evaluation batches of the {getattr(loader.dataset, 'name', '')} split "
                         f"for {world} processes: every process needs one; use a smaller batch or fewer devices")  # fmt: skip
    return torch.utils.data.DataLoader(loader.dataset, sampler=BatchShard(loader.sampler, rank, world), batch_size=None,
                                       collate_fn=loader.collate_fn, num_workers=loader.num_workers)  # fmt: skip
