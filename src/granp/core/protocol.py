"""The sample protocol of the paper (via PiP): 5 Hz, 3 s history, 5 s future, 200 ft x 35 ft grid."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from granp.core.options import at_least, check_types, positive, require

FT = 0.3048  # metres per foot
FORMAT_VERSION = 2  # 2: summary.json lists the size and SHA-256 of every file

# Manoeuvre codes stored with every sample.
LAT_KEEP, LAT_LEFT, LAT_RIGHT = 0, 1, 2
LON_NORMAL, LON_BRAKE = 0, 1
LAT_NAMES = ("keep", "left", "right")
LON_NAMES = ("normal", "brake")
SPLITS = ("train", "val", "test")
# A prepared dataset folder (granp.data.preparation writes it, granp.data.prepared reads it).
DATA_FILES = ("frames.npz", "train.npz", "val.npz", "test.npz", "stats.json")
FRAME_FIELDS = ("vehicle", "k", "lon", "lat", "speed", "acc", "lane", "direction", "first_row", "last_row")


@dataclass(frozen=True)
class Protocol:
    rate_hz: int = 5
    hist_steps: int = 16  # t-3 s ... t inclusive
    fut_steps: int = 25  # t+0.2 s ... t+5 s
    grid_length_ft: float = 200.0
    grid_width_ft: float = 35.0
    grid_cells_lon: int = 25
    grid_cells_lat: int = 5
    lat_window_s: float = 4.0  # lane-id window of the lateral manoeuvre label (CS-LSTM)
    brake_ratio: float = 0.8  # future/history mean speed below this is "brake"
    split_train: float = 0.7
    split_val: float = 0.1
    stride: int = 1  # sample every `stride`-th 5 Hz step

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "rate_hz", "fut_steps", "grid_cells_lon", "grid_cells_lat", "stride")
        at_least(self, 2, "hist_steps")  # a velocity needs two points
        positive(self, "grid_length_ft", "grid_width_ft", "lat_window_s", "brake_ratio", "split_train")
        require(self, "split_val", self.split_val >= 0, "0 or positive")
        require(
            self,
            "split_val",
            self.split_train + self.split_val < 1,
            f"below 1 - split_train ({self.split_train}), so a test split is left",
        )

    @property
    def half_length_m(self) -> float:
        return self.grid_length_ft * FT / 2

    @property
    def half_width_m(self) -> float:
        return self.grid_width_ft * FT / 2

    @property
    def delta_m(self) -> float:
        """RBF width: the largest distance from the grid's centre to a point of the grid."""
        return math.hypot(self.half_length_m, self.half_width_m)

    @property
    def cell_length_m(self) -> float:
        return self.grid_length_ft * FT / self.grid_cells_lon

    @property
    def cell_width_m(self) -> float:
        return self.grid_width_ft * FT / self.grid_cells_lat

    def to_dict(self) -> dict:
        return asdict(self)
