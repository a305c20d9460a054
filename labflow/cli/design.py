"""The design command group: DOEs optimised through a litho model."""

import functools
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from labflow.choices import HologramMethod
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
from labflow.validate import choices_text

design_app = typer.Typer(no_args_is_help=True, help="Designs: holograms optimised through a litho model.")
app.add_typer(design_app, name="design")

PlanOpt = Annotated[str, typer.Option(
    "--plan", help="Only print the memory per rank of a sharded run on ROWSxCOLS simulation samples "
                   "(e.g. 128640x85760) for P = 1, 2, 4, ... and the smallest P that fits; start nothing.")]
DeviceMemoryOpt = Annotated[str, typer.Option(help="Memory of one device (GPU) for --plan, e.g. 80GB.")]
RanksOpt = Annotated[int, typer.Option(
    "--ranks", help="Shard the design over P local ranks (processes; Gloo on CPUs, NCCL on GPUs), each "
                    "holding a slab of rows; 1: one process. Under torchrun leave it out.")]


@design_app.command("hologram")
def design_hologram(
    target: Annotated[str, typer.Option(help="Target image (PNG/TIFF of gray levels, .npy) or record "
                                             "(required but with --plan).")] = "",
    litho: Annotated[str, typer.Option(help="litho_model record to design through; omit: conventional.")
                     ] = "",
    method: Annotated[str, typer.Option(
        help=f"{choices_text(HologramMethod)} (adam: the B.2 loss through the litho model).")] = "adam",
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 500,
    design_pitch: Annotated[str, typer.Option(help="Writer pitch of the design, e.g. 2um.")] = "2um",
    wavelength: Annotated[str, typer.Option(help="Design wavelength, e.g. 633nm.")] = "633nm",
    name: Annotated[str, typer.Option(help="Record name; default hologram-<target>.")] = "",
    resume: Annotated[str, typer.Option(help="Checkpoint record to continue, or 'latest'.")] = "",
    set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False,
    plan: PlanOpt = "", device_memory: DeviceMemoryOpt = "80GB", ranks: RanksOpt = 1) -> None:
    """Design a far-field hologram DOE whose fabricated surface forms the target (supplement B.2).

    Example: labflow design hologram --target cat.png --litho litho_model:neural-r8 --steps 2000
    (sharded over 4 local ranks: add --ranks 4; over a cluster: torchrun --nproc-per-node 4 -m labflow
    design hologram ...; memory of a sharded run: labflow design hologram --plan 128640x85760
    --device-memory 80GB)
    """
    if plan:
        return _print_plan("hologram", plan, device_memory, as_json)
    if not target:  # required, but with --plan
        import sys

        click_errors = sys.modules[typer.BadParameter.__module__]  # click's, or typer's copy of click
        raise click_errors.MissingParameter(param_hint="'--target'", param_type="option")
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.units import parse_length

    params = {"target": target, "litho": litho, "method": method, "steps": steps, "name": name,
              "resume": resume, "design_pitch_m": parse_length(design_pitch, "--design-pitch"),
              "wavelength_m": parse_length(wavelength, "--wavelength")}
    run, outputs = _run_design("design.hologram", store, [params, parse_overrides(set_ or [])], ranks,
                                as_json)
    from labflow.records import Design, Run

    design = outputs[-1]
    metrics = dict(Design.from_record(design).metrics or {})
    if as_json:
        print_json({"run": record_summary(run), "outputs": [record_summary(r) for r in outputs],
                    "metrics": metrics})
        return
    typer.echo(f"{design.ref}  {design.short_id}  PSNR {metrics['psnr_db']:.2f} dB  "
               f"loss {metrics['loss']:.4g}  ({Run.from_record(run).wall_time_s:.1f} s)")


def _design_rank(rank: int, world: int, request: Any, quiet: bool = False) -> dict[str, Any]:
    """One rank of ``--ranks P`` (a spawned or forked process): rank 0 shows the progress, unless ``quiet``
    (``--json``)."""
    from labflow.recipes._runtime.sharded import run_rank

    if rank:
        return run_rank(rank, world, request)
    with progress_bar(request.recipe, quiet=quiet) as progress:
        return run_rank(rank, world, request, progress)


def _run_design(recipe: str, store: Path, layers: list[dict[str, Any]], ranks: int,
                as_json: bool) -> tuple[Any, list[Any]]:
    """Run a design recipe in one process, on ``ranks`` local ranks, or as this rank of a torchrun launch.

    Returns the ``run`` record and its outputs; a torchrun rank other than 0 ends here (exit 0, or
    its error's exit code without a line: rank 0 says it).
    """
    from labflow.errors import InputError, LabflowError
    from labflow.recipes._runtime.sharded import ShardRequest, run_sharded, run_torchrun, torchrun_world

    launched = torchrun_world()
    if launched is None and ranks == 1:
        from labflow.recipes._runtime.runner import run_recipe

        with progress_bar(recipe, quiet=as_json) as progress:
            result = run_recipe(open_store(store), recipe, *layers, progress=progress)
        return result.run, result.outputs
    request = ShardRequest(str(store), recipe, tuple(layers))
    if launched is None:
        ids = run_sharded(request, ranks, rank_fn=functools.partial(_design_rank, quiet=as_json))
    else:
        rank, world = launched
        if ranks not in (1, world):
            raise InputError(f"--ranks {ranks} under a torchrun launch of {world} processes; leave --ranks "
                             "out: torchrun starts the ranks")
        try:
            if rank:
                run_torchrun(request)
                raise typer.Exit(0)
            with progress_bar(recipe, quiet=as_json) as progress:
                ids = run_torchrun(request, progress)
        except LabflowError as e:
            if rank:
                raise typer.Exit(e.exit_code) from None
            raise
    s = open_store(store)
    return s.get(ids["run"]), [s.get(i) for i in ids["outputs"]]


def _cross_table(recipe_file: Path, recipe: str, key: str, set_: list[str] | None, store: Path,
                 output: Path | None, as_json: bool) -> None:
    """Run a cross-evaluation recipe file; print its table (``{key: {...}}`` with --json)."""
    from labflow.errors import InputError
    from labflow.outputs import HTML, OutputFile, check_output
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.recipes._runtime.runner import load_recipe_file, run_recipe

    files = []
    if output is not None:  # checked before any work; written with the run's records, or neither
        check_output(output, HTML, store=store)
        files.append(OutputFile(output, lambda records: records[-1].read("html").tobytes()))
    name, params = load_recipe_file(recipe_file)
    if name != recipe:
        raise InputError(f"{recipe_file} is a '{name}' recipe; `labflow design {recipe.split('.')[1]}` runs "
                         f"'{recipe}' files (recipes/hologram_{key}*.toml); run others with `labflow run`")
    with progress_bar(recipe, quiet=as_json) as progress:
        result = run_recipe(open_store(store), recipe, params, parse_overrides(set_ or []), progress=progress,
                            files=files)
    from labflow.records import CrossEvaluation, Run

    rec = result.outputs[-1]
    table = CrossEvaluation.from_record(rec)
    rows, columns, psnr = list(table.rows), list(table.columns), [list(r) for r in table.psnr_db]
    if as_json:
        print_json({key: {"rows": rows, "columns": columns, "psnr_db": psnr}})
        return
    typer.echo(f"{rec.ref}  {rec.short_id}  PSNR (dB), rows = evaluation, columns = design"
               f"  ({Run.from_record(result.run).wall_time_s:.1f} s)")
    width = max(len(r) for r in rows) + 2
    typer.echo(" " * width + "".join(f"{c:>14}" for c in columns))
    for row, values in zip(rows, psnr):
        typer.echo(f"{row:<{width}}" + "".join(f"{v:14.1f}" for v in values))


def _print_plan(kind: str, grid: str, device_memory: str, as_json: bool) -> None:
    """The sharded memory plan of ``--plan``; refuses (one line, exit 2) a grid that no P fits."""
    from labflow.distributed.plan import parse_bytes, parse_grid, plan
    from labflow.errors import InputError

    result = plan(kind, parse_grid(grid), parse_bytes(device_memory))
    if as_json:
        print_json({"kind": kind, "grid": list(result.grid), "device_memory_bytes": result.device_memory,
                    "formula": result.formula, "bytes_per_rank": result.bytes_per_rank,
                    "smallest_ranks": result.smallest_ranks})
    else:
        typer.echo(result.text())
    if result.smallest_ranks is None:
        raise InputError(f"no number of ranks fits a {kind} design on {grid} samples in {device_memory} "
                         "per device; use a coarser grid or larger devices")


RecipeArg = Annotated[Path, typer.Argument(help="Recipe TOML file.")]
HtmlOpt = Annotated[Optional[Path], typer.Option("-o", "--output", help="Also write the report page (HTML).")]


@design_app.command("table-s2")
def design_table_s2(recipe_file: RecipeArg, output: HtmlOpt = None, set_: SetOpt = None,
                    store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Supplement Table S2: designs through four litho models, each evaluated under each and the truth.

    Example: labflow design table-s2 recipes/hologram_table_s2.toml -o table_s2.html --json
    """
    _cross_table(recipe_file, "design.table-s2", "table_s2", set_, store, output, as_json)


@design_app.command("table-s3")
def design_table_s3(recipe_file: RecipeArg, output: HtmlOpt = None, set_: SetOpt = None,
                    store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Supplement Table S3: neural models at r = 2, 4, 8, 10; designs evaluated at their own r and at 10×.

    Example: labflow design table-s3 recipes/hologram_table_s3.toml --json
    """
    _cross_table(recipe_file, "design.table-s3", "table_s3", set_, store, output, as_json)


@design_app.command("imaging")
def design_imaging(
    focal_length: Annotated[str, typer.Option(help="Focal length, e.g. 50mm.")] = "50mm",
    aperture: Annotated[str, typer.Option(help="Clear aperture D, e.g. 2mm.")] = "2mm",
    litho: Annotated[str, typer.Option(help="litho_model record to design through; omit: conventional.")
                     ] = "",
    design_pitch: Annotated[str, typer.Option(help="Writer pitch of the design, e.g. 2um.")] = "2um",
    sensor_pitch: Annotated[str, typer.Option(help="Sensor pixel pitch, e.g. 5.36um.")] = "5.36um",
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 500,
    name: Annotated[str, typer.Option(help="Record name.")] = "imaging-lens",
    resume: Annotated[str, typer.Option(help="Checkpoint record to continue, or 'latest'.")] = "",
    set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False,
    plan: PlanOpt = "", device_memory: DeviceMemoryOpt = "80GB", ranks: RanksOpt = 1) -> None:
    """Design a broadband imaging DOE lens through a litho model (supplement B.3), with its report.

    Example: labflow design imaging --focal-length 50mm --aperture 2mm --litho litho_model:neural-r8
    (sharded: --ranks P, or torchrun --nproc-per-node P -m labflow design imaging ...)
    (then: labflow report write report:imaging-lens.report@latest -o lens.html;
    memory of a sharded run of 3 channels: labflow design imaging --plan 8000x8000 --device-memory 80GB)
    """
    if plan:
        return _print_plan("imaging", plan, device_memory, as_json)
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.units import parse_length

    params = {"focal_length_m": parse_length(focal_length, "--focal-length"),
              "aperture_m": parse_length(aperture, "--aperture"), "litho": litho,
              "design_pitch_m": parse_length(design_pitch, "--design-pitch"),
              "sensor_pitch_m": parse_length(sensor_pitch, "--sensor-pitch"), "steps": steps, "name": name,
              "resume": resume}
    run, outputs = _run_design("design.imaging", store, [params, parse_overrides(set_ or [])], ranks,
                                as_json)
    from labflow.records import Design, Run

    design = next(r for r in outputs if r.kind == "design")
    m = dict(Design.from_record(design).metrics or {})
    if as_json:
        print_json({"run": record_summary(run), "outputs": [record_summary(r) for r in outputs],
                    "metrics": m})
        return
    typer.echo(f"{design.ref}  {design.short_id}  L_total {m['loss']['total']:.4g}  L_cst {m['cst']:.3g}  "
               f"worst peak {m['worst_peak']:.3g}  ({Run.from_record(run).wall_time_s:.1f} s)")
