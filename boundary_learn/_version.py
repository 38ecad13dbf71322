"""Single source of the toolkit version (kept equal to ``pyproject.toml``)."""

__version__ = "0.1.0"
