"""``labflow handoff``: export a layout as a writer-ready package, and verify a package.

Exit codes: 0 success; 1 ``verify`` found a file that does not write the layout; 2 a user error.
"""

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from labflow.choices import ExportFormat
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
from labflow.validate import choices_text

handoff_app = typer.Typer(no_args_is_help=True, help="Fabrication handoff: GDS/OASIS/bitmap packages.")
app.add_typer(handoff_app, name="handoff")


@handoff_app.command("export")
def export(layout: Annotated[str, typer.Argument(help="layout record to hand off.")],
           out: Annotated[Path, typer.Option("-o", "--out", help="Package folder to write.")],
           format_: Annotated[Optional[list[str]], typer.Option(
               "--format", help=f"{choices_text(ExportFormat)}. Repeatable; default gds.")] = None,
           zip_: Annotated[bool, typer.Option("--zip", help="Also write FOLDER.zip.")] = False,
           tile_mm: Annotated[float, typer.Option(help="GDS cell size in mm; 0 = one flat cell.")] = 1.0,
           layer_map: Annotated[Optional[list[str]], typer.Option(
               "--layer-map", help="GRAY=LAYER or GRAY=LAYER/DATATYPE, not layer=gray. Repeatable.")] = None,
           write_zero: Annotated[bool, typer.Option(help="Also write gray 0 as polygons.")] = False,
           force: Annotated[bool, typer.Option(
               "--force", help="Replace a package labflow wrote (never a store or other files).")] = False,
           oasis_cblock: Annotated[bool, typer.Option(
               help="Compress the OASIS records in CBLOCKs (DEFLATE).")] = True,
           jobs: Annotated[int, typer.Option(
               "--jobs", help="Threads encoding GDS/OASIS tiles and TIFF/PNG bands, and reading GDS/OASIS "
                              "back; 0 = the cores.")
           ] = 0,
           plan: Annotated[bool, typer.Option(
               "--plan", help="Only predict each format's size and time from a sample of tiles.")] = False,
           store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Write a layout as a package (files + manifest.json + preview.png), verified by reading it back.

    With --plan nothing is written: each format's predicted size and time, and exit 2 if a file would
    not fit on the disk of -o. Example: labflow handoff export layout:fresnel-lens-f10 --format gds
    --format tiff -o lens-handoff
    """
    from labflow.recipes._runtime.runner import run_recipe

    params = {"layout": layout, "out": str(out), "formats": format_ or ["gds"], "tile_mm": tile_mm,
              "zip": zip_, "force": force, "write_zero": write_zero, "layer_map": layer_map or [],
              "oasis_cblock": oasis_cblock, "jobs": jobs}
    if plan:
        from labflow.recipes.handoff_export import plan as plan_export

        predictions = plan_export(open_store(store), params)
        if as_json:
            print_json([{"format": p.format, "bytes": p.bytes, "seconds": p.seconds} for p in predictions])
        for p in predictions if not as_json else []:
            typer.echo(f"{p.format:6s} {p.bytes / 1e9:9.3f} GB  about {p.seconds:7.1f} s to encode (one job)")
        return
    with progress_bar("handoff.export", quiet=as_json) as progress:
        result = run_recipe(open_store(store), "handoff.export", params, progress=progress)
    from labflow.records import Handoff

    (rec,) = result.outputs
    handoff = Handoff.from_record(rec)
    package = handoff.package
    if as_json:
        manifest = json.loads((Path(package) / "manifest.json").read_text())
        print_json({"run": record_summary(result.run), "package": package, "manifest": manifest})
        return
    typer.echo(f"{rec.ref}  {rec.short_id}  {package}")
    typer.echo(handoff.verification.verdict)


@handoff_app.command("verify")
def verify(folder: Annotated[Path, typer.Argument(help="Package folder (or its .zip).")],
           store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False,
           jobs: Annotated[int, typer.Option(
               "--jobs", min=0, max=1024, help="Threads reading GDS/OASIS bands; 0 = the cores available.")
           ] = 0) -> None:
    """Re-read every file of a package and prove it writes the layout pixel for pixel; exit 1 if not.

    Against the layout record when --store holds it, and always against the manifest's hashes.
    Example: labflow handoff verify lens-handoff
    """
    from labflow.recipes.handoff_export import verify_against_store

    with progress_bar("handoff.verify", quiet=as_json) as progress:
        report = verify_against_store(folder, store, jobs, progress)
    if as_json:
        print_json(report.to_json())
    else:
        typer.echo(report.verdict, err=not report.ok)
    if not report.ok:
        raise typer.Exit(1)
