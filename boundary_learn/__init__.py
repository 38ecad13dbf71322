"""boundary_learn — learn smooth joint-space safety boundaries for robot arms.

Pipeline (one subpackage per stage): ``robot`` → ``sampling`` → ``dataset`` → training → export →
control. Heavy dependencies (torch) are imported lazily, only by the stages that need them.
"""

from boundary_learn._version import __version__
from boundary_learn.errors import BoundaryLearnError

__all__ = ["BoundaryLearnError", "__version__", "load_dataset", "load_model", "models"]


def __getattr__(name: str):  # lazy public API (keeps `import boundary_learn` light)
    if name == "load_dataset":
        from boundary_learn.dataset import load_dataset

        return load_dataset
    if name == "load_model":
        from boundary_learn.export import load_model

        return load_model
    if name == "models":  # the bundled models: boundary_learn.models.path("panda_sca")
        import boundary_learn.models as models

        return models
    raise AttributeError(name)
