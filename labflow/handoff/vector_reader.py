"""The child process that reads an untrusted GDS/OASIS layout: ``python -m labflow.handoff.vector_reader``.

Reads a JSON request on stdin (``path``, ``pitch_m``, ``levels``, ``layer_map``, ``snap``, ``out``),
rasterises the layout (:func:`labflow.handoff.import_vector.rasterise_here`), saves the gray levels
to ``out`` (``.npy``) and prints one JSON reply: ``{"status": "ok", "levels": L, "extra": {...}}`` or
``{"status": "error", "message": ...}``. gdstk aborts the process on some damaged files (a double
free, exit by SIGABRT); then only this process dies and the parent reports the file as damaged.
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends this process
    import numpy as np

    from labflow.errors import LabflowError
    from labflow.handoff.import_vector import rasterise_here

    request = json.loads(sys.stdin.read())
    path = Path(request["path"])
    try:
        gray, levels, extra = rasterise_here(path, request["pitch_m"], request["levels"],
                                             tuple(request["layer_map"]), request["snap"])
        np.save(request["out"], gray, allow_pickle=False)
        reply = {"status": "ok", "levels": levels, "extra": extra}
    except LabflowError as e:
        reply = {"status": "error", "message": str(e)}
    except Exception as e:  # noqa: BLE001 - any failure to read an outside file is its damage
        detail = " ".join(f"{type(e).__name__}: {e}".split())
        reply = {"status": "error", "message": f"layout {path} is damaged ({detail})"}
    print(json.dumps(reply))


if __name__ == "__main__":
    main()
