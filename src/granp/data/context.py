"""Where GRANP's context set comes from (option `context`): built by the harness, passed into the model.

A context source decides which batches the model sees and what context each batch
carries; the model only encodes what a batch holds. Three sources:

- `PaperContext` (`paper`): random training pairs, as the paper reads it. A training
  batch's first `context_size` samples are the context of the rest; validation,
  evaluation and the API use a fixed set drawn from the training split at training
  time (stored in the checkpoint).
- `SceneContext` (`scene`): the causal windows of each target's own scene
  (granp.data.scenes); training windows from training vehicles only.
- `SimilarContext` (`similar`): each target's k training pairs nearest to its history,
  from a fixed bank of training pairs drawn at training time (stored in the
  checkpoint), laid out as windows so the model reads them as it reads a scene (one
  "scene" per target).

Each source: `fit(train_split, seed)` fits what it needs on the training split;
`state()` / `load_state()` is what travels in the checkpoint; `loader(...)` serves
training or evaluation batches; `prediction_set(split, ablation)` is a set whose
`[indices]` are batches with their context (`ablation == "context"`: each target's
context from another scene, see GRANP.set_ablation).
"""

from __future__ import annotations

import numpy as np
import torch

from granp.core.errors import GranpError
from granp.data.loaders import ContextSampler, EpochShuffle, ResumableLoader, identity_collate, make_loader
from granp.data.prepared import SampleSet, gather_target
from granp.data.scenes import SceneBatches, SceneIndex, SceneOptions, SceneSet, SplitView, split_vehicle_rows

CONTEXTS = ("paper", "scene", "similar")
ABLATION_SHIFT_S = 60.0  # the context ablation takes each scene's context from this far away in time


def context_source(options, protocol):
    """The source GRANP's `options.context` names (options: GranpOptions)."""
    sources = {"paper": PaperContext, "scene": SceneContext, "similar": SimilarContext}
    if options.context not in sources:
        raise GranpError(f"option context: '{options.context}' is not one of {', '.join(CONTEXTS)}")
    return sources[options.context](options, protocol)


class PaperContext:
    name = "paper"

    def __init__(self, options, protocol):
        self.context_size, self.eval_size = options.context_size, options.eval_context_size
        self.pairs: dict | None = None  # the stored set: training-split pairs drawn with the run's seed

    def training_batch_size(self, batch_size: int) -> int:
        return batch_size + self.context_size

    def fit(self, train_split, seed: int) -> None:
        self.pairs = self.draw(train_split, seed)

    def draw(self, train_split, seed: int) -> dict:
        """`eval_context_size` pairs of the training split (another seed, another set: the ablations)."""
        return ContextSampler(train_split, self.eval_size, seed).draw()

    def state(self) -> dict:
        return {"eval_context": self.pairs}

    def load_state(self, state: dict) -> None:
        self.pairs = state.get("eval_context")

    def loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
               drop_last: bool = False, ablation: str | None = None):  # fmt: skip
        return make_loader(split, batch_size, training, seed, num_workers, drop_last)

    def prediction_set(self, split, ablation: str | None = None):
        return split


class SceneContext:
    name = "scene"

    def __init__(self, options, protocol):
        self.options = SceneOptions(options.scene_window_s, options.scene_ref_every_s, options.scene_max_pairs)
        self.targets_per_scene, self.rate_hz = options.scene_targets, protocol.rate_hz

    def training_batch_size(self, batch_size: int) -> int:
        return batch_size

    def fit(self, train_split, seed: int) -> None:
        pass

    def state(self) -> dict:
        return {"eval_context": None}

    def load_state(self, state: dict) -> None:
        pass

    def loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
               drop_last: bool = False, ablation: str | None = None):  # fmt: skip
        """Training: batches of scene chunks whose windows come from training vehicles only; else whole
        scenes in order. Scene batches vary in size (whole scene chunks): no drop_last."""
        if training:
            index = SceneIndex(split.frames, split.proto, self.options, allowed=split_vehicle_rows(split))
            ds = SceneSet(split, index)
            return ResumableLoader(ds, SceneBatches(ds.keys, batch_size, self.targets_per_scene, seed), num_workers)
        ds = self.prediction_set(split, ablation)
        return torch.utils.data.DataLoader(ds, sampler=SceneBatches(ds.keys, batch_size), batch_size=None,
                                           collate_fn=identity_collate, num_workers=num_workers)  # fmt: skip

    def prediction_set(self, split, ablation: str | None = None):
        """Windows of any vehicle of the scene (the observed past an online predictor has), none after t."""
        if isinstance(split, SceneSet):
            return split
        shift = int(round(ABLATION_SHIFT_S * self.rate_hz)) if ablation == "context" else 0
        return SceneSet(split, SceneIndex(split.frames, split.proto, self.options), shift)


class SimilarContext:
    """The k training pairs nearest to a target's history, from a bank of training pairs.

    Metric: Euclidean on the history at steps -3, -2, -1, 0 s (lat, lon relative to the
    target at t, speed, acceleration), each feature z-scored over the bank. Excluded:
    pairs of the target's own vehicle (its own future) and pairs of its recording whose
    future ends after t (no state after t).
    """

    name = "similar"
    STEPS = (0, 5, 10, 15)  # history steps of the metric (3 s, 2 s, 1 s before t, and t)

    def __init__(self, options, protocol):
        self.k, self.bank_size, self.fut_steps = options.similar_k, options.similar_bank, protocol.fut_steps
        self.bank: dict | None = None

    def training_batch_size(self, batch_size: int) -> int:
        return batch_size

    def fit(self, train_split, seed: int) -> None:
        if train_split.name != "train":
            raise GranpError(f"similar context: the bank must come from the training split, not '{train_split.name}'")
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(len(train_split), size=min(self.bank_size, len(train_split)), replace=False))
        rows = train_split.s["row"][idx]
        fr = train_split.frames
        hist, fut = gather_target(fr, rows, train_split.proto)
        self.bank = {
            "hist": torch.from_numpy(hist),
            "fut": torch.from_numpy(fut),
            "recording": torch.from_numpy(fr["recording"][rows].astype(np.int64)),
            "vehicle": torch.from_numpy(fr["vehicle"][rows].astype(np.int64)),
            "k": torch.from_numpy(fr["k"][rows].astype(np.int64)),
        }
        self._index = None

    def state(self) -> dict:
        return {"eval_context": None, "similar_bank": self.bank}

    def load_state(self, state: dict) -> None:
        self.bank, self._index = state.get("similar_bank"), None

    def features(self, hist: torch.Tensor) -> torch.Tensor:
        return hist[:, list(self.STEPS)].reshape(len(hist), -1)

    def index(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The bank's normalised features, and the feature mean and scale."""
        if self.bank is None:
            raise GranpError("similar context: no bank of training pairs (call setup_training or load a checkpoint)")
        if getattr(self, "_index", None) is None:
            f = self.features(self.bank["hist"])
            mean, scale = f.mean(0), f.std(0).clamp_min(1e-3)
            self._index = ((f - mean) / scale, mean, scale)
        return self._index

    def nearest(self, hist: torch.Tensor, recording: torch.Tensor, vehicle: torch.Tensor, k_t: torch.Tensor):
        """Bank positions [B, k] of each target's nearest allowed pairs, and whether each is real."""
        bank_f, mean, scale = self.index()
        d = torch.cdist((self.features(hist) - mean) / scale, bank_f)  # [B, N]
        b = self.bank
        same_rec = b["recording"][None] == recording[:, None]
        banned = same_rec & ((b["vehicle"][None] == vehicle[:, None]) | (b["k"][None] + self.fut_steps > k_t[:, None]))
        d = d.masked_fill(banned, float("inf"))
        dist, pos = torch.topk(d, min(self.k, d.shape[1]), dim=1, largest=False)
        return pos, torch.isfinite(dist)

    def loader(self, split, batch_size: int, training: bool, seed: int = 0, num_workers: int = 0,
               drop_last: bool = False, ablation: str | None = None):  # fmt: skip
        ds = self.prediction_set(split, None if training else ablation)
        if training:
            return ResumableLoader(ds, EpochShuffle(len(ds), batch_size, seed, drop_last), num_workers)
        sampler = torch.utils.data.BatchSampler(torch.utils.data.SequentialSampler(ds), batch_size, drop_last)
        return torch.utils.data.DataLoader(
            ds, sampler=sampler, batch_size=None, collate_fn=identity_collate, num_workers=num_workers
        )

    def prediction_set(self, split, ablation: str | None = None):
        if isinstance(split, SimilarSet):
            return split
        return SimilarSet(split, self, shift=ablation == "context")


class SimilarSet(SplitView):
    """Batches whose targets each carry their nearest bank pairs as a one-target scene ([B, k, ...] windows).
    `shift`: each target gets the neighbours of the target half a batch away (the context ablation)."""

    def __init__(self, split: SampleSet, source: SimilarContext, shift: bool = False):
        self.split, self.source, self.shift = split, source, shift

    def __getitem__(self, idx) -> dict[str, torch.Tensor]:
        idx = np.asarray(idx)
        batch = self.split.batch(idx)
        n = len(idx)
        k_t = torch.from_numpy(self.split.frames["k"][self.split.s["row"][idx]].astype(np.int64))
        # The ablation looks up another target's neighbours, with this target's exclusions.
        query = batch["hist"].roll(n // 2, 0) if self.shift else batch["hist"]
        pos, valid = self.source.nearest(query, batch["recording"], batch["vehicle"], k_t)
        bank = self.source.bank
        m = pos.shape[1]
        batch.update({
            "scene": torch.arange(n),
            "scene_slot": torch.zeros(n, dtype=torch.long),
            "scene_key": torch.stack([batch["recording"], batch["vehicle"], k_t], -1),
            "point": torch.zeros(n, 3),
            "ctx_hist": bank["hist"][pos] * valid[..., None, None],
            "ctx_fut": bank["fut"][pos] * valid[..., None, None],
            "ctx_fut_mask": valid[..., None].expand(n, m, self.source.fut_steps).clone(),
            "ctx_point": torch.zeros(n, m, 3),
            "ctx_mask": valid,
            "ctx_vehicle": torch.full((n, m), -1),  # never the target's own vehicle (excluded above)
            "ctx_bank": torch.where(valid, pos, -1),
        })  # fmt: skip
        return batch
