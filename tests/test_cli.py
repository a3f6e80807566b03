"""The command line as one whole: every help page lists its choices and says what it reads and writes,
`granp models` is the registry, train --model takes the packaged config, evaluate reads the model from
--ckpt, every old spelling still works and says what replaced it, --json - prints JSON, checkpoint strip,
and every `granp` line of the user documentation parses."""

import argparse
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from conftest import TINY_MODEL_OPTIONS, one_line_error
from granp.cli import COMMANDS, build_parser, main
from granp.core.errors import GranpError
from granp.models import registry

ROOT = Path(__file__).parents[1]


def _leaf_parsers(parser, path=()):
    """(command words, parser) of every parser that runs something (no subcommands of its own)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for action in subs:
        for name, sub in action.choices.items():
            yield from _leaf_parsers(sub, (*path, name))


def _deprecation(capsys, line: str) -> str:
    """stdout, once stderr held the deprecation `line`."""
    captured = capsys.readouterr()
    assert line in captured.err.splitlines(), captured.err
    return captured.out


# -- help pages -------------------------------------------------------------------------------------
LEAVES = [words for words, _ in _leaf_parsers(build_parser())]


def test_every_command_has_a_leaf_and_the_top_help_states_the_naming_rule():
    assert {words[0] for words in LEAVES} == {name for name, _, _ in COMMANDS}
    top = build_parser().format_help()
    for part in ("--recordings DIR", "--data DIR", "--ckpt FILE", "--run DIR", "--out", "--json PATH", "--json -"):
        assert part in top, part


@pytest.mark.parametrize("words", LEAVES, ids=[" ".join(w) for w in LEAVES])
def test_every_help_exits_0_lists_its_choices_and_says_what_it_reads_and_writes(words, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "2000")  # no line breaks inside a value (argparse wraps at hyphens)
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([*words, "--help"])
    assert exit_info.value.code == 0
    page = " ".join(capsys.readouterr().out.split())  # unwrapped
    parser = dict(_leaf_parsers(build_parser()))[words]
    for action in parser._actions:
        for choice in action.choices or ():
            assert str(choice) in page, (action.option_strings, choice)
    description = " ".join(parser.description.split())
    assert "Reads" in description and re.search(r"[Ww]rites", description), words
    assert "the config's" not in page or words == ("train",)  # benchmark and sweep take no --config


def test_help_loads_neither_torch_nor_numpy_and_is_fast():
    code = (
        "import sys, time; t = time.perf_counter(); from granp.cli import build_parser; build_parser().format_help(); "
        "print(any(m in sys.modules for m in ('torch', 'numpy', 'yaml', 'lightning')), time.perf_counter() - t)"
    )
    loaded, seconds = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                     check=True).stdout.split()  # fmt: skip
    assert loaded == "False" and float(seconds) < 2.0


def test_value_lists_copied_for_a_fast_help_match_their_sources():
    import typing

    from lightning.fabric.connector import _PRECISION_INPUT_STR, _PRECISION_INPUT_STR_ALIAS
    from lightning.pytorch.accelerators import AcceleratorRegistry
    from lightning.pytorch.strategies import StrategyRegistry

    from granp.commands import args, evaluate
    from granp.evaluation import online_calibration
    from granp.training import config

    assert set(args.ACCELERATORS) == {"auto", "gpu", *AcceleratorRegistry.available_accelerators()}
    assert set(args.STRATEGIES) == {"auto", *StrategyRegistry.available_strategies()}
    assert set(args.PRECISIONS) == {
        *typing.get_args(_PRECISION_INPUT_STR_ALIAS),
        *typing.get_args(_PRECISION_INPUT_STR),
    }
    assert args.LOGGERS == config.LOGGERS and args.BENCHMARK_BUDGET == config.BENCHMARK_BUDGET
    assert evaluate.CALIBRATIONS == online_calibration.CALIBRATIONS
    assert evaluate.STATISTICS == online_calibration.STATISTICS
    cal = online_calibration.OnlineCalibration()
    assert evaluate.DEFAULTS == {k: getattr(cal, k) for k in evaluate.DEFAULTS}


def test_budget_helps_say_the_defaults_and_why_they_differ():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    pages = {name: " ".join(sub.choices[name].format_help().split()) for name in ("train", "benchmark", "sweep")}
    assert "benchmark and sweep default to 200000" in pages["train"] and "default to 5" in pages["train"]
    for name in ("benchmark", "sweep"):
        assert "default 200000: the same finite budget for every model, so the comparison is fair" in pages[name]
        assert "default 5:" in pages[name] and "granp train: off" in pages[name]


# -- granp models ---------------------------------------------------------------------------------
def test_models_lists_every_registered_model_with_the_registrys_flags(capsys):
    from granp.training.config import packaged_config

    assert main(["models", "--json", "-"]) == 0
    rows = json.loads(capsys.readouterr().out)["models"]
    assert [r["name"] for r in rows] == list(registry.names()) == sorted(registry._models(), key=registry.names().index)
    for r in rows:
        cls = registry.model_class(r["name"])
        assert r["needs_training"] == cls.needs_training and r["has_likelihood"] == cls.has_likelihood, r
        path = packaged_config(r["name"])
        assert r["config"] == (f"granp/configs/{path.name}" if path else "defaults")
        assert r["description"] and "\n" not in r["description"]
    assert {r["name"]: (r["needs_training"], r["has_likelihood"]) for r in rows}["cv"] == (False, True)
    assert {r["name"]: r["has_likelihood"] for r in rows}["sgan"] is False
    assert main(["models"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert len(text) == 1 + len(rows)
    for line, r in zip(text[1:], rows):
        assert line.split()[:4] == [r["name"], r["config"], "yes" if r["needs_training"] else "no",
                                    "yes" if r["has_likelihood"] else "no"]  # fmt: skip
        assert line.endswith(r["description"])


def test_model_names_are_hyphenated_and_the_old_one_resolves_with_one_line(capsys, monkeypatch):
    assert all("_" not in name for name in registry.names())
    assert (Path(registry.__file__).parents[1] / "configs" / "slstm-ar.yaml").is_file()
    monkeypatch.setattr(registry, "_warned", set())
    assert registry.model_class("slstm_ar") is registry.model_class("slstm-ar")
    assert registry.model_class("slstm_ar") is registry.model_class("slstm-ar")
    one_line_error(capsys, "granp: model name 'slstm_ar' is deprecated, use 'slstm-ar'")
    with pytest.raises(GranpError, match="unknown model 'nope'"):
        registry.model_class("nope")


def test_an_old_slstm_ar_checkpoint_loads_and_is_called_slstm_ar_no_more(tiny_prepared, tmp_path, capsys,
                                                                         monkeypatch):  # fmt: skip
    from granp.data.prepared import PreparedData
    from granp.training.checkpoints import checkpoint_model, load_checkpoint
    from granp.training.config import TrainConfig
    from granp.training.lit_model import LitModel

    data = PreparedData(tiny_prepared)
    config = TrainConfig(model="slstm-ar", options=TINY_MODEL_OPTIONS["slstm-ar"]).to_dict()
    module = LitModel(config, data.stats, data.protocol.to_dict())
    old = tmp_path / "old.ckpt"
    config_then = {**config, "model": "slstm_ar"}  # what a checkpoint saved before the rename holds
    torch.save({"state_dict": module.state_dict(),
                "hyper_parameters": {"config": config_then, "stats": data.stats, "protocol": data.protocol.to_dict()}},
               old)  # fmt: skip
    monkeypatch.setattr(registry, "_warned", set())
    assert checkpoint_model(old) == "slstm-ar"
    assert type(load_checkpoint(old, "slstm-ar").model).__name__ == "SLSTMAR"
    one_line_error(capsys, "granp: model name 'slstm_ar' is deprecated, use 'slstm-ar'")  # once per process
    assert main(["ablate", "--ckpt", str(old), "--data", str(tiny_prepared), "--out", str(tmp_path / "abl")]) == 2
    one_line_error(capsys, "a slstm-ar checkpoint has no parts to ablate")
    assert not (tmp_path / "abl").exists()


# -- train --model ----------------------------------------------------------------------------------
def test_train_model_takes_its_packaged_config(tiny_prepared, tmp_path, capsys):
    from granp.training.config import TrainConfig, packaged_config

    out = tmp_path / "run"
    assert main(["train", "--data", str(tiny_prepared), "--out", str(out), "--model", "slstm", "--max-steps", "2",
                 "--quiet"]) == 0  # fmt: skip
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    packaged = TrainConfig.load(packaged_config("slstm")).to_dict()
    assert resolved["model"] == "slstm" and resolved["max_steps"] == 2
    for key in ("lr", "batch_size", "grad_clip", "max_epochs", "options"):
        assert resolved[key] == packaged[key], key
    assert resolved["lr"] != TrainConfig().lr  # the packaged file's, not the defaults


def test_train_model_against_a_config_of_another_model_is_one_line(tiny_run, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--data", str(tiny_run["data"]), "--out", str(out), "--config", str(tiny_run["cfg"]), "--quiet"]
    assert main([*argv, "--model", "cslstm", "--max-steps", "1"]) == 2
    one_line_error(capsys, "--model cslstm:", "configures model 'granp'")
    assert main(["train", "--data", str(tiny_run["data"]), "--out", str(out), "--model", "cv"]) == 2
    one_line_error(capsys, "'cv' is not trained")
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["train", "--data", str(tiny_run["data"]), "--out", str(out), "--model", "nope"])
    one_line_error(capsys, "argument --model: invalid choice: 'nope'")


# -- evaluate reads the model from --ckpt -----------------------------------------------------------
def test_evaluate_reads_the_model_from_the_checkpoint_and_says_which_spread(tiny_run, tmp_path, capsys):
    ckpt, data = tiny_run["out"] / "checkpoints" / "best.ckpt", str(tiny_run["data"])
    path = tmp_path / "eval.json"
    assert main(["evaluate", "--ckpt", str(ckpt), "--data", data, "--json", str(path), "--quiet", "--split", "val",
                 "--calibrate", "none", "--accelerator", "cpu"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "granp on the val split" in out and "spreads: the model's own (--calibrate none)" in out
    result = json.loads(path.read_text())
    assert result["model"] == "granp" and result["calibration"]["method"] == "none" and result["device"] == "cpu"
    assert main(["evaluate", "--ckpt", str(ckpt), "--model", "granp", "--data", data, "--json", "-", "--quiet",
                 "--split", "val"]) == 0  # fmt: skip
    captured = capsys.readouterr()
    online = json.loads(captured.out)  # --json -: stdout is the JSON alone, the table goes to stderr
    assert online["calibration"]["method"] == "online" and "spreads: online calibration" in captured.err
    assert online["rmse_m"] == pytest.approx(result["rmse_m"])


def test_evaluate_refuses_a_model_that_is_not_the_checkpoints(tiny_run, capsys):
    ckpt, data = tiny_run["out"] / "checkpoints" / "best.ckpt", str(tiny_run["data"])
    for model in ("slstm", "cv"):
        assert main(["evaluate", "--ckpt", str(ckpt), "--model", model, "--data", data]) == 2
        one_line_error(capsys, f"{ckpt}: a granp checkpoint, not {model} (--model: leave it out")
    assert main(["evaluate", "--data", data]) == 2
    one_line_error(capsys, "give --ckpt FILE (a trained model) or --model cv")


def test_inference_device_options(tiny_run, capsys):
    from granp.core.devices import OnDevice, resolve_inference_device
    from granp.data.prepared import PreparedData
    from granp.training.checkpoints import load_checkpoint

    assert str(resolve_inference_device("cpu", None)) == "cpu" and str(resolve_inference_device("cpu", "1")) == "cpu"
    for accelerator, devices, message in (("cpu", "2", "inference runs on one device"),
                                          ("gpu", "0,1", "inference runs on one device"),
                                          ("auto", "two", "--devices two: expected auto, 1"),
                                          ("tpu", None, "inference runs on one of auto, cpu, cuda, gpu, mps")):  # fmt: skip
        with pytest.raises(GranpError, match=re.escape(message)):
            resolve_inference_device(accelerator, devices)
    if not torch.cuda.is_available():
        with pytest.raises(GranpError, match="--accelerator cuda: device 'cuda': this machine has no CUDA GPU"):
            resolve_inference_device("cuda", None)
    # The plots' view of a model on another device: CPU batches in, CPU results out (checked here on the CPU).
    net = load_checkpoint(tiny_run["out"] / "checkpoints" / "best.ckpt").model
    split = net.prediction_set(PreparedData(tiny_run["data"]).split("test"))
    batch = split[torch.arange(4).numpy()]
    on = OnDevice(net, torch.device("cpu"))
    assert on.prediction_set is not None and on.options == net.options
    torch.testing.assert_close(on.predict(batch).mean, net.predict(batch).mean)


# -- old spellings ----------------------------------------------------------------------------------
def test_old_spellings_parse_to_the_new_ones_with_one_line(capsys):
    args = build_parser().parse_args(["simulate", "--out", "x", "--recordings", "3"])
    assert args.count == 3
    one_line_error(capsys, "granp simulate: --recordings is deprecated, use --count")
    args = build_parser().parse_args(["evaluate", "--model", "cv", "--data", "d", "--device", "cpu"])
    assert args.device == "cpu"
    one_line_error(capsys, "granp evaluate: --device is deprecated, use --accelerator and --devices")
    assert build_parser().parse_args(["simulate", "--out", "x", "--count", "2"]).count == 2
    assert capsys.readouterr().err == ""


def test_old_positional_folders_and_prepare_highd_still_work(tiny_prepared, tmp_path, capsys):
    recordings, data = tiny_prepared.parent / "highd", str(tiny_prepared)
    assert main(["inspect", str(recordings)]) == 0
    out = _deprecation(capsys, "granp inspect: the positional DIR is deprecated, use --recordings DIR")
    assert out.startswith("recording 01: ")
    assert main(["verify", data]) == 0
    assert "files match summary.json" in _deprecation(
        capsys, "granp verify: the positional DIR is deprecated, use --data DIR"
    )
    assert main(["realism", data, "--json"]) == 0
    out = _deprecation(capsys, "granp realism: the positional DIR is deprecated, use --data DIR")
    assert "brake_share" in json.loads(out)
    out = tmp_path / "prep"
    assert main(["prepare", "--highd", str(recordings), "--recordings", "1", "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines() == ["granp prepare: --highd is deprecated, use --recordings",
                                         "granp prepare: --recordings LIST (with --highd) is deprecated, use --ids LIST"]  # fmt: skip
    assert [r["recording"] for r in json.loads((out / "summary.json").read_text())["inputs"]] == [1]
    assert main(["inspect"]) == 2
    one_line_error(capsys, "granp inspect: error: the following arguments are required: --recordings")


def test_evaluate_device_still_works(tiny_prepared, capsys):
    assert main(["evaluate", "--model", "cv", "--data", str(tiny_prepared), "--device", "cpu", "--json", "-"]) == 0
    out = _deprecation(capsys, "granp evaluate: --device is deprecated, use --accelerator and --devices")
    assert json.loads(out)["device"] == "cpu"
    assert (
        main(["evaluate", "--model", "cv", "--data", str(tiny_prepared), "--device", "cpu", "--accelerator", "cpu"])
        == 2
    )
    assert "--device: give --accelerator and --devices instead, not both" in capsys.readouterr().err


# -- --json - ----------------------------------------------------------------------------------------
def test_json_dash_prints_json_and_json_path_writes_it(tiny_prepared, tmp_path, capsys):
    recordings, data = str(tiny_prepared.parent / "highd"), str(tiny_prepared)
    for argv, key in ((["inspect", "--recordings", recordings], "recordings"), (["realism", "--data", data], "brake_share"),
                      (["models"], "models")):  # fmt: skip
        assert main([*argv, "--json", "-"]) == 0
        assert key in json.loads(capsys.readouterr().out), argv
        path = tmp_path / f"{argv[0]}.json"
        assert main([*argv, "--json", str(path)]) == 0
        assert key in json.loads(path.read_text()) and f"wrote {path}" in capsys.readouterr().out


# -- granp checkpoint strip --------------------------------------------------------------------------
def test_checkpoint_strip(tiny_run, tmp_path, capsys):
    from granp.training.checkpoints import load_checkpoint

    ckpt = tiny_run["out"] / "checkpoints" / "last.ckpt"
    small = tmp_path / "small.ckpt"
    assert main(["checkpoint", "strip", str(ckpt), "--out", str(small)]) == 0
    assert f"wrote {small}: " in capsys.readouterr().out
    assert small.stat().st_size < ckpt.stat().st_size
    assert type(load_checkpoint(small).model).__name__ == "GRANP"
    assert main(["checkpoint", "strip", str(tiny_run["data"] / "summary.json"), "--out", str(tmp_path / "x.ckpt")]) == 2
    one_line_error(capsys, "not a granp checkpoint")
    assert not (tmp_path / "x.ckpt").exists()


# -- the documentation's command lines ---------------------------------------------------------------
def _doc_pages() -> list[Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs").glob("*/*.md"))]
    return [p for p in pages if "experiments" not in p.relative_to(ROOT).parts]


def doc_command_lines(text: str) -> list[str]:
    """Every line of a shell block (```bash, ```sh, ```console, ```) that starts with `granp `,
    continuation lines joined."""
    lines, block, shell, buffer = [], False, False, ""
    for raw in text.splitlines():
        stripped = raw.strip()
        if stripped.startswith("```"):
            block = not block
            shell = block and stripped[3:].strip() in ("", "bash", "sh", "shell", "console")
            buffer = ""
            continue
        if not shell:
            continue
        line = buffer + stripped.removeprefix("$ ")
        if line.endswith("\\"):
            buffer = line[:-1] + " "
            continue
        buffer = ""
        if line.startswith("granp "):
            lines.append(line)
    return lines


def test_doc_command_lines_are_found():
    text = "```bash\ngranp a --b \\\n  --c d   # note\necho granp\n```\ngranp prose\n```python\ngranp x\n```\ngranp y\n"
    assert doc_command_lines(text) == ["granp a --b  --c d   # note"]


DOC_LINES = [(page.relative_to(ROOT).as_posix(), line) for page in _doc_pages()
             for line in doc_command_lines(page.read_text())]  # fmt: skip


def test_the_docs_have_command_lines():
    assert len(DOC_LINES) > 40
    assert {page for page, _ in DOC_LINES} >= {"README.md", "docs/training.md", "docs/evaluation.md"}


@pytest.mark.parametrize("page,line", DOC_LINES, ids=[f"{p}:{i}" for i, (p, _) in enumerate(DOC_LINES)])
def test_every_documented_command_line_parses(page, line, capsys):
    words = shlex.split(line.split(" #")[0], comments=True)
    try:
        build_parser().parse_args(words[1:])
    except SystemExit as exc:
        pytest.fail(f"{page}: `{line}` does not parse (exit {exc.code}): {capsys.readouterr().err.strip()}")
    assert capsys.readouterr().err == "", f"{page}: `{line}` uses an old spelling"
