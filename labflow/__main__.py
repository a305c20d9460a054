"""``python -m labflow``: the ``labflow`` console script."""

from labflow.console import main

main()
