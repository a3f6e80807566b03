"""Run folders, checkpoints and resuming: the one place every command goes through.

A run folder (from `granp train`):

- `config.yaml`: the resolved configuration (written only once every check passed);
- `run.json`: the data folder, the hash of its contents, the granp version and, once
  training ended normally, `"finished": true`;
- `checkpoints/last.ckpt`: the resume point (every `checkpoint_every_n_steps` steps,
  every epoch, at the end and on Ctrl-C); `checkpoints/best.ckpt`: lowest validation NLL.

Checkpoints are read with `torch.load(weights_only=True)`: tensors and plain
containers only, so a checkpoint cannot run code when it is opened. One that needs
more is refused.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

from granp.errors import GranpError

CONFIG_NAME = "config.yaml"
RUN_INFO = "run.json"
CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"
BEST = "best.ckpt"


# -- checkpoints ------------------------------------------------------------------------------
def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's contents (tensors on the CPU), read without running any of its pickle code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise GranpError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = " ".join(str(exc).split("Check the documentation")[0].split())[:160]
        raise GranpError(f"{path}: refused: the checkpoint holds more than weights and plain data ({what})") from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise GranpError(f"{path}: not a granp checkpoint ({' '.join(str(exc).split())[:160]})") from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not {"config", "stats", "protocol"} <= set(hp) or "state_dict" not in ckpt:
        raise GranpError(f"{path}: not a granp checkpoint (no model configuration and weights)")
    return ckpt


def checkpoint_model(path: str | Path) -> str:
    """The model name a checkpoint holds (granp, slstm, ...)."""
    return str(read_checkpoint(path)["hyper_parameters"]["config"].get("model"))


def load_checkpoint(path: str | Path, model: str | None = None, needs: str | None = None):
    """The LitModel of a checkpoint, on the CPU, in eval mode.

    `model` refuses a checkpoint of another model; `needs` (a method name, e.g.
    "attention") refuses a model that lacks that ability. Both with one line naming the file.
    """
    from granp.models.registry import model_class
    from granp.training.lit_model import LitModel

    path = Path(path)
    ckpt = read_checkpoint(path)
    hp = ckpt["hyper_parameters"]
    kind = hp["config"].get("model")
    if model is not None and kind != model:
        raise GranpError(f"{path}: a {kind} checkpoint, not {model}")
    try:
        cls = model_class(kind)
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    if needs is not None and not hasattr(cls, needs):
        raise GranpError(f"{path}: a {kind} checkpoint; this command needs a model with {needs} (granp)")
    try:
        module = LitModel(hp["config"], hp["stats"], hp["protocol"])
        module.load_state_dict(ckpt["state_dict"])
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise GranpError(f"{path}: does not fit a {kind} model ({' '.join(str(exc).split())[:160]})") from None
    module.eval()
    return module
