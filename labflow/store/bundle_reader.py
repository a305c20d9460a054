"""The child process that reads an untrusted bundle: ``python -m labflow.store.bundle_reader``.

Request (:mod:`labflow.child_process`): ``root``, ``path``, ``prefix``, ``schemas``. Stages the
bundle's records as temporary files named ``tmp/<prefix>*.part`` in the store and replies
``{"status": "ok", "staged": [[header, file], ...]}``. Should the HDF5 library crash on a damaged
file, only this process dies; the parent removes the files it left and reports the crash.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def stage(request: dict[str, Any]) -> dict[str, Any]:
    """Stage the requested bundle's records in the store; their headers and temporary files."""
    from labflow.store.bundle import stage_bundle
    from labflow.store.schema import SchemaRegistry
    from labflow.store.store import Store

    store = Store.open(request["root"], schemas=SchemaRegistry(tuple(Path(f) for f in request["schemas"])))
    store.tmp_prefix = request["prefix"]
    staged = stage_bundle(store, Path(request["path"]))
    return {"staged": [[header, str(tmp)] for header, tmp in staged]}


if __name__ == "__main__":
    from labflow.child_process import serve

    serve(stage, lambda request, detail: f"bundle {request['path']} is damaged ({detail}); "
                                         f"nothing was imported")
