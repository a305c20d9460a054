"""Calling a third-party file parser (gwyfile, igor2, tifffile) at labflow's edge.

Those parsers raise many exception types on damaged input (struct, index, value, key, unicode,
their own) and log their complaints. Inside :func:`decoding` their loggers are quiet and any
exception becomes one :class:`~labflow.errors.InputError` line naming the file.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

from labflow.errors import InputError


@contextlib.contextmanager
def decoding(name: str, what: str, logger: str) -> Iterator[None]:
    """Run a third-party parse; turn its failure into InputError.

    Parameters
    ----------
    name
        File name, for the message.
    what
        What is being decoded (``"Igor binary wave"``), for the message.
    logger
        Name of the library's logger to silence meanwhile.
    """
    log = logging.getLogger(logger)
    level = log.level
    log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    except InputError:
        raise
    # The parser's failure modes are not documented as a closed set; every one of them means the
    # same to the user: the file cannot be decoded.
    except Exception as error:
        detail = f"{type(error).__name__}: {error}"
        detail = detail if len(detail) <= 100 else detail[:97] + "..."
        raise InputError(f"{name}: {what} cannot be decoded ({detail}); the file is damaged or "
                         f"not of this format") from None
    finally:
        log.setLevel(level)
