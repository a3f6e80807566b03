"""`granp benchmark`: several models trained alike over several seeds, evaluated alike: the paper's Table I.

    from granp.experiments.benchmark.run import run_benchmark

    run_benchmark(data, ["cv", "slstm", "cslstm"], "runs/bench", seeds=[0, 1, 2],
                  budget={"max_samples": 200_000, "patience": 5, "val_every_n_samples": 20_000})

Every trained model gets the same budget (granp.training.budget: optimiser steps,
training samples seen, early stopping on validation; the config files' epochs and
minutes do not count) and, per seed, one run in OUT/runs/NAME/seedS. Each run
is evaluated on the test split and on its samples that have an ego
(granp.data.ego, the subset PiP's figures are comparable on), with the same
metrics, batch size and inference threads for every model (granp.evaluation.evaluate).
Writes OUT/benchmark.json (schema: docs/benchmark_schema.md), OUT/benchmark.md and
OUT/benchmark.png/.svg (RMSE and NLL against horizon, mean and seed band), atomically.

Configurations: NAME.yaml from the folder `configs` (argument), else from the folder
in the environment variable GRANP_BENCHMARK_CONFIGS (for the command line), else the
packaged one (granp/configs/NAME.yaml, the paper's settings), else TrainConfig's
defaults with `model: NAME`. `overrides` (a YAML file: model name -> options) changes
some of them for this benchmark (e.g. a pre-training schedule that fits the budget);
budget and seed always come from the arguments.

Resuming, across sessions too: a finished run (run.json "finished") is reused when its
config.yaml and run.json match the asked configuration, budget, seed and data SHA-256
(granp.training.run_folder.finished_checkpoint); a run with other settings is moved aside to
seedS.replaced-N and trained again, so a rerun after a model's options changed redoes
only that model. An interrupted run resumes from its last checkpoint. A run's evaluations are kept in its folder and reused while
the checkpoint's SHA-256, data, seed and inference settings are the same.

The steps, one module each: `plan` (check the request, each model's configuration),
`execute` (train or reuse a run, evaluate it), `aggregate` (mean and standard deviation
over seeds), `results` (benchmark.json's schema, reading it back, Table I as Markdown)
and `run` (the whole, in that order). `results` loads no training code, so a report can
read a benchmark cheaply; importing this package loads none of them.
"""
