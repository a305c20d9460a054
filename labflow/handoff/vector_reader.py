"""The child process that reads an untrusted GDS/OASIS layout: ``python -m labflow.handoff.vector_reader``.

Request (:mod:`labflow.child_process`): ``path``, ``pitch_m``, ``levels``, ``layer_map``, ``snap``,
``out``, ``budget_bytes`` (memory the layout may take, bytes; ``None``: what this process may
allocate). Rasterises the layout (:func:`labflow.handoff.import_vector.rasterise_here`), saves the
gray levels to ``out`` (``.npy``) and replies ``{"status": "ok", "levels": L, "extra": {...}}``.
gdstk aborts the process on some damaged files (a double free, exit by SIGABRT); then only this
process dies and the parent reports the file as damaged. Its memory and CPU time are limited by
the kernel and it dies with its parent (:func:`labflow.child_process.ask_child`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def rasterise(request: dict[str, Any]) -> dict[str, Any]:
    """Rasterise the requested layout into ``request["out"]``; its level count and extras."""
    import numpy as np

    from labflow.handoff.import_vector import rasterise_here

    gray, levels, extra = rasterise_here(Path(request["path"]), request["pitch_m"], request["levels"],
                                         tuple(request["layer_map"]), request["snap"],
                                         request.get("budget_bytes"))
    np.save(request["out"], gray, allow_pickle=False)
    return {"levels": levels, "extra": extra}


if __name__ == "__main__":
    from labflow.child_process import serve

    serve(rasterise, lambda request, detail: f"layout {request['path']} is damaged ({detail})")
