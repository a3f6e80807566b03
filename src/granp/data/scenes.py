"""Scene context: the causal context set of a scene (recording, driving direction, 5 Hz step t).

A context pair is a *window* of one vehicle of the same recording and direction: its
3 s history up to a reference step k < t and its 5 s future after k, in the travel
frame relative to its own position at k. Reference steps are t - s, t - 2s, ... back to
`window_s` seconds before t. Future steps after t are masked (zeroed, `ctx_fut_mask`
false): they were not observed when predicting at t, so no state in a context is later
than t. Each window also carries its reference point (lon, lat at k, and k) so the
model can place it relative to each target of the scene after encoding it once.

Which vehicles may give windows is the caller's rule: training passes the rows of
training-split vehicles only; evaluation passes every row (the observed past an
online predictor also has).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from granp.core.protocol import Protocol
from granp.data.prepared import SampleSet


@dataclass(frozen=True)
class SceneOptions:
    window_s: float = 10.0  # how far back reference steps reach
    ref_every_s: float = 2.0  # spacing of reference steps
    max_pairs: int = 256  # windows per scene at most (evenly thinned beyond)

    def ref_offsets(self, rate_hz: int) -> np.ndarray:
        step = max(int(round(self.ref_every_s * rate_hz)), 1)
        return np.arange(step, int(round(self.window_s * rate_hz)) + 1, step)


def split_vehicle_rows(split: SampleSet) -> np.ndarray:
    """Boolean mask over frame rows: the rows of vehicles that have a sample in `split`."""
    fr = split.frames
    firsts = np.unique(fr["first_row"][split.s["row"]])
    mark = np.zeros(len(fr["k"]) + 1, np.int64)
    np.add.at(mark, firsts, 1)
    np.add.at(mark, fr["last_row"][firsts] + 1, -1)
    return np.cumsum(mark)[:-1] > 0


class SceneIndex:
    """Frame rows that can serve as window reference points, sorted by (recording, direction, k)."""

    def __init__(self, frames: dict, proto: Protocol, options: SceneOptions, allowed: np.ndarray | None = None):
        self.frames, self.proto, self.options = frames, proto, options
        rows = np.arange(len(frames["k"]))
        k = frames["k"].astype(np.int64)
        self.kmin, self.kspan = int(k.min()), int(k.max() - k.min() + 1)
        ok = (rows - frames["first_row"] >= proto.hist_steps - 1) & (rows < frames["last_row"])
        if allowed is not None:
            ok &= allowed
        cand = rows[ok]
        key = self.key(frames["recording"][cand], frames["direction"][cand], k[cand])
        order = np.argsort(key, kind="stable")
        self.rows, self.keys = cand[order], key[order]

    def key(self, rec, direction, k) -> np.ndarray:
        return (np.asarray(rec, np.int64) * 4 + np.asarray(direction, np.int64)) * self.kspan + (
            np.asarray(k, np.int64) - self.kmin
        )

    def windows(self, scenes: np.ndarray) -> dict[str, torch.Tensor]:
        """Context windows of scenes [S, 3] (recording, direction, t), padded to [S, M, ...]."""
        fr, proto, o = self.frames, self.proto, self.options
        s_count = len(scenes)
        offs = o.ref_offsets(proto.rate_hz)
        ref = scenes[:, 2:3].astype(np.int64) - offs[None, :]  # [S, R]
        q = self.key(scenes[:, :1], scenes[:, 1:2], ref)
        lo = np.searchsorted(self.keys, q, side="left")
        hi = np.where(ref >= self.kmin, np.searchsorted(self.keys, q, side="right"), lo)
        n = (hi - lo).ravel()
        owner = np.repeat(np.repeat(np.arange(s_count), len(offs)), n)
        pos = np.repeat(lo.ravel(), n) + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        rows = self.rows[pos]
        count = np.bincount(owner, minlength=s_count)
        rank = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
        # Beyond max_pairs, keep evenly spaced windows (over vehicles and reference steps).
        c = count[owner]
        cap = o.max_pairs
        i = -((-rank * cap) // c)
        keep = (c <= cap) | ((i < cap) & ((i * c) // cap == rank))
        rows, owner = rows[keep], owner[keep]
        count = np.bincount(owner, minlength=s_count)
        slot = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
        m = max(int(count.max()) if s_count else 0, 1)

        h = np.arange(-(proto.hist_steps - 1), 1)
        j = np.arange(1, proto.fut_steps + 1)
        ref_lat, ref_lon = fr["lat"][rows][:, None], fr["lon"][rows][:, None]
        hr = rows[:, None] + h
        hist = np.stack([fr["lat"][hr] - ref_lat, fr["lon"][hr] - ref_lon, fr["speed"][hr], fr["acc"][hr]], -1)
        last = fr["last_row"][rows][:, None]
        t = scenes[owner, 2][:, None].astype(np.int64)
        seen = (fr["k"][rows][:, None].astype(np.int64) + j <= t) & (rows[:, None] + j <= last)
        frow = np.minimum(rows[:, None] + j, last)
        fut = np.stack([fr["lat"][frow] - ref_lat, fr["lon"][frow] - ref_lon], -1) * seen[..., None]

        def pad(values: np.ndarray, fill=0) -> torch.Tensor:
            out = np.full((s_count, m, *values.shape[1:]), fill, dtype=values.dtype)
            out[owner, slot] = values
            return torch.from_numpy(out)

        point = np.stack([fr["lon"][rows], fr["lat"][rows], fr["k"][rows].astype(np.float32)], -1)
        return {
            "ctx_hist": pad(hist.astype(np.float32)),
            "ctx_fut": pad(fut.astype(np.float32)),
            "ctx_fut_mask": pad(seen),
            "ctx_point": pad(point.astype(np.float32)),
            "ctx_mask": pad(np.ones(len(rows), bool), False),
            "ctx_vehicle": pad(fr["vehicle"][rows].astype(np.int64), -1),
            "ctx_row": pad(rows.astype(np.int64), -1),
        }


def scene_keys(split: SampleSet) -> np.ndarray:
    """Per sample its scene (recording, direction, k) [N, 3]."""
    fr, rows = split.frames, split.s["row"]
    return np.stack([fr["recording"][rows], fr["direction"][rows], fr["k"][rows]], -1).astype(np.int64)


class SplitView(torch.utils.data.Dataset):
    """A split with more per batch: `len` and every attribute (proto, frames, s, name, find) are the
    split's, so a view stands in for it wherever a split is read; subclasses add to `__getitem__`."""

    split: SampleSet

    def __len__(self) -> int:
        return len(self.split)

    def __getattr__(self, name: str):
        if name == "split":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.split, name)


class SceneSet(SplitView):
    """Target batches with their scenes' context: `ds[indices]` -> batch dict.

    Every target gets `scene` (its scene's position in the batch), `scene_slot` (its
    position among the scene's targets) and `point` (lon, lat, k at t); the windows
    are [S, M, ...] (see SceneIndex.windows). `shift_steps` takes each scene's context
    from the same recording and direction that many steps earlier (later where the
    recording does not reach back so far): the context ablation.
    """

    def __init__(self, split: SampleSet, index: SceneIndex, shift_steps: int = 0):
        self.split, self.index, self.shift = split, index, shift_steps
        self.keys = scene_keys(split)

    def __getitem__(self, idx) -> dict[str, torch.Tensor]:
        idx = np.asarray(idx)
        batch = self.split.batch(idx)
        scenes, inverse = np.unique(self.keys[idx], axis=0, return_inverse=True)
        inverse = inverse.ravel()
        order = np.argsort(inverse, kind="stable")
        count = np.bincount(inverse, minlength=len(scenes))
        slot = np.empty(len(idx), np.int64)
        slot[order] = np.arange(len(idx)) - np.repeat(np.cumsum(count) - count, count)
        fr, rows = self.split.frames, self.split.s["row"][idx]
        batch["scene"] = torch.from_numpy(inverse.astype(np.int64))
        batch["scene_slot"] = torch.from_numpy(slot)
        batch["point"] = torch.from_numpy(
            np.stack([fr["lon"][rows], fr["lat"][rows], fr["k"][rows].astype(np.float32)], -1).astype(np.float32)
        )
        batch["scene_key"] = torch.from_numpy(scenes)
        source = scenes.copy()
        if self.shift:
            reach = self.index.options.ref_offsets(self.split.proto.rate_hz).max()
            back = source[:, 2] - self.shift
            source[:, 2] = np.where(back - reach >= self.index.kmin, back, source[:, 2] + self.shift)
        batch.update(self.index.windows(source))
        return batch


class SceneBatches(torch.utils.data.Sampler):
    """Batches of whole scenes (evaluation, in order) or of scene chunks of at most `per_scene` targets
    (training: `batches(epoch)` shuffles with (seed, epoch) alone, as a ResumableLoader needs)."""

    def __init__(self, keys: np.ndarray, batch_size: int, per_scene: int | None = None, seed: int | None = None):
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        order = np.argsort(inverse, kind="stable")
        bounds = np.flatnonzero(np.r_[True, np.diff(inverse[order]) != 0, True])
        self.scenes = [order[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        self.batch_size, self.per_scene, self.seed = batch_size, per_scene, seed
        # Packing shuffled chunks gives an epoch a few batches more or less: every epoch serves epoch 0's count.
        self._len = len(self._pack(self._units(0)))

    def _units(self, epoch: int) -> list[np.ndarray]:
        if self.seed is None:
            return self.scenes
        rng = np.random.default_rng([self.seed, epoch])
        units = []
        for s in self.scenes:
            s = rng.permutation(s)
            units.extend(s[i : i + self.per_scene] for i in range(0, len(s), self.per_scene))
        return [units[i] for i in rng.permutation(len(units))]

    def _pack(self, units) -> list[np.ndarray]:
        out, batch, n = [], [], 0
        for u in units:
            if n and n + len(u) > self.batch_size:
                out.append(np.concatenate(batch))
                batch, n = [], 0
            batch.append(u)
            n += len(u)
        if batch:
            out.append(np.concatenate(batch))
        return out

    def batches(self, epoch: int) -> list[np.ndarray]:
        return self._pack(self._units(epoch))[: self._len]

    def __len__(self) -> int:
        return self._len

    def __iter__(self):
        yield from self.batches(0)
