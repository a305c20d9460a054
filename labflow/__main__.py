"""``python -m labflow`` (and ``torchrun ... -m labflow``): the ``labflow`` command line."""

from labflow.cli.__main__ import main

if __name__ == "__main__":
    main()
