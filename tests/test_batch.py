"""The one batch definition (granp.core.batch) covers every key the loaders give and the export takes."""

import numpy as np
import pytest

from conftest import TINY_MODEL_OPTIONS
from granp.core.batch import FIELDS, MODEL_INPUTS, Batch
from granp.data.prepared import PreparedData
from granp.models.granp_options import GranpOptions
from granp.models.registry import build_model, model_options
from granp.serving.onnx_schema import INPUTS


def test_the_typed_dict_and_the_table_name_the_same_keys():
    assert set(Batch.__annotations__) == set(FIELDS)
    assert INPUTS is MODEL_INPUTS  # the export's inputs are the batch's model inputs, in their order
    for name, (shape, dtype, meaning) in FIELDS.items():
        assert isinstance(shape, tuple) and dtype in ("float32", "int64", "bool") and meaning, name


@pytest.mark.parametrize("model", ["plain", "scene", "similar", "pip"])
def test_every_key_a_loader_gives_is_defined(tiny_prepared, model):
    data = PreparedData(tiny_prepared)
    split = data.split("test")
    if model == "plain":
        batch = split[np.arange(8)]
    else:
        if model == "pip":
            net = build_model("pip", model_options("pip", TINY_MODEL_OPTIONS["pip"]), data.stats, data.protocol)
        else:
            opts = GranpOptions(hidden=8, heads=2, context=model, similar_bank=64, similar_k=4)
            net = build_model("granp", opts, data.stats, data.protocol)
        net.setup_training(data.split("train"), seed=0)
        batch = next(iter(net.make_loader(net.prediction_set(split), 8, training=False)))
    unknown = sorted(set(batch) - set(FIELDS))
    assert unknown == []
    assert {"hist", "fut", "nbr_hist", "adj"} <= set(batch)
    for key, value in batch.items():
        assert value.dim() == len(FIELDS[key][0]), key
