"""Run folders, checkpoints and resuming: the one place every command goes through.

A run folder (from `granp train`):

- `config.yaml`: the resolved configuration (written only once every check passed);
- `run.json`: the data folder, the hash of its contents, the granp version and, once
  training ended normally, `"finished": true`;
- `checkpoints/last.ckpt`: the resume point (every `checkpoint_every_n_steps` steps,
  every epoch, at the end and on Ctrl-C); `checkpoints/best.ckpt`: lowest validation NLL.

Checkpoints are read with `torch.load(weights_only=True)`: tensors and plain
containers only, so a checkpoint cannot run code when it is opened. One that needs
more is refused.
"""

from __future__ import annotations

import json
import pickle
import re
import zipfile
from pathlib import Path

from lightning.pytorch.callbacks import Callback

from granp.config import BUDGET_KEYS  # how long to train: a resumed run may change it
from granp.errors import GranpError

CONFIG_NAME = "config.yaml"
RUN_INFO = "run.json"
CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"
BEST = "best.ckpt"


# -- checkpoints ------------------------------------------------------------------------------
def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's contents (tensors on the CPU), read without running any of its pickle code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise GranpError(f"{path}: checkpoint not found")
    if not zipfile.is_zipfile(path):
        raise GranpError(f"{path}: not a granp checkpoint (not a PyTorch checkpoint archive)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL (\S+)", str(exc))
        what = f"it needs {found.group(1)}" if found else " ".join(str(exc).split())[:120]
        raise GranpError(
            f"{path}: refused: the checkpoint holds more than weights and plain data ({what}); "
            "granp loads weights only, so such a file cannot run code"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise GranpError(f"{path}: not a granp checkpoint ({' '.join(str(exc).split())[:160]})") from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not {"config", "stats", "protocol"} <= set(hp) or "state_dict" not in ckpt:
        raise GranpError(f"{path}: not a granp checkpoint (no model configuration and weights)")
    return ckpt


def checkpoint_model(path: str | Path) -> str:
    """The model name a checkpoint holds (granp, slstm, ...)."""
    return str(read_checkpoint(path)["hyper_parameters"]["config"].get("model"))


def resolve_device(device: str | None = None):
    """A torch.device: "auto" (or None) is cuda when this machine has a GPU, else cpu."""
    import torch

    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise GranpError(
            f"device '{device}': not a device name such as cpu, cuda, cuda:1 ({' '.join(str(exc).split())[:120]})"
        ) from None
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise GranpError(f"device '{device}': this machine has no CUDA GPU (use cpu or auto)")
    if resolved.type == "cuda" and resolved.index is not None and resolved.index >= torch.cuda.device_count():
        raise GranpError(f"device '{device}': this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    return resolved


def load_checkpoint(
    path: str | Path, model: str | None = None, needs_graph_attention: bool = False, device: str | None = "cpu"
):
    """The LitModel of a checkpoint, on `device` (see resolve_device; default the CPU), in eval mode.

    `model` refuses a checkpoint of another model; `needs_graph_attention` one of a model without
    graph attention (TrajectoryModel.has_graph_attention). Both with one line naming the file.
    """
    from granp.models.registry import model_class
    from granp.training.lit_model import LitModel

    path = Path(path)
    ckpt = read_checkpoint(path)
    hp = ckpt["hyper_parameters"]
    kind = hp["config"].get("model")
    if model is not None and kind != model:
        raise GranpError(f"{path}: a {kind} checkpoint, not {model}")
    try:
        cls = model_class(kind)
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    if needs_graph_attention and not cls.has_graph_attention:
        raise GranpError(f"{path}: a {kind} checkpoint; this command needs a model with attention (granp)")
    try:
        module = LitModel(hp["config"], hp["stats"], hp["protocol"])
        module.load_state_dict(ckpt["state_dict"])
    except GranpError as exc:
        raise GranpError(f"{path}: {exc}") from None
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise GranpError(f"{path}: does not fit a {kind} model ({' '.join(str(exc).split())[:160]})") from None
    module.eval()
    return module.to(resolve_device(device))


# -- run folders ------------------------------------------------------------------------------
def resume_checkpoint(out: str | Path) -> Path | None:
    """The run's resume point, if it has one."""
    last = Path(out) / CHECKPOINTS / LAST
    return last if last.exists() else None


def run_info(out: str | Path) -> dict | None:
    path = Path(out) / RUN_INFO
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GranpError(f"{path}: truncated or not JSON ({exc})") from None


# How often to save and where the curves go: changes nothing that is trained.
SAVING_KEYS = ("checkpoint_every_n_steps", "logger")


def _differences(out: Path, cfg, ignore: tuple[str, ...]) -> list[str]:
    """Options of `cfg` that differ from the run's config.yaml, leaving out `ignore`."""
    from granp.config import TrainConfig

    saved, asked = TrainConfig.load(out / CONFIG_NAME).to_dict(), cfg.to_dict()
    return sorted(k for k in saved.keys() | asked.keys() if k not in ignore and saved.get(k) != asked.get(k))


def check_resumable(out: Path, cfg, data_sha256: str) -> Path:
    """The checkpoint to resume `out` from, after checking the run was started with `cfg` (budget aside) on this data."""
    last = resume_checkpoint(out)
    if last is None:
        raise GranpError(f"{out / CHECKPOINTS}: no checkpoint to resume from; start the run without --resume")
    diff = _differences(out, cfg, BUDGET_KEYS + SAVING_KEYS)
    if diff:
        raise GranpError(f"{out / CONFIG_NAME}: the run was started with other options ({', '.join(diff)}); "
                         "resume with the same ones")  # fmt: skip
    check_same_data(out, data_sha256)
    read_checkpoint(last)  # refuses an unsafe or damaged checkpoint before Lightning opens it
    return last


def check_same_data(out: Path, data_sha256: str) -> None:
    info = run_info(out) or {}
    if "data_sha256" not in info:
        raise GranpError(
            f"{out / RUN_INFO}: records no data hash (made by an older granp); use another --out or remove {out}"
        )
    if info["data_sha256"] != data_sha256:
        raise GranpError(f"{out}: was trained on other data (data hash {str(info.get('data_sha256'))[:16]}, "
                         f"now {data_sha256[:16]}); use the same --data or another --out")  # fmt: skip


def check_new_run(out: Path) -> None:
    """A fresh start refuses a folder that holds a run with something to continue."""
    if resume_checkpoint(out) is not None:
        raise GranpError(f"{out}: already holds a run; use --resume to continue it or choose another --out")


def write_run(out: Path, cfg, data: str | Path, data_sha256: str) -> None:
    """config.yaml and run.json: written once every check has passed, just before training starts."""
    from granp import __version__
    from granp.atomic import atomic_path

    out.mkdir(parents=True, exist_ok=True)
    cfg.save(out / CONFIG_NAME)
    info = {
        "data": str(Path(data).resolve()),
        "data_sha256": data_sha256,
        "granp_version": __version__,
        "finished": False,
    }
    with atomic_path(out / RUN_INFO) as tmp:
        tmp.write_text(json.dumps(info, indent=2) + "\n")


def mark_finished(out: Path, used: dict | None = None) -> None:
    """run.json says the run finished, and what it used (granp.training.budget.used: steps, samples seen, ...)."""
    from granp.atomic import atomic_path

    info = {**(run_info(out) or {}), "finished": True, **({"used": used} if used else {})}
    with atomic_path(out / RUN_INFO) as tmp:
        tmp.write_text(json.dumps(info, indent=2) + "\n")


def finished_checkpoint(run: Path, cfg, data_sha256: str) -> Path | None:
    """The best checkpoint of a run that finished with exactly `cfg` (budget included) on this data.

    None if `run` holds no finished run; a finished run with other options or data is refused.
    """
    info = run_info(run)
    if not info or not info.get("finished"):
        return None
    diff = _differences(run, cfg, SAVING_KEYS)
    if diff:
        raise GranpError(f"{run}: holds a finished run with other options ({', '.join(diff)}); "
                         "choose another --out or remove it")  # fmt: skip
    check_same_data(run, data_sha256)
    for name in (BEST, LAST):
        if (run / CHECKPOINTS / name).exists():
            return run / CHECKPOINTS / name
    raise GranpError(f"{run / CHECKPOINTS}: the finished run's checkpoints are missing; remove {run} to train again")


# -- exact resume -----------------------------------------------------------------------------
class TrainingInterrupted(Exception):
    """Ctrl-C during training, after the resume point was saved."""


def step_seed(seed: int, step: int, stage: int = 0) -> int:
    import numpy as np

    return int(np.random.SeedSequence([seed, step, stage]).generate_state(1)[0])


class StepSeeds(Callback):
    """Reseeds every random number generator before each training step (and each validation)
    from (seed, step): the noise of a step does not depend on what ran before it in this
    process, so a resumed run draws what an uninterrupted one draws."""

    def __init__(self, seed: int):
        self.seed = seed

    @staticmethod
    def _seed(value: int) -> None:
        import random

        import numpy as np
        import torch

        random.seed(value)
        np.random.seed(value)
        torch.manual_seed(value)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._seed(step_seed(self.seed, trainer.global_step))

    def on_validation_epoch_start(self, trainer, pl_module):
        self._seed(step_seed(self.seed, trainer.global_step, 1))


class ResumePoints(Callback):
    """Saves checkpoints/last.ckpt every `every_n_steps` steps and at the end of each epoch.

    Ctrl-C sets a flag: the step in progress finishes, last.ckpt is saved at that
    consistent point and TrainingInterrupted ends the run (a second Ctrl-C stops at once).
    """

    def __init__(self, ckpt_dir: Path, every_n_steps: int):
        self.path, self.every = Path(ckpt_dir) / LAST, every_n_steps
        self._stop = False
        self._previous_handler = None

    def _save(self, trainer) -> None:
        trainer.save_checkpoint(self.path)

    def on_train_start(self, trainer, pl_module):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():

            def on_sigint(signum, frame):
                if self._stop:
                    raise KeyboardInterrupt
                self._stop = True

            self._previous_handler = signal.signal(signal.SIGINT, on_sigint)

    def _restore_handler(self) -> None:
        import signal

        if self._previous_handler is not None:
            signal.signal(signal.SIGINT, self._previous_handler)
            self._previous_handler = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self._stop:
            self._save(trainer)
            raise TrainingInterrupted
        if trainer.global_step % self.every == 0:
            self._save(trainer)

    def on_train_epoch_end(self, trainer, pl_module):
        self._save(trainer)

    def on_train_end(self, trainer, pl_module):
        self._restore_handler()

    def on_exception(self, trainer, pl_module, exception):
        self._restore_handler()


def atomic_checkpoint_io():
    """Lightning's checkpoint writer, writing to a temporary sibling and renaming: a kill at any
    moment leaves the previous checkpoint or the new one, never a truncated file."""
    import torch
    from lightning.pytorch.plugins.io import TorchCheckpointIO

    from granp.atomic import atomic_path

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None):
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                torch.save(checkpoint, tmp)

    return AtomicCheckpointIO()
