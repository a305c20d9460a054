"""A measured-index CSV is hostile: each row is checked where it stands, a changed byte changes at most
its own row, and a point that a slipped digit moved off the material's curve is named in a warning."""

from __future__ import annotations

import random
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.io.index_csv import parse_index_csv
from labflow.optics import fit_cauchy, fit_sellmeier
from labflow.store import Store

LAM_NM = np.linspace(450.0, 1000.0, 12)


def truth(lam_nm: np.ndarray) -> np.ndarray:
    """The example polymer: a Cauchy n = 1.505 + 0.0042 / lambda^2, lambda in um."""
    return 1.505 + 0.0042 / (np.asarray(lam_nm) / 1e3) ** 2


TABLE = "# synthetic ellipsometer table\nwavelength_nm,n\n" + "".join(
    f"{w:.1f},{v:.4f}\n" for w, v in zip(LAM_NM, truth(LAM_NM)))


def rows(text: str) -> dict[int, tuple[float, float]]:
    """Line number -> (wavelength m, n) of the data rows of the unchanged table (rows start at line 3)."""
    lam, n = parse_index_csv(text)
    return {3 + i: (float(a), float(b)) for i, (a, b) in enumerate(zip(lam, n))}


@pytest.mark.parametrize(("text", "message"), [
    ("wavelength_nm,n\n450,1.52\n600,1.51\n450,1.50\n", "lines 2 and 4 both give 450 nm"),
    ("wavelength_nm,n\n450,1.52\n600,1,51\n", r"line 3 has 3 fields but the header \(line 1\) names 2"),
    ("wavelength_um,n\n450,1.52\n", "line 2: 450 um, n = 1.52 is not an optical wavelength"),
    ("wavelength_nm,n\n450,nan\n", "line 2: 450 nm, n = nan"),
    ("wavelength_nm,n\n450,0.52\n", "with an index >= 1"),
    ('wavelength_nm,n\n"450,1.52\n600,1.51\n', "line 2 has 1 field but"),
])
def test_a_bad_row_is_refused_with_its_line(text, message):
    with pytest.raises(InputError, match=message):
        parse_index_csv(text)


def test_one_changed_byte_changes_at_most_its_own_row():
    """200 seeded one-byte changes: refused in one line, or the table differs only in the changed line."""
    original, lines = rows(TABLE), TABLE.splitlines(keepends=True)
    starts = np.cumsum([0] + [len(line) for line in lines])
    rng, accepted = random.Random(23), 0
    for _ in range(200):
        at = rng.randrange(len(TABLE))
        text = TABLE[:at] + chr(rng.choice([*range(32, 127), 10, 9])) + TABLE[at + 1:]
        line = int(np.searchsorted(starts, at, side="right"))  # 1-based line of the changed byte
        try:
            lam, n = parse_index_csv(text)
        except InputError as e:
            assert "\n" not in str(e)
            continue
        accepted += 1
        found = set(zip(lam.tolist(), n.tolist()))
        kept = {pair for number, pair in original.items() if number != line}
        assert kept <= found and len(found - kept) <= 1, (at, text)
    assert 40 < accepted < 200  # digits changed into digits are accepted; most other bytes are refused


def test_a_point_a_slipped_digit_moved_is_named():
    lam = LAM_NM * 1e-9
    n = np.round(truth(LAM_NM), 4)
    for fit in (fit_cauchy, fit_sellmeier):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit(lam, n, 2)
        assert caught == []
        for point, value in ((4, 1.5719), (0, 1.5125), (11, 1.0)):  # 1.5179 -> 1.5719, ...
            moved = n.copy()
            moved[point] = value
            with pytest.warns(UserWarning, match=f"n = {value:.6g} at {LAM_NM[point]:.6g} nm"):
                fit(lam, moved, 2)


def test_a_model_short_of_terms_is_not_taken_for_a_bad_point():
    """Fused silica (Malitson's Sellmeier) over 250 nm - 2.5 um: Cauchy-3 misses by 5e-3 rms, no warning."""
    lam_um = np.linspace(0.25, 2.5, 20)
    l2 = lam_um**2
    n = np.sqrt(1 + 0.6961663 * l2 / (l2 - 0.0684043**2) + 0.4079426 * l2 / (l2 - 0.1162414**2)
                + 0.8974794 * l2 / (l2 - 9.896161**2))
    for fit, terms in ((fit_cauchy, 3), (fit_sellmeier, 2), (fit_sellmeier, 3)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit(lam_um * 1e-6, n, terms)
        assert [str(w.message) for w in caught if "from what the other" in str(w.message)] == []


def test_changed_files_through_the_cli_are_one_line_or_stored(tmp_path):
    """A seeded sample through ``labflow calibrate material``: exit 0 with a record, or exit 2, one line,
    nothing stored."""
    store = Store.create(tmp_path / "labstore")
    rng = random.Random(5)
    for k in range(12):
        at = rng.randrange(len(TABLE))
        csv = tmp_path / f"n{k}.csv"
        csv.write_text(TABLE[:at] + chr(rng.randrange(32, 127)) + TABLE[at + 1:])
        before = store.log()
        out = CliRunner().invoke(app, ["calibrate", "material", str(csv), "--name", f"m{k}",
                                       "--store", str(store.root)])
        assert "Traceback" not in out.output
        if out.exit_code == 0:
            assert len(store.log()) == len(before) + 1
        else:
            assert out.exit_code == 2 and out.stderr.count("\n") == 1, out.output
            assert store.log() == before
