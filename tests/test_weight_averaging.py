"""The exponential moving average of the weights (TrainConfig.ema_decay, Lightning's EMAWeightAveraging)."""

import pytest
import torch
from tests.conftest import TINY_MODEL_OPTIONS

from granp.core.errors import GranpError
from granp.training.checkpoints import strip_checkpoint
from granp.training.config import TrainConfig
from granp.training.train import train

pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(**kw):
    return TrainConfig(model="slstm", batch_size=32, options=TINY_MODEL_OPTIONS["slstm"], **kw)


def _weights(path, key="state_dict"):
    return {k: v for k, v in torch.load(path, weights_only=True)[key].items() if torch.is_tensor(v)}


def test_a_run_with_ema_checkpoints_the_average_and_keeps_the_trained_weights_to_resume(tiny_prepared, tmp_path):
    # The average starts as the weights after the first step; a decay this close to 1 keeps it there, so
    # it must equal a one-step run's weights (same seed, deterministic) while the trained weights move on.
    train(tiny_prepared, tmp_path / "one", _cfg(max_steps=1), progress=False)
    train(tiny_prepared, tmp_path / "ema", _cfg(max_steps=4, ema_decay=1 - 1e-9), progress=False)
    first = _weights(tmp_path / "one" / "checkpoints" / "last.ckpt")
    last = tmp_path / "ema" / "checkpoints" / "last.ckpt"
    average, trained = _weights(last), _weights(last, "current_model_state")
    assert set(average) == set(first) == set(trained)
    assert max((average[k] - first[k]).abs().max().item() for k in first) < 1e-6
    assert max((trained[k] - first[k]).abs().max().item() for k in first) > 1e-4  # three more Adam steps
    # What ships is the average alone.
    shipped = torch.load(strip_checkpoint(last, tmp_path / "shipped.ckpt"), weights_only=True)
    assert "current_model_state" not in shipped and "averaging_state" not in shipped
    assert all(torch.equal(shipped["state_dict"][k], average[k]) for k in average)
    # Resumed, the run goes on from the trained weights and the average's state, not from the average.
    train(tiny_prepared, tmp_path / "ema", _cfg(max_steps=6, ema_decay=1 - 1e-9), resume=True, progress=False)
    resumed = _weights(last)
    assert max((resumed[k] - first[k]).abs().max().item() for k in first) < 1e-6
    assert torch.load(last, weights_only=True)["averaging_state"]["n_averaged"].item() == 6


def test_ema_decay_is_checked():
    for value in (0.0, 1.0, -0.5):
        with pytest.raises(GranpError, match=r"option 'ema_decay': must be in \(0, 1\), or null \(off\)"):
            TrainConfig(ema_decay=value)
