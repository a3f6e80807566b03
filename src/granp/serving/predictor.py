"""Python API: load a checkpoint, predict mean and covariance of every future step.

    from granp import Predictor
    p = Predictor.load("checkpoints/granp_sim.ckpt")
    out = p.predict_recording("data/sim", frame=5000, recording_id=1)
    out[42]["mean_xy"]   # [25, 2] centre (x, y) in the recording's own metres, at frames out[42]["frames"]
    out[42]["cov_xy"]    # [25, 2, 2]
    many = p.predict_frames("data/sim", frames=range(2000, 4000, 125), recording_id=1)  # reads the CSVs once
    many.to_dataframe()  # one row per frame, vehicle and step: future_frame, x, y, cov_xx, cov_xy, cov_yy

Predictions use the checkpoint's own context set (`context: paper`, training-split
pairs stored at training time) or each scene's causal context, built from the
recording's (or prepared split's) observed past before the frame (`context: scene`);
no prepared data is needed to predict a recording. `predict_recording(...,
calibration=OnlineCalibration())` also scales the covariances by how wrong the
predictions of the seconds before were on the states observed by the frame
(granp.evaluation.online_calibration).

A model that predicts a mixture (GRANP with `modes` > 1, CS-LSTM, ...) gives its moment-matched
Gaussian as "mean_xy" and "cov_xy", and its modes too: "weights" [K], "modes_mean_xy" [K, 25, 2] and
"modes_cov_xy" [K, 25, 2, 2].

A recording given as a folder is read once and kept (the last one, until one of its CSV files
changes), so calling `predict_recording` with the same folder again does not read it again; passing
a Recording (granp.read_recording) never reads anything.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from granp.core.distributions import BivariateGaussian, GaussianMixture
from granp.core.errors import GranpError
from granp.core.protocol import Protocol
from granp.data.prepared import PreparedData, SampleSet
from granp.data.samples import neighbours_in_grid
from granp.evaluation.online_calibration import OnlineCalibration
from granp.io.highd import Recording, list_recordings, read_recording, recording_paths
from granp.io.resample import resample

COLUMNS = ("frame", "vehicle", "step", "future_frame", "x", "y", "cov_xx", "cov_xy", "cov_yy")


class FramePrediction(dict):
    """The predictions at one frame: {vehicle id: {"frames" [25], "mean_xy" [25, 2], "cov_xy" [25, 2, 2]}}."""

    def __init__(self, frame: int, items=()):
        super().__init__(items)
        self.frame = frame

    def _columns(self) -> dict[str, np.ndarray]:
        vehicles = np.fromiter(self.keys(), np.int64, len(self))
        if not len(self):
            empty = np.zeros(0)
            return {c: empty.astype(np.int64) if c in ("frame", "vehicle", "step") else empty for c in COLUMNS}
        frames = np.stack([p["frames"] for p in self.values()])
        mean = np.stack([p["mean_xy"] for p in self.values()]).astype(np.float64)
        cov = np.stack([p["cov_xy"] for p in self.values()]).astype(np.float64)
        n, steps = frames.shape
        return {
            "frame": np.full(n * steps, self.frame, np.int64),
            "vehicle": np.repeat(vehicles, steps),
            "step": np.tile(np.arange(1, steps + 1, dtype=np.int64), n),
            "future_frame": frames.reshape(-1).astype(np.float64),
            "x": mean[..., 0].reshape(-1),
            "y": mean[..., 1].reshape(-1),
            "cov_xx": cov[..., 0, 0].reshape(-1),
            "cov_xy": cov[..., 0, 1].reshape(-1),
            "cov_yy": cov[..., 1, 1].reshape(-1),
        }

    def to_dataframe(self) -> pd.DataFrame:
        """One row per vehicle and future step (1..25); see Predictions.to_dataframe for the columns."""
        return _frame_table([self._columns()])


class Predictions(dict):
    """predict_frames' result: {frame: FramePrediction}."""

    def to_dataframe(self) -> pd.DataFrame:
        """One row per (frame, vehicle, step): frame (the prediction's frame t), vehicle, step (1..25),
        future_frame (the recording's frame of that step; an integer unless the recording's frame rate is
        not a multiple of 5 Hz), x, y (the predicted centre in the recording's metres) and the covariance
        cov_xx, cov_xy, cov_yy (m^2)."""
        return _frame_table([p._columns() for p in self.values()])


def _frame_table(parts: list[dict[str, np.ndarray]]) -> pd.DataFrame:
    parts = parts or [FramePrediction(0)._columns()]
    cols = {c: np.concatenate([p[c] for p in parts]) for c in COLUMNS}
    ff = cols["future_frame"]
    if np.array_equal(ff, np.round(ff)):
        cols["future_frame"] = ff.astype(np.int64)
    return pd.DataFrame(cols, columns=list(COLUMNS))


class Predictor:
    """A trained model (Predictor.load) and its predictions on recordings or prepared samples."""

    def __init__(self, module):
        self.module = module
        self.protocol = Protocol(**module.hparams.protocol)
        self._last = None  # (key, Recording) of the last recording read from a folder

    @classmethod
    def load(cls, ckpt: str | Path, device: str | None = None) -> Predictor:
        """`device`: where the model runs (auto, the default: cuda if this machine has one, else cpu)."""
        from granp.training.checkpoints import load_checkpoint

        return cls(load_checkpoint(ckpt, device=device or "auto"))

    @property
    def device(self) -> torch.device:
        return self.module.device

    @torch.no_grad()
    def predict_distribution(self, batch: dict):
        """The model's own prediction for `batch`, on the CPU: a BivariateGaussian (mean [B, 25, 2], ...) or,
        for a model that predicts a mixture (GRANP with `modes` > 1, CS-LSTM, ...), a GaussianMixture
        (weights [B, K], components [B, K, 25, ...]); travel frame (lat, lon), relative to the target at t."""
        from lightning.fabric.utilities.apply_func import move_data_to_device

        g = self.module.model.predict(move_data_to_device(batch, self.device))
        if isinstance(g, GaussianMixture):
            c = g.components
            comp = BivariateGaussian(c.mean.cpu(), c.sigma.cpu(), c.rho.cpu())
            return GaussianMixture(g.weights.cpu(), comp, g.hdr_samples, g.seed, g.point)
        return BivariateGaussian(g.mean.cpu(), g.sigma.cpu(), g.rho.cpu())

    def predict(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean [B, 25, 2] and covariance [B, 25, 2, 2] in the travel frame (lat, lon), relative to the target at t;
        computed on the model's device, returned on the CPU. A model that predicts a mixture gives the
        mixture's mean and covariance (its moment-matched Gaussian)."""
        g = self.predict_distribution(batch)
        if isinstance(g, GaussianMixture):
            g = g.moment_matched()
        return g.mean, g.cov

    def predict_prepared(self, data: str | Path, split: str = "test", indices=None, batch_size: int = 1024) -> dict:
        """Predictions for prepared samples, with their ids (recording, vehicle, frame)."""
        ds = self.module.model.prediction_set(PreparedData(data, expect_protocol=self.protocol).split(split))
        indices = np.arange(len(ds)) if indices is None else np.asarray(indices)
        means, covs, ids = [], [], []
        for start in range(0, len(indices), batch_size):
            batch = ds[indices[start : start + batch_size]]
            m, c = self.predict(batch)
            means.append(m)
            covs.append(c)
            ids.append(torch.stack([batch["recording"], batch["vehicle"], batch["frame"]], -1))
        return {"mean": torch.cat(means), "cov": torch.cat(covs), "ids": torch.cat(ids)}

    def predict_recording(
        self,
        recording: Recording | str | Path,
        frame: int,
        recording_id: int | None = None,
        vehicles=None,
        calibration: OnlineCalibration | None = None,
    ) -> FramePrediction:
        """Predict every vehicle (or those listed) that has a full 3 s history at `frame`.

        Returns a FramePrediction, a dict {vehicle id: {"frames": [25] future frame numbers
        (fractional if the recording is not a multiple of 5 Hz), "mean_xy": [25, 2], "cov_xy":
        [25, 2, 2]}} in the recording's own coordinates: the vehicle centre (x, y) in metres, y
        down; `.to_dataframe()` gives it as a table. `recording`: a Recording, or a folder of
        highD-format recordings with `recording_id` (which may be left out when the folder holds
        one recording); a folder is read once and kept for the next call (see the module's docstring).
        `calibration`: also predict every vehicle once a second over the calibration window
        before `frame` and scale the covariances by how wrong those were on the states
        observed by `frame` (granp.evaluation.online_calibration; nothing after `frame` is read).
        A frame outside the recording, or one where no vehicle (of those listed) has a full
        history, raises GranpError.
        """
        rec = self._recording(recording, recording_id)
        self._check_frames(rec, [frame])
        return self._predict_frame(rec, int(frame), vehicles, calibration, empty_ok=False)

    def predict_frames(
        self,
        recording: Recording | str | Path,
        frames,
        recording_id: int | None = None,
        vehicles=None,
        calibration: OnlineCalibration | None = None,
    ) -> Predictions:
        """predict_recording at every frame of `frames`, reading the recording once.

        Returns Predictions, a dict {frame: FramePrediction} in the order given; `.to_dataframe()`
        has one row per frame, vehicle and step. Every frame must lie inside the recording (checked
        before any prediction); a frame where no vehicle (of those listed) has a full 3 s history
        gets an empty FramePrediction instead of an error.
        """
        rec = self._recording(recording, recording_id)
        frames = list(frames)
        self._check_frames(rec, frames)
        return Predictions(
            (t, self._predict_frame(rec, t, vehicles, calibration, empty_ok=True))
            for t in dict.fromkeys(map(int, frames))
        )

    def _recording(self, recording: Recording | str | Path, recording_id: int | None) -> Recording:
        """The Recording itself, or the one read from a folder (the last one read is reused while its files
        are unchanged)."""
        if isinstance(recording, Recording):
            if recording_id is not None and recording_id != recording.id:
                raise GranpError(f"recording_id {recording_id} given with recording {recording.id}")
            return recording
        folder = Path(recording)
        if recording_id is None:
            ids = list_recordings(folder)
            if len(ids) > 1:
                raise GranpError(f"{folder}: holds recordings {', '.join(map(str, ids))}; give recording_id")
            recording_id = ids[0]
        key = (str(folder.resolve()), int(recording_id), _stamps(folder, int(recording_id)))
        if self._last is None or self._last[0] != key:
            self._last = None  # a failed read keeps nothing
            self._last = (key, read_recording(folder, int(recording_id)))
        return self._last[1]

    @staticmethod
    def _check_frames(rec: Recording, frames: list) -> None:
        frame_numbers = rec.tracks["frame"].to_numpy()
        lo, hi = int(frame_numbers.min()), int(frame_numbers.max())
        for t in frames:
            try:
                whole = not isinstance(t, bool) and int(t) == t
            except (TypeError, ValueError):
                whole = False
            if not whole:
                raise GranpError(f"frame {t!r} is not a frame number (an integer)")
            if not lo <= t <= hi:
                raise GranpError(f"frame {t} is outside recording {rec.id}'s frames {lo}-{hi}")

    def _predict_frame(self, rec: Recording, frame: int, vehicles, calibration, empty_ok: bool) -> FramePrediction:
        proto = self.protocol
        f = resample(rec, proto.rate_hz, origin_frame=frame)
        f["recording"] = np.full(len(f["k"]), rec.id, np.int16)
        rows = np.flatnonzero((f["k"] == 0) & (np.arange(len(f["k"])) - f["first_row"] >= proto.hist_steps - 1))
        if vehicles is not None:
            rows = rows[np.isin(f["vehicle"][rows], np.asarray(list(vehicles)))]
        out = FramePrediction(frame)
        if not len(rows):
            if empty_ok:
                return out
            raise GranpError(self._no_history(rec, frame, vehicles))
        dist = self._predict_rows(f, rows, frame, rec.frame_rate)
        mm = dist.moment_matched() if isinstance(dist, GaussianMixture) else dist
        mean, cov = mm.mean, mm.cov
        if calibration is not None:
            calibrated = self._calibrated(f, rows, frame, rec.frame_rate, cov, calibration)
            if isinstance(dist, GaussianMixture):  # stretched about its point by the same factor as its covariance
                dist = dist.scaled((calibrated[..., 0, 0] / cov[..., 0, 0]).sqrt().to(mean.dtype))
                if dist.point != "mean":  # stretched about the mode (CS-LSTM's point): the mixture's mean moves
                    mean = dist.mixture_mean
            cov = calibrated
        modes = _modes_xy(dist) if isinstance(dist, GaussianMixture) else None
        sign = np.where(f["direction"][rows] == 2, 1.0, -1.0)[:, None]
        steps = np.arange(1, proto.fut_steps + 1) * rec.frame_rate / proto.rate_hz
        for i, r in enumerate(rows):
            lat = f["lat"][r] + mean[i, :, 0].numpy()
            lon = f["lon"][r] + mean[i, :, 1].numpy()
            # Travel frame (lat, lon) = sign * (y, x): swap the axes, the sign cancels in the covariance.
            mean_xy = np.stack([sign[i] * lon, sign[i] * lat], -1)
            cov_xy = cov[i].numpy()[:, ::-1, ::-1].copy()
            out[int(f["vehicle"][r])] = {"frames": frame + steps, "mean_xy": mean_xy, "cov_xy": cov_xy}
            if modes is not None:
                weights, m_lat, m_lon, m_cov = (x[i] for x in modes)
                out[int(f["vehicle"][r])].update(
                    weights=weights,
                    modes_mean_xy=np.stack([sign[i] * (f["lon"][r] + m_lon), sign[i] * (f["lat"][r] + m_lat)], -1),
                    modes_cov_xy=m_cov,
                )
        return out

    def _no_history(self, rec: Recording, frame: int, vehicles) -> str:
        """Why nothing is predicted at `frame`, with the next frame where a vehicle (of those listed) could be."""
        proto = self.protocol
        span = rec.tracks.groupby("id")["frame"].agg(["min", "max"])
        if vehicles is not None:
            span = span[span.index.isin(list(vehicles))]
        # A full history at t: the track starts (hist_steps - 1) steps before t and reaches t.
        start = np.ceil(span["min"].to_numpy() + (proto.hist_steps - 1) * rec.frame_rate / proto.rate_hz - 1e-9)
        last = span["max"].to_numpy()
        later = np.maximum(start, frame)[(start <= last) & (last >= frame)]
        who = "no vehicle" if vehicles is None else "no listed vehicle"
        hint = f"the next frame where one has it: {int(later.min())}" if len(later) else "none has it later"
        seconds = (proto.hist_steps - 1) / proto.rate_hz
        return f"recording {rec.id}, frame {frame}: {who} with a full {seconds:g} s history ({hint})"

    def _predict_rows(self, f: dict, rows: np.ndarray, frame: int, fps: float):
        """The predicted distribution of the resampled recording's `rows` (5 Hz steps k, k = 0 at `frame`)."""
        proto = self.protocol
        ptr, nbr_row, nbr_cell = neighbours_in_grid(f, rows.astype(np.int32), proto)
        samples = {
            "row": rows.astype(np.int32),
            "frame": np.round(frame + f["k"][rows] * fps / proto.rate_hz).astype(np.int32),
            "lat": np.zeros(len(rows), np.int8),
            "lon": np.zeros(len(rows), np.int8),
            "nbr_ptr": ptr,
            "nbr_row": nbr_row,
            "nbr_cell": nbr_cell,
        }
        # With scene context, the model builds each scene's context from the recording's past before its step.
        ds = self.module.model.prediction_set(SampleSet(f, samples, proto, "recording", has_future=False))
        return self.predict_distribution(ds[np.arange(len(rows))])

    def _calibrated(self, f: dict, rows: np.ndarray, frame: int, fps: float, cov: torch.Tensor,
                    calibration: OnlineCalibration) -> torch.Tensor:  # fmt: skip
        """`cov` of the predictions at k = 0 scaled by the predictions made every second before, on the
        truths observed by k = 0 (a step after it, or past a vehicle's track, counts as not observed)."""
        proto = self.protocol
        back = np.arange(1, int(np.ceil(calibration.window_s + proto.fut_steps / proto.rate_hz)) + 1) * proto.rate_hz
        index = np.arange(len(f["k"]))
        past = np.flatnonzero(np.isin(f["k"], -back) & (index - f["first_row"] >= proto.hist_steps - 1))
        if not len(past):
            return cov
        past_pred = self._predict_rows(f, past, frame, fps)
        if isinstance(past_pred, GaussianMixture):
            past_pred = past_pred.moment_matched()
        mean_p, cov_p = past_pred.mean, past_pred.cov
        ahead = np.arange(1, proto.fut_steps + 1)
        later = past[:, None] + ahead
        seen = (later <= f["last_row"][past][:, None]) & (f["k"][past][:, None] + ahead <= 0)
        later = np.minimum(later, f["last_row"][past][:, None])
        truth = np.stack([f["lat"][later] - f["lat"][past][:, None], f["lon"][later] - f["lon"][past][:, None]], -1)
        truth[~seen] = np.nan
        keys = np.stack([f["recording"][past], f["direction"][past], f["k"][past]], -1)
        query = np.stack([f["recording"][rows], f["direction"][rows], f["k"][rows]], -1)
        return calibration.calibrate(mean_p, cov_p, truth, keys, query, cov).to(cov.dtype)


def _modes_xy(g: GaussianMixture) -> tuple[np.ndarray, ...]:
    """A mixture's weights [B, K] and its components' lat, lon offsets [B, K, 25] and covariances
    [B, K, 25, 2, 2] with the axes in the recording's (x, y) order (the sign of the direction cancels)."""
    m = g.components.mean.numpy()
    return g.weights.numpy(), m[..., 0], m[..., 1], g.components.cov.numpy()[..., ::-1, ::-1].copy()


def _stamps(folder: Path, recording_id: int) -> tuple:
    """(name, mtime in ns, size) of a recording's CSV files: a change to any of them means reading it again."""
    out = []
    for kind, path in recording_paths(folder, recording_id).items():
        if kind != "image" and path.exists():
            st = path.stat()
            out.append((path.name, st.st_mtime_ns, st.st_size))
    return tuple(out)
