"""The recipes labflow knows, by name. Each lives in its own module, imported only when it runs.

A recipe module defines ``Params`` (a frozen dataclass of its parameters, with units in the field
names: ``_m``, ``_nm``, ``_um``) and ``run(ctx, params)``, whose docstring's first line is its summary.
"""

from __future__ import annotations

import difflib
import importlib
from types import ModuleType

from labflow.errors import NotFoundError

RECIPES: dict[str, str] = {
    "afm.ingest": "labflow.recipes.afm_ingest",
    "afm.level": "labflow.recipes.afm_level",
    "afm.register": "labflow.recipes.afm_register",
    "capture.ingest": "labflow.recipes.capture_ingest",
    "calibrate.contrast-curve": "labflow.recipes.calibrate_contrast",
    "calibrate.material": "labflow.recipes.material_calibration",
    "dataset.build": "labflow.recipes.dataset_build",
    "dataset.import-pairs": "labflow.recipes.dataset_import_pairs",
    "layout.step-wedge": "labflow.recipes.layout_step_wedge",
    "litho.train": "labflow.recipes.litho_train",
    "layout.import": "labflow.recipes.layout_import",
    "design.fresnel-lens": "labflow.recipes.design_lens",
    "design.hologram": "labflow.recipes.design_hologram",
    "design.imaging": "labflow.recipes.design_imaging",
    "design.table-s2": "labflow.recipes.design_table_s2",
    "design.table-s3": "labflow.recipes.design_table_s3",
    "layout.from-design": "labflow.recipes.layout_from_design",
    "simulate.psf": "labflow.recipes.simulate_psf",
    "report.psf": "labflow.recipes.report_psf",
    "handoff.export": "labflow.recipes.handoff_export",
}


def recipe_names() -> list[str]:
    """All registered recipe names, sorted."""
    return sorted(RECIPES)


def load_recipe(name: str) -> ModuleType:
    """The module of recipe ``name``.

    Raises
    ------
    NotFoundError
        For an unknown name, with the close matches.
    """
    if name not in RECIPES:
        close = difflib.get_close_matches(name, RECIPES, n=2)
        hint = f"did you mean {' or '.join(close)}?" if close else f"known: {', '.join(recipe_names())}"
        raise NotFoundError(f"no recipe '{name}'; {hint}")
    return importlib.import_module(RECIPES[name])


def summary(name: str) -> str:
    """The first line of recipe ``name``'s docstring."""
    doc = load_recipe(name).run.__doc__ or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""
