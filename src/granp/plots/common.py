"""What every figure shares: matplotlib without a display, saving PNG and SVG, sample ids and labels."""

from __future__ import annotations

from pathlib import Path

from granp.core.errors import GranpError


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out_stem: str | Path) -> list[Path]:
    """Write `out_stem`.png and .svg (each to a temporary name, then renamed); returns both paths."""
    from granp.core.atomic import atomic_path

    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = out_stem.with_suffix(f".{ext}")
        with atomic_path(p) as tmp:
            fig.savefig(tmp, format=ext, dpi=130, bbox_inches="tight")
        paths.append(p)
    pyplot().close(fig)
    return paths


def parse_sample_id(text: str) -> tuple[int, int, int]:
    """'RECORDING:VEHICLE:FRAME' (the ids `granp prepare` records) -> three ints."""
    try:
        rec, veh, frame = (int(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise GranpError(f"--sample: expected RECORDING:VEHICLE:FRAME, e.g. 2:183:2416, got '{text}'") from None
    return rec, veh, frame


def sample_label(batch: dict, i: int = 0) -> str:
    return f"recording {int(batch['recording'][i])}, vehicle {int(batch['vehicle'][i])}, frame {int(batch['frame'][i])}"


def ids_of(batch: dict, i: int = 0) -> str:
    return f"{int(batch['recording'][i])}:{int(batch['vehicle'][i])}:{int(batch['frame'][i])}"
