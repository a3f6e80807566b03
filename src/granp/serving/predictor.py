"""Python API: load a checkpoint, predict mean and covariance of every future step.

    from granp.serving.predictor import Predictor
    p = Predictor.load("checkpoints/granp_sim.ckpt")
    out = p.predict_recording("data/sim", recording_id=1, frame=5000)
    out[42]["mean_xy"]   # [25, 2] centre (x, y) in the recording's own metres, at frames out[42]["frames"]
    out[42]["cov_xy"]    # [25, 2, 2]

Predictions use the checkpoint's own context set (`context: paper`, training-split
pairs stored at training time) or each scene's causal context, built from the
recording's (or prepared split's) observed past before the frame (`context: scene`);
no prepared data is needed to predict a recording. `predict_recording(...,
calibration=OnlineCalibration())` also scales the covariances by how wrong the
predictions of the seconds before were on the states observed by the frame
(granp.evaluation.online_calibration).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from granp.core.errors import GranpError
from granp.core.protocol import Protocol
from granp.data.prepared import PreparedData, SampleSet
from granp.data.samples import neighbours_in_grid
from granp.evaluation.online_calibration import OnlineCalibration
from granp.io.highd import Recording, read_recording
from granp.io.resample import resample


class Predictor:
    def __init__(self, module):
        self.module = module
        self.protocol = Protocol(**module.hparams.protocol)

    @classmethod
    def load(cls, ckpt: str | Path, device: str | None = None) -> Predictor:
        """`device`: where the model runs (auto, the default: cuda if this machine has one, else cpu)."""
        from granp.training.checkpoints import load_checkpoint

        return cls(load_checkpoint(ckpt, device=device or "auto"))

    @property
    def device(self) -> torch.device:
        return self.module.device

    @torch.no_grad()
    def predict(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean [B, 25, 2] and covariance [B, 25, 2, 2] in the travel frame (lat, lon), relative to the target at t;
        computed on the model's device, returned on the CPU."""
        from lightning.fabric.utilities.apply_func import move_data_to_device

        g = self.module.model.predict(move_data_to_device(batch, self.device))
        return g.mean.cpu(), g.cov.cpu()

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
    ) -> dict[int, dict]:
        """Predict every vehicle (or those listed) that has a full 3 s history at `frame`.

        Returns {vehicle id: {"frames": [25] future frame numbers (fractional if the
        recording is not a multiple of 5 Hz), "mean_xy": [25, 2], "cov_xy": [25, 2, 2]}}
        in the recording's own coordinates: the vehicle centre (x, y) in metres, y down.
        `calibration`: also predict every vehicle once a second over the calibration window
        before `frame` and scale the covariances by how wrong those were on the states
        observed by `frame` (granp.evaluation.online_calibration; nothing after `frame` is read).
        """
        rec = recording if isinstance(recording, Recording) else read_recording(recording, recording_id or 1)
        proto = self.protocol
        f = resample(rec, proto.rate_hz, origin_frame=frame)
        f["recording"] = np.full(len(f["k"]), rec.id, np.int16)
        rows = np.flatnonzero((f["k"] == 0) & (np.arange(len(f["k"])) - f["first_row"] >= proto.hist_steps - 1))
        if vehicles is not None:
            rows = rows[np.isin(f["vehicle"][rows], np.asarray(list(vehicles)))]
        if not len(rows):
            raise GranpError(
                f"recording {rec.id}, frame {frame}: no vehicle with a full {(proto.hist_steps - 1) / proto.rate_hz:g} s history"
            )
        mean, cov = self._predict_rows(f, rows, frame, rec.frame_rate)
        if calibration is not None:
            cov = self._calibrated(f, rows, frame, rec.frame_rate, cov, calibration)
        sign = np.where(f["direction"][rows] == 2, 1.0, -1.0)[:, None]
        steps = np.arange(1, proto.fut_steps + 1) * rec.frame_rate / proto.rate_hz
        out = {}
        for i, r in enumerate(rows):
            lat = f["lat"][r] + mean[i, :, 0].numpy()
            lon = f["lon"][r] + mean[i, :, 1].numpy()
            # Travel frame (lat, lon) = sign * (y, x): swap the axes, the sign cancels in the covariance.
            mean_xy = np.stack([sign[i] * lon, sign[i] * lat], -1)
            cov_xy = cov[i].numpy()[:, ::-1, ::-1].copy()
            out[int(f["vehicle"][r])] = {"frames": frame + steps, "mean_xy": mean_xy, "cov_xy": cov_xy}
        return out

    def _predict_rows(self, f: dict, rows: np.ndarray, frame: int, fps: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictions of the resampled recording's `rows` (5 Hz steps k, k = 0 at `frame`)."""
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
        return self.predict(ds[np.arange(len(rows))])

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
        mean_p, cov_p = self._predict_rows(f, past, frame, fps)
        ahead = np.arange(1, proto.fut_steps + 1)
        later = past[:, None] + ahead
        seen = (later <= f["last_row"][past][:, None]) & (f["k"][past][:, None] + ahead <= 0)
        later = np.minimum(later, f["last_row"][past][:, None])
        truth = np.stack([f["lat"][later] - f["lat"][past][:, None], f["lon"][later] - f["lon"][past][:, None]], -1)
        truth[~seen] = np.nan
        keys = np.stack([f["recording"][past], f["direction"][past], f["k"][past]], -1)
        query = np.stack([f["recording"][rows], f["direction"][rows], f["k"][rows]], -1)
        return calibration.calibrate(mean_p, cov_p, truth, keys, query, cov).to(cov.dtype)
