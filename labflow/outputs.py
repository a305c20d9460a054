"""Files a command writes outside the store (``-o``): checked before any work, written whole or not at all.

The rule, the same for every output path of the CLI:

- the path's folder exists and is writable, the path is not a folder, not a symbolic link, and is
  neither the store nor inside it;
- an existing file is replaced only where it is a file of the kind the command writes
  (:class:`FileKind`: an HTML page, its metrics JSON, a PNG, a labflow bundle) -- never anything
  labflow did not write; a command with ``--force`` also needs that flag to replace it;
- the file is written under a hidden temporary name in the same folder, flushed to disk, and
  renamed over the path (:func:`stage`, :func:`place`), so a reader sees the old file or the new
  one, never part of one. :func:`labflow.recipes._runtime.runner.run_recipe` stages a run's files before it
  commits the run's records and renames them after: a file that cannot be written stores nothing.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labflow.errors import InputError, reason

_SNIFF_BYTES = 1 << 16


@dataclass(frozen=True)
class FileKind:
    """What a command writes: its name for messages and how to recognise one already on disk.

    Attributes
    ----------
    what : str
        The kind in words, for messages ("an HTML page").
    recognise : callable
        ``recognise(path)``: whether the existing regular file at ``path`` is of this kind.
    """

    what: str
    recognise: Callable[[Path], bool]


def _head(path: Path, n: int = _SNIFF_BYTES) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


def _is_html(path: Path) -> bool:
    return _head(path, 256).lstrip().lower().startswith((b"<!doctype html", b"<html"))


def _is_report_json(path: Path) -> bool:
    """A report's metrics file as labflow writes it: a JSON object naming its record's id and ref."""
    if path.stat().st_size > 64 << 20:
        return False
    try:
        data = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError):
        return False
    return (isinstance(data, dict) and isinstance(data.get("record"), str) and len(data["record"]) == 64
            and isinstance(data.get("ref"), str))


def _is_png(path: Path) -> bool:
    return _head(path, 8) == b"\x89PNG\r\n\x1a\n"


def _is_bundle(path: Path) -> bool:
    """An HDF5 file whose root says ``format = labflow-bundle`` (what :mod:`labflow.store.bundle` writes)."""
    if _head(path, 8) != b"\x89HDF\r\n\x1a\n":
        return False
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            value = f.attrs.get("format")
    except (OSError, ValueError, KeyError):
        return False
    return (value.decode("utf-8", "replace") if isinstance(value, bytes) else value) == "labflow-bundle"


HTML = FileKind("an HTML page", _is_html)
REPORT_JSON = FileKind("a labflow report's metrics JSON", _is_report_json)
PNG = FileKind("a PNG image", _is_png)
BUNDLE = FileKind("a labflow bundle", _is_bundle)


def check_output(path: Path | str, kind: FileKind, *, option: str = "-o", store: Path | str | None = None,
                 force: bool | None = None) -> Path:
    """Refuse an output path the command could not, or must not, write; before any work starts.

    Parameters
    ----------
    path : path
        The file the command will write.
    kind : FileKind
        What it writes: an existing file is replaced only where it is of this kind.
    option : str
        The option that named the path, for messages ("-o", "--overlay").
    store : path, optional
        The store's folder: the output may be neither it nor inside it.
    force : bool, optional
        The command's ``--force``: ``False`` refuses any existing file; ``None`` (a command
        without ``--force``, such as a report that rewrites its page) replaces one of ``kind``.

    Returns
    -------
    Path
        ``path``, absolute (its folder resolved), where the file will be.

    Raises
    ------
    InputError
        One line naming the path, the rule and what to do.
    """
    given = Path(path)
    where = f"{option} {given}"
    if given.is_symlink():
        raise InputError(f"{where} is a symbolic link; labflow writes a file of its own there only: "
                         f"give the target's path or another name")
    if given.is_dir():
        raise InputError(f"{where} is a folder; give the name of the file to write, outside the store")
    folder = given.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise InputError(f"{where}: {folder} {what}; create the folder or choose another path")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{where}: folder {folder} is not writable; choose another path")
    target = folder.resolve() / given.name
    if store is not None:
        root = Path(store).resolve()
        if target == root or root in target.parents:
            raise InputError(f"{where} is inside the store {store}; write outputs outside the store folder")
    if target.exists():
        if force is False:
            raise InputError(f"{where} exists; choose another name or add --force to replace it")
        try:
            ours = target.is_file() and kind.recognise(target)
        except OSError as e:
            raise InputError(f"{where} exists and cannot be read ({reason(e)}); choose another name") from e
        if not ours:
            flag = "--force " if force else ""
            raise InputError(f"{where} exists and is not {kind.what}; {flag}replaces only {kind.what} "
                             f"labflow wrote: remove it yourself or choose another name")
    return target


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.part")


def stage(path: Path, data: bytes) -> Path:
    """Write ``data`` to a hidden temporary file beside ``path``, flushed to disk; returns it.

    Raises
    ------
    OSError
        Where the file cannot be written; nothing is left behind.
    """
    tmp = _temp_name(Path(path))
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def place(tmp: Path, path: Path) -> None:
    """Rename a staged file over ``path`` (atomic within its folder) and flush the folder."""
    os.replace(tmp, path)
    try:
        fd = os.open(Path(path).parent, os.O_RDONLY)
    except OSError:  # a platform without directory handles: the rename itself is done
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole or not at all (:func:`stage`, then :func:`place`)."""
    tmp = stage(Path(path), data)
    try:
        place(tmp, Path(path))
    finally:
        tmp.unlink(missing_ok=True)
    return Path(path)


@dataclass(frozen=True)
class OutputFile:
    """A file made from a run's output records: ``content(records)`` gives its bytes.

    ``records`` are the run's outputs in the order the recipe put them (records with ``id``,
    ``ref``, ``metadata`` and ``read(name)``), before and again after they are committed.
    """

    path: Path
    content: Callable[[Sequence[Any]], bytes]


def output_error(path: Path, error: OSError) -> InputError:
    """The one line for an output file that could not be written (nothing was stored)."""
    return InputError(f"cannot write {path}: {reason(error)}; nothing was stored")
