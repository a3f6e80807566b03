"""Run folders: what `granp train` writes, resumes from and reuses.

A run folder:

- `config.yaml`: the resolved configuration (written only once every check passed);
- `run.json`: the data folder, the hash of its contents, the granp version and, once
  training ended normally, `"finished": true`;
- `checkpoints/last.ckpt`: the resume point (every `checkpoint_every_n_steps` steps,
  every epoch, at the end and on Ctrl-C); `checkpoints/best.ckpt`: lowest validation NLL.
"""

from __future__ import annotations

import json
from pathlib import Path

from granp.core.atomic import atomic_path
from granp.core.errors import GranpError
from granp.training.checkpoints import read_checkpoint
from granp.training.config import (  # BUDGET_KEYS: how long to train, a resumed run may change it
    BUDGET_KEYS,
    TrainConfig,
)

CONFIG_NAME = "config.yaml"
RUN_INFO = "run.json"
CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"
BEST = "best.ckpt"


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
