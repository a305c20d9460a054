"""The ``report`` command group: reports made from records, stored as records, written as HTML."""

from pathlib import Path
from typing import Annotated

import typer

from labflow.cli.common import (
    DEFAULT_STORE,
    JsonOpt,
    SetOpt,
    StoreOpt,
    app,
    open_store,
    print_json,
    progress_bar,
    record_summary,
)

report_app = typer.Typer(no_args_is_help=True, help="Reports: measured against simulated, as HTML and JSON.")
app.add_typer(report_app, name="report")


@report_app.command("psf")
def report_psf(measured: Annotated[str, typer.Option(help="psf_capture record of a point source.")],
               simulated: Annotated[str, typer.Option(help="simulation record of the same lens.")],
               output: Annotated[Path, typer.Option("-o", "--output", help="HTML file to write.")],
               scene: Annotated[str, typer.Option(
                   help="psf_capture of a scene to inverse-filter with both PSFs (Fig. S6).")] = "",
               white: Annotated[str, typer.Option(help="White-reference calibration (vignetting).")] = "",
               dark: Annotated[str, typer.Option(help="Dark-reference calibration.")] = "",
               strict: Annotated[bool, typer.Option(
                   "--strict", help="Refuse a PSF core clipped at the white level, not warn.")] = False,
               set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Compare a measured PSF with its simulation: a report record, its HTML page and JSON metrics.

    A PSF core at the white level is a warning in the JSON and on the page, an error with --strict.

    Example: labflow report psf --measured psf_capture:spot --simulated simulation:lens -o report.html
    """
    from labflow.outputs import OutputFile
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.report.psf_report import metrics_json

    page, data = _check_outputs(output, store)  # refuse a bad -o before any work
    s = open_store(store)
    files = [OutputFile(page, lambda records: records[0].read("html").tobytes()),
             OutputFile(data, lambda records: metrics_json(records[0]))]
    with progress_bar("report.psf", quiet=as_json) as progress:
        result = run_recipe(s, "report.psf", {"measured": measured, "simulated": simulated, "scene": scene,
                                              "white": white, "dark": dark, "strict": strict},
                            parse_overrides(set_ or []), progress=progress, files=files)
    (rec,) = result.outputs
    from labflow.records import Report

    metrics = dict(Report.from_record(rec).metrics)
    if as_json:
        print_json({"run": record_summary(result.run), "output": record_summary(rec), "html": str(page),
                    "json": str(data), "metrics": metrics})
        return
    typer.echo(f"{rec.ref}  {rec.short_id}  -> {page}, {data}")
    g = lambda v: "n/a" if v is None else f"{v:.4g}"  # noqa: E731  (undefined values are null)
    for name, m in metrics["channels"].items():
        typer.echo(f"  {name}: MTF50 {g(m['mtf50_measured_cy_per_mm'])} measured, "
                   f"{g(m['mtf50_simulated_cy_per_mm'])} simulated cycles/mm; "
                   f"peak ratio {g(m['peak_ratio'])}, NCC {g(m['ncc'])}")
    for text in metrics["warnings"]:
        typer.echo(f"  warning: {text}")


@report_app.command("write")
def report_write(ref: Annotated[str, typer.Argument(help="report record (id or kind:name@version).")],
                 output: Annotated[Path, typer.Option("-o", "--output", help="HTML file to write.")],
                 store: StoreOpt = DEFAULT_STORE) -> None:
    """Write a stored report's HTML page, and its metrics as JSON beside it.

    Example: labflow run recipes/psf_report.toml ; labflow report write report:psf-demo-spot -o psf.html
    """
    from labflow.report.psf_report import save

    _check_outputs(output, store)
    page, data = save(open_store(store).get(ref, "report"), output)
    typer.echo(f"{page}\n{data}")


def _check_outputs(output: Path, store: Path) -> tuple[Path, Path]:
    """The page ``-o`` names and its JSON beside it, each checked as an output (:mod:`labflow.outputs`).

    A report rewrites its own files: an existing page or metrics JSON is replaced, anything else
    at those paths is refused.
    """
    from labflow.outputs import HTML, REPORT_JSON, check_output
    from labflow.report.psf_report import output_paths

    page, data = output_paths(output)
    check_output(page, HTML, store=store)
    check_output(data, REPORT_JSON, store=store)
    return page, data
