"""layout.from-design streams: the layout holds the in-memory quantisation's levels and errors, linear
and through the real pyMOE contrast curve, and a refusal or a failure in a tile stores nothing."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho import levels as levels_module
from labflow.litho.contrast_curve import fit_contrast_curve
from labflow.litho.levels import quantise_linear, quantise_through
from labflow.recipes import layout_from_design
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Array, Store
from tests.conftest import design_meta

SHAPE = (150, 131)  # tiles of 48: 4 x 3 tiles, the last ones ragged


@pytest.fixture(autouse=True)
def small_tiles(monkeypatch):
    monkeypatch.setattr(layout_from_design, "TILE_PX", 48)


@pytest.fixture(scope="module")
def pymoe_curve(shared_data):
    gray, thickness_um = np.loadtxt(shared_data / "calibration" / "pymoe_calibration_128_levels.csv",
                                    delimiter=",", unpack=True)
    return fit_contrast_curve(gray, -thickness_um * 1e-6, n_levels=128)


def put_design(store: Store, name: str, top: float, seed: int = 0):
    height = np.random.default_rng(seed).uniform(0, top, SHAPE)
    return store.put("design", name, design_meta(), {"height": Array(height, "m", pitch=(1e-6, 1e-6),
                                                                      origin=(-75e-6, -65e-6))})


def nothing_stored(store: Store, before: list[str]) -> None:
    assert [r.id for r in store.log()] == before and not list(store.tmp_dir.glob("*.part"))


@pytest.mark.parametrize("level_height_m", [0.0, 2.5e-9])
def test_linear_layout_is_the_in_memory_quantisation(store, level_height_m):
    design = put_design(store, "d", 1.5e-6)
    params = {"design": design.ref, "level_height_m": level_height_m}
    (layout,) = run_recipe(store, "layout.from-design", params).outputs
    whole = quantise_linear(design.read("height"), 1024, level_height_m, design.ref)
    assert layout.read("gray").tobytes() == whole.gray.tobytes()
    meta = layout.metadata
    assert meta["levels"] == 1024 and meta["level_height_m"] == whole.level_height
    assert meta["extra"]["quantisation_max_m"] == whole.max_error
    assert meta["extra"]["quantisation_rms_m"] == pytest.approx(whole.rms_error, rel=1e-13)
    info = layout.arrays["gray"]
    assert info.pitch == (1e-6, 1e-6) and info.origin == (-75e-6, -65e-6) and layout.parents == (design.id,)


def test_layout_through_the_real_curve_is_the_in_memory_quantisation(store, pymoe_curve):
    cal = store.put("calibration", "pymoe", {"calibration_type": "contrast_curve",
                                             "params": pymoe_curve.to_dict()})
    reach = float(pymoe_curve.forward(pymoe_curve.invertible_levels[-1]))
    design = put_design(store, "d", reach, seed=1)
    params = {"design": design.ref, "calibration": cal.ref}
    (layout,) = run_recipe(store, "layout.from-design", params).outputs
    whole = quantise_through(design.read("height"), pymoe_curve, design.ref, cal.ref)
    assert layout.read("gray").tobytes() == whole.gray.tobytes()
    assert layout.metadata["levels"] == 128 and "level_height_m" not in layout.metadata
    assert layout.metadata["extra"]["quantisation_max_m"] == whole.max_error
    assert layout.metadata["extra"]["quantisation_rms_m"] == pytest.approx(whole.rms_error, rel=1e-13)
    assert layout.parents == (design.id, cal.id)
    deep = put_design(store, "deep", 1.2 * reach, seed=2)
    before = [r.id for r in store.log()]
    with pytest.raises(InputError, match=rf"{deep.ref} needs 2\.\d+ µm of depth but {cal.ref} reaches"):
        run_recipe(store, "layout.from-design", {"design": deep.ref, "calibration": cal.ref})
    nothing_stored(store, before)


def test_a_design_deeper_than_the_writer_reaches_stores_nothing(store):
    design = put_design(store, "deep", 2e-6)
    before = [r.id for r in store.log()]
    with pytest.raises(InputError, match=r"needs 801 levels of 2\.5e-09 m; the writer has 256"):
        run_recipe(store, "layout.from-design", {"design": design.ref, "levels": 256,
                                                 "level_height_m": 2.5e-9})
    nothing_stored(store, before)


def test_a_failure_in_a_later_tile_stores_nothing(store, monkeypatch):
    """The gray array is written tile by tile inside the run: a tile that fails after others were
    written leaves no layout record, no run record and no temporary file."""
    design = put_design(store, "d", 1e-6)
    before = [r.id for r in store.log()]
    written = []
    real = levels_module.LevelMap.__call__

    def third_fails(self, depth):
        if len(written) == 2:
            raise InputError("injected: tile 3 cannot be quantised")
        written.append(depth.shape)
        return real(self, depth)

    monkeypatch.setattr(levels_module.LevelMap, "__call__", third_fails)
    with pytest.raises(InputError, match="injected"):
        run_recipe(store, "layout.from-design", {"design": design.ref})
    assert written == [(48, 48), (48, 48)]
    nothing_stored(store, before)
