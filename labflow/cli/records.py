"""Commands on the store and its records: init, log, show, lineage, verify, rebuild, bundles."""

import datetime as dt
import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from labflow.cli.common import (
    DEFAULT_STORE,
    JsonOpt,
    StoreOpt,
    app,
    open_store,
    print_json,
    progress_bar,
    record_summary,
)
from labflow.errors import InputError

store_app = typer.Typer(no_args_is_help=True, help="Look after the store itself.")
app.add_typer(store_app, name="store")


@app.command()
def init(store: StoreOpt = DEFAULT_STORE,
         codec: Annotated[str, typer.Option(
             help="Array compression: blosc2-lz4 (fast; readers need `import hdf5plugin`) or gzip "
                  "(any HDF5 tool).")] = "blosc2-lz4") -> None:
    """Create a new, empty store.

    Example: labflow init --store ~/lab/labstore
    """
    from labflow.store import Store
    s = Store.create(store, codec=codec)
    typer.echo(f"created store {s.root} (arrays compressed with {s.codec})")


@app.command()
def log(store: StoreOpt = DEFAULT_STORE,
        kind: Annotated[Optional[str], typer.Option(help="Only records of this kind.")] = None,
        name: Annotated[Optional[str], typer.Option(help="Only names matching this glob.")] = None,
        since: Annotated[Optional[str], typer.Option(
            help="Only records made at or after this ISO date/time (UTC unless a zone is given).")] = None,
        as_json: JsonOpt = False) -> None:
    """List records, oldest first.

    Examples: labflow log --kind afm_scan; labflow log --name 'cat-*' --since 2026-12-01
    """
    when = None
    if since:
        try:
            when = dt.datetime.fromisoformat(since)
        except ValueError:
            raise InputError(f"--since {since!r} is not an ISO date or time, e.g. 2026-12-01 "
                             f"or 2026-12-01T14:00") from None
    records = open_store(store).log(kind=kind, name=name, since=when)
    if as_json:
        print_json([record_summary(r) for r in records])
        return
    for r in records:
        typer.echo(f"{r.short_id}  {r.created[:19]}  {r.ref}")


@app.command()
def show(ref: Annotated[str, typer.Argument(help="Record id (or prefix) or kind:name@version.")],
         store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Show one record: header, metadata, arrays with units, and the run that made it.

    Example: labflow show design:cat-hologram@latest
    """
    s = open_store(store)
    rec = s.get(ref)
    runs = [r.ref for r in s.produced_by(rec.id)]
    data = {**record_summary(rec), "schema_version": rec.schema_version,
            "labflow_version": rec.labflow_version, "path": str(rec.path),
            "metadata": rec.metadata, "produced_by": runs,
            "arrays": {n: a.to_json() for n, a in rec.arrays.items()}}
    missing = not rec.path.is_file()
    if as_json:
        print_json({**data, "file_missing": missing})
    else:
        _print_record(rec, runs)
    if missing:
        typer.echo(f"labflow: error: the file of {rec.ref} ({rec.path}) is missing; the catalog lists "
                   f"it but its arrays are gone; run `labflow verify`", err=True)
        raise typer.Exit(1)


def _print_record(rec, runs: list[str]) -> None:
    typer.echo(f"{rec.ref}  id {rec.id}\ncreated {rec.created}  schema v{rec.schema_version}  "
               f"file {rec.path}")
    for name, a in rec.arrays.items():
        grid = f"  pitch {a.pitch[0]:.4g} x {a.pitch[1]:.4g} m" if a.pitch else ""
        typer.echo(f"array {name}: {a.dtype} {'x'.join(map(str, a.shape))} [{a.units}]{grid}")
    typer.echo("parents: " + (", ".join(p[:12] for p in rec.parents)
                              or ("none (made by a recipe from no inputs)" if runs else "none (raw input)")))
    if runs:
        typer.echo("made by: " + ", ".join(runs))
    typer.echo("metadata: " + json.dumps(rec.metadata, indent=2))


@app.command()
def lineage(ref: Annotated[str, typer.Argument(help="Record id (or prefix) or kind:name@version.")],
            store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Print the tree of records a record was made from, back to the raw inputs.

    Example: labflow lineage layout:cat-hologram@2
    """
    s = open_store(store)
    tree = s.lineage(ref)

    def plain(node: dict) -> dict:
        if node.get("missing"):
            return {"id": node["id"], "missing": True, "parents": []}
        return {**record_summary(node["record"]), "repeat": node["repeat"],
                "parents": [plain(p) for p in node["parents"]]}

    if as_json:
        print_json(plain(tree))
        return

    def draw(node: dict, prefix: str, last: bool, top: bool) -> None:
        rec = node["record"]
        branch = "" if top else ("└── " if last else "├── ")
        if rec is None:
            typer.echo(f"{prefix}{branch}{node['id'][:12]}  [missing: not in this store; import the "
                       f"bundle it came in, or `labflow store rebuild` if its file is here]")
            return
        note = "  (shown above)" if node["repeat"] else "" if node["parents"] else (
            "  [made by a recipe from no inputs]" if rec.kind != "run" and s.produced_by(rec.id)
            else "  [raw input]")
        typer.echo(f"{prefix}{branch}{rec.ref}  {rec.short_id}{note}")
        child_prefix = prefix if top else prefix + ("    " if last else "│   ")
        for i, p in enumerate(node["parents"]):
            draw(p, child_prefix, i == len(node["parents"]) - 1, False)

    draw(tree, "", True, True)


@app.command()
def verify(store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Recompute every record's hash; list damaged records by id. Exit code 1 if any.

    Example: labflow verify --store /data/labstore
    """
    s = open_store(store)
    total = max(1, len(s.log()))
    done = [0]

    with progress_bar("verify", quiet=as_json) as update:  # drawn on a terminal only: no blank line in a log
        def step(rec) -> None:
            done[0] += 1
            update(rec.ref, done[0] / total)

        report = s.verify(progress=step)
    if as_json:
        print_json({"checked": report.checked, "untracked": report.untracked,
                     "damaged": [p.__dict__ for p in report.damaged]})
    else:
        for p in report.damaged:
            typer.echo(f"DAMAGED {p.id[:12]} {p.ref}: {p.message}")
        for path in report.untracked:
            typer.echo(f"untracked file {path} (run `labflow store rebuild`)")
        typer.echo(f"checked {report.checked} record(s), {len(report.damaged)} damaged")
    if not report:
        raise typer.Exit(1)


@store_app.command("rebuild")
def store_rebuild(store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Rebuild the catalog from the record files (after a crash, a copy, or a damaged catalog).

    Example: labflow store rebuild --store ./labstore
    """
    from labflow.store import Store

    s = Store.open(store, for_rebuild=True)
    problems = s.rebuild()
    count = len(s.log())
    if as_json:
        print_json({"records": count, "problems": [p.__dict__ for p in problems]})
        return
    for p in problems:
        typer.echo(f"skipped {p.ref}: {p.message}")
    typer.echo(f"catalog rebuilt: {count} record(s)")


@app.command("export-bundle")
def export_bundle(refs: Annotated[list[str], typer.Argument(help="Records to export.")],
                  output: Annotated[Path, typer.Option("-o", "--output", help="Bundle file to write.")],
                  store: StoreOpt = DEFAULT_STORE,
                  force: Annotated[bool, typer.Option("--force", help="Replace an existing file.")] = False,
                  portable: Annotated[bool, typer.Option(
                      "--portable", help="Compress with gzip, readable by any HDF5 tool without "
                                         "plugins (for other labs).")] = False,
                  as_json: JsonOpt = False) -> None:
    """Write records, all their ancestors and the schemas used into one HDF5 bundle.

    Example: labflow export-bundle layout:cat-hologram@2 -o cat.h5 --portable
    """
    from labflow.outputs import BUNDLE, check_output
    from labflow.store.bundle import export_bundle as export

    s = open_store(store)
    check_output(output, BUNDLE, store=s.root, force=force)  # a user's -o: never inside the store
    ids = export(s, refs, output, force=force, portable=portable)
    if as_json:
        print_json({"bundle": str(output), "ids": ids})
    else:
        typer.echo(f"wrote {len(ids)} record(s) to {output}")


@app.command("import-bundle")
def import_bundle(bundle: Annotated[Path, typer.Argument(help="Bundle file.")],
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Add the records of a bundle to the store (made if the folder is new or empty); ids stay the same.

    Example: labflow import-bundle cat.h5 --store ./labstore
    """
    import shutil

    from labflow.store import Store
    from labflow.store.bundle import import_bundle as do_import

    existed = store.exists()
    new = not existed or (store.is_dir() and not any(store.iterdir()))
    s = Store.create(store) if new else open_store(store)
    try:
        imported, present = do_import(s, bundle)
    except Exception:
        if new:  # a bad bundle leaves no store behind that the user did not have
            shutil.rmtree(s.root)
            if existed:
                s.root.mkdir()
        raise
    if new and not as_json:
        typer.echo(f"created store {s.root}")
    if as_json:
        print_json({"imported": imported, "already_present": present})
    else:
        typer.echo(f"imported {len(imported)} record(s); {len(present)} already present")


