"""Broadband imaging lens design (labflow.design.imaging) against physics: Airy focus, energy, B.3 pattern."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from labflow.design.adam import adam_heights
from labflow.design.forward import LithoStage
from labflow.design.hologram import LossNotFinite
from labflow.design.imaging import (
    ImagingForward,
    Lens,
    Spectrum,
    check_lens_sampling,
    design_imaging,
    psf_metrics,
    sensor_matrix,
    target_psf,
)
from labflow.errors import InputError, SamplingError
from labflow.litho.neural import Conventional, NearestUpsample
from labflow.optics import get_material
from labflow.optics.grid import Grid
from labflow.optics.propagation import angular_spectrum
from labflow.optics.thin_element import transmission

SILICA = get_material("fused silica")  # valid 210 nm .. 3.71 µm: no extrapolation warning over the band


def conventional(pitch: float) -> LithoStage:
    return LithoStage(Conventional(), pitch, pitch, "conventional")


def test_fresnel_baseline_focuses_at_f_to_the_diffraction_limited_airy_disk():
    # D = 256 µm, f = 5 mm at 1 µm pitch: the Airy first zero 1.22 λ f / D = 13.1 µm is 13 pixels
    lam, f, d, aperture = 550e-9, 5e-3, 1e-6, 256e-6
    fw = ImagingForward(conventional(d), d, SILICA, Spectrum.band([lam]), Lens(f, aperture), d, 63)
    psf = fw.psf(fw.fresnel_heights(lam).double())[0].numpy()
    c = psf.shape[0] // 2
    assert np.unravel_index(psf.argmax(), psf.shape) == (c, c)
    # Airy peak of a uniformly lit circular pupil, as a fraction of its power on a d² pixel:
    # I0 d² / P = π D² d² / (4 λ² f²). A defocus of f/100 or a sampled zone ruining the phase
    # would lower it by far more than the 2 %: the pixelated 2π sawtooth keeps >= 98 % in the
    # first order (>= 9.7 pixels per zone at the rim, area-weighted), paraxial error ~NA² = 7e-4
    airy_peak = math.pi * aperture**2 * d**2 / (4 * lam**2 * f**2)
    assert psf[c, c] == pytest.approx(airy_peak, rel=0.02)
    profile = psf[c, c:c + 20]
    first_zero = 1.22 * lam * f / aperture / d
    assert abs(int(profile[8:18].argmin()) + 8 - first_zero) <= 1
    assert profile[round(first_zero)] < 1e-3 * profile[0]
    # it focuses at f: seen 3 % nearer or farther, the defocus phase at the rim is
    # φ = π R² |1/f − 1/z| / λ ≈ 0.56 rad and the axial peak of a perfect lens drops to
    # sinc²(φ / 2) = 0.974 of the in-focus Airy peak at that distance, π D² d² / (4 λ² z²)
    for z in (0.97 * f, 1.03 * f):
        off = ImagingForward(conventional(d), d, SILICA, Spectrum.band([lam]), Lens(z, aperture), d, 63)
        peak = float(off.psf(fw.fresnel_heights(lam).double())[0, c, c])
        phi = math.pi * (aperture / 2) ** 2 * abs(1 / f - 1 / z) / lam
        assert peak / (psf[c, c] * (f / z) ** 2) == pytest.approx(np.sinc(phi / 2 / math.pi) ** 2, abs=0.002)


def test_the_propagation_conserves_energy_and_the_sensor_integrates_it_exactly():
    grid = Grid.centered((64, 64), 2e-6)
    heights = torch.rand(64, 64, dtype=torch.float64) * 1e-6
    t = transmission(heights, 550e-9, SILICA, dtype=torch.complex128)
    # periodic ASM without the band limit is unitary (|H| = 1, no evanescent waves at 2 µm pitch)
    u = angular_spectrum(t, grid, 550e-9, 3e-3, padding=1, band_limit=False, check=False)
    assert float((u.abs() ** 2).sum()) == pytest.approx(float((t.abs() ** 2).sum()), rel=1e-10)
    # a non-integer pitch ratio (5.36 µm over 2 µm): every simulation pixel inside the window is
    # shared out in full, and each sensor pixel covers its area
    s = sensor_matrix(np.asarray(grid.y), 2e-6, 5.36e-6, 9).numpy()
    inside = np.abs(np.asarray(grid.y)) + 1e-6 < 4.5 * 5.36e-6
    np.testing.assert_allclose(s.sum(axis=0)[inside], 1.0, atol=1e-12)
    np.testing.assert_allclose(s.sum(axis=1), 5.36 / 2, rtol=1e-12)
    # the PSF stack is a fraction of the aperture's power: < 1, and nearly all of a focused lens's
    fw = ImagingForward(conventional(2e-6), 2e-6, SILICA, Spectrum.band([550e-9]), Lens(5e-3, 128e-6),
                        2e-6, 63)
    total = float(fw.psf(fw.fresnel_heights(550e-9).double()).sum())
    assert 0.9 < total < 1.0


def small_problem(litho: LithoStage | None = None) -> ImagingForward:
    """The problem of recipes/imaging_lens_small.toml: NA 0.05, five channels over 450–650 nm."""
    return ImagingForward(litho or conventional(2e-6), 2e-6, SILICA, Spectrum.even(450e-9, 650e-9, 5),
                          Lens(2.5e-3, 256e-6), 4e-6, 15)


@pytest.mark.slow
def test_the_broadband_design_is_more_consistent_and_better_in_its_worst_channel_than_fresnel():
    fw = small_problem()
    target = target_psf(fw.channels, 15)
    fresnel = fw.fresnel_heights(550e-9)
    result = design_imaging(fw, target, fresnel, steps=60, lr=0.03, max_height=fw.two_pi_height(650e-9))
    radius = 1.22 * 550e-9 * 2.5e-3 / 256e-6
    base, mine = (psf_metrics(fw.psf(h), fw.spectrum.names, 4e-6, radius) for h in (fresnel, result.heights))
    # the paper's pattern (C.2): the Fresnel lens is sharp at λ0 only; the B.3 design spreads it
    # evenly over the band (measured here: L_cst 1.29 → ~0.6, worst peak 0.003 → ~0.05)
    assert mine["cst"] < 0.7 * base["cst"]
    assert mine["worst_peak"] > 3 * base["worst_peak"]
    assert mine["worst_encircled_energy"] > 1.5 * base["worst_encircled_energy"]
    assert result.final["total"] < fw.loss(fresnel, target).as_floats()["total"]
    assert base["channels"]["550nm"]["peak"] > mine["channels"]["550nm"]["peak"]  # the price: λ0's peak



@pytest.mark.slow
def test_designing_through_the_litho_model_beats_the_nearest_upsample_design_under_it():
    from labflow.litho.physical import PhysicalLitho

    # a fabrication process that blurs the written depth by σ = 1.5 µm (zones at the rim are ~13 µm
    # wide), the design's litho model; the conventional design assumes the nearest upsample
    process = LithoStage(PhysicalLitho(sigma=1.5e-6, pitch=1e-6, r=1), 1e-6, 1e-6, "physical")
    spectrum = Spectrum.even(450e-9, 650e-9, 3)
    aware, nearest = (ImagingForward(stage, 2e-6, SILICA, spectrum, Lens(1.5e-3, 128e-6), 4e-6, 9)
                      for stage in (process, LithoStage(NearestUpsample(r=1), 1e-6, 1e-6, "nearest")))
    target, start = target_psf(3, 9), aware.fresnel_heights()
    runs = [design_imaging(fw, target, start, steps=20, lr=0.03, max_height=aware.two_pi_height(650e-9))
            for fw in (aware, nearest)]
    # both judged under the process (measured: L_total 9.90 vs 10.33, L_cst 0.61 vs 0.64)
    (mine, conventional) = (aware.loss(r.heights, target).as_floats() for r in runs)
    assert mine["total"] < conventional["total"] - 0.2 and mine["cst"] < conventional["cst"]

def test_psf_gradcheck_float64():
    fw = ImagingForward(conventional(2e-6), 2e-6, SILICA, Spectrum(
        (450e-9, 650e-9), ((1.0, 0.5), (0.0, 1.0)), ("B", "R")), Lens(1e-3, 12e-6), 2.5e-6, 3)
    h_um = (torch.rand(6, 6, dtype=torch.float64) * 0.5).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: fw.psf(x * 1e-6), (h_um,), atol=1e-6)


def test_nearest_upsample_forward_runs_on_the_simulation_grid_with_the_lens_on_the_axis():
    fw = ImagingForward(LithoStage(NearestUpsample(r=2), 1e-6, 0.5e-6), 2e-6, SILICA,
                        Spectrum.band([550e-9]), Lens(2e-3, 64e-6), 0.5e-6, 61)
    assert fw.design_shape == (32, 32) and fw.grid.shape == (128, 128) and fw.grid.pitch == (0.5e-6, 0.5e-6)
    psf = fw.psf(fw.fresnel_heights().double())[0].numpy()
    # the design's samples sit at its pixel centres on the simulation grid's footprint, so the
    # Fresnel lens is centred within half a simulation pixel (0.25 µm) of the axis, not a design pixel off
    r = (np.arange(61) - 30) * 0.5e-6
    centroid = [float((psf.sum(axis=1 - k) * r).sum() / psf.sum()) for k in (0, 1)]
    assert max(abs(c) for c in centroid) < 0.3e-6, centroid


def test_aliasing_zones_name_the_largest_aperture_and_shortest_focal_length():
    grid = lambda aperture: Grid.centered((round(aperture / 2e-6),) * 2, 2e-6)  # noqa: E731
    # D <= λ f / d = 0.225 mm and f >= D d / λ = 8.9 mm at 450 nm, 2 µm
    with pytest.raises(SamplingError, match=r"aperture D <= 0\.225 mm or a focal length f >= 8\.889 mm"):
        check_lens_sampling(Lens(1e-3, 2e-3), grid(2e-3), 450e-9)
    assert check_lens_sampling(Lens(1e-3, 0.22e-3), grid(0.22e-3), 450e-9) <= math.pi
    assert check_lens_sampling(Lens(9e-3, 2e-3), grid(2e-3), 450e-9) <= math.pi
    with pytest.raises(SamplingError, match="alias"):
        small_problem().__class__(conventional(2e-6), 2e-6, SILICA, Spectrum.band([450e-9]),
                                  Lens(1e-3, 2e-3), 4e-6, 15)


def test_the_check_before_torch_refuses_only_lenses_the_grid_check_refuses():
    """design.imaging refuses plainly aliasing zones before importing torch; each such lens, on its
    design grid, is refused by check_lens_sampling too, with the same remedies."""
    from labflow.recipes.design_imaging import Params, refuse_aliasing_zones

    rng = np.random.default_rng(25)
    refused = 0
    for _ in range(40):
        d = float(rng.choice([1e-6, 2e-6, 4e-6]))
        aperture, f = float(rng.uniform(20, 400)) * d, float(10 ** rng.uniform(-4.3, -2))
        lam = float(rng.uniform(400e-9, 700e-9))
        p = Params(design_pitch_m=d, aperture_m=aperture, focal_length_m=f, wavelengths_m=(lam,))
        n = math.ceil(aperture / d - 1e-9)
        try:
            refuse_aliasing_zones(p)
        except InputError as e:
            refused += 1
            with pytest.raises(SamplingError) as exact:
                check_lens_sampling(Lens(f, aperture), Grid.centered((n, n), d), lam)
            assert str(e).split("; at this pitch")[1] == str(exact.value).split("; at this pitch")[1]
    assert refused >= 5
    with pytest.raises(InputError, match=r"aperture D <= 0\.225 mm or a focal length f >= 8\.889 mm"):
        refuse_aliasing_zones(Params(design_pitch_m=2e-6, aperture_m=2e-3, focal_length_m=1e-3,
                                     wavelength_min_m=450e-9))


def test_a_material_outside_its_valid_range_warns():
    with pytest.warns(UserWarning, match="valid range"):
        ImagingForward(conventional(2e-6), 2e-6, get_material("OrmoComp"), Spectrum.band([450e-9, 650e-9]),
                       Lens(2.5e-3, 64e-6), 4e-6, 5)


def test_a_non_finite_loss_stops_with_the_step_and_the_last_good_checkpoint():
    kept = []
    calls = iter(range(100))

    def objective(h):
        return (h**2).sum() * (float("nan") if next(calls) == 4 else 1.0)

    with pytest.raises(LossNotFinite, match="at step 5; the last good checkpoint is step 4") as e:
        adam_heights(objective, torch.full((4, 4), 1e-7), steps=10, lr=0.1, max_height=1e-6,
                     checkpoint_every=2, on_checkpoint=kept.append)
    assert e.value.step == 5 and e.value.checkpoint is kept[-1] and [c.step for c in kept] == [2, 4]


def test_bad_input():
    with pytest.raises(InputError, match="odd number"):
        ImagingForward(conventional(2e-6), 2e-6, SILICA, Spectrum.band([550e-9]), Lens(2e-3, 64e-6), 4e-6, 4)
    with pytest.raises(InputError, match="wider than"):
        ImagingForward(conventional(2e-6), 2e-6, SILICA, Spectrum.band([550e-9]), Lens(2e-3, 64e-6), 4e-6, 21)
    with pytest.raises(InputError, match="not an integer multiple"):
        ImagingForward(LithoStage(NearestUpsample(r=2), 1e-6, 0.5e-6), 1.5e-6, SILICA,
                       Spectrum.band([550e-9]), Lens(2e-3, 64e-6), 4e-6, 5)
    with pytest.raises(InputError, match="channel weights"):
        Spectrum((450e-9, 550e-9), ((1.0, -1.0),), ("R",))
    with pytest.raises(InputError, match="target PSF"):
        fw = ImagingForward(conventional(2e-6), 2e-6, SILICA, Spectrum.band([550e-9]), Lens(2e-3, 64e-6),
                            4e-6, 5)
        design_imaging(fw, torch.zeros(1, 5, 5), fw.fresnel_heights(), steps=1, max_height=1e-6)
