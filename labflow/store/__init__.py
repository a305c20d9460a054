"""The versioned record store: immutable HDF5 records, content ids, lineage, schemas, bundles.

Use :class:`Store` from a notebook exactly as the CLI does::

    from labflow.store import Array, Store
    store = Store.open("labstore")
    rec = store.get("design:cat-hologram@latest")
    height = rec.read("height")            # metres
"""

from labflow.store.record import ArrayInfo, Record
from labflow.store.schema import SchemaRegistry
from labflow.store.store import Array, Problem, Store, VerifyReport
from labflow.store.writer import RecordWriter

__all__ = ["Array", "ArrayInfo", "Problem", "Record", "RecordWriter", "SchemaRegistry", "Store",
           "VerifyReport"]
