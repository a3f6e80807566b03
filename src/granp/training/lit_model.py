"""Any registered model in PyTorch Lightning: its own loss for training, shared metrics for validation."""

from __future__ import annotations

import lightning as L
import torch

from granp.datasets.protocol import Protocol
from granp.metrics.trajectory import TrajectoryMetrics
from granp.models.registry import build_model, model_options


class LitModel(L.LightningModule):
    def __init__(self, config: dict, stats: dict, protocol: dict):
        super().__init__()
        self.save_hyperparameters()
        self.config = config
        self.model = build_model(config["model"], model_options(config["model"], config["options"]), stats, Protocol(**protocol))
        self._val_metrics: TrajectoryMetrics | None = None

    def training_step(self, batch, batch_idx):
        out = self.model.training_loss(batch, self.current_epoch)
        if out is None:
            return None  # Lightning skips the optimiser step
        n = len(batch["hist"])
        for key, value in out.items():
            self.log(f"train_{key}", value, prog_bar=key in ("loss", "kl_nats"), batch_size=n)
        return out["loss"]

    def on_validation_epoch_start(self):
        self._val_metrics = TrajectoryMetrics(self.hparams.protocol["rate_hz"])

    def validation_step(self, batch, batch_idx):
        self._val_metrics.update(self.model.predict(batch), batch["fut"], batch)

    def on_validation_epoch_end(self):
        if not self._val_metrics.sq_err:
            return
        m = self._val_metrics.compute()
        self.log("val_nll_nats_m", sum(m["nll_nats_m"]) / len(m["nll_nats_m"]), prog_bar=True)
        self.log("val_rmse_m", sum(m["rmse_m"]) / len(m["rmse_m"]), prog_bar=True)
        for h, (r, n, c) in enumerate(zip(m["rmse_m"], m["nll_nats_m"], m["coverage95"]), start=1):
            self.log(f"val_rmse_m_{h}s", r)
            self.log(f"val_nll_nats_m_{h}s", n)
            self.log(f"val_coverage95_{h}s", c)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.config["lr"])
