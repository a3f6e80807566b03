"""Any registered model in PyTorch Lightning: its own loss for training, shared metrics for validation and test.

`trainer.validate` / `trainer.test` log the metrics of granp.metrics (gathered across
processes, so every process logs the figures of the whole split); `trainer.predict`
returns per batch the samples' ids and the model's prediction.
"""

from __future__ import annotations

import lightning as L
import torch

from granp.core.protocol import Protocol
from granp.metrics.trajectory import TrajectoryMetrics
from granp.models.registry import build_model, model_options, saved_options


class LitModel(L.LightningModule):
    def __init__(self, config: dict, stats: dict, protocol: dict):
        super().__init__()
        self.save_hyperparameters()
        self.config = config
        options = model_options(config["model"], saved_options(config["model"], config["options"]))
        self.model = build_model(config["model"], options, stats, Protocol(**protocol))
        if config.get("spread_holdout"):  # fitted after training (granp.training.spread_scale); ones until then
            self.model.register_buffer("spread_scale", torch.ones(protocol["fut_steps"]))
        # Child modules, so they follow the model's device; their states are not saved in checkpoints.
        self.val_metrics = TrajectoryMetrics(protocol["rate_hz"])
        self.test_metrics = TrajectoryMetrics(protocol["rate_hz"])

    def training_step(self, batch, batch_idx):
        out = self.model.training_loss(batch, self.current_epoch)
        # A batch with nothing to learn from skips the optimiser step; under DDP every process skips it
        # together (the others would wait for its gradients forever).
        if self.trainer.strategy.reduce_boolean_decision(out is None, all=False):
            return None
        n = len(batch["hist"])
        for key, value in out.items():
            self.log(f"train_{key}", value, prog_bar=key in ("loss", "kl_nats"), batch_size=n)
        return out["loss"]

    def validation_step(self, batch, batch_idx):
        self.val_metrics.update(self.model.predict(batch), batch["fut"], batch)

    def on_validation_epoch_end(self):
        self._log_metrics("val", self.val_metrics)

    def test_step(self, batch, batch_idx):
        self.test_metrics.update(self.model.predict(batch), batch["fut"], batch)

    def on_test_epoch_end(self):
        self._log_metrics("test", self.test_metrics)

    def predict_step(self, batch, batch_idx):
        """The batch's sample ids (index in its split, recording, vehicle, frame) and the model's
        prediction (a BivariateGaussian or mixture over the 5 s future, metres, travel frame)."""
        ids = {k: batch[k] for k in ("index", "recording", "vehicle", "frame")}
        return {**ids, "prediction": self.model.predict(batch)}

    def _log_metrics(self, stage: str, metrics: TrajectoryMetrics) -> None:
        if metrics.update_count == 0:
            return
        m = metrics.compute()  # every process's samples: the same figures on each process
        metrics.reset()
        self.log(f"{stage}_nll_nats_m", sum(m["nll_nats_m"]) / len(m["nll_nats_m"]), prog_bar=True)
        self.log(f"{stage}_rmse_m", sum(m["rmse_m"]) / len(m["rmse_m"]), prog_bar=True)
        for h, (r, n, c) in enumerate(zip(m["rmse_m"], m["nll_nats_m"], m["coverage95"]), start=1):
            self.log(f"{stage}_rmse_m_{h}s", r)
            self.log(f"{stage}_nll_nats_m_{h}s", n)
            self.log(f"{stage}_coverage95_{h}s", c)
        self.log(f"{stage}_n_samples", float(m["n_samples"]))

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.config["lr"])
