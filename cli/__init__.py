"""The ``boundary-learn`` command line (installed as the ``boundary_learn_cli`` package)."""
