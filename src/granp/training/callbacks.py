"""Lightning callbacks that make a run resume exactly: per-step seeds and resume points."""

from __future__ import annotations

from pathlib import Path

from lightning.pytorch.callbacks import Callback

from granp.training.run_folder import LAST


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
