"""The one definition of a batch: every tensor the loaders give, the models read and the export takes.

A batch is a dict of tensors (`Batch`), built by granp.data.prepared.SampleSet.batch (the
target, its neighbours, labels and ids), granp.data.scenes.SceneSet and
granp.data.context (scene context), and granp.data.ego (PiP's ego). FIELDS says for each
key its shape, dtype and meaning: H = history steps (16), F = future steps (25), B targets,
N neighbour slots, S scenes, M context windows per scene, K samples. Positions are in the
travel frame (lat to the right of travel, lon along it), metres, relative to each target's
position at t unless said otherwise; speeds m/s, accelerations m/s^2.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypedDict

if TYPE_CHECKING:  # annotations only: importing the definition loads no torch
    from torch import Tensor

# What a model may read (the export's inputs, in this order): name -> (shape, dtype, meaning).
MODEL_INPUTS = {
    "hist": (
        ("B", "H", 4),
        "float32",
        "target history: lat, lon (m, relative to the target at t), speed (m/s), acc (m/s^2)",
    ),
    "nbr_hist": (
        ("B", "N", "H", 4),
        "float32",
        "neighbour histories, same features and frame; zero where nbr_mask is false",
    ),
    "nbr_step_mask": (("B", "N", "H"), "bool", "a neighbour has a recorded state at that history step"),
    "nbr_mask": (("B", "N"), "bool", "the neighbour slot is used (the used slots come first)"),
    "nbr_cell": (("B", "N", 2), "int64", "the neighbour's grid cell: longitudinal index, lateral index"),
    "adj": (("B", "H", "N+1", "N+1"), "float32", "RBF edge weights per history step, node 0 the target"),
    "scene": (("B",), "int64", "scene context: the target's scene, an index into the S scenes"),
    "point": (
        ("B", 3),
        "float32",
        "scene context: the target's lon, lat (m, absolute in the travel frame) and 5 Hz step k at t",
    ),
    "vehicle": (("B",), "int64", "scene context: the target's vehicle id"),
    "ctx_hist": (
        ("S", "M", "H", 4),
        "float32",
        "scene context: a window (a vehicle at a reference step before t): its history, relative to its position there",
    ),
    "ctx_fut": (
        ("S", "M", "F", 2),
        "float32",
        "scene context: the window's future after its reference step, same frame, zero where not observed by t",
    ),
    "ctx_fut_mask": (("S", "M", "F"), "bool", "scene context: the window's future step is observed (not after t)"),
    "ctx_mask": (("S", "M"), "bool", "scene context: the window slot is used (the used slots come first)"),
    "ctx_point": (
        ("S", "M", 3),
        "float32",
        "scene context: the window's lon, lat (m, absolute) and step k at its reference step",
    ),
    "ctx_vehicle": (("S", "M"), "int64", "scene context: the window's vehicle id"),
    "ego_fut": (
        ("B", "F", 2),
        "float32",
        "PiP: the ego vehicle's planned future (lat, lon, m, relative to the target at t); zero where no ego",
    ),
    "ego_mask": (("B",), "bool", "PiP: the sample has an ego vehicle"),
    "ego_cell": (("B", 2), "int64", "PiP: the ego's grid cell: longitudinal index, lateral index"),
    "ego_slot": (("B",), "int64", "PiP: the ego's index among the target's neighbour slots (0 where none)"),
    "noise": (
        ("K", "B", "Z"),
        "float32",
        "S-GAN: the generator's standard normal noise, K = eval_samples draws of Z = noise_dim per target "
        "(granp's predict: torch.randn((K, B, Z), generator=torch.Generator().manual_seed(sample_seed)))",
    ),
}
# What the loaders add for training, evaluation and bookkeeping; no model reads them to predict.
TARGETS_AND_IDS = {
    "fut": (("B", "F", 2), "float32", "the target's recorded future lat, lon (the prediction's truth)"),
    "lat_label": (("B",), "int64", "lateral manoeuvre of the future: 0 keep, 1 left, 2 right (CS-LSTM's classes)"),
    "lon_label": (("B",), "int64", "longitudinal manoeuvre of the future: 0 normal, 1 braking (CS-LSTM's classes)"),
    "recording": (("B",), "int64", "the target's recording id"),
    "frame": (("B",), "int64", "the recording's frame at t"),
    "index": (("B",), "int64", "the sample's index in its split"),
    "scene_slot": (("B",), "int64", "scene context: the target's index among its scene's targets"),
    "scene_key": (("S", 3), "int64", "scene context: each scene's recording, direction and 5 Hz step"),
    "ctx_row": (("S", "M"), "int64", "scene context: the window's row in the split's 5 Hz frames (-1 where unused)"),
    "ctx_bank": (("S", "M"), "int64", "similar context: the window's index in the training bank (-1 where unused)"),
}
FIELDS = {**MODEL_INPUTS, **TARGETS_AND_IDS}


class Batch(TypedDict, total=False):
    """A batch as the loaders give it; see FIELDS for each key's shape, dtype and meaning."""

    hist: Tensor
    nbr_hist: Tensor
    nbr_step_mask: Tensor
    nbr_mask: Tensor
    nbr_cell: Tensor
    adj: Tensor
    scene: Tensor
    point: Tensor
    vehicle: Tensor
    ctx_hist: Tensor
    ctx_fut: Tensor
    ctx_fut_mask: Tensor
    ctx_mask: Tensor
    ctx_point: Tensor
    ctx_vehicle: Tensor
    ego_fut: Tensor
    ego_mask: Tensor
    ego_cell: Tensor
    ego_slot: Tensor
    noise: Tensor
    fut: Tensor
    lat_label: Tensor
    lon_label: Tensor
    recording: Tensor
    frame: Tensor
    index: Tensor
    scene_slot: Tensor
    scene_key: Tensor
    ctx_row: Tensor
    ctx_bank: Tensor
