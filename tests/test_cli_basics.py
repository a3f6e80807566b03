import argparse
import subprocess
import sys

import numpy as np
import pytest
import torch

from granp import __version__
from granp.cli import COMMANDS, build_parser, main
from granp.data.prepared import PreparedData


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


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_every_command_is_wired_from_its_module_and_help_pages_print_single_percent_signs():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == [name for name, _, _ in COMMANDS]
    for name, _, module in COMMANDS:
        assert sub.choices[name].get_default("func") is module.run, name
    pages = [p.format_help() for p in _parsers(parser)]
    assert len(pages) >= 1 + len(COMMANDS) + 4  # and convert ngsim, plot uncertainty / attention / calibration
    assert [p.splitlines()[0] for p in pages if "%%" in p] == []


def test_help_loads_no_torch():
    code = "import sys; from granp.cli import build_parser; build_parser().format_help(); print('torch' in sys.modules)"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
        == "False"
    )
