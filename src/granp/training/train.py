"""`granp train`: fit a model on a prepared dataset with PyTorch Lightning."""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint, OnExceptionCheckpoint
from lightning.pytorch.loggers import CSVLogger

from granp import __version__
from granp.atomic import atomic_path
from granp.config import TrainConfig
from granp.datasets.datamodule import PreparedDataModule
from granp.errors import GranpError
from granp.report import RUN_INFO
from granp.training.init import init_stats, load_init_weights
from granp.training.lit_model import LitModel

CONFIG_NAME = "config.yaml"
INTERRUPTED = "interrupted"  # written on Ctrl-C or an error, removed by Lightning when training ends normally


def quiet_lightning() -> None:
    # Lightning's tips (e.g. about DataLoader workers on a 2-core CPU) only add noise here.
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    warnings.filterwarnings("ignore", ".*GPU available but not used.*")
    # OnExceptionCheckpoint makes Lightning look for a "last" checkpoint on a fresh fit; we pass the path ourselves.
    warnings.filterwarnings("ignore", ".*was called without a model.*")
    warnings.filterwarnings("ignore", ".*Checkpoint directory .* exists and is not empty.*")
    warnings.filterwarnings("ignore", r'.*ckpt_path="last"\) is set, but there is no last checkpoint.*')


def resume_checkpoint(out: Path) -> Path | None:
    """The newest of last.ckpt (end of an epoch) and interrupted.ckpt (an interruption)."""
    found = [p for p in (out / "checkpoints" / "last.ckpt", out / "checkpoints" / f"{INTERRUPTED}.ckpt") if p.exists()]
    return max(found, key=lambda p: p.stat().st_mtime_ns) if found else None


def train(data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False, progress: bool = True) -> Path:
    """Train into `out`; returns the path of the best checkpoint."""
    out = Path(out)
    quiet_lightning()
    cfg_path = out / CONFIG_NAME
    last = resume_checkpoint(out)
    if resume:
        if last is None:
            raise GranpError(f"{out / 'checkpoints'}: no checkpoint to resume from")
        saved = TrainConfig.load(cfg_path)
        if saved.to_dict() != {**cfg.to_dict(), "max_epochs": saved.max_epochs, "max_minutes": saved.max_minutes}:
            raise GranpError(f"{cfg_path}: the run was started with other options; resume with the same ones")
    elif cfg_path.exists():
        raise GranpError(f"{out}: already holds a run; use --resume to continue it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    cfg.save(cfg_path)
    with atomic_path(out / RUN_INFO) as tmp:
        tmp.write_text(json.dumps({"data": str(Path(data).resolve()), "granp_version": __version__}, indent=2) + "\n")

    L.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = PreparedDataModule(data, seed=cfg.seed, num_workers=cfg.num_workers, drop_last=True)
    dm.setup()
    # A fine-tuned model keeps its checkpoint's normalisation (training/init.py says why).
    stats = init_stats(cfg.init, dm.data.protocol, data) if cfg.init else dm.data.stats
    module = LitModel(cfg.to_dict(), stats, dm.data.protocol.to_dict())
    dm.batch_size = module.model.loader_batch_size(cfg.batch_size)
    train_split = dm.splits["train"]
    if len(train_split) <= dm.batch_size:
        raise GranpError(f"{data}: {len(train_split)} training samples, need more than one batch of {dm.batch_size}")
    if len(dm.splits["val"]) == 0:
        raise GranpError(f"{data}: the validation split is empty")
    if not resume:
        if cfg.init:
            load_init_weights(module, cfg.init)
        module.model.setup_training(train_split, cfg.seed)

    ckpt_dir = out / "checkpoints"
    callbacks = [
        ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val_nll_nats_m", mode="min", enable_version_counter=False),
        # Every finished epoch, and an interruption, leave last.ckpt to resume from.
        ModelCheckpoint(dirpath=ckpt_dir, filename="last", save_top_k=1, enable_version_counter=False),
        OnExceptionCheckpoint(dirpath=ckpt_dir, filename=INTERRUPTED),
    ]
    trainer = L.Trainer(
        default_root_dir=out,
        max_epochs=cfg.max_epochs,
        max_time={"minutes": cfg.max_minutes} if cfg.max_minutes else None,
        accelerator=cfg.accelerator,
        devices=cfg.devices,
        # A resumed run logs to the next version_N folder, keeping the earlier logs.
        logger=CSVLogger(out, name="logs"),
        callbacks=callbacks,
        gradient_clip_val=cfg.grad_clip,
        enable_progress_bar=progress,
        enable_model_summary=False,
        deterministic=True,
        num_sanity_val_steps=0,
    )
    trainer.fit(module, dm, ckpt_path=str(last) if resume else None)
    best = ckpt_dir / "best.ckpt"
    return best if best.exists() else ckpt_dir / "last.ckpt"
