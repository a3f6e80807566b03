"""Where a trained model runs: a device name checked against this machine."""

from __future__ import annotations

from granp.core.errors import GranpError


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
    return resolved
