import numpy as np
import pytest
import torch

from granp import __version__
from granp.cli import main
from granp.datasets.prepared import PreparedData


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"granp {__version__}"


def test_plain_dataloader_with_collate(tiny_prepared):
    split = PreparedData(tiny_prepared).split("train")
    loader = torch.utils.data.DataLoader(split, batch_size=7, shuffle=False, collate_fn=split.collate)
    first = next(iter(loader))
    direct = split[np.arange(7)]
    assert first["hist"].shape == (7, 16, 4) and first["fut"].shape == (7, 25, 2)
    for key, value in direct.items():
        assert torch.equal(first[key], value), key
