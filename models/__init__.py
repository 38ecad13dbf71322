"""Data package, not code: the trained models that ship with boundary_learn.

This folder is installed as ``boundary_learn._model_files`` (pyproject ``package-dir``) so the
model files (``*.npz``) and their cards (``README.md``, ``sca_comparison.*``) travel with the
package; :mod:`boundary_learn.models` finds and loads them by name.
"""
