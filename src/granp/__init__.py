"""granp: highway vehicle trajectory prediction with calibrated uncertainty.

The public API, importable from `granp` itself:

- `Predictor`: a trained model; `predict_recording`, `predict_frames`, `predict_prepared`;
- `read_recording`: one highD-format recording of a folder;
- `simulate` and `SimulationConfig`: the simulator behind `granp simulate`;
- `prepare`: recordings to train/val/test samples, behind `granp prepare`;
- `PreparedData`: a prepared folder, whose splits are PyTorch datasets;
- `OnlineCalibration`: online spread calibration for `Predictor.predict_recording`;
- `causal_recording`: a recording whose states are re-estimated from past positions only, as an
  onboard tracker has them (`granp prepare --states causal`);
- `load_checkpoint`: any checkpoint, opened safely.

Each name is imported the first time it is used, so `import granp` (and `granp --help`) loads
neither torch nor the model code.
"""

__version__ = "0.2.0"

# Public name -> (module, name there).
_PUBLIC = {
    "Predictor": ("granp.serving.predictor", "Predictor"),
    "read_recording": ("granp.io.highd", "read_recording"),
    "simulate": ("granp.sim.recordings", "simulate_dataset"),
    "SimulationConfig": ("granp.sim.recordings", "DatasetConfig"),
    "prepare": ("granp.data.preparation", "prepare"),
    "PreparedData": ("granp.data.prepared", "PreparedData"),
    "OnlineCalibration": ("granp.evaluation.online_calibration", "OnlineCalibration"),
    "causal_recording": ("granp.data.causal_states", "causal_recording"),
    "load_checkpoint": ("granp.training.checkpoints", "load_checkpoint"),
}

__all__ = [
    "__version__",
    "Predictor",
    "read_recording",
    "simulate",
    "SimulationConfig",
    "prepare",
    "PreparedData",
    "OnlineCalibration",
    "causal_recording",
    "load_checkpoint",
]

# For type checkers and editors (which take a module-level TYPE_CHECKING = False as typing's, without
# importing typing here); at run time __getattr__ imports each name on first use.
TYPE_CHECKING = False
if TYPE_CHECKING:
    from granp.data.causal_states import causal_recording as causal_recording
    from granp.data.preparation import prepare as prepare
    from granp.data.prepared import PreparedData as PreparedData
    from granp.evaluation.online_calibration import OnlineCalibration as OnlineCalibration
    from granp.io.highd import read_recording as read_recording
    from granp.serving.predictor import Predictor as Predictor
    from granp.sim.recordings import DatasetConfig as SimulationConfig
    from granp.sim.recordings import simulate_dataset as simulate
    from granp.training.checkpoints import load_checkpoint as load_checkpoint


def __getattr__(name: str):
    import importlib

    try:
        module, attr = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'granp' has no attribute '{name}'") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # the next use is a plain attribute
    return value


def __dir__() -> list[str]:
    return list(__all__)
