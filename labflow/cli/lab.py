"""The lab's steps: afm, layout, dataset, litho and calibrate command groups."""

import json
from pathlib import Path
from typing import Annotated, Any, Optional, get_args

import typer

from labflow.choices import (
    Augment,
    LevelStepName,
    LithoModelName,
    MaterialModel,
    Motion,
    Polarity,
    RowAlignMethod,
    TrainLoss,
    ZeroReferenceMethod,
)
from labflow.cli.common import (
    DEFAULT_STORE,
    JsonOpt,
    SetOpt,
    StoreOpt,
    app,
    run_and_print,
)
from labflow.validate import choices_text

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


@litho_app.command("train", epilog=f"Choices for --set: loss = {choices_text(TrainLoss)}; "
                                   f"augment = {choices_text(Augment)}.")
def litho_train(dataset: Annotated[str, typer.Option(help="dataset record of aligned pairs.")],
                model: Annotated[str, typer.Option(
                    help=f"{choices_text(LithoModelName)} (neural: Table S1).")] = "neural",
                set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Train a litho model on a pair data set (split by scan) into a litho_model record.

    Example: labflow litho train --dataset dataset:pairs --model neural --set max_epochs=50
    """
    from labflow.recipes._runtime.params import parse_overrides

    run_and_print(store, "litho.train", {"dataset": dataset, "model": model}, parse_overrides(set_ or []),
         as_json=as_json)


@calibrate_app.command("contrast-curve")
def calibrate_contrast(scan: Annotated[str, typer.Option(help="Step-wedge scan registered to its layout.")],
                       wedge: Annotated[str, typer.Option(help="The step-wedge layout record.")],
                       set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
                       as_json: JsonOpt = False) -> None:
    """Fit the writer's monotone contrast curve (gray level -> depth) from a step-wedge scan.

    Example: labflow calibrate contrast-curve --scan afm_scan:wedge-on-step-wedge --wedge layout:step-wedge
    """
    from labflow.recipes._runtime.params import parse_overrides

    run_and_print(store, "calibrate.contrast-curve", {"scan": scan, "wedge": wedge},
                  parse_overrides(set_ or []), as_json=as_json)


@calibrate_app.command("material")
def calibrate_material(csv: Annotated[Path, typer.Argument(help="CSV: wavelength_nm (or _um, _m), n.")],
                       name: Annotated[str, typer.Option(help="Material (record) name.")],
                       model: Annotated[str, typer.Option(help=f"{choices_text(MaterialModel)}.")] = "cauchy",
                       terms: Annotated[int, typer.Option(min=1, help="Number of terms.")] = 3,
                       store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Fit a measured refractive index table; recipes then take material = "calibration:NAME".

    Example: labflow calibrate material ormocomp-measured.csv --name ormocomp-lot7 --model sellmeier
    """
    run_and_print(store, "calibrate.material",
                  {"file": str(csv), "name": name, "model": model, "terms": terms}, as_json=as_json)


@layout_app.command("step-wedge")
def layout_step_wedge(pitch: Annotated[str, typer.Option(help="Writer pixel pitch, e.g. 1um.")] = "1um",
                      levels: Annotated[int, typer.Option(min=2, help="Gray levels of the writer.")] = 1024,
                      name: Annotated[str, typer.Option(help="Record name.")] = "step-wedge",
                      set_: SetOpt = None, store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Make the 7x7 step-wedge test layout (supplement Fig. S1) for contrast-curve calibration.

    Example: labflow layout step-wedge --pitch 1um --set patch_px=64 --set gap_px=32
    """
    from labflow.recipes._runtime.params import parse_overrides
    from labflow.units import parse_length

    run_and_print(store, "layout.step-wedge", {"pitch_m": parse_length(pitch, "--pitch"), "levels": levels,
                                      "name": name}, parse_overrides(set_ or []), as_json=as_json)


@dataset_app.command("build")
def dataset_build(scans: Annotated[list[str], typer.Argument(help="Registered afm_scan records.")],
                  input_pitch: Annotated[str, typer.Option(help="Litho model input pitch, e.g. 1um.")],
                  output_pitch: Annotated[str, typer.Option(help="Its output pitch, e.g. 250nm.")],
                  crop: Annotated[int, typer.Option(min=1, help="Crop side, input pixels.")] = 64,
                  stride: Annotated[int, typer.Option(
                      min=0, help="Crop spacing, input pixels; 0 = crop.")] = 0,
                  name: Annotated[str, typer.Option(help="Record name.")] = "pairs",
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Cut aligned (layout, AFM) crops from registered scans into a dataset record.

    Example: labflow dataset build afm_scan:FOV11-Height-on-FOV11 --input-pitch 100nm --output-pitch 100nm
    """
    from labflow.units import parse_length

    run_and_print(store, "dataset.build", {
        "scans": scans, "input_pitch_m": parse_length(input_pitch, "--input-pitch"),
        "output_pitch_m": parse_length(output_pitch, "--output-pitch"), "crop_px": crop,
        "stride_px": stride, "name": name}, as_json=as_json)


@afm_app.command("ingest")
def afm_ingest(files: Annotated[list[Path], typer.Argument(help=(
                   "AFM files, recognised by content: Gwyddion .gwy .gsf, Igor .ibw, Bruker "
                   "Nanoscope .spm .di .00N (and force-volume height maps), Park .tiff, JPK .jpk "
                   ".jpk-qi-image .h5-jpk, Nanosurf .nid, Nanonis .sxm .3ds, WSxM .top .stp, "
                   "NT-MDT .mdt, Agilent .mi, Seiko .xqd, Anasys .axz, text .txt .xyz (.gz)."))],
               channel: Annotated[str, typer.Option(
                   help="Channel name, or 'all' (each under an array named for its quantity); "
                        "default: the topography (height) channels only.")] = "",
               pitch: Annotated[Optional[str], typer.Option(
                   help="Pixel pitch for files without one: 100nm or dy,dx.")] = None,
               z_unit: Annotated[Optional[str], typer.Option(
                   help="Unit of the values of files that state none (XYZ/matrix text): m, nm, "
                        "um; a length makes them heights.")] = None,
               store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Read AFM files into afm_scan records (heights in metres, the original file kept).

    All files are read and checked first: one bad file stores nothing.

    Example: labflow afm ingest scans/*.ibw ; labflow afm ingest FOV11.txt.gz --pitch 100nm --z-unit m
    """
    from labflow.validate import parse_pitch

    params = {"files": [str(f) for f in files], "channel": channel,
              "pitch_m": list(parse_pitch(pitch, "--pitch")) if pitch else [], "z_unit": z_unit or ""}
    run_and_print(store, "afm.ingest", params, as_json=as_json)


@afm_app.command("level")
def afm_level(scan: Annotated[str, typer.Argument(help="afm_scan record.")],
              step: Annotated[Optional[list[str]], typer.Option(
                  "--step", help=f"A levelling step, in order: {choices_text(LevelStepName)}; NAME:KEY=VALUE "
                  f"sets its parameters, e.g. polynomial:order=2, row_align:method="
                  f"{'|'.join(get_args(RowAlignMethod))}, zero_reference:method="
                  f"{'|'.join(get_args(ZeroReferenceMethod))}. Repeatable.")] = None,
              store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Level a scan into a new version of it; the steps go into its provenance.

    Example: labflow afm level afm_scan:chip-Height --step row_align --step polynomial:order=2
    """
    params: dict[str, Any] = {"scan": scan}
    if step:
        params["steps"] = step
    run_and_print(store, "afm.level", params, as_json=as_json)


@afm_app.command("register")
def afm_register(scan: Annotated[str, typer.Argument(help="afm_scan record (heights).")],
                 layout: Annotated[str, typer.Option(help="layout record the scan imaged.")],
                 motion: Annotated[str, typer.Option(help=f"{choices_text(Motion)}.")] = "homography",
                 drift: Annotated[bool, typer.Option(help="Correct slow drift line by line.")] = False,
                 upsample: Annotated[int, typer.Option(
                     min=1, help="Store the scan on a grid this many times finer than the layout's.")] = 1,
                 overlay: Annotated[Optional[Path], typer.Option(
                     help="Also write the check image (layout magenta, scan green) to this PNG.")] = None,
                 store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Register a scan to its layout; store it resampled onto the layout grid with the transform.

    Example: labflow afm register afm_scan:FOV11-Height --layout layout:FOV11 --overlay check.png
    """
    from labflow.records import AfmScan

    def describe(rec) -> str:
        reg = AfmScan.from_record(rec).registration or {}
        return (f"NCC {reg['ncc']:.4f}, residual {reg['residual']:.4f} (RMS of the robustly normalised "
                f"difference, dimensionless), scale {reg['scale']:.4f} (true / nominal pitch), "
                f"{reg['method']}")

    from labflow.outputs import PNG, OutputFile, check_output
    from labflow.report.html import encode_png

    files = []
    if overlay is not None:  # checked before any work; written with the run's records, or neither
        check_output(overlay, PNG, option="--overlay", store=store)
        files.append(OutputFile(overlay, lambda records: encode_png(records[0].read("overlay"))))
    result = run_and_print(store, "afm.register", {"scan": scan, "layout": layout, "motion": motion,
                                                   "drift": drift, "upsample": upsample},
                           as_json=as_json, describe=describe, files=files)
    if not as_json:
        reg = AfmScan.from_record(result.outputs[0]).registration or {}
        typer.echo("  scan px -> layout px: " + json.dumps(reg["matrix_scan_px_to_layout_px"]))


@layout_app.command("import")
def layout_import(file: Annotated[Path, typer.Argument(help="Bitmap/TIFF of gray levels, or .gds/.oas.")],
                  pitch: Annotated[str, typer.Option(help="Writer pixel pitch, e.g. 1um.")],
                  level_height: Annotated[Optional[str], typer.Option(
                      help="Height (or depth) of one gray level, e.g. 100nm.")] = None,
                  levels: Annotated[int, typer.Option(
                      min=0, help="Gray levels; 0 = from the image type.")] = 0,
                  polarity: Annotated[str, typer.Option(
                      help=f"{choices_text(Polarity)}: depth to write in the master, height of the part."
                  )] = "depth",
                  name: Annotated[str, typer.Option(help="Record name; default the file stem.")] = "",
                  layer_map: Annotated[Optional[list[str]], typer.Option(
                      "--layer-map",
                      help="GDS/OASIS: GRAY=LAYER or GRAY=LAYER/DATATYPE (default layer=gray).")] = None,
                  snap: Annotated[bool, typer.Option(
                      "--snap", help="GDS/OASIS: round off-grid vertices to the pitch grid.")] = False,
                  store: StoreOpt = DEFAULT_STORE, as_json: JsonOpt = False) -> None:
    """Turn a bitmap of gray levels, or a GDS/OASIS layout, into a layout record on the given pitch.

    Example: labflow layout import FOV11.tif --pitch 100nm --level-height 100nm --polarity height ;
    labflow layout import lens.gds --pitch 1um
    """
    from labflow.units import parse_length

    params = {"file": str(file), "pitch_m": parse_length(pitch, "--pitch"), "levels": levels,
              "polarity": polarity, "name": name,
              "level_height_m": parse_length(level_height, "--level-height") if level_height else 0.0}
    if layer_map or snap:
        params.update(layer_map=layer_map or [], snap=snap)
    run_and_print(store, "layout.import", params, as_json=as_json)


