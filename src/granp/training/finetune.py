"""`granp train --init CKPT`: start a run from a checkpoint's weights (fine-tuning).

What is kept from the checkpoint, and why:

- the model kind and its options (the architecture the weights belong to);
- every parameter and buffer, through Lightning's generic state dict (models need not
  know about fine-tuning), including the normalisation statistics: the weights were
  learned on inputs z-scored with the old training split's statistics, and
  re-estimating them would move every input the first layers see;
- the protocol (sample rate, history and future lengths, grid): the data must have
  been prepared with the same options, else the weights do not fit its tensors.

What is fitted again on the new training split, and why: whatever the model's own
`setup_training` hook fits there, after the weights are loaded (GRANP: the
constant-velocity residual scale its offsets are decoded in, so its spread starts
at the new data's size, and its stored context set, which must come from the data
the model is used on and from the training split only). The optimiser starts
fresh (Adam's moments belong to the old loss surface) at the run's learning rate,
and epochs count from 0. Training options (lr, batch size, budget, seed) are this
run's, and so are the weights of the loss's terms (RUN_OPTIONS): they shape how the
weights move from here, not what they are.
"""

from __future__ import annotations

from pathlib import Path

from granp.core.errors import GranpError
from granp.core.protocol import Protocol
from granp.data.prepared import check_protocol
from granp.models.registry import canonical_name, saved_options
from granp.training.checkpoints import read_checkpoint
from granp.training.config import TrainConfig

RUN_OPTIONS = ("kl_weight", "prior_nll_weight")


def init_config(cfg: TrainConfig, ckpt_path: str | Path) -> TrainConfig:
    """`cfg` with the checkpoint's model and options, and the checkpoint recorded as `init`."""
    hp = read_checkpoint(ckpt_path)["hyper_parameters"]["config"]
    if canonical_name(cfg.model) != canonical_name(hp["model"]):
        raise GranpError(f"{ckpt_path}: a {hp['model']} checkpoint; --init cannot start a {cfg.model} model from it")
    saved = saved_options(cfg.model, hp["options"])  # as when the checkpoint is loaded
    default = TrainConfig(model=cfg.model).options
    asked = {k: v for k, v in cfg.options.items() if v != default.get(k)}
    clash = {k: v for k, v in asked.items() if saved.get(k) != v and k not in RUN_OPTIONS}
    if clash:
        k = sorted(clash)[0]
        raise GranpError(
            f"{ckpt_path}: the checkpoint has {k}={saved.get(k)}, the config asks for {k}={clash[k]}; "
            "--init keeps the checkpoint's model options"
        )
    options = {**saved, **{k: cfg.options[k] for k in RUN_OPTIONS if k in cfg.options}}
    values = {**cfg.to_dict(), "options": options, "init": str(Path(ckpt_path).resolve())}
    return TrainConfig(**values)


def init_stats(ckpt_path: str | Path, protocol: Protocol, data: str | Path) -> dict:
    """The checkpoint's normalisation statistics, once its protocol matches the data's."""
    hp = read_checkpoint(ckpt_path)["hyper_parameters"]
    check_protocol(protocol, Protocol(**hp["protocol"]), data)
    return hp["stats"]


def load_init_weights(module, ckpt_path: str | Path) -> None:
    """Every parameter, buffer and extra state of the checkpoint into `module` (strict), except a held-out
    spread scale (granp.training.spread_scale): that is the trained model's, refitted after this run if at all."""
    state = read_checkpoint(ckpt_path)["state_dict"]
    state.pop("model.spread_scale", None)
    if "model.spread_scale" in module.state_dict():
        state["model.spread_scale"] = module.state_dict()["model.spread_scale"]
    try:
        module.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise GranpError(f"{ckpt_path}: does not fit this model ({' '.join(str(exc).split())[:160]})") from None
