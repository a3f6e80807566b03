"""The `NN_highway.png` background highD ships, drawn from the lane markings.

highD's images are orthophotos at 0.10 m per pixel scaled down by 4, and tools such
as lxd-io map track metres to pixels with that factor; we draw at the same scale so
tracks overlay the drawn road correctly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from granp.core.atomic import atomic_path

METRES_PER_PIXEL = 0.10 * 4
_ASPHALT = (0.36, 0.36, 0.38)
_VERGE = (0.33, 0.45, 0.27)
_MARK = (0.95, 0.95, 0.95)


def highway_image(upper: list[float], lower: list[float], width_m: float) -> np.ndarray:
    """RGB array: verge, two carriageways between their outer markings, dashed inner lines."""
    # The verge below the road is as wide as the one above it; an empty carriageway has no markings.
    height_m = (lower or upper)[-1] + max((upper or lower)[0], 0.0)
    w = int(np.ceil(width_m / METRES_PER_PIXEL))
    h = int(np.ceil(height_m / METRES_PER_PIXEL))
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = _VERGE
    row = lambda y: min(max(int(round(y / METRES_PER_PIXEL)), 0), h - 1)  # noqa: E731
    for marks in (m for m in (upper, lower) if m):
        img[row(marks[0]) : row(marks[-1]) + 1] = _ASPHALT
        for i, y in enumerate(marks):
            r = row(y)
            if i in (0, len(marks) - 1):
                img[r, :] = _MARK
            else:
                # highD's dashes: 6 m line, 12 m gap.
                dash = (np.arange(w) * METRES_PER_PIXEL) % 18.0 < 6.0
                img[r, dash] = _MARK
    return img


def write_highway_image(path: str | Path, upper: list[float], lower: list[float], tracks: pd.DataFrame) -> None:
    import matplotlib.image

    # The observed window ends at the last vehicle centre seen in the tracks.
    right = float((tracks["x"] + tracks["width"] / 2).max()) if len(tracks) else 420.0
    img = highway_image(upper, lower, max(right, 1.0))
    with atomic_path(path) as tmp:
        # No metadata, so the same recording always gives byte-identical files.
        matplotlib.image.imsave(tmp, img, format="png", metadata={"Software": None})
