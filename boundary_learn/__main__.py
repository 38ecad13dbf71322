"""``python -m boundary_learn`` = the ``boundary-learn`` command."""

from boundary_learn_cli.main import main

main()
