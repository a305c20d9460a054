"""``python -m labflow.cli``."""

from labflow.cli import main

main()
