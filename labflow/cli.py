"""The ``labflow`` command: a thin layer over the library. Each command parses, calls, prints.

Exit codes: 0 success; 1 ``verify`` found damage; 2 a user error (bad input, unknown record,
schema violation, unusable store), printed as one line on stderr without a traceback.
"""

from __future__ import annotations

import datetime as dt
import json
import sys
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from labflow.errors import InputError, LabflowError


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    typer.echo(f"labflow: warning: {message}", err=True)


class _Group(TyperGroup):
    """Turn labflow's user errors into one line on stderr and their exit code; warnings likewise."""

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("default")
                warnings.showwarning = _show_warning
                return super().invoke(ctx)
        except LabflowError as e:
            typer.echo(f"labflow: error: {e}", err=True)
            raise typer.Exit(e.exit_code) from None
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            sys.stderr.close()
            raise typer.Exit(0) from None
        except OSError as e:
            typer.echo(f"labflow: error: {e}", err=True)
            raise typer.Exit(2) from None


app = typer.Typer(cls=_Group, no_args_is_help=True, add_completion=False, help=(
    "labflow: a diffractive-optics lab's designs, fabrication and measurements as one versioned "
    "record. Every command takes --store DIR (default $LABFLOW_STORE, else ./labstore)."))
store_app = typer.Typer(no_args_is_help=True, help="Look after the store itself.")
app.add_typer(store_app, name="store")

StoreOpt = Annotated[Path, typer.Option("--store", envvar="LABFLOW_STORE", show_envvar=True,
                                        help="Store folder.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")]
DEFAULT_STORE = Path("labstore")


def _open(path: Path):
    from labflow.store import Store
    return Store.open(path)


def _summary(rec) -> dict[str, Any]:
    return {"id": rec.id, "ref": rec.ref, "kind": rec.kind, "name": rec.name,
            "version": rec.version, "created": rec.created, "parents": list(rec.parents)}


def _print_json(data: Any) -> None:
    typer.echo(json.dumps(data, indent=2, default=str))


@app.command()
def init(store: StoreOpt = DEFAULT_STORE) -> None:
    """Create a new, empty store.

    Example: labflow init --store ~/lab/labstore
    """
    from labflow.store import Store
    s = Store.create(store)
    typer.echo(f"created store {s.root}")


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
    records = _open(store).log(kind=kind, name=name, since=when)
    if as_json:
        _print_json([_summary(r) for r in records])
        return
    for r in records:
        typer.echo(f"{r.short_id}  {r.created[:19]}  {r.ref}")


@app.command()
def show(ref: Annotated[str, typer.Argument(help="Record id (or prefix) or kind:name@version.")],
         store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Show one record: header, metadata, arrays with units, and the run that made it.

    Example: labflow show design:cat-hologram@latest
    """
    s = _open(store)
    rec = s.get(ref)
    runs = [r.ref for r in s.produced_by(rec.id)]
    data = {**_summary(rec), "schema_version": rec.schema_version,
            "labflow_version": rec.labflow_version, "path": str(rec.path),
            "metadata": rec.metadata, "produced_by": runs,
            "arrays": {n: a.to_json() for n, a in rec.arrays.items()}}
    if as_json:
        _print_json(data)
        return
    typer.echo(f"{rec.ref}  id {rec.id}\ncreated {rec.created}  schema v{rec.schema_version}  "
               f"file {rec.path}")
    for name, a in rec.arrays.items():
        grid = f"  pitch {a.pitch[0]:.4g} x {a.pitch[1]:.4g} m" if a.pitch else ""
        typer.echo(f"array {name}: {a.dtype} {'x'.join(map(str, a.shape))} [{a.units}]{grid}")
    typer.echo("parents: " + (", ".join(p[:12] for p in rec.parents) or "none (raw input)"))
    if runs:
        typer.echo("made by: " + ", ".join(runs))
    typer.echo("metadata: " + json.dumps(rec.metadata, indent=2))


@app.command()
def lineage(ref: Annotated[str, typer.Argument(help="Record id (or prefix) or kind:name@version.")],
            store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Print the tree of records a record was made from, back to the raw inputs.

    Example: labflow lineage layout:cat-hologram@2
    """
    tree = _open(store).lineage(ref)

    def plain(node: dict) -> dict:
        return {**_summary(node["record"]), "repeat": node["repeat"],
                "parents": [plain(p) for p in node["parents"]]}

    if as_json:
        _print_json(plain(tree))
        return

    def draw(node: dict, prefix: str, last: bool, top: bool) -> None:
        rec = node["record"]
        branch = "" if top else ("└── " if last else "├── ")
        note = "  (shown above)" if node["repeat"] else ("" if node["parents"] else "  [raw input]")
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
    from rich.progress import Progress

    s = _open(store)
    total = len(s.log())
    with Progress(transient=True, console=_stderr_console()) as bar:
        task = bar.add_task("verifying", total=total)
        report = s.verify(progress=lambda rec: bar.advance(task))
    if as_json:
        _print_json({"checked": report.checked, "untracked": report.untracked,
                     "damaged": [p.__dict__ for p in report.damaged]})
    else:
        for p in report.damaged:
            typer.echo(f"DAMAGED {p.id[:12]} {p.ref}: {p.message}")
        for path in report.untracked:
            typer.echo(f"untracked file {path} (run `labflow store rebuild`)")
        typer.echo(f"checked {report.checked} record(s), {len(report.damaged)} damaged")
    if not report:
        raise typer.Exit(1)


def _stderr_console():
    from rich.console import Console
    return Console(stderr=True)


@contextmanager
def _progress(description: str) -> Iterator[Callable[[str, float], None]]:
    """A transient progress bar on stderr; yields ``update(message, fraction done)``."""
    from rich.progress import Progress

    with Progress(transient=True, console=_stderr_console()) as bar:
        task = bar.add_task(description, total=1.0)
        yield lambda message, fraction: bar.update(task, completed=fraction,
                                                   description=f"{description}: {message}")


@store_app.command("rebuild")
def store_rebuild(store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Rebuild the catalog from the record files (after a crash, a copy, or a damaged catalog).

    Example: labflow store rebuild --store ./labstore
    """
    s = _open(store)
    problems = s.rebuild()
    count = len(s.log())
    if as_json:
        _print_json({"records": count, "problems": [p.__dict__ for p in problems]})
        return
    for p in problems:
        typer.echo(f"skipped {p.ref}: {p.message}")
    typer.echo(f"catalog rebuilt: {count} record(s)")


@app.command("export-bundle")
def export_bundle(refs: Annotated[list[str], typer.Argument(help="Records to export.")],
                  output: Annotated[Path, typer.Option("-o", "--output", help="Bundle file to write.")],
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Write records, all their ancestors and the schemas used into one HDF5 bundle.

    Example: labflow export-bundle layout:cat-hologram@2 -o cat.h5
    """
    from labflow.store.bundle import export_bundle as export

    ids = export(_open(store), refs, output)
    if as_json:
        _print_json({"bundle": str(output), "ids": ids})
    else:
        typer.echo(f"wrote {len(ids)} record(s) to {output}")


@app.command("import-bundle")
def import_bundle(bundle: Annotated[Path, typer.Argument(help="Bundle file.")],
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Add the records of a bundle to the store; ids stay the same.

    Example: labflow import-bundle cat.h5 --store ./labstore
    """
    from labflow.store.bundle import import_bundle as do_import

    imported, present = do_import(_open(store), bundle)
    if as_json:
        _print_json({"imported": imported, "already_present": present})
    else:
        typer.echo(f"imported {len(imported)} record(s); {len(present)} already present")


@app.command()
def recipes(as_json: JsonOpt = False) -> None:
    """List the recipes `labflow run` knows, with their parameters and defaults.

    Example: labflow recipes --json
    """
    import dataclasses

    from labflow.recipes.registry import load_recipe, recipe_names, summary

    if as_json:
        _print_json({name: {"summary": summary(name), "params": {
            f.name: (None if f.default is dataclasses.MISSING else f.default)
            for f in dataclasses.fields(load_recipe(name).Params)}} for name in recipe_names()})
        return
    for name in recipe_names():
        typer.echo(f"{name:24s} {summary(name)}")


@app.command()
def run(recipe_file: Annotated[Path, typer.Argument(help="Recipe TOML file.")],
        store: StoreOpt = DEFAULT_STORE,
        set_: Annotated[Optional[list[str]], typer.Option(
            "--set", help="Override a parameter: KEY=VALUE (TOML value). Repeatable.")] = None,
        as_json: JsonOpt = False) -> None:
    """Run a recipe file and record the run (parameters: defaults, then file, then --set).

    Example: labflow run recipes/fresnel_lens.toml --set focal_length_m=0.05
    """
    from labflow.recipes.params import parse_overrides
    from labflow.recipes.runner import load_recipe_file

    name, params = load_recipe_file(recipe_file)
    _run(store, name, params, parse_overrides(set_ or []), as_json=as_json)


def _run(store: Path, name: str, *layers: dict[str, Any], as_json: bool) -> None:
    """Run a recipe with progress on stderr, then print its run record and outputs."""
    from labflow.recipes.runner import run_recipe

    s = _open(store)
    with _progress(name) as progress:
        result = run_recipe(s, name, *layers, progress=progress)
    if as_json:
        _print_json({"run": _summary(result.run), "outputs": [_summary(r) for r in result.outputs]})
        return
    typer.echo(f"{result.run.ref}  {result.run.short_id}  "
               f"{result.run.metadata['wall_time_s']:.2f} s")
    for rec in result.outputs:
        typer.echo(f"  -> {rec.ref}  {rec.short_id}")


afm_app = typer.Typer(no_args_is_help=True, help="AFM scans: ingest vendor files, level them.")
layout_app = typer.Typer(no_args_is_help=True, help="Layouts for the writer.")
dataset_app = typer.Typer(no_args_is_help=True, help="Pair data sets for litho-model training.")
app.add_typer(afm_app, name="afm")
app.add_typer(layout_app, name="layout")
app.add_typer(dataset_app, name="dataset")
litho_app = typer.Typer(no_args_is_help=True, help="Lithography models: train them on pair data sets.")
calibrate_app = typer.Typer(no_args_is_help=True, help="Calibrations: contrast curve, materials.")
app.add_typer(litho_app, name="litho")
app.add_typer(calibrate_app, name="calibrate")

SetOpt = Annotated[Optional[list[str]], typer.Option(
    "--set", help="Another recipe parameter: KEY=VALUE (TOML value). Repeatable.")]


@litho_app.command("train")
def litho_train(dataset: Annotated[str, typer.Option(help="dataset record of aligned pairs.")],
                model: Annotated[str, typer.Option(
                    help="neural (Table S1), physical, nearest or conventional.")] = "neural",
                set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Train a litho model on a pair data set (split by scan) into a litho_model record.

    Example: labflow litho train --dataset dataset:pairs --model neural --set max_epochs=50
    """
    from labflow.recipes.params import parse_overrides

    _run(store, "litho.train", {"dataset": dataset, "model": model}, parse_overrides(set_ or []),
         as_json=as_json)


@calibrate_app.command("contrast-curve")
def calibrate_contrast(scan: Annotated[str, typer.Option(help="Step-wedge scan registered to its layout.")],
                       wedge: Annotated[str, typer.Option(help="The step-wedge layout record.")],
                       set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
                       as_json: JsonOpt = False) -> None:
    """Fit the writer's monotone contrast curve (gray level -> depth) from a step-wedge scan.

    Example: labflow calibrate contrast-curve --scan afm_scan:wedge-on-step-wedge --wedge layout:step-wedge
    """
    from labflow.recipes.params import parse_overrides

    _run(store, "calibrate.contrast-curve", {"scan": scan, "wedge": wedge}, parse_overrides(set_ or []),
         as_json=as_json)


@calibrate_app.command("material")
def calibrate_material(csv: Annotated[Path, typer.Argument(help="CSV: wavelength_nm (or _um, _m), n.")],
                       name: Annotated[str, typer.Option(help="Material (record) name.")],
                       model: Annotated[str, typer.Option(help="cauchy or sellmeier.")] = "cauchy",
                       terms: Annotated[int, typer.Option(help="Number of terms.")] = 3,
                       store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Fit a measured refractive index table; recipes then take material = "calibration:NAME".

    Example: labflow calibrate material ormocomp-measured.csv --name ormocomp-lot7 --model sellmeier
    """
    _run(store, "calibrate.material", {"file": str(csv), "name": name, "model": model, "terms": terms},
         as_json=as_json)


@layout_app.command("step-wedge")
def layout_step_wedge(pitch: Annotated[str, typer.Option(help="Writer pixel pitch, e.g. 1um.")] = "1um",
                      levels: Annotated[int, typer.Option(help="Gray levels of the writer.")] = 1024,
                      name: Annotated[str, typer.Option(help="Record name.")] = "step-wedge",
                      set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Make the 7x7 step-wedge test layout (supplement Fig. S1) for contrast-curve calibration.

    Example: labflow layout step-wedge --pitch 1um --set patch_px=64 --set gap_px=32
    """
    from labflow.recipes.params import parse_overrides
    from labflow.units import parse_length

    _run(store, "layout.step-wedge", {"pitch_m": parse_length(pitch, "--pitch"), "levels": levels,
                                      "name": name}, parse_overrides(set_ or []), as_json=as_json)


@dataset_app.command("build")
def dataset_build(scans: Annotated[list[str], typer.Argument(help="Registered afm_scan records.")],
                  input_pitch: Annotated[str, typer.Option(help="Litho model input pitch, e.g. 1um.")],
                  output_pitch: Annotated[str, typer.Option(help="Its output pitch, e.g. 250nm.")],
                  crop: Annotated[int, typer.Option(help="Crop side, input pixels.")] = 64,
                  stride: Annotated[int, typer.Option(help="Crop spacing, input pixels; 0 = crop.")] = 0,
                  name: Annotated[str, typer.Option(help="Record name.")] = "pairs",
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Cut aligned (layout, AFM) crops from registered scans into a dataset record.

    Example: labflow dataset build afm_scan:FOV11-Height-on-FOV11 --input-pitch 100nm --output-pitch 100nm
    """
    from labflow.units import parse_length

    _run(store, "dataset.build", {
        "scans": scans, "input_pitch_m": parse_length(input_pitch, "--input-pitch"),
        "output_pitch_m": parse_length(output_pitch, "--output-pitch"), "crop_px": crop,
        "stride_px": stride, "name": name}, as_json=as_json)


@afm_app.command("ingest")
def afm_ingest(files: Annotated[list[Path], typer.Argument(help="AFM files (.gwy .gsf .ibw .spm .di "
                                                            ".00N .tiff .nid .txt .xyz .gz).")],
               channel: Annotated[str, typer.Option(
                   help="Channel name, or 'all'; default: the height channels.")] = "",
               pitch: Annotated[Optional[str], typer.Option(
                   help="Pixel pitch for files without one: 100nm or dy,dx.")] = None,
               store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Read AFM files into afm_scan records (heights in metres, the original file kept).

    Example: labflow afm ingest scans/*.ibw ; labflow afm ingest FOV11.txt.gz --pitch 100nm
    """
    from labflow.units import parse_pitch

    params = {"files": [str(f) for f in files], "channel": channel,
              "pitch_m": list(parse_pitch(pitch)) if pitch else []}
    _run(store, "afm.ingest", params, as_json=as_json)


@afm_app.command("level")
def afm_level(scan: Annotated[str, typer.Argument(help="afm_scan record.")],
              step: Annotated[Optional[list[str]], typer.Option(
                  "--step", help="A levelling step, in order: plane, polynomial:order=2, "
                  "masked_polynomial:order=2, row_align:method=median, scar_removal, "
                  "zero_reference:method=minimum. Repeatable.")] = None,
              store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Level a scan into a new version of it; the steps go into its provenance.

    Example: labflow afm level afm_scan:chip-Height --step row_align --step polynomial:order=2
    """
    params: dict[str, Any] = {"scan": scan}
    if step:
        params["steps"] = step
    _run(store, "afm.level", params, as_json=as_json)


@afm_app.command("register")
def afm_register(scan: Annotated[str, typer.Argument(help="afm_scan record (heights).")],
                 layout: Annotated[str, typer.Option(help="layout record the scan imaged.")],
                 motion: Annotated[str, typer.Option(help="affine or homography.")] = "homography",
                 drift: Annotated[bool, typer.Option(help="Correct slow drift line by line.")] = False,
                 overlay: Annotated[Optional[Path], typer.Option(
                     help="Also write the check image (layout magenta, scan green) to this PNG.")] = None,
                 store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Register a scan to its layout; store it resampled onto the layout grid with the transform.

    Example: labflow afm register afm_scan:FOV11-Height --layout layout:FOV11 --overlay check.png
    """
    from labflow.recipes.runner import run_recipe

    s = _open(store)
    with _progress("afm.register") as progress:
        result = run_recipe(s, "afm.register", {"scan": scan, "layout": layout, "motion": motion,
                                                "drift": drift}, progress=progress)
    (rec,) = result.outputs
    reg = rec.metadata["registration"]
    if overlay is not None:
        from labflow.report.html import write_png

        write_png(overlay, rec.read("overlay"))
    if as_json:
        _print_json({"run": _summary(result.run), "output": _summary(rec), "registration": reg})
        return
    typer.echo(f"{rec.ref}  {rec.short_id}  ncc {reg['ncc']:.4f}  residual {reg['residual']:.4f}  "
               f"{reg['method']}")
    typer.echo("scan px -> layout px: " + json.dumps(reg["matrix_scan_px_to_layout_px"]))


@layout_app.command("import")
def layout_import(file: Annotated[Path, typer.Argument(help="Bitmap or TIFF of gray levels.")],
                  pitch: Annotated[str, typer.Option(help="Writer pixel pitch, e.g. 1um.")],
                  level_height: Annotated[Optional[str], typer.Option(
                      help="Height (or depth) of one gray level, e.g. 100nm.")] = None,
                  levels: Annotated[int, typer.Option(help="Gray levels; 0 = from the image type.")] = 0,
                  polarity: Annotated[str, typer.Option(
                      help="depth (to write in the master) or height (of the part).")] = "depth",
                  name: Annotated[str, typer.Option(help="Record name; default the file stem.")] = "",
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Turn a bitmap of gray levels into a layout record on the given pitch.

    Example: labflow layout import FOV11.tif --pitch 100nm --level-height 100nm --polarity height
    """
    from labflow.units import parse_length

    params = {"file": str(file), "pitch_m": parse_length(pitch, "--pitch"), "levels": levels,
              "polarity": polarity, "name": name,
              "level_height_m": parse_length(level_height, "--level-height") if level_height else 0.0}
    _run(store, "layout.import", params, as_json=as_json)


@app.command()
def demo(store: Annotated[Optional[Path], typer.Option(
            "--store", help="New folder for the demo store (default: a new labflow-demo-* folder).")] = None,
         as_json: JsonOpt = False) -> None:
    """Run the lab's whole loop on synthesised data in a new store, and write a report.

    Example: labflow demo --store /tmp/labflow-demo
    """
    from labflow.demo import run_demo

    result = run_demo(store, echo=None if as_json else typer.echo)
    if as_json:
        _print_json(result)
    else:
        typer.echo(f"store:  {result['store']}\nreport: {result['report']}")


def main() -> None:
    """Entry point of the ``labflow`` console script."""
    app()


if __name__ == "__main__":
    sys.exit(main())
