"""The versioned record store: immutable HDF5 records, content ids, lineage, schemas, bundles.

Use :class:`Store` from a notebook exactly as the CLI does::

    from labflow.store import Array, Store
    store = Store.open("labstore")
    rec = store.get("design:cat-hologram@latest")
    height = rec.read("height")            # metres

Importing this package loads no numpy or h5py (a store opens and lists its records without them);
:class:`RecordWriter` is loaded, with them, when first named.
"""

from typing import TYPE_CHECKING, Any

from labflow.store.record import ArrayInfo, Record
from labflow.store.schema import SchemaRegistry
from labflow.store.store import Array, Problem, Store, VerifyReport

if TYPE_CHECKING:
    from labflow.store.writer import RecordWriter


def __getattr__(name: str) -> Any:
    if name == "RecordWriter":
        from labflow.store.writer import RecordWriter

        return RecordWriter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Array", "ArrayInfo", "Problem", "Record", "RecordWriter", "SchemaRegistry", "Store",
           "VerifyReport"]
