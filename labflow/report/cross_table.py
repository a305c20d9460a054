"""The HTML page of a cross-evaluation table (supplement Tables S2, S3): the matrix, then the designs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from labflow.report.hologram_figures import (
    clipped_peaks,
    far_field_pitch,
    heights_figure,
    reconstructions_figure,
    window_power,
)
from labflow.report.html import Report
from labflow.report.quantities import length_text


def cross_table_page(title: str, rows: Sequence[str], columns: Sequence[str],
                     psnr_db: Sequence[Sequence[float]], notes: Sequence[str] = (),
                     designs: Mapping[str, np.ndarray] | None = None,
                     intensities: Mapping[str, np.ndarray] | None = None, *, target: np.ndarray | None = None,
                     design_pitch_m: float = 0.0, wavelength_m: float = 0.0, distance_m: float = 0.0) -> str:
    """A self-contained HTML page: the PSNR matrix (rows = evaluation, columns = design), then images.

    Parameters
    ----------
    title : str
        Page title.
    rows, columns : sequence of str
        Evaluation models (rows) and design models (columns), as the paper's table.
    psnr_db : sequence of sequence of float
        ``psnr_db[i][j]``: PSNR (dB) of design ``columns[j]`` under ``rows[i]``; the best of each
        column is marked with a star.
    notes : sequence of str
        Paragraphs under the table (settings, what the rows mean).
    designs, intensities : mapping of str to numpy.ndarray, optional
        Per column: the design heights (metres) and its reconstruction under the true process
        (relative to the incident power); shown with the target, which they then require.
    target : numpy.ndarray, optional
        The target intensity, shown beside the reconstructions.
    design_pitch_m, wavelength_m, distance_m : float
        The designs' pitch, the wavelength and the Fraunhofer distance, metres: the figures' axes
        (the far field's pitch is ``λ z / (N d)``).
    """
    page = Report(title)
    matrix = np.asarray(psnr_db, float)
    best = matrix.argmax(axis=0)
    body = [[row] + [f"{v:.1f}{' *' if best[j] == i else ''}" for j, v in enumerate(matrix[i])]
            for i, row in enumerate(rows)]
    page.table(["evaluation \\ design", *columns], body)
    page.text("PSNR in dB; * marks each column's best.")
    for note in notes:
        page.text(note)
    if designs:
        page.heading("Designs (height)")
        page.figure(heights_figure(designs, design_pitch_m), f"design heights, {length_text(design_pitch_m)} "
                    f"pixels, one colour scale for all")
    if intensities:
        if target is None or not designs:
            raise ValueError("reconstructions are shown beside their target and designs: give both")
        pitch = far_field_pitch(next(iter(designs.values())).shape, design_pitch_m, wavelength_m, distance_m)
        page.heading("Reconstructions under the true process, beside the target")
        page.figure(reconstructions_figure(target, intensities, pitch),
                    f"far field at {length_text(distance_m)} ({length_text(pitch[1])} pixels): the target, "
                    f"then each design's under the true process scaled by B.2's α onto it (what the PSNR "
                    f"compares); intensity ** 0.5 on one scale")
        shares = [f"{window_power(i):.1%}" for i in intensities.values()]
        page.table(["", *intensities], [["light in the target's window under the true process (% of the "
                                         "incident)", *shares]])
        page.text("α hides a dim far field, so a low fraction of the light in the window marks a design that "
                  "sends its light elsewhere.")
        for text in clipped_peaks(target, intensities).values():
            page.warning(text)
    return page.html()
