"""Running a recipe: parameters checked first, then the work, then a ``run`` record of it all.

A run is atomic: the records a recipe puts are staged (written and hashed, not yet in the store)
and committed together with the ``run`` record at the end, so a recipe that fails part-way, or a
process killed mid-commit, stores nothing (:meth:`labflow.store.Store.commit_all`). Files a
command writes from the outputs (``files``: a report's page given with ``-o``) are written under
temporary names before that commit and renamed into place after it, so a file that cannot be
written leaves no record and no run (:mod:`labflow.outputs`).
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labflow import __version__
from labflow.compat import tomllib
from labflow.errors import InputError, StoreError, reason
from labflow.memory import PeakMemory
from labflow.outputs import OutputFile, output_error, place, stage
from labflow.recipes._runtime.params import as_config, build_params
from labflow.recipes._runtime.registry import load_recipe
from labflow.records import Run
from labflow.store import Array, Record, Store
from labflow.store.record import ArrayInfo
from labflow.store.store import now_utc

if TYPE_CHECKING:
    from labflow.store.writer import RecordWriter  # loaded (with numpy and h5py) to write


@dataclass
class RunContext:
    """What a recipe gets: the store, and a note of every record it reads or writes.

    With ``staged`` a list (as :func:`run_recipe` makes it), :meth:`put` stages each record there
    for the runner to commit with the run; with ``None`` it stores it at once. ``shard``: this
    rank's :class:`~labflow.recipes._runtime.sharded.Shard` of a recipe run on several ranks
    (``None`` in one process); only rank 0's context writes.
    """

    store: Store
    progress: Callable[[str, float], None] = lambda message, fraction: None
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    staged: list[RecordWriter] | None = None
    shard: Any = None

    @property
    def lead(self) -> bool:
        """Whether this context writes records: one process, or rank 0 of a sharded run."""
        return self.shard is None or self.shard.rank == 0

    def input(self, ref: str, kind: str | None = None) -> Record:
        """Read an input record (refusing another kind) and note it as an input of the run."""
        rec = self.store.get(ref, kind)
        if rec.id not in self.inputs:
            self.inputs.append(rec.id)
        return rec

    def progress_step(self, message: str, done: int, total: int, start: float = 0.0,
                      end: float = 1.0) -> None:
        """Report ``done`` of ``total`` equal steps of the part of the run from ``start`` to ``end``.

        Parameters
        ----------
        message
            What was just done.
        done, total
            Steps finished and steps in the part (a ``total`` below 1 counts as 1).
        start, end
            Fractions of the whole run (0 to 1) at which the part begins and ends; the fraction
            reported is ``start + (end − start) · done / total``.
        """
        self.progress(message, start + (end - start) * done / max(total, 1))

    def put(self, kind: str, name: str, metadata: Mapping[str, Any],
            arrays: Mapping[str, Array] | None = None, parents: Sequence[str] | None = None,
            fill: Callable[[RecordWriter], Mapping[str, Any] | None] | None = None) -> str:
        """Store (or stage) an output record, note it as an output of the run; returns its id.

        ``parents`` default to every record the run has read so far; an output staged earlier in
        the run may be a parent. ``fill(writer)``, if given, adds arrays too large for memory
        tile by tile (:meth:`RecordWriter.create_array`); if it raises, nothing is stored. What
        it returns, if anything, is added to the metadata: figures known only once the arrays
        are written (an error tallied over the tiles); the record is checked against its schema
        with them.
        """
        if not self.lead:
            raise RuntimeError(f"rank {self.shard.rank} tried to write {kind}:{name}; only rank 0 writes "
                               "records")
        parents = list(self.inputs) if parents is None else list(parents)
        if self.staged is None:
            with self.store.writer(kind, name, metadata, parents) as w:
                for array_name, a in (arrays or {}).items():
                    w.add_array(array_name, a.data, a.units, pitch=a.pitch, origin=a.origin)
                if fill is not None:
                    w.metadata.update(fill(w) or {})
            rid = w.record.id
        else:
            from labflow.store.writer import RecordWriter

            self.store._require_writable(f"write {kind}:{name}")
            staged = set(self.outputs)
            writer = RecordWriter(self.store, kind, name, metadata,
                                  [p if p in staged else self.store.resolve(p) for p in parents])
            self.staged.append(writer)
            for array_name, a in (arrays or {}).items():
                writer.add_array(array_name, a.data, a.units, pitch=a.pitch, origin=a.origin)
            if fill is not None:
                writer.metadata.update(fill(writer) or {})
            rid = writer.seal()["id"]
        self.outputs.append(rid)
        return rid


@dataclass(frozen=True)
class RunResult:
    """The ``run`` record and the records the recipe wrote."""

    run: Record
    outputs: list[Record]


def git_commit() -> str | None:
    """The commit of the labflow source tree, where it is a git checkout; else ``None``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def run_recipe(store: Store, name: str, *layers: Mapping[str, Any],
               progress: Callable[[str, float], None] | None = None,
               files: Sequence[OutputFile] = (), shard: Any = None) -> RunResult:
    """Run recipe ``name`` with parameters from ``layers`` (later ones win) and record the run.

    The parameters are checked in full before any work starts. The run record's
    ``peak_memory_bytes`` is the peak resident size during this run alone where the platform
    allows (``extra.peak_memory_scope`` = ``"run"``; see :mod:`labflow.memory` for how and its
    limits), with ``extra.memory_at_start_bytes`` the resident size when it began.

    ``files`` are written from the outputs together with the run: each is staged beside its path
    before the records are committed; a file that cannot be staged stores nothing (an
    :class:`~labflow.errors.InputError`), a commit that fails removes the staged files, and after
    the commit each is renamed into place (rewritten first where a record's version, in its
    ``ref``, came out other than foreseen: another writer committed the same name meanwhile).

    ``shard``: rank 0's :class:`~labflow.recipes._runtime.sharded.Shard` where the recipe runs on
    several ranks (:mod:`labflow.recipes._runtime.sharded`); the run record then states the ranks.
    """
    import socket

    module = load_recipe(name)
    params = build_params(name, module.Params, *layers, share=shard.share if shard is not None else 1.0)
    store._require_writable(f"run recipe {name}")
    staged: list[RecordWriter] = []
    pending: list[Path] = []
    ctx = RunContext(store, progress or (lambda message, fraction: None), staged=staged, shard=shard)
    started, t0 = now_utc(), time.perf_counter()
    try:
        with PeakMemory() as memory:
            module.run(ctx, params)
        wall = time.perf_counter() - t0
        extra: dict[str, Any] = {"pid": os.getpid(), "peak_memory_scope": memory.scope,
                                 "memory_at_start_bytes": memory.start_bytes}
        if shard is not None:  # the peak is then rank 0's alone
            extra["ranks"] = shard.world
        meta = Run(recipe=name, config=as_config(params), inputs=tuple(ctx.inputs),
                   outputs=tuple(ctx.outputs), labflow_version=__version__, git_commit=git_commit(),
                   host=socket.gethostname(), started=started, ended=now_utc(),
                   wall_time_s=wall, peak_memory_bytes=memory.peak_bytes, extra=extra).to_metadata()
        staged.append(store.writer("run", name, meta, parents=ctx.inputs))
        foreseen = _foreseen_records(store, staged[:-1], ctx.outputs) if files else []
        for f in files:
            try:
                pending.append(stage(f.path, f.content(foreseen)))
            except OSError as e:
                raise output_error(f.path, e) from e
    except BaseException:
        for writer in staged:
            writer.abort()
        _discard(pending)
        raise
    try:
        *outputs, run = store.commit_all(staged)
    except BaseException:
        _discard(pending)
        raise
    by_id = {r.id: r for r in outputs}
    records = [by_id[r] for r in ctx.outputs]
    _place(files, pending, records, foreseen, run)
    return RunResult(run, records)


def _foreseen_records(store: Store, writers: Sequence[RecordWriter], order: Sequence[str]) -> list[Record]:
    """The staged outputs as records, in ``order``, with the versions a commit now would give them.

    Their arrays are read from the staged files; a record the store already holds keeps its version.
    """
    versions: dict[tuple[str, str], int] = {}
    by_id: dict[str, Record] = {}
    for w in writers:
        header = w.seal()
        held = store.catalog.query("id=?", (header["id"],))
        if held:
            version = held[0].version
        else:
            key = (w.kind, w.name)
            if key not in versions:
                with store.catalog.connect() as con:
                    versions[key] = store.catalog.next_version(con, *key)
            version, versions[key] = versions[key], versions[key] + 1
        by_id[header["id"]] = Record(
            id=header["id"], kind=w.kind, name=w.name, version=version, created="",
            schema_version=header["schema_version"], parents=tuple(header["parents"]),
            metadata=header["metadata"], labflow_version=__version__, path=w.tmp_path,
            arrays={n: ArrayInfo.from_json(a) for n, a in header["arrays"].items()})
    return [by_id[rid] for rid in order]


def _discard(paths: Sequence[Path]) -> None:
    for path in paths:
        path.unlink(missing_ok=True)


def _place(files: Sequence[OutputFile], pending: Sequence[Path], records: Sequence[Record],
           foreseen: Sequence[Record], run: Record) -> None:
    """Rename the staged files into place after the commit (rewriting them if a ref changed)."""
    stale = [r.ref for r in records] != [r.ref for r in foreseen]
    for f, tmp in zip(files, pending):
        try:
            place(stage(f.path, f.content(records)) if stale else tmp, f.path)
        except OSError as e:
            _discard(pending)
            raise StoreError(f"cannot write {f.path}: {reason(e)}; the run is stored ({run.ref}, outputs "
                             f"{', '.join(r.ref for r in records)}): write the file again from its record "
                             f"(e.g. `labflow report write`)") from e


def load_recipe_file(path: Path) -> tuple[str, dict[str, Any]]:
    """Read a recipe file: ``recipe = "name"`` and a ``[params]`` table.

    Raises
    ------
    InputError
        For unreadable TOML, a missing ``recipe`` key or unknown top-level keys.
    """
    if not Path(path).is_file():
        raise InputError(f"recipe file {path} does not exist; `ls recipes/` shows the ones in the project")
    try:
        doc = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read recipe file {path}: {reason(e)}") from e
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"recipe file {path} is not valid TOML: {e}") from e
    unknown = set(doc) - {"recipe", "params"}
    if unknown:
        raise InputError(f"recipe file {path} has unknown top-level key(s) {', '.join(sorted(unknown))}; "
                         f"only 'recipe' and a [params] table are allowed")
    if not isinstance(doc.get("recipe"), str):
        raise InputError(f"recipe file {path} needs a line recipe = \"<name>\" (see `labflow recipes`)")
    params = doc.get("params", {})
    if not isinstance(params, dict):
        raise InputError(f"recipe file {path}: 'params' must be a table ([params])")
    return doc["recipe"], params
