"""Where a trained model runs: a device name checked against this machine.

The commands that run a trained model for inference (evaluate, ablate, plot) take the same
`--accelerator` and `--devices` as training; resolve_inference_device maps them to one
torch device, since inference runs on one device.
"""

from __future__ import annotations

from granp.core.errors import GranpError

# The accelerators inference runs on (Lightning's names; tpu needs torch_xla and trains only).
INFERENCE_ACCELERATORS = ("auto", "cpu", "cuda", "gpu", "mps")


def resolve_device(device: str | None = None):
    """A torch.device: "auto" (or None) is cuda when this machine has a GPU, else cpu."""
    import torch

    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise GranpError(
            f"device '{device}': not a device name such as cpu, cuda, cuda:1 ({' '.join(str(exc).split())[:120]})"
        ) from None
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise GranpError(f"device '{device}': this machine has no CUDA GPU (use cpu or auto)")
    if resolved.type == "cuda" and resolved.index is not None and resolved.index >= torch.cuda.device_count():
        raise GranpError(f"device '{device}': this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    if resolved.type == "mps" and not torch.backends.mps.is_available():
        raise GranpError(f"device '{device}': this machine has no MPS device (use cpu or auto)")
    return resolved


def _device_index(devices: str | int | None) -> int | None:
    """The one device `devices` names, Lightning's way: auto or 1 (one device: the first; None here),
    or one index followed by a comma (`1,` is the second GPU). More than one device is refused."""
    text = "auto" if devices is None else str(devices).strip()
    if text in ("auto", "1"):
        return None
    items = [p.strip() for p in text.split(",") if p.strip()]
    if "," in text and len(items) == 1 and items[0].isdigit():
        return int(items[0])
    if len(items) > 1 or text == "-1" or (text.isdigit() and int(text) > 1):
        raise GranpError(f"--devices {text}: inference runs on one device; give 1, or one index such as 1,")
    raise GranpError(f"--devices {text}: expected auto, 1 (one device) or one device index with a comma, such as 1,")


def resolve_inference_device(accelerator: str | None = "auto", devices: str | int | None = None):
    """One torch.device from Lightning-style --accelerator (auto, cpu, cuda, gpu, mps) and --devices
    (auto or 1: the first device; `K,`: device K). auto: cuda if this machine has a GPU, else mps
    if it has one, else cpu. A device the machine lacks is a one-line GranpError."""
    import torch

    accelerator = accelerator or "auto"
    if accelerator not in INFERENCE_ACCELERATORS:
        raise GranpError(f"--accelerator {accelerator}: inference runs on one of {', '.join(INFERENCE_ACCELERATORS)}")
    index = _device_index(devices)
    if accelerator == "auto":
        if torch.cuda.is_available():
            accelerator = "cuda"
        elif torch.backends.mps.is_available():
            accelerator = "mps"
        else:
            accelerator = "cpu"
    kind = "cuda" if accelerator == "gpu" else accelerator
    if kind == "cpu":
        if index not in (None, 0):
            raise GranpError(f"--devices {devices}: the CPU is one device; leave --devices out")
        return torch.device("cpu")
    name = kind if index is None else f"{kind}:{index}"
    try:
        return resolve_device(name)
    except GranpError as exc:
        given = f"--accelerator {accelerator}" + (f" --devices {devices}" if devices not in (None, "auto") else "")
        raise GranpError(f"{given}: {exc}") from None


class OnDevice:
    """A model that runs on `device` behind the CPU interface plotting code uses: `predict` and
    `graph_attention` take CPU batches and return CPU results; everything else is the model's."""

    def __init__(self, model, device):
        self._model, self._device = model.to(device), device

    def __getattr__(self, name):
        return getattr(self._model, name)

    def _call(self, fn, batch, *args, **kwargs):
        import torch
        from lightning.fabric.utilities.apply_func import move_data_to_device

        with torch.no_grad():
            out = fn(move_data_to_device(batch, self._device), *args, **kwargs)
        return move_data_to_device(out, torch.device("cpu"))

    def predict(self, batch, *args, **kwargs):
        return self._call(self._model.predict, batch, *args, **kwargs)

    def graph_attention(self, batch):
        return self._call(self._model.graph_attention, batch)
