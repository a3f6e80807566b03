"""Reading a prepared dataset: batches of samples, the data module, context pairs.

Batches are gathered with vectorised indexing straight from the 5 Hz frames (one
call per batch, not per sample), which is what keeps the loader far ahead of training.
Everything a batch holds is in physical units (metres, m/s, m/s^2) in the travel
frame, relative to the target's position at t; models normalise with `stats`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from granp.core.errors import GranpError
from granp.core.protocol import DATA_FILES, FORMAT_VERSION, FRAME_FIELDS, SPLITS, Protocol


def gather_target(frames: dict, rows: np.ndarray, proto: Protocol, future: bool = True):
    """Target histories [B, 16, 4] (lat, lon, speed, acc) and futures [B, 25, 2] (lat, lon; None if not asked).

    Both are relative to the target's input position at t. The futures are the recorded positions
    (`truth_lat`/`truth_lon` where the frames hold causal input states, granp.data.causal_states):
    the ground truth stays what the recording says, whatever the inputs are.
    """
    h = np.arange(-(proto.hist_steps - 1), 1)
    ref_lat, ref_lon = frames["lat"][rows][:, None], frames["lon"][rows][:, None]
    hr = rows[:, None] + h
    hist = np.stack(
        [frames["lat"][hr] - ref_lat, frames["lon"][hr] - ref_lon, frames["speed"][hr], frames["acc"][hr]], axis=-1
    ).astype(np.float32)
    if not future:
        return hist, None
    fr = rows[:, None] + np.arange(1, proto.fut_steps + 1)
    lat, lon = frames.get("truth_lat", frames["lat"]), frames.get("truth_lon", frames["lon"])
    fut = np.stack([lat[fr] - ref_lat, lon[fr] - ref_lon], axis=-1)
    return hist, fut.astype(np.float32)


def adjacency(pos: np.ndarray, valid: np.ndarray, proto: Protocol) -> np.ndarray:
    """RBF edge weights per history step: exp(-d^2 / delta^2) between nodes in the grid, else 0.

    pos [B, V, T, 2] (lat, lon; node 0 is the target), valid [B, V, T]. A node is in
    the grid at a step if it has a real state there and lies in the grid centred on
    the target's position at that step. Returns [B, T, V, V].
    """
    rel = pos - pos[:, :1]
    inside = (
        valid & (np.abs(rel[..., 0]) <= proto.half_width_m + 1e-6) & (np.abs(rel[..., 1]) <= proto.half_length_m + 1e-6)
    )
    p = pos.transpose(0, 2, 1, 3)  # [B, T, V, 2]
    d2 = ((p[:, :, :, None, :] - p[:, :, None, :, :]) ** 2).sum(-1)
    m = inside.transpose(0, 2, 1)
    a = np.exp(-d2 / proto.delta_m**2) * (m[:, :, :, None] & m[:, :, None, :])
    return a.astype(np.float32)


class PreparedData:
    """A prepared dataset folder: summary, protocol, normalisation and 5 Hz frames.

    Opening checks what is cheap to check: every file summary.json lists exists with
    the size it records, the statistics are the summary's, the arrays have the fields,
    lengths and index ranges they must have (splits when opened). Each problem is one
    GranpError naming the file. `verify()` also compares the SHA-256 of every file.
    """

    def __init__(self, root: str | Path, expect_protocol: Protocol | None = None):
        self.root = Path(root)
        path = self.root / "summary.json"
        if not path.exists():
            hint = (f"{self.root} is incomplete (an interrupted `granp prepare`?); run `granp prepare` again"
                    if (self.root / "parts").is_dir() else f"is {self.root} a folder made by `granp prepare`?")  # fmt: skip
            raise GranpError(f"{path}: not found; {hint}")
        self.summary = _read_json(path)
        version = self.summary.get("format_version")
        if version != FORMAT_VERSION:
            raise GranpError(
                f"{path}: prepared-data format version {version}, this granp reads version {FORMAT_VERSION}; "
                "run `granp prepare` again"
            )
        files = self.summary.get("files")
        if not isinstance(files, dict) or set(files) != set(DATA_FILES):
            raise GranpError(f"{path}: no valid 'files' list (sizes and hashes); run `granp prepare` again")
        for name, record in files.items():
            p = self.root / name
            if not p.is_file():
                raise GranpError(f"{p}: missing (listed in summary.json); run `granp prepare` again")
            if p.stat().st_size != record.get("bytes"):
                raise GranpError(f"{p}: {p.stat().st_size} bytes, summary.json records {record.get('bytes')} "
                                 "(truncated, or from another run); run `granp prepare` again")  # fmt: skip
        try:
            self.protocol = Protocol(**self.summary["protocol"])
        except (KeyError, TypeError) as exc:
            raise GranpError(f"{path}: no valid protocol ({exc})") from None
        if expect_protocol is not None:
            check_protocol(self.protocol, expect_protocol, path)
        self.stats = _read_json(self.root / "stats.json")
        if self.stats != self.summary.get("stats"):
            raise GranpError(
                f"{self.root / 'stats.json'}: differs from the statistics in summary.json (from another run?)"
            )
        self.frames = _read_npz(self.root / "frames.npz", (*FRAME_FIELDS, "recording"))
        n = len(self.frames["k"])
        if any(len(v) != n for v in self.frames.values()):
            raise GranpError(f"{self.root / 'frames.npz'}: its arrays differ in length")
        if n and not (0 <= self.frames["first_row"].min() and self.frames["last_row"].max() < n):
            raise GranpError(f"{self.root / 'frames.npz'}: row pointers outside the frames")
        if self.states == "causal" and not {"truth_lat", "truth_lon"} <= set(self.frames):
            raise GranpError(f"{self.root / 'frames.npz'}: causal states without the recorded positions (truth_lat)")

    @property
    def states(self) -> str:
        """The input states: `recorded` (the recording's columns) or `causal` (granp.data.causal_states)."""
        return str(self.summary.get("states", {}).get("kind", "recorded"))  # folders from before --states

    @property
    def sha256(self) -> str:
        """Identity of the contents: the hash of the per-file SHA-256 list in summary.json."""
        return hashlib.sha256(json.dumps(self.summary["files"], sort_keys=True).encode()).hexdigest()

    def verify(self) -> None:
        """Compare the SHA-256 of every file with summary.json; raises GranpError on the first difference."""
        for name, record in self.summary["files"].items():
            with open(self.root / name, "rb") as f:
                digest = hashlib.file_digest(f, "sha256").hexdigest()
            if digest != record.get("sha256"):
                raise GranpError(
                    f"{self.root / name}: SHA-256 differs from summary.json (changed since `granp prepare`)"
                )
        for name in SPLITS:
            self.split(name)

    def split(self, name: str) -> PreparedSplit:
        return PreparedSplit(self, name)


def _read_json(path: Path) -> dict:
    try:
        value = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GranpError(f"{path}: truncated or not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise GranpError(f"{path}: expected a JSON object")
    return value


def _read_npz(path: Path, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in fields if k not in z.files]
            if missing:
                raise GranpError(f"{path}: no array '{missing[0]}'")
            return {k: z[k] for k in z.files}
    except GranpError:
        raise
    except Exception as exc:  # zipfile, zlib and numpy each raise their own kind for a damaged file
        raise GranpError(f"{path}: unreadable ({' '.join(str(exc).split())[:160]})") from None


def check_protocol(have: Protocol, want: Protocol, where: str | Path) -> None:
    diff = [
        f"{k}={v} (expected {want.to_dict()[k]})"
        for k, v in have.to_dict().items()
        if k != "stride" and want.to_dict()[k] != v
    ]
    if diff:
        raise GranpError(f"{where}: prepared with other protocol options: {', '.join(diff)}")


class SampleSet(torch.utils.data.Dataset):
    """Samples over 5 Hz frames. `ds[i]` is one sample, `ds[[i, j, ...]]` a batch.

    `samples` holds per sample its target `row`, `frame`, labels `lat`/`lon` and the
    neighbour CSR (`nbr_ptr`, `nbr_row`, `nbr_cell`); `frames` the 5 Hz states.
    """

    def __init__(self, frames: dict, samples: dict, proto: Protocol, name: str, has_future: bool = True):
        self.frames, self.s, self.proto, self.name, self.has_future = frames, samples, proto, name, has_future

    def __len__(self) -> int:
        return len(self.s["row"])

    def __getitem__(self, idx):
        if isinstance(idx, (int, np.integer)):
            return {k: v[0] for k, v in self.batch(np.array([idx])).items()}
        return self.batch(np.asarray(idx))

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        fr, s, proto = self.frames, self.s, self.proto
        rows = s["row"][idx]
        hist, fut = gather_target(fr, rows, proto, future=self.has_future)
        start, stop = s["nbr_ptr"][idx], s["nbr_ptr"][idx + 1]
        count = stop - start
        n = max(int(count.max()) if len(count) else 0, 1)
        slot = np.arange(n)
        has = slot[None, :] < count[:, None]  # [B, N]
        flat = np.where(has, start[:, None] + slot[None, :], 0)
        # A set without a single neighbour (lone vehicles) still needs a slot to index.
        nbr_row = s["nbr_row"] if len(s["nbr_row"]) else np.zeros(1, np.int32)
        nbr_cell = s["nbr_cell"] if len(s["nbr_cell"]) else np.zeros((1, 2), np.int8)
        nrow = np.where(has, nbr_row[flat], rows[:, None])
        cell = np.where(has[..., None], nbr_cell[flat], 0).astype(np.int64)

        # Neighbour histories; a short one is padded with its first state (as PiP pads).
        steps = np.arange(-(proto.hist_steps - 1), 1)
        hr = nrow[..., None] + steps
        first = fr["first_row"][nrow][..., None]
        step_ok = (hr >= first) & has[..., None]
        hr = np.maximum(hr, first)
        ref_lat, ref_lon = fr["lat"][rows][:, None, None], fr["lon"][rows][:, None, None]
        nbr_hist = (
            np.stack([fr["lat"][hr] - ref_lat, fr["lon"][hr] - ref_lon, fr["speed"][hr], fr["acc"][hr]], axis=-1)
            * has[..., None, None]
        )

        pos = np.concatenate([hist[:, None, :, :2], nbr_hist[..., :2]], axis=1)
        valid = np.concatenate([np.ones((len(idx), 1, proto.hist_steps), bool), step_ok], axis=1)
        rec = fr["recording"][rows]
        out = {
            "hist": torch.from_numpy(hist),
            "nbr_hist": torch.from_numpy(nbr_hist.astype(np.float32)),
            "nbr_step_mask": torch.from_numpy(step_ok),
            "nbr_mask": torch.from_numpy(has),
            "nbr_cell": torch.from_numpy(cell),
            "adj": torch.from_numpy(adjacency(pos, valid, proto)),
            "lat_label": torch.from_numpy(s["lat"][idx].astype(np.int64)),
            "lon_label": torch.from_numpy(s["lon"][idx].astype(np.int64)),
            "recording": torch.from_numpy(rec.astype(np.int64)),
            "vehicle": torch.from_numpy(fr["vehicle"][rows].astype(np.int64)),
            "frame": torch.from_numpy(s["frame"][idx].astype(np.int64)),
            "index": torch.from_numpy(idx.astype(np.int64)),
        }
        if fut is not None:
            out["fut"] = torch.from_numpy(fut)
        return out

    def subset(self, keep: np.ndarray, name: str) -> SampleSet:
        """The samples where `keep` (a boolean mask over this set) holds, as a set of their own."""
        s, idx = self.s, np.flatnonzero(keep)
        ptr = s["nbr_ptr"]
        count = ptr[idx + 1] - ptr[idx]
        nbr = np.repeat(ptr[idx] - np.concatenate([[0], np.cumsum(count)[:-1]]), count) + np.arange(count.sum())
        samples = {k: s[k][idx] for k in ("row", "frame", "lat", "lon")}
        samples["nbr_ptr"] = np.concatenate([[0], np.cumsum(count)]).astype(ptr.dtype)
        samples["nbr_row"], samples["nbr_cell"] = s["nbr_row"][nbr], s["nbr_cell"][nbr]
        return SampleSet(self.frames, samples, self.proto, name, self.has_future)

    def collate(self, samples: list[dict]) -> dict[str, torch.Tensor]:
        """`collate_fn` for a plain DataLoader over this set: the samples' batch, neighbours padded and masked."""
        return self.batch(np.array([int(s["index"]) for s in samples]))

    def find(self, recording: int, vehicle: int, frame: int) -> int:
        """Index of the sample with these ids (as `granp prepare` records them)."""
        fr = self.frames
        hit = np.flatnonzero(
            (fr["recording"][self.s["row"]] == recording)
            & (fr["vehicle"][self.s["row"]] == vehicle)
            & (self.s["frame"] == frame)
        )
        if not len(hit):
            raise GranpError(f"no {self.name} sample for recording {recording}, vehicle {vehicle}, frame {frame}")
        return int(hit[0])


class PreparedSplit(SampleSet):
    """One split (train, val or test) of a prepared dataset folder."""

    def __init__(self, data: PreparedData, name: str):
        if name not in SPLITS:
            raise GranpError(f"unknown split '{name}' (expected one of {', '.join(SPLITS)})")
        path = data.root / f"{name}.npz"
        samples = _read_npz(path, ("row", "frame", "lat", "lon", "nbr_ptr", "nbr_row", "nbr_cell"))
        _check_samples(samples, data, name, path)
        super().__init__(data.frames, samples, data.protocol, name)
        self.data = data


def _check_samples(s: dict, data: PreparedData, name: str, path: Path) -> None:
    """Every index a batch follows stays inside the frames and inside its vehicle's track."""
    fr, proto = data.frames, data.protocol
    n, rows = len(s["row"]), s["row"].astype(np.int64)
    expected = data.summary.get("splits", {}).get(name, {}).get("n_samples")
    if n != expected:
        raise GranpError(f"{path}: {n} samples, summary.json records {expected} (from another run?)")
    ptr = s["nbr_ptr"]
    if len(ptr) != n + 1 or ptr[0] != 0 or np.any(np.diff(ptr) < 0) or ptr[-1] != len(s["nbr_row"]):
        raise GranpError(f"{path}: inconsistent neighbour pointers")
    if any(len(s[k]) != n for k in ("frame", "lat", "lon")) or len(s["nbr_cell"]) != len(s["nbr_row"]):
        raise GranpError(f"{path}: its arrays differ in length")
    n_frames = len(fr["k"])
    if n and (rows.min() < 0 or rows.max() >= n_frames):
        raise GranpError(f"{path}: sample rows outside frames.npz (from another run?)")
    if n and (
        np.any(rows - (proto.hist_steps - 1) < fr["first_row"][rows])
        or np.any(rows + proto.fut_steps > fr["last_row"][rows])
    ):
        raise GranpError(
            f"{path}: samples whose history or future leave their vehicle's track in frames.npz (from another run?)"
        )
    if len(s["nbr_row"]) and (s["nbr_row"].min() < 0 or s["nbr_row"].max() >= n_frames):
        raise GranpError(f"{path}: neighbour rows outside frames.npz (from another run?)")
