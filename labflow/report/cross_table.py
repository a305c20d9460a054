"""The HTML page of a cross-evaluation table (supplement Tables S2, S3): the matrix, then the designs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from labflow.report.html import Report


def cross_table_page(title: str, rows: Sequence[str], columns: Sequence[str],
                     psnr_db: Sequence[Sequence[float]], notes: Sequence[str] = (),
                     designs: Mapping[str, np.ndarray] | None = None,
                     intensities: Mapping[str, np.ndarray] | None = None) -> str:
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
        Per column: the design heights (metres) and its reconstruction under the true process.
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
    for heading, images, gamma in (("Designs (height)", designs, 1.0),
                                   ("Reconstructions under the true process", intensities, 0.5)):
        if images:
            page.heading(heading)
            for name, image in images.items():
                page.image(np.asarray(image), name, gamma=gamma, width_px=192)
    return page.html()
