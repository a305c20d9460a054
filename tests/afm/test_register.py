"""Registration of AFM scans to their layout: known synthetic warps, then the real raw scans.

Synthetic scans are made from a real layout: a "fabricated" surface (the layout blurred), sampled
through a known scan → layout matrix, plus tip blur, tilt, line offsets and noise, with either
height polarity. Real scans are the four raw 540x540 AFM scans of litho_pairs, judged against the
authors' own registered tiles.
"""

from __future__ import annotations

import gzip
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from labflow.afm.register import (
    ORIENTATIONS,
    Registration,
    coarse_placement,
    corner_error,
    map_points,
    overlay,
    refine,
    register,
    resample_to_pitch,
    warp_to_layout,
)
from labflow.afm.register_grid import orient, orient_matrix
from labflow.errors import InputError

LAYOUT_PITCH, SCAN_PITCH, SCAN_PX = 1e-7, 1.2e-7, 224
RAW_SCANS = ["FOV11", "FOV12", "FOV13", "FOV14"]


def read_tif(path: Path) -> np.ndarray:
    """A TIFF as float64 (channel 0 of a 3-channel file)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return (image[..., 0] if image.ndim == 3 else image).astype(float)


def layout_of(shared_data: Path, name: str) -> np.ndarray:
    return read_tif(shared_data / "litho_pairs" / "raw_scans" / "mask" / f"{name}.tif")


def true_matrix(rng: np.random.Generator, layout_shape: tuple[int, int]) -> np.ndarray:
    """Scan → layout pixels: scale ±8 %, rotation ±5°, centre shifted up to 19 % of the field."""
    mag = (1 + rng.uniform(-0.08, 0.08)) * SCAN_PITCH / LAYOUT_PITCH
    angle = np.deg2rad(rng.uniform(-5, 5))
    rot = mag * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    field = np.array(layout_shape[::-1], dtype=float)
    centre = (field - 1) / 2 + rng.uniform(-0.19, 0.19, 2) * field
    matrix = np.eye(3)
    matrix[:2, :2], matrix[:2, 2] = rot, centre - rot @ np.full(2, (SCAN_PX - 1) / 2)
    return matrix


def fabricate(layout: np.ndarray, matrix: np.ndarray, rng: np.random.Generator, polarity: int,
              shift=lambda y: (0 * y, 0 * y), background: bool = True) -> np.ndarray:
    """A synthetic scan (metres): blurred layout sampled at ``matrix @ (x + ux(y), y + uy(y))``,
    tip-blurred, with noise and (if ``background``) a tilt and line offsets."""
    surface = cv2.GaussianBlur(layout.astype(np.float32), (0, 0), 2.0) * 1e-7
    ys, xs = np.mgrid[:SCAN_PX, :SCAN_PX].astype(float)
    ux, uy = shift(ys)
    x, y, w = matrix @ np.stack([(xs + ux).ravel(), (ys + uy).ravel(), np.ones(xs.size)])
    scan = cv2.remap(surface, (x / w).reshape(xs.shape).astype(np.float32),
                     (y / w).reshape(xs.shape).astype(np.float32), cv2.INTER_CUBIC)
    scan = polarity * cv2.GaussianBlur(scan.astype(float), (0, 0), 1.0)
    sd = scan.std()
    tilt = background * sd * (3 * xs - 2 * ys) / SCAN_PX
    lines = background * 0.2 * sd * rng.standard_normal((SCAN_PX, 1))
    return scan + tilt + lines + 0.05 * sd * rng.standard_normal(scan.shape)


def ncc(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    return float(np.corrcoef(a[where], b[where])[0, 1])


@pytest.mark.slow
def test_known_warps_are_recovered_to_a_tenth_of_a_pixel(shared_data):
    rng = np.random.default_rng(20240611)
    errors, polarities = [], []
    for case in range(24):
        layout = layout_of(shared_data, RAW_SCANS[case % 4])
        truth, polarity = true_matrix(rng, layout.shape), (1, -1)[case % 2]
        scan = fabricate(layout, truth, rng, polarity)
        result = register(scan, layout, SCAN_PITCH, LAYOUT_PITCH)
        assert result, result.message
        errors.append(corner_error(result, truth, scan.shape))
        polarities.append(result.polarity == polarity)
    errors = np.concatenate(errors)
    assert all(polarities)
    assert np.median(errors) <= 0.1, np.median(errors)
    assert np.percentile(errors, 95) <= 0.3, np.percentile(errors, 95)


def test_mirrored_and_quarter_turned_scan_is_recovered(shared_data):
    rng = np.random.default_rng(7)
    layout = layout_of(shared_data, "FOV12")
    truth = true_matrix(rng, layout.shape)
    scan = np.rot90(fabricate(layout, truth, rng, -1)[:, ::-1])
    ys, xs = np.mgrid[:SCAN_PX, :SCAN_PX]
    src_x, src_y = np.rot90(xs[:, ::-1]).ravel(), np.rot90(ys[:, ::-1]).ravel()
    rows, cols = np.mgrid[:SCAN_PX, :SCAN_PX]
    design = np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)], axis=1)
    to_unturned = np.vstack([np.linalg.lstsq(design, np.stack([src_x, src_y], 1), rcond=None)[0].T,
                             [0, 0, 1]])
    result = register(scan, layout, SCAN_PITCH, LAYOUT_PITCH)
    assert result, result.message
    assert result.mirror and result.polarity == -1
    assert corner_error(result, truth @ to_unturned, scan.shape).max() <= 0.3


def test_orientation_matrix_follows_numpy():
    image = np.arange(12.0).reshape(3, 4)
    for k90, mirror in ORIENTATIONS:
        moved = orient(image, k90, mirror)
        for y, x in [(0, 0), (2, 1), (1, 3)]:
            u, v, _ = orient_matrix(image.shape, k90, mirror) @ [x, y, 1]
            assert moved[int(round(v)), int(round(u))] == image[y, x]


def test_slow_drift_is_corrected_by_the_line_fit(shared_data):
    rng = np.random.default_rng(3)
    layout = layout_of(shared_data, "FOV13")
    truth = true_matrix(rng, layout.shape)

    def drift(y):
        return 2.0 * np.sin(np.pi * y / (SCAN_PX - 1)), (y / (SCAN_PX - 1)) ** 2

    scan = fabricate(layout, truth, rng, 1, drift)
    ys, xs = np.mgrid[:SCAN_PX:7, :SCAN_PX:7].astype(float)
    points = np.stack([xs.ravel(), ys.ravel()], axis=1)
    moved = points + np.stack(drift(points[:, 1]), axis=1)
    where = (truth @ np.vstack([moved.T, np.ones(len(moved))]))[:2].T

    def rms(result: Registration) -> float:
        return float(np.sqrt(np.mean(np.sum((map_points(result, points) - where) ** 2, axis=1))))

    rigid = register(scan, layout, SCAN_PITCH, LAYOUT_PITCH)
    lines = register(scan, layout, SCAN_PITCH, LAYOUT_PITCH, drift=True)
    assert lines and lines.method.endswith("+rows") and lines.drift_gain > 0
    assert rms(rigid) > 0.5
    assert rms(lines) <= 0.3


def test_pure_noise_gives_a_falsy_result_with_a_message(shared_data):
    layout = layout_of(shared_data, "FOV11")
    noise = cv2.GaussianBlur(np.random.default_rng(0).standard_normal((SCAN_PX, SCAN_PX)), (0, 0), 2)
    result = register(1e-8 * noise, layout, SCAN_PITCH, LAYOUT_PITCH)
    assert not result
    assert "registration failed" in result.message and "\n" not in result.message


def test_ecc_failure_is_reported_not_raised(shared_data):
    rng = np.random.default_rng(1)
    layout = layout_of(shared_data, "FOV11")
    scan = fabricate(layout, true_matrix(rng, layout.shape), rng, 1)
    placement = coarse_placement(scan, layout, SCAN_PITCH, LAYOUT_PITCH)
    flipped = refine(scan, layout, SCAN_PITCH, LAYOUT_PITCH, replace(placement, polarity=-1))
    assert not flipped and not flipped.converged
    assert flipped.message.startswith("ECC did not converge")
    assert np.array_equal(flipped.matrix, placement.matrix)


def test_warped_scan_matches_the_fabricated_surface(shared_data):
    rng = np.random.default_rng(11)
    layout = layout_of(shared_data, "FOV14")
    truth = true_matrix(rng, layout.shape)
    scan = fabricate(layout, truth, rng, 1, background=False)
    warped, valid = warp_to_layout(scan, register(scan, layout, SCAN_PITCH, LAYOUT_PITCH),
                                   layout.shape)
    corners = (truth @ np.array([[0, SCAN_PX - 1, SCAN_PX - 1, 0], [0, 0, SCAN_PX - 1, SCAN_PX - 1],
                                 [1, 1, 1, 1]]))[:2].T.astype(np.float32)
    footprint = np.zeros(layout.shape, np.uint8)
    cv2.fillConvexPoly(footprint, np.round(corners).astype(np.int32), 1)
    assert abs(valid.sum() - footprint.sum()) < 0.02 * footprint.sum()
    assert np.isnan(warped[~valid]).all()
    surface = cv2.GaussianBlur(layout.astype(np.float32), (0, 0), 2.0)
    assert ncc(surface, warped, valid) > 0.99


def test_overlay_is_grey_where_images_agree_and_black_outside():
    layout = np.tile(np.linspace(0, 1, 64), (32, 1))
    warped = 1e-7 * layout.copy()
    warped[:, :8] = np.nan
    image = overlay(layout, warped)
    assert image.shape == (32, 64, 3) and image.dtype == np.uint8
    assert (image[:, :8, 1] == 0).all()
    assert np.abs(image[:, 20:, 0].astype(int) - image[:, 20:, 1]).max() <= 3
    with pytest.raises(InputError, match="equal shapes"):
        overlay(layout, warped[:, :10])


def test_corner_error_measures_layout_pixels():
    result = Registration(np.array([[1, 0, 3.0], [0, 1, 4.0], [0, 0, 1]]), 0, False, 1, 1.0, 1.0,
                          0.0, 1.0, True, "test", "", 1.0, success=True)
    assert np.allclose(corner_error(result, np.eye(3), (10, 20)), 5.0)


def test_resampling_follows_both_pitches():
    scan = np.random.default_rng(0).random((100, 60))
    out = resample_to_pitch(scan, (2e-7, 1e-7), 1e-7)
    assert out.shape == (200, 60)
    assert out.mean() == pytest.approx(scan.mean(), rel=1e-3)
    assert resample_to_pitch(scan, 1e-7, 2e-7).shape == (50, 30)


@pytest.mark.parametrize("pitch", [0.0, -1e-7, np.nan, 0.1, (1e-7, 1e-3)])
def test_nonsense_pitch_is_refused_in_one_line(pitch):
    with pytest.raises(InputError, match=r"scan pitch .* m is outside") as caught:
        resample_to_pitch(np.zeros((64, 64)), pitch, 1e-7)
    assert "\n" not in str(caught.value)


def test_bad_options_are_refused(shared_data):
    layout = layout_of(shared_data, "FOV11")
    scan = layout[100:300, 100:300]
    with pytest.raises(InputError, match="motion"):
        register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH, motion="rigid")
    with pytest.raises(InputError, match="polarity"):
        register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH, polarity=0)
    with pytest.raises(InputError, match="scale search"):
        register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH, max_scale_error=0.6)
    with pytest.raises(InputError, match=r"orientations \[\] is empty"):  # was an AttributeError
        register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH, orientations=[])
    with pytest.raises(InputError, match="constant"):
        register(np.ones((64, 64)), layout, LAYOUT_PITCH, LAYOUT_PITCH)
    with pytest.raises(InputError, match="16..32768 px"):
        register(np.random.default_rng(0).random((64, 64)), layout, 1e-9, LAYOUT_PITCH)


# --- real raw scans ---------------------------------------------------------------------------

def level_plane(z: np.ndarray) -> np.ndarray:
    """Heights minus their least-squares plane (metres)."""
    rows, cols = np.mgrid[:z.shape[0], :z.shape[1]]
    design = np.stack([np.ones(z.size), cols.ravel(), rows.ravel()], axis=1)
    return z - (design @ np.linalg.lstsq(design, z.ravel(), rcond=None)[0]).reshape(z.shape)


def authors_tiles(pairs: Path, name: str) -> np.ndarray:
    """The authors' registered AFM tiles as one 512x512 height map (metres); c = 1 TL, 2 TR,
    3 BL, 4 BR (each mask tile equals that quadrant of the layout)."""
    top = json.loads((pairs / "registered" / "src_max_dict.txt").read_text())
    tiles = [read_tif(pairs / "registered" / "afm" / f"{name}{c}.tif") / 255 * top[f"{name}{c}.tif"]
             for c in "1234"]
    return np.block([[tiles[0], tiles[1]], [tiles[2], tiles[3]]])


def authors_alignment(scan: np.ndarray, tiles: np.ndarray) -> np.ndarray:
    """3×3 homography: authors' tile pixel (= layout pixel) → raw scan pixel, by ECC of their
    tiles on the raw scan (same modality), started from the best integer offset."""
    zs, ts = (np.float32((a - a.mean()) / a.std()) for a in (scan, tiles))
    scores = cv2.matchTemplate(zs, ts, cv2.TM_CCOEFF_NORMED)
    dy, dx = np.unravel_index(np.argmax(scores), scores.shape)
    start = np.array([[1, 0, dx], [0, 1, dy], [0, 0, 1]], dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-7)
    cc, warp = cv2.findTransformECC(ts, zs, start, cv2.MOTION_HOMOGRAPHY, criteria, None, 5)
    assert cc > 0.99
    return warp.astype(float)


@pytest.fixture(scope="module")
def raw(shared_data):
    pairs = shared_data / "litho_pairs"
    out = {}
    for name in RAW_SCANS:
        with gzip.open(pairs / "raw_scans" / "afm" / f"{name}.txt.gz") as f:
            out[name] = (level_plane(np.loadtxt(f)), layout_of(shared_data, name),
                         authors_tiles(pairs, name))
    return out


@pytest.mark.parametrize("name", RAW_SCANS)
def test_raw_scan_registers_as_well_as_the_authors(raw, name):
    scan, layout, tiles = raw[name]
    result = register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH, motion="homography")
    assert result, result.message
    warped, valid = warp_to_layout(scan, result, layout.shape)
    everywhere = np.ones(layout.shape, dtype=bool)
    plain = cv2.resize(scan, layout.shape[::-1], interpolation=cv2.INTER_AREA)
    assert valid.all()
    assert ncc(layout, warped, everywhere) >= ncc(layout, tiles, everywhere)
    assert ncc(layout, plain, everywhere) < 0.7
    rows, cols = layout.shape
    corners = np.array([[0, 0], [cols - 1, 0], [0, rows - 1], [cols - 1, rows - 1]], dtype=float)
    theirs = authors_alignment(scan, tiles) @ np.vstack([corners.T, np.ones(4)])
    in_scan = (theirs[:2] / theirs[2]).T
    assert np.linalg.norm(map_points(result, in_scan) - corners, axis=1).max() <= 4.0


@pytest.mark.parametrize("nominal", [0.9e-7, 1.12e-7])
def test_wrong_nominal_pitch_is_found_by_a_wider_scale_search(raw, nominal):
    scan, layout, _ = raw["FOV13"]
    right = register(scan, layout, LAYOUT_PITCH, LAYOUT_PITCH)
    wide = register(scan, layout, nominal, LAYOUT_PITCH, max_scale_error=0.16)
    assert wide and wide.scale == pytest.approx(right.scale * LAYOUT_PITCH / nominal, rel=2e-3)
    assert corner_error(wide, right.matrix, scan.shape).max() <= 0.1
