site_name: granp
site_description: Highway vehicle trajectory prediction with calibrated uncertainty (GRANP) and the experimental system around it
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            # The docstrings are plain prose, not Google/NumPy/Sphinx sections: render them as Markdown, unparsed.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

# Strict build: a link to a missing page or anchor fails it.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Data:
      - highD layout and inspect: data/highd.md
      - Preparing samples: data/prepare.md
      - NGSIM: data/ngsim.md
      - CommonRoad scenarios: data/commonroad.md
      - Your own data: data/your-own-data.md
  - Simulator: simulator.md
  - Model: model.md
  - Training: training.md
  - Evaluation: evaluation.md
  - Benchmark:
      - Table I: benchmark.md
      - benchmark.json schema: benchmark_schema.md
  - Export and Python API:
      - Python API: python-api.md
      - ONNX export: export.md
  - Performance: performance.md
  - Development: development.md
  - Model card: model-card.md
  - Experiments:
      - experiments/index.md
      - "2026-12-14: Decodings compared on a short budget": experiments/2026-12-14-decodings-compared.md
      - "2026-12-14: Simulator: EIDM's driving error, the lane drop and the demand cycle": experiments/2026-12-14-eidm-and-the-lane-drop.md
      - "2026-12-14: Fine-tuning with `--init` on a small shifted dataset": experiments/2026-12-14-fine-tuning-on-congested-traffic.md
      - "2026-12-14: Where GRANP's time goes, and scene against paper context": experiments/2026-12-14-model-speed-profile.md
      - "2026-12-14: NGSIM conversion speed": experiments/2026-12-14-ngsim-conversion-speed.md
      - "2026-12-14: Paper context against scene context on mixed traffic": experiments/2026-12-14-paper-context-against-scene-context.md
      - "2026-12-14: Preparation speed": experiments/2026-12-14-prepare-speed.md
      - "2026-12-14: Ablations: what r*, z and the context contribute": experiments/2026-12-14-scene-context-ablations.md
      - "2026-12-14: Sensitivity analysis: hidden size x heads": experiments/2026-12-14-sensitivity-sweep.md
      - "2026-12-14: Under shift: the mixed-trained checkpoints on other traffic": experiments/2026-12-14-under-shift.md
      - "2026-12-15: Baselines' inputs: positions against kinematics": experiments/2026-12-15-baseline-inputs-kinematics-against-positions.md
      - "2026-12-15: Simulator: `congested`'s bottleneck and brake share": experiments/2026-12-15-congested-bottleneck.md
      - "2026-12-15: Paper, scene and similar context on a small budget": experiments/2026-12-15-context-modes-on-a-small-budget.md
      - "2026-12-15: Simulator: a desired-speed drift with IDM instead of EIDM's driving error": experiments/2026-12-15-desired-speed-drift-with-idm.md
      - "2026-12-15: Simulator: the crawl behind EIDM's queues, and scheduled closures": experiments/2026-12-15-eidm-crawl-and-scheduled-closures.md
      - "2026-12-15: Fine-tuned further: the KL's weight and a shorter deterministic window": experiments/2026-12-15-kl-weight-and-deterministic-window.md
      - "2026-12-15: Simulator: the lateral wander's time scale": experiments/2026-12-15-lateral-wander-time-scale.md
      - "2026-12-15: Simulator: making `mixed`'s congestion a fixed pattern": experiments/2026-12-15-mixed-congestion-as-a-fixed-pattern.md
      - "2026-12-15: Online spread calibration: the defaults, and what it repairs": experiments/2026-12-15-online-spread-calibration.md
      - "2026-12-15: ONNX export speed: OnnxPredictor against PyTorch": experiments/2026-12-15-onnx-export-speed.md
      - "2026-12-15: Retrained on the 8d62f7e simulator with the ELBO alone": experiments/2026-12-15-retrained-on-the-8d62f7e-simulator.md
      - "2026-12-15: Speed of GRANP with scene context: meeting the targets": experiments/2026-12-15-scene-context-speed-work.md
      - "2026-12-15: The shipped checkpoint trained on both simulators' traffic": experiments/2026-12-15-shipped-checkpoint-trained-on-both-simulators.md
      - "2026-12-15: Simulation time: where it goes, and the 90 s target": experiments/2026-12-15-simulation-timing.md
      - "2026-12-15: Giving z a job: `residuals_to` and `spread_from`": experiments/2026-12-15-spread-from-h-z.md
      - "2026-12-15: Table I on simulated `mixed` traffic, three seeds": experiments/2026-12-15-table-i-on-mixed-three-seeds.md
      - "2026-12-15: Training for the prediction evaluation makes: the prior term": experiments/2026-12-15-training-for-the-prediction-evaluation-makes.md
      - "2026-12-15: Simulator: a wave from downstream in every `mixed` cycle": experiments/2026-12-15-wave-zone-from-downstream.md
      - "2026-12-22: GRANP's decoder: one Gaussian against a mixture of three": experiments/2026-12-22-mixture-decoder-on-validation.md
      - "2026-12-22: Simulator: ramps and four lanes": experiments/2026-12-22-ramps-and-four-lanes.md
      - "2026-12-22: Simulator: tracking noise and frame rate": experiments/2026-12-22-tracking-noise.md
      - "2026-12-22: Causal input states": experiments/2026-12-22-causal-states.md
      - "2026-12-22: The shipped checkpoint on the four shifted sets": experiments/2026-12-22-shipped-checkpoint-on-the-shifted-sets.md
      - "2026-12-22: CommonRoad conversion speed": experiments/2026-12-22-commonroad-conversion-speed.md
      - "2026-12-22: The shipped checkpoint retrained on every condition": experiments/2026-12-22-shipped-checkpoint-retrained-on-every-condition.md
      - "2026-12-22: GRANP's speed with the mixture decoder": experiments/2026-12-22-mixture-decoder-speed.md
      - "2026-12-22: Why own-spread coverage falls to 0.90 at 5 s": experiments/2026-12-22-long-horizon-coverage.md
      - "2026-12-25: Table I trained to convergence": experiments/2026-12-25-table-i-trained-to-convergence.md
      - "2026-12-25: Recalibrating GRANP's spread after training": experiments/2026-12-25-recalibrating-the-spread.md
      - "2026-12-25: Online calibration in congestion": experiments/2026-12-25-online-calibration-in-congestion.md
      - "2026-12-25: GRANP's speed with its packaged config": experiments/2026-12-25-speed-with-the-packaged-config.md
      - "2026-12-25: One dense scene in 5 ms": experiments/2026-12-25-dense-scene-latency.md
  - Reference: reference/api.md
