"""`granp train`: fit a model on a prepared dataset with PyTorch Lightning."""

from __future__ import annotations

import logging
import signal
import warnings
from pathlib import Path

import lightning as L
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import EMAWeightAveraging, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from granp.core.errors import GranpError
from granp.data.datamodule import PreparedDataModule
from granp.models.registry import model_class
from granp.training.budget import budget_callbacks, trainer_budget, used
from granp.training.callbacks import ResumePoints, StepSeeds, TrainingInterrupted
from granp.training.checkpoints import atomic_checkpoint_io
from granp.training.config import TrainConfig
from granp.training.finetune import init_stats, load_init_weights
from granp.training.lit_gan import AdversarialLitModel
from granp.training.lit_model import LitModel
from granp.training.run_folder import BEST, CHECKPOINTS, LAST, check_new_run, check_resumable, mark_finished, write_run
from granp.training.spread_scale import split_holdout, write_spread_scale


def quiet_lightning() -> None:
    # Lightning's tips (e.g. about DataLoader workers on a 2-core CPU) only add noise here.
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    warnings.filterwarnings("ignore", ".*GPU available but not used.*")
    warnings.filterwarnings("ignore", ".*Checkpoint directory .* exists and is not empty.*")
    # Validation metrics are gathered across processes before they are logged: every process logs the same value.
    warnings.filterwarnings("ignore", ".*when logging on epoch level in distributed setting.*")


def make_trainer(cfg: TrainConfig, **kwargs) -> L.Trainer:
    """Lightning's Trainer with the hardware options of `cfg`; one that Lightning refuses (no such
    device here, a strategy that does not fit) is a GranpError naming the options."""
    hardware = {k: getattr(cfg, k) for k in ("accelerator", "devices", "strategy", "precision", "deterministic")}
    asked = ", ".join(f"{k}={v}" for k, v in hardware.items())
    quiet_lightning()  # before the first Trainer: it prints its tips when it is made
    try:
        # PreparedDataModule gives each process its share itself (exact resume, no padded repeats).
        trainer = L.Trainer(**hardware, use_distributed_sampler=False, **kwargs)
    except (ValueError, RuntimeError, TypeError, ImportError, MisconfigurationException) as exc:
        raise GranpError(f"trainer options ({asked}): {' '.join(str(exc).split())}") from None
    return trainer


def check_hardware(cfg: TrainConfig) -> None:
    """Refuses hardware options this machine cannot run, without writing anything (benchmark and
    sweep call it before their first run)."""
    make_trainer(cfg, logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False)
    make_logger(cfg, None)


def make_logger(cfg: TrainConfig, out: Path | None):
    """CSV logs in out/logs, or TensorBoard event files there (the optional extra granp[tensorboard]).

    A resumed run logs to the next version_N folder, keeping the earlier logs. With `out`
    None only checks that the logger can be made."""
    if cfg.logger == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise GranpError(
                "option 'logger': tensorboard is not installed; pip install 'granp[tensorboard]' or use --logger csv"
            )
        return TensorBoardLogger(out, name="logs", default_hp_metric=False) if out is not None else None
    return CSVLogger(out, name="logs") if out is not None else None


def train(data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False, progress: bool = True) -> Path:
    """Train into `out`; returns the path of the best checkpoint.

    Everything is checked (options, data, model construction, the run folder) before
    anything is written, so a failed start leaves `out` as it was. Training is exact
    to resume: see granp.training.callbacks (StepSeeds, ResumePoints) and ResumableLoader.
    """
    out = Path(out)
    if not resume:
        check_new_run(out)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = PreparedDataModule(data, seed=cfg.seed, num_workers=cfg.num_workers, drop_last=True)
    dm.setup()
    data_sha256 = dm.data.sha256
    last = check_resumable(out, cfg, data_sha256) if resume else None
    # A fine-tuned model keeps its checkpoint's normalisation (training/init.py says why).
    stats = init_stats(cfg.init, dm.data.protocol, data) if cfg.init else dm.data.stats
    try:
        lit = AdversarialLitModel if model_class(cfg.model).adversarial else LitModel
        module = lit(cfg.to_dict(), stats, dm.data.protocol.to_dict())
    except (ValueError, AssertionError, TypeError, RuntimeError) as exc:  # options the model's layers cannot take
        default = TrainConfig(model=cfg.model).options
        asked = ", ".join(f"{k}={v}" for k, v in cfg.options.items() if default.get(k) != v) or "its default options"
        raise GranpError(
            f"model '{cfg.model}' with {asked}: {' '.join(str(exc).split()) or type(exc).__name__}"
        ) from None
    dm.batch_size = module.model.loader_batch_size(cfg.batch_size)
    dm.model = module.model  # the model says how its batches are served (scene context)
    holdout = None
    if cfg.spread_holdout:  # held out of everything training reads: samples, context sets, residual scales
        dm.splits["train"], holdout = split_holdout(dm.splits["train"], cfg.spread_holdout)
    train_split = dm.splits["train"]
    if len(train_split) <= dm.batch_size:
        raise GranpError(f"{data}: {len(train_split)} training samples, need more than one batch of {dm.batch_size}")
    if len(dm.splits["val"]) == 0:
        raise GranpError(f"{data}: the validation split is empty")
    if not resume:
        if cfg.init:
            load_init_weights(module, cfg.init)
        module.model.setup_training(train_split, cfg.seed)

    ckpt_dir = out / CHECKPOINTS
    metric, mode = module.model.monitor
    callbacks = [
        ModelCheckpoint(
            dirpath=ckpt_dir, filename=Path(BEST).stem, monitor=metric, mode=mode, enable_version_counter=False
        ),  # fmt: skip
        *budget_callbacks(cfg, module.model),
        ResumePoints(ckpt_dir, cfg.checkpoint_every_n_steps),
        StepSeeds(cfg.seed),
    ]
    if cfg.ema_decay is not None:
        callbacks.append(EMAWeightAveraging(decay=cfg.ema_decay))
    trainer = make_trainer(
        cfg,
        default_root_dir=out,
        **trainer_budget(cfg),
        logger=make_logger(cfg, out),
        callbacks=callbacks,
        plugins=[atomic_checkpoint_io()],
        gradient_clip_val=cfg.grad_clip
        if module.automatic_optimization
        else None,  # a GAN clips its generator's itself
        enable_progress_bar=progress,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    if trainer.is_global_zero:  # under DDP every process runs this function; one writes the run folder
        write_run(out, cfg, data, data_sha256)
    try:
        trainer.fit(module, dm, ckpt_path=str(last) if resume else None, weights_only=True)
    except TrainingInterrupted:
        raise KeyboardInterrupt from None
    except SystemExit:  # Lightning's answer to a KeyboardInterrupt it caught (a second Ctrl-C)
        if trainer.interrupted:
            signal.signal(signal.SIGINT, signal.default_int_handler)  # Lightning left Ctrl-C ignored
            raise KeyboardInterrupt from None
        raise
    best = ckpt_dir / BEST
    if trainer.is_global_zero:
        done = used(trainer, cfg, len(train_split), best)
        if holdout is not None and best.exists():
            done["spread_scale"] = write_spread_scale(best, holdout)
            done["holdout_samples"] = len(holdout)
        mark_finished(out, done)
    return best if best.exists() else ckpt_dir / LAST
