"""design.fresnel-lens streams: tiles hold the whole grid's numbers, memory stays bounded, a lens too
large for the disk or for 64-bit indexing is refused in one line before any work."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.design.lens import FresnelLensSpec, fresnel_lens
from labflow.errors import SamplingError
from labflow.optics.materials import ORMOCOMP
from labflow.optics.sampling import check_phase_gradient
from labflow.optics.thin_element import lens_phase
from labflow.recipes import design_lens
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Store
from tests.conftest import EXACT_MALLOC

ROOT = Path(__file__).resolve().parents[2]
LAM, F = 633e-9, 0.5e-3


@pytest.mark.parametrize("tile", [64, 37])  # 37 does not divide the 211-sample grid
def test_tiles_are_the_whole_grid_byte_for_byte(tile):
    spec = FresnelLensSpec(1e-6, 200e-6, LAM, F, ORMOCOMP, window=211e-6)
    whole = fresnel_lens(1e-6, 200e-6, LAM, F, ORMOCOMP, window=211e-6)
    height, phase = np.full((211, 211), np.nan), np.full((211, 211), np.nan)
    for window, h, phi in spec.tiles(tile):
        height[window], phase[window] = h.numpy(), phi.numpy()
    assert height.tobytes() == whole.height.numpy().tobytes()
    assert phase.tobytes() == whole.phase.numpy().tobytes()


@pytest.mark.parametrize("pitch, focal_length", [(1e-6, F), (2.5e-6, F)])  # samples well / aliases
def test_the_edge_check_is_the_whole_grid_check(pitch, focal_length):
    """The steepest neighbour step of the quadratic phase is at the window's edge: the check on the
    corners says what check_phase_gradient on the whole grid says, numbers and message."""
    spec = FresnelLensSpec(pitch, 300e-6, LAM, focal_length, ORMOCOMP)
    whole = lens_phase(spec.grid, LAM, focal_length)
    try:
        expected = check_phase_gradient(whole, spec.grid)
    except SamplingError as e:
        with pytest.raises(SamplingError) as got:
            spec.check_sampling()
        assert str(got.value) == str(e)
    else:
        assert spec.check_sampling() == pytest.approx(expected, rel=1e-12)
        assert expected < math.pi


def test_the_recipe_stores_the_in_memory_lens_in_tiles_that_do_not_divide_it(store, monkeypatch):
    monkeypatch.setattr(design_lens, "TILE_PX", 48)  # 150 samples: tiles of 48, 48, 48, 6
    params = {"name": "lens", "focal_length_m": F, "diameter_m": 150e-6, "pitch_m": 1e-6}
    (design,) = run_recipe(store, "design.fresnel-lens", params).outputs
    whole = fresnel_lens(1e-6, 150e-6, 633e-9, F, ORMOCOMP)
    assert design.read("height").tobytes() == whole.height.numpy().tobytes()
    assert design.read("phase").tobytes() == whole.phase.numpy().tobytes()
    info = design.arrays["height"]
    assert info.pitch == whole.grid.pitch and info.origin == whole.grid.origin and info.units == "m"


def test_memory_bytes_is_one_tile_whatever_the_lens():
    small, large = (design_lens.Params(diameter_m=d, pitch_m=1e-7, focal_length_m=1.0) for d in (50e-6, 0.1))
    assert small.memory_bytes() == 56 * 500**2
    assert large.memory_bytes() == 56 * design_lens.TILE_PX**2


@pytest.mark.parametrize("setting, message", [
    # 1 m at 100 nm: 1e14 samples, 800 TB of float64 height before compression
    (["diameter_m=1", "pitch_m=1e-7", "focal_length_m=1"],
     r"^labflow: error: not enough disk space for design:fresnel-lens-f10 .* array 'height' brings the "
     r"record to 808000001\.0 MB \(uncompressed\), [\d.]+ MB free; nothing was stored"),
    (["diameter_m=1e4", "pitch_m=1e-12", "focal_length_m=1"],
     r"^labflow: error: a Fresnel lens window of 9999999990000000 x 9999999990000000 samples .* more "
     r"samples than 64-bit indexing addresses; choose a coarser pitch or a smaller window$"),
])
def test_a_lens_too_large_is_refused_in_one_line_and_stores_nothing(store, setting, message):
    args = ["run", str(ROOT / "recipes" / "fresnel_lens.toml"), "--store", str(store.root)]
    result = CliRunner().invoke(app, [*args, *(a for s in setting for a in ("--set", s))])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert len(result.stderr.strip().splitlines()) == 1
    assert re.search(message, result.stderr.strip()), result.stderr
    assert store.log() == [] and not list(store.tmp_dir.glob("*.part"))


CHILD = textwrap.dedent("""
    import json, resource, sys, threading
    import numpy as np
    import labflow.store.writer as writer
    from labflow.recipes import design_lens
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    root, headroom, side = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    # a worker thread a pool starts only when the machine is busy reserves its stack (8 MiB by default)
    # in the address space; small stacks keep that from counting as the recipe's memory
    threading.stack_size(256 << 10)
    # the store's read-back band (64 MiB) scaled with the limit: an eighth of it, so that the band the
    # seal reads for its digest (a fresh buffer each) fits beside what the run's tiles left mapped
    writer.BAND_BYTES = headroom // 8
    design_lens.TILE_PX = design_lens.CHUNK_PX = 128  # tiles of ~0.9 MB of float64 planes
    store = Store.open(root)
    params = {"focal_length_m": 0.05, "pitch_m": 1e-6}
    # a quarter-area lens first: imports, the allocator's working pools; the limit then says the big
    # lens needs no more than that run left behind plus the headroom
    run_recipe(store, "design.fresnel-lens", {**params, "name": "warm", "diameter_m": side // 2 * 1e-6})

    def vm(key):
        return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith(key))

    limit = vm("VmSize:") + headroom  # address space: every mapping counts, resident or not
    resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    try:
        np.ones((6, side, side))  # the six float64 planes the whole-grid design held
        sys.exit("the limit does not bind: the whole-grid planes fit")
    except MemoryError:
        pass
    big = {**params, "name": "big", "diameter_m": side * 1e-6}
    (lens,) = run_recipe(store, "design.fresnel-lens", big).outputs
    print(json.dumps({"id": lens.id}))
""")


@pytest.mark.slow  # ~3 s: a fresh interpreter and a 2.8 Mpx lens in 196 tiles
def test_a_lens_four_times_the_memory_limit_is_designed_and_is_right(store: Store) -> None:
    headroom = 32 << 20
    side = math.ceil(math.sqrt(4 * headroom / 48))  # its six whole-grid float64 planes are 4x the headroom
    child = subprocess.run([sys.executable, "-c", CHILD, str(store.root), str(headroom), str(side)],
                           capture_output=True, text=True, timeout=120,
                           env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                **EXACT_MALLOC})
    assert child.returncode == 0, child.stderr[-3000:]
    lens = store.get(json.loads(child.stdout.strip().splitlines()[-1])["id"])
    assert lens.arrays["height"].shape == (side, side)
    whole = fresnel_lens(1e-6, side * 1e-6, LAM, 0.05, ORMOCOMP)
    assert lens.read("height").tobytes() == whole.height.numpy().tobytes()
    assert lens.read("phase").tobytes() == whole.phase.numpy().tobytes()
