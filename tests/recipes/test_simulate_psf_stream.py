"""simulate.psf streams: the same PSF as the in-memory propagator, physics on axis, bounded memory."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import StoreError
from labflow.optics import ORMOCOMP, Grid, angular_spectrum, padded_shape, transmission
from labflow.optics.sampling import SamplingWarning
from labflow.optics.streaming import angular_spectrum_streamed
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Array, Store
from labflow.store.hashing import array_digest, c_order_bands, digest_blocks
from tests.conftest import EXACT_MALLOC

PITCH = 1e-6
LEVEL = 4e-9  # m per gray level: 256 levels span ~1 um of OrmoComp, about 2 pi at 633 nm
META = {"pitch_m": [PITCH, PITCH], "levels": 256, "polarity": "depth", "level_height_m": LEVEL,
        "description": "streaming test layout"}


def _centred(n: int) -> tuple[float, float]:
    """Store origin (pixel centre of [0, 0]) that puts the centre of pixel n // 2 at 0."""
    return (-(n // 2) * PITCH, -(n // 2) * PITCH)


def put_layout(store: Store, name: str, gray: np.ndarray, **meta):
    array = Array(gray.astype(np.uint16), "1", pitch=(PITCH, PITCH), origin=_centred(gray.shape[0]))
    return store.put("layout", name, {**META, **meta}, {"gray": array})


def disc_on_axis(radius: float, distance: float, wavelength: float) -> float:
    """Exact on-axis intensity behind a clear circular aperture (Rayleigh-Sommerfeld I), unit plane wave in.

    ``U(0, 0, z) = exp(i k z) - (z / rho) exp(i k rho)``, ``rho = sqrt(z^2 + R^2)``.
    """
    rho = math.hypot(distance, radius)
    k = 2 * math.pi / wavelength
    return 1 + (distance / rho) ** 2 - 2 * (distance / rho) * math.cos(k * (rho - distance))


def test_streamed_propagation_equals_the_in_memory_one() -> None:
    """Random field, two wavelengths, ragged strips, numpy scratch: float32 rounding apart."""
    grid = Grid((77, 90), (PITCH, 0.8 * PITCH))
    lam = torch.tensor([450e-9, 633e-9], dtype=torch.float64)
    rng = np.random.default_rng(0)
    field = torch.from_numpy(np.exp(2j * np.pi * rng.random((2, 77, 90))).astype(np.complex64))
    expected = angular_spectrum(field, grid, lam, 60e-6).numpy()
    scratch = np.zeros((2, 77, padded_shape(grid, 2.0)[1]), np.complex64)
    out = np.zeros((2, 77, 90), np.complex64)

    def sink(rows, u):
        out[:, rows] = u.numpy()

    strips = ((slice(y, min(y + 10, 77)), field[:, y:y + 10]) for y in range(0, 77, 10))
    angular_spectrum_streamed(strips, sink, scratch, grid, lam, 60e-6, strip_bytes=1 << 20)
    assert np.abs(out - expected).max() < 1e-5 * np.abs(expected).max()


def test_streamed_band_limit_warning_reports_the_same_loss() -> None:
    """Far beyond the critical distance the band limit removes most of a random field's spectrum."""
    grid = Grid((64, 64), (PITCH, PITCH))
    lam = torch.tensor([633e-9], dtype=torch.float64)
    phase = np.random.default_rng(3).random((1, 64, 64))
    field = torch.from_numpy(np.exp(2j * np.pi * phase).astype(np.complex64))
    with pytest.warns(SamplingWarning) as whole:
        expected = angular_spectrum(field, grid, lam, 2e-3).numpy()
    out = np.zeros_like(expected)

    def sink(rows, u):
        out[:, rows] = u.numpy()

    with pytest.warns(SamplingWarning) as streamed:
        angular_spectrum_streamed([(slice(0, 64), field)], sink, np.zeros((1, 64, 128), np.complex64), grid,
                                  lam, 2e-3, strip_bytes=1 << 18)
    lost = [float(str(w.message).split("drops ")[1].split("%")[0]) for w in (*whole, *streamed)]
    assert len(lost) == 2 and lost[0] == lost[1] > 90
    assert np.abs(out - expected).max() < 1e-5 * np.abs(expected).max()


def test_streamed_recipe_equals_in_memory_and_the_on_axis_formula(store: Store) -> None:
    n, radius, lam = 200, 20e-6, 633e-9
    distance = radius**2 / (3 * lam)  # Fresnel number 3: an on-axis maximum (first-order insensitive to R)
    rng = np.random.default_rng(1)
    flat = put_layout(store, "flat", np.full((n, n), 7))
    rough = put_layout(store, "rough", rng.integers(0, 256, (n, n)))
    params = {"distance_m": distance, "wavelengths_m": [lam], "aperture_diameter_m": 2 * radius,
              "working_memory_bytes": 1 << 20}  # strips of a few rows: many of them
    psfs = {}
    for layout in (flat, rough):
        (sim,) = run_recipe(store, "simulate.psf", {**params, "layout": layout.ref}).outputs
        psf = psfs[layout.name] = sim.read("intensity")
        grid = Grid((n, n), (PITCH, PITCH), origin=_centred(n))
        r2 = grid.y[:, None] ** 2 + grid.x[None, :] ** 2
        open_ = torch.as_tensor(r2 <= radius**2)
        lams = torch.tensor([lam], dtype=torch.float64)
        u = transmission(torch.as_tensor(layout.read("gray") * LEVEL), lams, ORMOCOMP) * open_
        whole = angular_spectrum(u, grid, lams, distance).abs().square()
        whole = (whole / whole.sum()).numpy()
        assert psf.shape == (1, n, n) and psf.dtype == np.float32
        np.testing.assert_allclose(psf, whole, rtol=0, atol=1e-5 * whole.max())
    # flat layout: a clear disc; the light stays in the window, so intensity x open pixels is |U|^2
    centre = float(psfs["flat"][0, n // 2, n // 2]) * int(open_.sum())
    assert centre == pytest.approx(disc_on_axis(radius, distance, lam), rel=0.03)  # 20 px staircase: 1.3 %


def test_a_layout_without_pitch_is_refused_in_one_line(store: Store, tmp_path) -> None:
    layout = store.put("layout", "nopitch", META, {"gray": Array(np.zeros((8, 8), np.uint16), "1")})
    before = [r.id for r in store.log()]
    recipe = tmp_path / "psf.toml"
    recipe.write_text(f'recipe = "simulate.psf"\n[params]\nlayout = "{layout.ref}"\ndistance_m = 1e-4\n')
    out = CliRunner().invoke(app, ["run", str(recipe), "--store", str(store.root)])
    assert out.exit_code == 2 and "Traceback" not in out.output, out.output
    assert "needs a 2-D 'gray' array with a pitch" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert [r.id for r in store.log()] == before


def test_a_scratch_the_disk_cannot_hold_is_refused(store: Store, tmp_path, monkeypatch) -> None:
    layout = put_layout(store, "wide", np.zeros((256, 256)))  # its scratch (1.3 MB) goes to disk
    before = [r.id for r in store.log()]
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=100_000))
    params = {"layout": layout.ref, "distance_m": 1e-4, "working_memory_bytes": 1 << 20}
    with pytest.raises(StoreError, match=r"needs 0\.00131 GB of scratch .* 256 x 256 px layout at 1 wave"):
        run_recipe(store, "simulate.psf", params)
    assert [r.id for r in store.log()] == before and not list(store.tmp_dir.glob("*.part"))


def test_digest_bands_split_leading_axes_and_hash_the_same() -> None:
    stack = np.random.default_rng(2).random((2, 33, 17)).astype(np.float32)
    bands = list(c_order_bands(stack.shape, 17 * 4 * 5, 4))
    assert all(stack[b].nbytes <= 17 * 4 * 5 for b in bands) and len(bands) == 2 * 7
    assert digest_blocks(stack[b] for b in bands) == array_digest(stack)


CHILD = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    import labflow.store.writer as writer
    from labflow.recipes._runtime.runner import run_recipe
    from labflow.store import Store

    root, headroom, side = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    writer.BAND_BYTES = headroom // 4  # the store's read-back band (64 MiB) scaled with the limit
    store = Store.open(root)
    params = json.loads(sys.argv[4])
    # a run on half the area first: imports, threads, FFT plans, HDF5's caches, some 45 MiB that a
    # streamed run holds whatever its size; the limit then says the big run's peak address space is
    # less than the headroom above that run's peak, where the big depth map alone is 4x the headroom
    run_recipe(store, "simulate.psf", {**params, "layout": "layout:warm"})

    def vm(key):
        return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith(key))

    limit = vm("VmPeak:") + headroom  # address space: every mapping counts, resident or not
    resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    try:
        np.ones((side, side))  # what the in-memory recipe made first: the depth map, float64
        sys.exit("the limit does not bind: the depth map fits")
    except MemoryError:
        pass
    sim = run_recipe(store, "simulate.psf", {**params, "layout": "layout:big"}).outputs[0]
    print(json.dumps({"id": sim.id}))
""")


@pytest.mark.slow  # ~20 s: a fresh interpreter, an 8.4 Mpx layout, a 68 MB padded spectrum on disk
def test_a_layout_four_times_the_memory_limit_runs_and_is_right(store: Store, tmp_path) -> None:
    headroom = 16 << 20
    side = math.ceil(math.sqrt(4 * headroom / 8))  # its float64 depth map is 4x the headroom
    radius, lam = 50e-6, 633e-9
    distance = radius**2 / (3 * lam)
    put_layout(store, "warm", np.full((round(side / 2**0.5),) * 2, 7))
    with store.writer("layout", "big", META) as w:
        sink = w.create_array("gray", (side, side), np.uint16, "1", pitch=(PITCH, PITCH),
                              origin=_centred(side))
        for y in range(0, side, 512):
            sink[y:y + 512] = 7
    params = {"distance_m": distance, "wavelengths_m": [lam], "aperture_diameter_m": 2 * radius,
              "working_memory_bytes": headroom // 2}
    child = subprocess.run([sys.executable, "-c", CHILD, str(store.root), str(headroom), str(side),
                            json.dumps(params)], capture_output=True, text=True, timeout=300,
                           env={**os.environ, "OMP_NUM_THREADS": "1", **EXACT_MALLOC})
    assert child.returncode == 0, child.stderr[-3000:]
    result = json.loads(child.stdout.strip().splitlines()[-1])
    sim = store.get(result["id"])
    assert sim.arrays["intensity"].shape == (1, side, side)
    with sim.open("intensity") as ds:
        c = side // 2
        centre = float(ds[0, c, c])
        total = sum(float(ds[0, y:y + 512].sum(dtype=np.float64)) for y in range(0, side, 512))
    grid = Grid((side, side), (PITCH, PITCH), origin=_centred(side))
    n_open = int(((grid.y[:, None] ** 2 + grid.x[None, :] ** 2) <= radius**2).sum())
    assert total == pytest.approx(1.0, rel=1e-5)
    assert centre * n_open == pytest.approx(disc_on_axis(radius, distance, lam), rel=0.01)  # 50 px: 4e-4


def test_the_propagation_tells_its_progress_strip_by_strip(store: Store) -> None:
    layout = put_layout(store, "told", np.full((256, 256), 7))
    told: list[tuple[str, float]] = []
    run_recipe(store, "simulate.psf", {"layout": layout.ref, "distance_m": 1e-4, "wavelengths_m": [633e-9],
                                       "working_memory_bytes": 1 << 20},
               progress=lambda message, fraction: told.append((message, fraction)))
    fractions = [f for _, f in told]
    assert len(fractions) > 4 and fractions == sorted(fractions) and fractions[-1] == 1.0
    assert told[0][0].startswith("transmission rows") and told[-1][0] == "propagated rows 256/256"
