"""``python -m mocapfit``: the same as the ``mocapfit`` command."""

from mocapfit.cli.main import main

main()
