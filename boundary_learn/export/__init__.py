"""Exported models: the model file format and the torch-free evaluators (numpy only)."""

from boundary_learn.export.evaluators import SCAModel, load_model
from boundary_learn.export.modelfile import ModelFileError, read_model_file, write_model_file
from boundary_learn.export.tanh_core import MLPWeights, mlp_evaluate, mlp_value

__all__ = [
    "MLPWeights",
    "ModelFileError",
    "SCAModel",
    "load_model",
    "mlp_evaluate",
    "mlp_value",
    "read_model_file",
    "write_model_file",
]
