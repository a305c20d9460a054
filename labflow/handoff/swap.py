"""Replace a handoff package (its folder and, where asked, its zip) as one unit, and only one labflow wrote.

An export stages the new package in a hidden transaction folder beside the target ``DIR``::

    .DIR.part-PID-TOKEN/
        labflow-export.json   {"format": "labflow-handoff-export", "target": "DIR", "pid": PID, "host": ...}
        new/                  the new package folder, written and verified
        new.zip               its zip, written from new/ and checked (with --zip)
        READY                 created once new/ and new.zip are complete: the commit point
        old/, old.zip         the replaced package, moved here during the swap and removed with it

The swap is four renames in one folder (``DIR -> old``, ``new -> DIR``, ``DIR.zip -> old.zip``,
``new.zip -> DIR.zip``), then the transaction folder is removed. A SIGKILL can stop it anywhere, so
the next export first recovers every transaction of ``DIR`` whose process is dead: one without
``READY`` is rolled back (removed; the old package was never touched), one with ``READY`` is rolled
forward (each rename not yet done is done, then it is removed). After recovery the folder and the
zip are therefore both new or both old. Until then :func:`pending` finds the interrupted swap, and
``handoff verify`` refuses the package, naming it. A folder and a zip of one export hold the same
``manifest.json`` bytes (the manifest names its zip), so verify also refuses a pair whose manifests
differ, however they came to disagree.

Only what labflow wrote is ever replaced or removed (:func:`check_replaceable`): a package folder
whose ``manifest.json`` says ``labflow-handoff`` and that holds nothing but the files its manifest
lists, a zip of such a package, and transaction folders named as above that hold only the entries
above and whose process is dead. A store, or a folder holding one, is never replaced.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import zipfile
from collections.abc import Sequence
from pathlib import Path

from labflow.errors import InputError
from labflow.handoff.manifest import MANIFEST, MAX_MANIFEST_BYTES, PREVIEW
from labflow.machine import pid_alive

STORE_MARK = "labflow-store.json"
JOURNAL = "labflow-export.json"
READY = "READY"
ENTRIES = frozenset({JOURNAL, READY, "new", "new.zip", "old", "old.zip"})


def transaction_name(target: Path) -> str:
    """A fresh transaction folder name for ``target``: ``.NAME.part-PID-TOKEN``."""
    return f".{target.name}.part-{os.getpid()}-{secrets.token_hex(4)}"


def _pattern(target: Path) -> re.Pattern[str]:
    return re.compile(rf"^\.{re.escape(target.name)}\.part-(\d+)-[0-9a-f]{{8}}$")


def _journal(t: Path) -> dict | None:
    """The transaction's journal; ``{}`` where it is absent or empty (killed while starting), ``None``
    where it is not labflow's."""
    path = t / JOURNAL
    if not path.exists():
        return {}
    try:
        text = path.read_text()[:4096]
        return json.loads(text) if text else {}
    except (OSError, ValueError):
        return None


def begin(t: Path, target: Path) -> None:
    """Create transaction folder ``t`` for ``target`` with its journal (one small write)."""
    t.mkdir()
    doc = {"format": "labflow-handoff-export", "target": target.name, "pid": os.getpid(),
           "host": socket.gethostname()}
    fd = os.open(t / JOURNAL, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        os.write(fd, json.dumps(doc).encode())
    finally:
        os.close(fd)


def _fsync_tree(path: Path) -> None:
    for p in [path] if path.is_file() else sorted(path.iterdir()):
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def commit(t: Path) -> None:
    """Mark ``t``'s new package (``new/`` and ``new.zip`` where there is one) complete."""
    for p in (t / "new", t / "new.zip"):
        if p.exists():
            _fsync_tree(p)
    fd = os.open(t / READY, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    os.fsync(fd)
    os.close(fd)


def swap(t: Path, target: Path) -> None:
    """Do the renames of committed transaction ``t`` that are not done yet, then remove ``t``.

    Idempotent: run again after an interruption at any point, it finishes the same swap.
    """
    zip_target = target.with_name(target.name + ".zip")
    for new, old, dest in ((t / "new", t / "old", target), (t / "new.zip", t / "old.zip", zip_target)):
        if not new.exists():
            continue  # this half is swapped already, or the export wrote no zip
        if dest.exists() or dest.is_symlink():
            os.replace(dest, old)
        os.replace(new, dest)
    shutil.rmtree(t)


def _ours(t: Path, target: Path) -> tuple[bool, bool]:
    """(labflow's, committed) for a folder named like a transaction of ``target``."""
    if t.is_symlink() or not t.is_dir():
        return False, False
    names = {p.name for p in t.iterdir()}
    journal = _journal(t)
    if journal is None or (journal and (journal.get("format") != "labflow-handoff-export"
                                        or journal.get("target") != target.name)):
        return _old_style(t, names), False
    return names <= ENTRIES, READY in names


def _old_style(t: Path, names: set[str]) -> bool:
    """A staging folder of an earlier labflow: the package's files written straight into it."""
    if not names:
        return True
    if MANIFEST not in names or any((t / n).is_symlink() or not (t / n).is_file() for n in names):
        return False
    try:
        return json.loads((t / MANIFEST).read_text()).get("format") == "labflow-handoff"
    except (OSError, ValueError, AttributeError, RecursionError):
        return False


def transactions(target: Path) -> list[tuple[Path, int]]:
    """Transaction folders beside ``target`` that are named as labflow names them, with their pid."""
    rx = _pattern(target)
    found = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return []
    for p in entries:
        m = rx.match(p.name)
        if m:
            found.append((p, int(m.group(1))))
    return sorted(found)


def _dead(t: Path, pid: int) -> bool:
    journal = _journal(t) or {}
    if journal.get("host") not in (None, socket.gethostname()):
        return False  # a process on another machine: its pid means nothing here
    return pid != os.getpid() and not pid_alive(pid)


def pending(target: Path) -> str | None:
    """Why ``target`` (a package folder or its zip) is mid-swap, or ``None``: a committed transaction
    with new files not yet in place, from a live export or a killed one."""
    folder = target.with_suffix("") if target.suffix == ".zip" else target
    for t, pid in transactions(folder):
        ours, committed = _ours(t, folder)
        if ours and committed and ((t / "new").exists() or (t / "new.zip").exists()):
            how = "is being replaced by a running export" if not _dead(t, pid) else \
                "was left half-replaced by an interrupted export"
            return (f"{folder} {how} ({t.name} holds the new package); its folder and zip may disagree: "
                    f"run the export again with --force to finish it")
    return None


def recover(target: Path) -> list[str]:
    """Finish or undo every transaction of ``target`` whose process is dead; what was done, one line each.

    A committed one is rolled forward (after :func:`check_replaceable` of what it replaces), any
    other removed. Folders that only look like transactions are left alone.
    """
    done = []
    for t, pid in transactions(target):
        ours, committed = _ours(t, target)
        if not ours or not _dead(t, pid):
            continue
        if committed:
            zip_target = target.with_name(target.name + ".zip")
            try:
                if (t / "new").exists() and (target.exists() or target.is_symlink()):
                    check_replaceable(target, None, force=True)
                if (t / "new.zip").exists() and (zip_target.exists() or zip_target.is_symlink()):
                    check_replaceable(zip_target, None, force=True)
            except InputError as e:
                raise InputError(f"an interrupted export left its new package in {t}, but {e}") from None
            swap(t, target)
            done.append(f"finished the interrupted replacement of {target} ({t.name})")
        else:
            shutil.rmtree(t)
            done.append(f"removed {t.name}, left by an interrupted export")
    return done


def _refuse(path: Path, why: str) -> InputError:
    return InputError(f"{path} {why}; --force replaces only a handoff package labflow wrote: move it away or "
                      f"choose another -o")


def _find_store(folder: Path, limit: int = 10_000) -> Path | None:
    """A ``labflow-store.json`` at or under ``folder`` (at most ``limit`` entries looked at)."""
    seen = 0
    for root, dirs, files in os.walk(folder):
        if STORE_MARK in files:
            return Path(root)
        seen += len(dirs) + len(files)
        if seen > limit:
            return None
    return None


def _listed(manifest: object) -> set[str] | None:
    if not isinstance(manifest, dict) or manifest.get("format") != "labflow-handoff":
        return None
    files = manifest.get("files")
    if not isinstance(files, list):
        return None
    names = {f.get("path") for f in files if isinstance(f, dict)}
    return {n for n in names if isinstance(n, str)} | {MANIFEST, PREVIEW}


def _folder_manifest(folder: Path) -> object:
    path = folder / MANIFEST
    if path.is_symlink() or not path.is_file() or path.stat().st_size > MAX_MANIFEST_BYTES:
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None


def zip_manifest_bytes(path: Path) -> bytes | None:
    """The ``manifest.json`` member of a zip, read with a size limit; ``None`` where there is none."""
    try:
        with zipfile.ZipFile(path) as z:
            info = z.getinfo(MANIFEST)
            if info.file_size > MAX_MANIFEST_BYTES:
                return None
            with z.open(info) as f:
                return f.read(MAX_MANIFEST_BYTES + 1)[:MAX_MANIFEST_BYTES]
    except (OSError, KeyError, zipfile.BadZipFile, ValueError, NotImplementedError, RuntimeError, EOFError):
        return None


def check_replaceable(path: Path, protected: Sequence[Path] | None, force: bool) -> None:
    """Refuse, in one line, to replace ``path`` unless it is a handoff package (folder or zip) labflow wrote.

    Parameters
    ----------
    path
        An existing package folder or zip that an export would replace.
    protected
        Paths never to replace nor replace a parent of (the store).
    force
        Without it, any existing ``path`` is refused.
    """
    if not force:
        raise InputError(f"{path} already exists; choose a new folder or pass --force to replace it")
    resolved = path.resolve()
    for p in protected or ():
        p = Path(p).resolve()
        if p == resolved or resolved in p.parents:
            raise _refuse(path, f"is (or holds) the store {p}")
    if path.is_symlink():
        raise _refuse(path, "is a symbolic link")
    if path.suffix == ".zip" and path.is_file():
        raw = zip_manifest_bytes(path)
        try:
            listed = _listed(json.loads(raw)) if raw is not None else None
        except (ValueError, RecursionError):
            listed = None
        if listed is None:
            raise _refuse(path, "is not the zip of a labflow handoff package")
        with zipfile.ZipFile(path) as z:
            extra = next((n for n in z.namelist() if n not in listed), None)
        if extra is not None:
            raise _refuse(path, f"holds {extra!r}, which its manifest does not list")
        return
    if not path.is_dir():
        raise _refuse(path, "is not a package folder")
    store = _find_store(path)
    if store is not None:
        raise _refuse(path, f"is (or holds) a labflow store ({store})")
    listed = _listed(_folder_manifest(path))
    if listed is None:
        raise _refuse(path, f"is not a labflow handoff package (no {MANIFEST} of format labflow-handoff)")
    for p in sorted(path.iterdir()):
        if p.name not in listed or p.is_symlink() or not p.is_file():
            raise _refuse(path, f"holds {p.name!r}, which its manifest does not list as a file")
