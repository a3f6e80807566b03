"""A GAN in PyTorch Lightning, trained as S-GAN's code trains it (Gupta et al. 2018, scripts/train.py).

For a model whose `adversarial` is True (granp.models.base): Lightning's manual
optimisation with two Adam optimisers at the run's learning rate, the generator's
(`model.generator_parameters()`) and the discriminator's (`model.discriminator`). Each
training batch is one optimiser step of one network, chosen by `model.step_kind(step)`
from the number of steps taken so far (so a resumed run goes on where it stopped):
`model.discriminator_loss(batch)` or `model.generator_loss(batch)`, the other network
frozen meanwhile; the generator's gradient norm is clipped at the run's `grad_clip`
(0: off), the discriminator's is not, as the code. Validation adds `val_ade_m`, the mean
of `model.validation_ade(batch)` over the split (the code's check_accuracy), which the
model names as its `monitor`: it selects best.ckpt and drives early stopping. Everything
else (validation and test metrics, prediction, checkpoints) is LitModel's.
"""

from __future__ import annotations

import torch
from torchmetrics import MeanMetric

from granp.training.lit_model import LitModel


class AdversarialLitModel(LitModel):
    def __init__(self, config: dict, stats: dict, protocol: dict):
        super().__init__(config, stats, protocol)
        self.automatic_optimization = False
        self.val_ade = MeanMetric()

    def configure_optimizers(self):
        lr = self.config["lr"]
        return [torch.optim.Adam(self.model.generator_parameters(), lr=lr),
                torch.optim.Adam(self.model.discriminator.parameters(), lr=lr)]  # fmt: skip

    def training_step(self, batch, batch_idx):
        opt_g, opt_d = self.optimizers()
        kind = self.model.step_kind(self.global_step)
        opt = opt_d if kind == "d" else opt_g
        self.toggle_optimizer(opt)
        out = self.model.discriminator_loss(batch) if kind == "d" else self.model.generator_loss(batch)
        opt.zero_grad()
        self.manual_backward(out["loss"])
        if kind == "g" and self.config["grad_clip"]:
            self.clip_gradients(opt, gradient_clip_val=self.config["grad_clip"], gradient_clip_algorithm="norm")
        opt.step()
        self.untoggle_optimizer(opt)
        n = len(batch["hist"])
        for key, value in out.items():
            self.log(f"train_{kind}_{key}", value, prog_bar=key == "loss", batch_size=n)

    def validation_step(self, batch, batch_idx):
        super().validation_step(batch, batch_idx)
        self.val_ade.update(self.model.validation_ade(batch))
        self.log("val_ade_m", self.val_ade, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch["hist"]))
