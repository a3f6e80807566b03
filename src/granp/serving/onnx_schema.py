"""The ONNX file's interface: its inputs (a subset of granp.core.batch.MODEL_INPUTS, the ones the model
reads, in that order), its outputs, and made-up batches of every input's shape to trace and check with.

Every size named (B, N, S, M) is free in the file; H and F are the protocol's.
"""

from __future__ import annotations

from granp.core.batch import MODEL_INPUTS as INPUTS

OUTPUTS = {
    "mean_m": (
        ("B", "F", 2),
        "float32",
        "predicted position (lat, lon) per future step, metres, relative to the target at t",
    ),
    "sigma_m": (("B", "F", 2), "float32", "standard deviation of lat and lon per future step, metres"),
    "rho": (("B", "F"), "float32", "correlation of lat and lon per future step"),
}
# A model that predicts a mixture (CS-LSTM, PiP: K = 6 manoeuvres, 3 lateral x 2 longitudinal) exports its
# parameters instead; its point prediction is the mean of the most probable component.
MIXTURE_OUTPUTS = {
    "weights": (
        ("B", "K"),
        "float32",
        "mixture: each component's probability (the manoeuvre probabilities), summing to one over K",
    ),
    "mean_m": (("B", "K", "F", 2), "float32", "mixture: each component's mean position (lat, lon), metres"),
    "sigma_m": (("B", "K", "F", 2), "float32", "mixture: each component's standard deviation of lat and lon"),
    "rho": (("B", "K", "F"), "float32", "mixture: each component's correlation of lat and lon"),
}


def output_values(pred) -> tuple:
    """A prediction's parameters in the file's output order: OUTPUTS for a Gaussian, MIXTURE_OUTPUTS for a
    GaussianMixture."""
    if hasattr(pred, "components"):
        return pred.weights, pred.components.mean, pred.components.sigma, pred.components.rho
    return pred.mean, pred.sigma, pred.rho


# Example sizes for tracing: all different from each other and from the fixed sizes, so no size is
# mistaken for another (torch.export would tie equal sizes together).
TRACE_SIZES = {"B": 7, "N": 5, "S": 3, "M": 9}
CHECK_SIZES = {"B": 11, "N": 8, "S": 4, "M": 13}


def example_batch(protocol, sizes: dict, seed: int = 0) -> dict:
    """Random tensors with every input's shape and type (a check of the file, not real traffic)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    fixed = {"H": protocol.hist_steps, "F": protocol.fut_steps, "N+1": sizes["N"] + 1}
    batch = {}
    for name, (shape, dtype, _) in INPUTS.items():
        dims = [d if isinstance(d, int) else fixed.get(d, sizes.get(d)) for d in shape]
        if None in dims:  # sized by the model (S-GAN's noise): the export adds it
            continue
        if dtype == "bool":
            batch[name] = torch.rand(dims, generator=g) > 0.2
        elif dtype == "int64":
            batch[name] = torch.randint(0, 1000, dims, generator=g)
        else:
            batch[name] = torch.randn(dims, generator=g)
    # As a prepared batch lays them out: the used slots first, nothing where a slot is empty.
    batch["nbr_mask"] = _prefix(sizes["B"], sizes["N"], g)
    batch["ctx_mask"] = _prefix(sizes["S"], sizes["M"], g)
    batch["nbr_hist"] *= batch["nbr_mask"][..., None, None]
    node = torch.cat([torch.ones(sizes["B"], 1, dtype=torch.bool), batch["nbr_mask"]], 1)
    batch["adj"] = batch["adj"].abs().clamp(max=1.0) * (node[:, None, :, None] & node[:, None, None, :])
    cells = torch.tensor([protocol.grid_cells_lon, protocol.grid_cells_lat])
    batch["nbr_cell"] = batch["nbr_cell"] % cells
    batch["ego_cell"] = batch["ego_cell"] % cells
    batch["ego_slot"] = batch["ego_slot"] % sizes["N"]
    batch["scene"] = torch.arange(sizes["B"]) % sizes["S"]  # every scene has a target
    return batch


def _prefix(rows: int, slots: int, g):
    """[rows, slots] masks whose first 1..slots entries are set."""
    import torch

    used = torch.randint(1, slots + 1, (rows, 1), generator=g)
    return torch.arange(slots)[None] < used
