"""The one door to a checkpoint: safe reading, loading a model, atomic writing, stripping for shipping.

Checkpoints are read with `torch.load(weights_only=True)`: tensors and plain
containers only, so a checkpoint cannot run code when it is opened. One that needs
more is refused.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

from granp.core.atomic import atomic_path
from granp.core.devices import resolve_device
from granp.core.errors import GranpError

# What a shipped checkpoint keeps: weights, buffers (the stored context set among them) and the
# hyperparameters that rebuild the model; the optimiser's moments and the loop state are for resuming only.
SHIPPED_KEYS = ("state_dict", "hyper_parameters", "hparams_name", "pytorch-lightning_version", "epoch", "global_step")


def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's contents (tensors on the CPU), read without running any of its pickle code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise GranpError(f"{path}: checkpoint not found")
    if not zipfile.is_zipfile(path):
        raise GranpError(f"{path}: not a granp checkpoint (not a PyTorch checkpoint archive)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL (\S+)", str(exc))
        what = f"it needs {found.group(1)}" if found else " ".join(str(exc).split())[:120]
        raise GranpError(
            f"{path}: refused: the checkpoint holds more than weights and plain data ({what}); "
            "granp loads weights only, so such a file cannot run code"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise GranpError(f"{path}: not a granp checkpoint ({' '.join(str(exc).split())[:160]})") from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not {"config", "stats", "protocol"} <= set(hp) or "state_dict" not in ckpt:
        raise GranpError(f"{path}: not a granp checkpoint (no model configuration and weights)")
    return ckpt


def checkpoint_model(path: str | Path) -> str:
    """The model name a checkpoint holds (granp, slstm, ...); an old name (slstm_ar) as it is called now."""
    from granp.models.registry import canonical_name

    return canonical_name(str(read_checkpoint(path)["hyper_parameters"]["config"].get("model")))


def load_checkpoint(
    path: str | Path, model: str | None = None, needs_graph_attention: bool = False, device: str | None = "cpu"
):
    """The LitModel of a checkpoint, on `device` (see resolve_device; default the CPU), in eval mode.

    `model` refuses a checkpoint of another model; `needs_graph_attention` one of a model without
    graph attention (TrajectoryModel.has_graph_attention). Both with one line naming the file.
    """
    from granp.models.registry import canonical_name, model_class
    from granp.training.lit_model import LitModel

    path = Path(path)
    ckpt = read_checkpoint(path)
    hp = ckpt["hyper_parameters"]
    kind = hp["config"].get("model")
    if isinstance(kind, str):
        kind = canonical_name(kind)  # a checkpoint saved under a model's old name (slstm_ar) loads
    if model is not None and kind != canonical_name(model):
        raise GranpError(f"{path}: a {kind} checkpoint, not {model}")
    try:
        cls = model_class(kind)
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    if needs_graph_attention and not cls.has_graph_attention:
        raise GranpError(f"{path}: a {kind} checkpoint; this command needs a model with attention (granp)")
    try:
        module = LitModel(hp["config"], hp["stats"], hp["protocol"])
        module.load_state_dict(ckpt["state_dict"])
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise GranpError(f"{path}: does not fit a {kind} model ({' '.join(str(exc).split())[:160]})") from None
    module.eval()
    return module.to(resolve_device(device))


def strip_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy `src` without its optimiser and loop state (SHIPPED_KEYS only), written atomically to `dst`.

    What remains loads with `granp evaluate`, `granp.Predictor` and `train --init`; it cannot resume a run.
    """
    import torch

    src, dst = Path(src), Path(dst)
    ckpt = read_checkpoint(src)  # refuses a file that is not a safe granp checkpoint
    if src.resolve() == dst.resolve():
        raise GranpError(f"{dst}: the output must be another file than the input")
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(dst) as tmp:
        torch.save({k: ckpt[k] for k in SHIPPED_KEYS if k in ckpt}, tmp)
    return dst


def atomic_checkpoint_io():
    """Lightning's checkpoint writer, writing to a temporary sibling and renaming: a kill at any
    moment leaves the previous checkpoint or the new one, never a truncated file."""
    import torch
    from lightning.pytorch.plugins.io import TorchCheckpointIO

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None):
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                torch.save(checkpoint, tmp)

    return AtomicCheckpointIO()
