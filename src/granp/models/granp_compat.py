"""GRANP checkpoints and configs written by earlier versions, read as today's: the one place that knows them.

- `SAVED_BEFORE`: options whose key did not exist when a checkpoint was saved, with the value it used then.
  Saved options list every value in use, so a missing key means the checkpoint predates it.
- `upgrade_options`: `cv_prior: true | false`, the old name of `decoding` (cv_residual | absolute).
- `upgrade_state`: the state dict of checkpoints that kept the decoding's statistics on GRANP itself.
"""

from __future__ import annotations

from granp.core.errors import GranpError

# spread_from "h_z", scene_range_m 100 and prior_nll_weight 1 won on validation and became the defaults;
# a checkpoint without the key used the value here.
SAVED_BEFORE = {"modes": 1, "spread_from": "all", "scene_range_m": 300.0, "prior_nll_weight": 0.0}


def upgrade_options(values: dict) -> dict:
    """Options as configs and checkpoints from before `decoding` wrote them: `cv_prior: true` is
    `decoding: cv_residual`, `cv_prior: false` the paper's `decoding: absolute`."""
    if "cv_prior" not in values:
        return values
    values = dict(values)
    old = values.pop("cv_prior")
    if not isinstance(old, bool):
        raise GranpError(f"option 'cv_prior': expected bool, got {old!r}")
    if "decoding" in values:
        raise GranpError("option 'cv_prior' is the old name of 'decoding': give only 'decoding'")
    values["decoding"] = "cv_residual" if old else "absolute"
    return values


def upgrade_state(module, state_dict, prefix, *_):
    """Checkpoints from before `decoding` (option cv_prior) kept its statistics on GRANP itself:
    fut_mean, fut_std and residual_scale (the constant-velocity residual RMS, fitted whatever cv_prior)."""
    if prefix + "residual_scale" not in state_dict:
        return
    scale, d = state_dict.pop(prefix + "residual_scale"), prefix + "decoding."
    for name in ("fut_mean", "fut_std"):
        state_dict[d + name] = state_dict.pop(prefix + name)
    state_dict[d + "cv_scale"] = scale
    state_dict[d + "spread"] = scale if module.decoding.kind == "cv_residual" else module.decoding.spread.clone()
    for name in ("step_mean", "step_std", "per_step_mean"):  # decodings those checkpoints could not have
        state_dict[d + name] = getattr(module.decoding, name).clone()
