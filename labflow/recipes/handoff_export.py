"""Recipe ``handoff.export``: a layout record as a verified writer package (GDS, OASIS, bitmaps)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from labflow.choices import ExportFormat
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Calibration, ContrastCurve, Handoff, Layout, PackageFile, Verification
from labflow.store import Record, Store
from labflow.validate import Range


@dataclass(frozen=True)
class Params:
    """Parameters. ``out``: the package folder; ``tile_mm``: GDS cells of that size (0: one flat cell).

    ``layer_map`` entries ``GRAY=LAYER[/DATATYPE]`` replace the default layer = gray, datatype 0;
    ``write_zero`` also writes gray 0 (unexposed) as polygons; ``force`` replaces an existing package
    (folder and zip) that labflow wrote, never a store nor a folder holding other files;
    ``oasis_cblock`` packs the OASIS records into compressed CBLOCKs; ``jobs`` threads encode the
    tiles and the TIFF/PNG row bands and read the vector files back (0: the cores this process may
    use; the files are the same bytes, and the verdict the same, for any number).
    """

    layout: str
    out: str
    formats: tuple[ExportFormat, ...] = ("gds",)
    tile_mm: Annotated[float, Range(0, 4000, unit="mm", what="a GDS cell size (0: one flat cell)")] = 1.0
    zip: bool = False
    force: bool = False
    write_zero: bool = False
    layer_map: tuple[str, ...] = ()
    name: str = ""
    oasis_cblock: bool = True
    jobs: Annotated[int, Range(0, 1024, what="encoding threads (0: the cores available)")] = 0


def _ancestors(store: Store, rec: Record) -> list[Record]:
    out, stack = [], [store.lineage(rec.id)]
    while stack:
        node = stack.pop()
        for p in node["parents"]:
            if not p["repeat"]:
                out.append(p["record"])
                stack.append(p)
    return out


def _depth_columns(store: Store, rec: Record, ancestors: list[Record]) -> dict[str, Any]:
    """Level-table columns: target depth (linear levels, or the design's mean per level) and the
    depth a contrast curve in the lineage predicts."""
    import numpy as np

    from labflow.litho.written import written_depth

    cols: dict[str, Any] = {}
    layout = Layout.from_record(rec)
    step = layout.level_height_m
    if step:
        cols["target_depth_m"] = lambda g: written_depth(g, step)
    designs = [a for a in ancestors if a.kind == "design" and a.id in rec.parents
               and a.arrays.get("height") and a.arrays["height"].shape == rec.arrays["gray"].shape]
    if designs and "target_depth_m" not in cols:
        design = designs[0]

        def mean_design_depth(g):
            from labflow.litho.levels import mean_per_level  # scipy's interpolation: a second, only here

            tiles = zip(rec.tiles("gray", (1024, 1024)), design.tiles("height", (1024, 1024)))
            return mean_per_level(((gray, height) for (_, gray), (_, height) in tiles), layout.levels)[
                np.asarray(g)]

        cols["target_depth_m"] = mean_design_depth
    curves = [a for a in ancestors if a.kind == "calibration"
              and Calibration.from_record(a).calibration_type == "contrast_curve"]
    if curves:
        curve = ContrastCurve.from_record(curves[0]).curve()
        cols["predicted_depth_m"] = lambda g: np.asarray(curve.forward(np.asarray(g, float)), float)
    return cols


def layout_source(store: Store, rec: Record):
    """The :class:`~labflow.handoff.package.LayoutSource` of a layout record, read tile by tile."""
    from labflow.handoff.package import LayoutSource

    ancestors = _ancestors(store, rec)
    layout = Layout.from_record(rec)
    info = layout.gray.info
    lineage = {"design": [a.id for a in ancestors if a.kind == "design"],
               "calibration": [a.id for a in ancestors if a.kind == "calibration"],
               "ancestors": [a.id for a in ancestors]}
    tiles: Any = layout.gray.tiles  # ((rows, cols) slices of a 2-D array)
    return LayoutSource((info.shape[0], info.shape[1]), layout.pitch_m, layout.levels,
                        info.dtype, info.sha256, tiles,
                        {"id": rec.id, "ref": rec.ref, "lineage": lineage,
                         "polarity": layout.polarity, "writer": layout.writer}, layout.gray.region)


def _options(store: Store, rec: Record, p: Params, columns: bool = True):
    from labflow.handoff.layers import parse_layer_map
    from labflow.handoff.package import ExportOptions

    return ExportOptions(formats=tuple(p.formats), tile_mm=p.tile_mm, write_zero=p.write_zero,
                         layer_map=parse_layer_map(p.layer_map) if p.layer_map else None, zip=p.zip,
                         force=p.force, protected=(str(store.root),), oasis_compress=p.oasis_cblock,
                         jobs=p.jobs,
                         depth_columns=_depth_columns(store, rec, _ancestors(store, rec)) if columns else {})


def plan(store: Store, params: dict[str, Any]):
    """Each format's predicted size and time for these ``handoff.export`` parameters, checked against
    the free space of the package's disk; nothing is written.

    Returns
    -------
    list of labflow.handoff.plan.Prediction

    Raises
    ------
    InputError
        For bad parameters, and when a format's file would not fit on the disk.
    """
    from labflow.handoff.plan import check_fits, predict
    from labflow.validate import fill

    p = fill("recipe 'handoff.export'", Params, params)
    rec = store.get(p.layout, "layout")
    predictions = predict(layout_source(store, rec), _options(store, rec, p, columns=False))
    check_fits(predictions, Path(p.out))
    return predictions


def run(ctx: RunContext, p: Params) -> None:
    """Write a layout as a handoff package (files, manifest.json, preview.png), verified by read-back.

    A format whose file, predicted from a sample of tiles as ``--plan`` does, would not fit on the
    package's disk is refused before anything is written.
    """
    from labflow.handoff.manifest import manifest_sha256
    from labflow.handoff.package import export_package
    from labflow.handoff.plan import check_fits, predict

    rec = ctx.input(p.layout, "layout")
    out = Path(p.out).resolve()
    check_fits(predict(layout_source(ctx.store, rec), _options(ctx.store, rec, p, columns=False)), out)
    opt = _options(ctx.store, rec, p)
    manifest = export_package(layout_source(ctx.store, rec), out, opt, name=rec.name, progress=ctx.progress)
    ver = manifest["verification"]
    handoff = Handoff(
        package=str(out), zip=str(out.with_name(out.name + ".zip")) if p.zip else None,
        layout_sha256=rec.arrays["gray"].sha256, manifest_sha256=manifest_sha256(out),
        files=tuple(PackageFile(f["path"], f["format"], f["bytes"], f["sha256"]) for f in manifest["files"]
                    if f["format"] != "preview"),
        verification=Verification(ver["ok"], ver["verdict"]),
        extra={"formats": list(p.formats), "levels_written": len(manifest["level_table"])})
    ctx.put("handoff", p.name or rec.name, handoff.to_metadata())


def store_lookup(store_root: Path | None):
    """What a package is checked against in the store at ``store_root``: its layout record and the
    ``manifest_sha256`` of the layout's handoff records (:class:`labflow.handoff.verify.Against`).

    The manifest's layout id decides; a manifest whose id the store lacks but whose ref names one of
    its layouts is refused (it would otherwise be checked only against its own hash).
    """
    from labflow.errors import LabflowError, NotFoundError
    from labflow.handoff.verify import Against

    root = None if store_root is None else Path(store_root)

    def lookup(manifest: dict[str, Any]) -> Against:
        lay = manifest["layout"]
        if root is None or not (root / "labflow-store.json").is_file():
            return Against(note=f"no store at {root}" if root is not None else "no store given")
        where = f"store {root.resolve()}"
        try:
            store = Store.open(root)
        except LabflowError as e:
            return Against(note=f"store {root} cannot be opened ({e})")
        short = (lay["id"] or "none")[:12]
        try:
            rec = store.get(lay["id"], "layout") if lay["id"] else None
        except NotFoundError:
            rec = None
        except LabflowError as e:
            return Against(where=where,
                           refusal=f"the manifest's layout id {short} is not a layout in {where} ({e})")
        if rec is None:
            try:
                other = store.get(lay["ref"], "layout") if lay["ref"] else None
            except LabflowError:
                other = None
            if other is not None:
                return Against(where=where, refusal=(
                    f"the manifest names {lay['ref']} with id {short}, but {where} holds {other.ref} as "
                    f"{other.short_id}: the package is not of this layout; verify it against the store it "
                    f"came from"))
            return Against(note=f"layout id {short} is not in {where}")
        made = store.catalog.query("kind='handoff' AND id IN (SELECT child FROM parents WHERE parent=?)",
                                   (rec.id,))
        handoffs = {h.ref: Handoff.from_record(h).manifest_sha256 for h in made}
        return Against(reference=layout_source(store, rec), where=where, handoffs=handoffs)

    return lookup


def verify_against_store(folder: Path, store_root: Path | None, jobs: int = 0,
                         progress: Callable[[str, float], None] = lambda message, fraction: None):
    """Verify a package against the store at ``store_root`` (:func:`store_lookup`), reading its vector
    files with ``jobs`` threads (0: the cores available) and telling ``progress(message, fraction)``
    band by band (:func:`labflow.handoff.verify.verify_package`).

    Returns
    -------
    labflow.handoff.verify.PackageReport
    """
    from labflow.handoff.verify import verify_package

    return verify_package(folder, lookup=store_lookup(store_root), jobs=jobs, progress=progress)
