"""Option dataclasses (training options, every model's options) refuse a bad value on one line naming it."""

import pytest

from granp.core.errors import GranpError
from granp.core.protocol import Protocol
from granp.models.registry import _models, model_class, model_options
from granp.training.config import TrainConfig

BAD = [
    ("granp", {"hidden": 0}, "option 'hidden': must be at least 1, got 0"),
    ("granp", {"hidden": 30, "heads": 4}, "option 'heads': must be a divisor of hidden (30), got 4"),
    ("granp", {"z_sigma_min": 0.0}, "option 'z_sigma_min': must be positive, got 0.0"),
    ("granp", {"kl_weight": -1.0}, "option 'kl_weight': must be 0 or positive, got -1.0"),
    ("slstm", {"social_fc": 0}, "option 'social_fc': must be at least 1, got 0"),
    ("slstm-ar", {"lane_width_m": 0.0}, "option 'lane_width_m': must be positive, got 0.0"),
    ("cslstm", {"pretrain_epochs": -1}, "option 'pretrain_epochs': must be at least 0, got -1"),
    ("nlslstm", {"attention_dim": 10, "heads": 4}, "option 'heads': must be a divisor of attention_dim (10), got 4"),
    ("pip", {"conv2_filters": 0}, "option 'conv2_filters': must be at least 1, got 0"),
    (
        "sgan",
        {"noise_dim": 32, "decoder_hidden": 32},
        "option 'noise_dim': must be smaller than decoder_hidden (32), got 32",
    ),
    ("sgan", {"best_k": 0}, "option 'best_k': must be at least 1, got 0"),
]


@pytest.mark.parametrize("name,values,message", BAD, ids=[f"{n}-{m.split(':')[0]}" for n, _, m in BAD])
def test_model_options_refuse_bad_values_naming_the_option(name, values, message):
    with pytest.raises(GranpError) as info:
        model_class(name).Options(**values)
    assert str(info.value) == message
    with pytest.raises(GranpError) as info:
        model_options(name, values)
    assert str(info.value) == f"model '{name}': {message}"


@pytest.mark.parametrize("name", sorted(n for n in _models() if n != "cv"))
def test_every_model_options_check_their_types_on_construction(name):
    cls = model_class(name).Options
    first_int = next(f.name for f in cls.__dataclass_fields__.values() if f.type == "int")
    with pytest.raises(GranpError, match=f"^option '{first_int}': expected int, got 'big'$"):
        cls(**{first_int: "big"})
    assert cls() == model_options(name, {})  # the defaults pass


def test_training_options_refuse_bad_values_naming_the_option():
    with pytest.raises(GranpError, match=r"^option 'lr': must be positive, got 0\.0$"):
        TrainConfig(lr=0.0)
    with pytest.raises(GranpError, match=r"^option 'batch_size': must be at least 1, got 0$"):
        TrainConfig(batch_size=0)
    with pytest.raises(GranpError, match=r"^model 'slstm': option 'encoder_size': must be at least 1, got 0$"):
        TrainConfig(model="slstm", options={"encoder_size": 0})


def test_the_sample_protocol_refuses_bad_values_naming_the_option():
    assert Protocol(grid_length_ft=200) == Protocol()  # an int where a float is meant is the same protocol
    with pytest.raises(GranpError, match=r"^option 'stride': must be at least 1, got 0$"):
        Protocol(stride=0)
    with pytest.raises(GranpError, match=r"^option 'hist_steps': must be at least 2, got 1$"):
        Protocol(hist_steps=1)
    with pytest.raises(
        GranpError,
        match=r"^option 'split_val': must be below 1 - split_train \(0\.7\), so a test split is left, got 0\.3$",
    ):
        Protocol(split_val=0.3)
