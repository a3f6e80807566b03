"""Using a trained model: the Python Predictor (granp.serving.predictor, also `from granp import Predictor`),
ONNX export (granp.serving.export) and a runtime for the exported file (granp.serving.onnx_runtime)."""
