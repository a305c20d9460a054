"""labflow serve: push and pull against export/import of the same bundle, the records page with many
records, the first view of a large layout, and concurrent pushers against one.

Run from the project root:  python benchmarks/bench_serve.py [--gib 1.0] [--records 100000]
Writes benchmarks/results/serve.json.

- ``transfer``: one record of ``--gib`` GiB of float32 noise (it does not compress). ``export-bundle``
  then ``import-bundle`` into a new store (the by-hand way, ``by_hand_s``), against ``labflow push``
  to a server (a ``labflow serve`` process on 127.0.0.1, into its new store) and ``labflow pull``
  from it into another new store. Push and pull each export, send and import one bundle (a record
  over 64 MiB travels as a piece of its own), so
  ``push_over_by_hand`` = by_hand_s / push_s (target >= 0.7, issue 26).
- ``records_page``: ``--records`` rows entered into a catalog (the page reads only the catalog, so
  the rows' files are not made), then GET /records newest first, GET page 1000 sorted by name, and
  a text filter, each repeated; median and p95 in seconds.
- ``first_view``: a 10^4 x 10^4 uint16 layout (10^8 px); its pages dropped from the page cache
  (``posix_fadvise(DONTNEED)``), then GET /records/{id} (drawn 512 px a side) and the array page
  (1024 px), each from a cold cache.
- ``concurrent_push``: ``--pushers`` stores each push their own record of ``--gib / pushers`` GiB at
  once; their total throughput against one store pushing one such record alone.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from bench_store import evict  # run as a script from benchmarks/, beside it

OUT = Path(__file__).parent / "results" / "serve.json"
ROWS = 4096  # rows per tile written


def noise_record(store, name: str, nbytes: int, seed: int):
    """A float32 record of about ``nbytes`` bytes of noise, written tile by tile."""
    side = 8192
    rows = max(1, nbytes // (4 * side))
    rng = np.random.default_rng(seed)
    with store.writer("design", name, {"pitch_m": [1e-6, 1e-6], "wavelengths_m": [550e-9],
                                        "polarity": "height"}) as w:
        sink = w.create_array("height", (rows, side), "<f4", "m", pitch=(1e-6, 1e-6))
        for y in range(0, rows, ROWS):
            sink[y:y + ROWS] = rng.random((min(ROWS, rows - y), side), dtype=np.float32) * 1e-6
    return w.record


class Server:
    """``labflow serve --port 0`` on a store, in its own process."""

    def __init__(self, root: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "labflow.cli", "serve", "--store", str(root),
                                      "--port", "0", "--max-push-gib", "64"],
                                     stderr=subprocess.PIPE, text=True)
        self.url = self.proc.stderr.readline().split(" at ")[1].split(" ")[0].rstrip("/")

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(60)
        self.proc.stderr.close()


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def get(url: str, token: str) -> float:
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"})
    t = time.perf_counter()
    with urllib.request.urlopen(request, timeout=600) as r:
        r.read()
        assert r.status == 200
    return time.perf_counter() - t


def transfer(work: Path, gib: float) -> dict:
    from labflow.server import remotes, tokens
    from labflow.store import Store
    from labflow.store.bundle import export_bundle, import_bundle

    source = Store.create(work / "source")
    rec = noise_record(source, "noise", int(gib * (1 << 30)), 0)
    export_s = timed(lambda: export_bundle(source, [rec.id], work / "b.h5"))
    target = Store.create(work / "by-hand")
    import_s = timed(lambda: import_bundle(target, work / "b.h5"))
    (work / "b.h5").unlink()
    server_store = Store.create(work / "server")
    secret = tokens.create(server_store.root, "write", "bench")[1]
    (work / "w.token").write_text(secret)
    server = Server(server_store.root)
    try:
        remote = remotes.Remote("lab", server.url, str(work / "w.token"))
        remotes.check(remote, 60)
        push_s = timed(lambda: remotes.push(source, remote, [rec.id]))
        puller = Store.create(work / "puller")
        pull_s = timed(lambda: remotes.pull(puller, remote, [rec.id]))
    finally:
        server.stop()
    assert [r.id for r in puller.log()] == [rec.id] == [r.id for r in Store.open(server_store.root).log()]
    by_hand = export_s + import_s
    return {"record_bytes": rec.nbytes(), "export_s": export_s, "import_s": import_s, "by_hand_s": by_hand,
            "push_s": push_s, "pull_s": pull_s, "push_over_by_hand": by_hand / push_s,
            "pull_over_by_hand": by_hand / pull_s, "target": 0.7}


def records_page(work: Path, n: int, repeats: int) -> dict:
    from labflow.server import tokens
    from labflow.store import Store

    store = Store.create(work / "many")
    arrays = {"height": {"dtype": "<f4", "shape": [1000, 1000], "units": "m", "sha256": "0" * 64,
                         "pitch": [1e-6, 1e-6], "origin": None}}
    with store.catalog.connect() as con:
        previous = None
        for i in range(n):
            rid = hashlib.sha256(str(i).encode()).hexdigest()
            store.catalog.insert(con, {
                "id": rid, "kind": "design" if i % 3 else "afm_scan", "name": f"lens-{i % 5000}",
                "version": i // 5000 + 1, "created": f"2026-12-{1 + i % 28:02d}T00:00:00.{i:06d}+00:00",
                "schema_version": 1, "labflow_version": "0.1.0", "arrays": arrays,
                "metadata": {"pitch_m": [1e-6, 1e-6], "note": f"sample {i}"},
                "parents": [previous] if previous and i % 2 else []}, f"records/design/{rid[:2]}/{rid}.h5")
            previous = rid
    secret = tokens.create(store.root, "read", "bench")[1]
    server = Server(store.root)
    out = {"records": n, "repeats": repeats}
    try:
        for label, query in (("newest_first", ""), ("page_1000_by_name", "?sort=name&order=asc&page=1000"),
                             ("text_filter", f"?q=sample%20{n - 1}")):
            get(f"{server.url}/records{query}", secret)  # once untimed: the catalog in the page cache
            times = sorted(get(f"{server.url}/records{query}", secret) for _ in range(repeats))
            out[label] = {"median_s": statistics.median(times),
                          "p95_s": times[min(len(times) - 1, round(0.95 * (len(times) - 1)))]}
    finally:
        server.stop()
    return out


def first_view(work: Path) -> dict:
    from labflow.server import tokens
    from labflow.store import Store

    store = Store.create(work / "layout")
    n = 10_000
    rng = np.random.default_rng(1)
    with store.writer("layout", "big", {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth"}) as w:
        sink = w.create_array("gray", (n, n), "<u2", "1", pitch=(1e-6, 1e-6))
        for y in range(0, n, 1000):
            sink[y:y + 1000] = rng.integers(0, 1024, (1000, n), dtype=np.uint16)
    rec = w.record
    secret = tokens.create(store.root, "read", "bench")[1]
    server = Server(store.root)
    try:
        get(f"{server.url}/records", secret)  # the server's first request (imports) is not the view's
        evict(rec.path)
        page_s = get(f"{server.url}/records/{rec.id}", secret)
        evict(rec.path)
        array_s = get(f"{server.url}/records/{rec.id}/arrays/gray", secret)
        evict(rec.path)
        window_s = get(f"{server.url}/records/{rec.id}/arrays/gray?y0=4000&y1=5024&x0=4000&x1=5024", secret)
    finally:
        server.stop()
    return {"pixels": n * n, "file_bytes": rec.path.stat().st_size, "record_page_s": page_s,
            "array_page_s": array_s, "window_1024_s": window_s, "target_s": 2.0}


def concurrent_push(work: Path, gib: float, pushers: int) -> dict:
    from labflow.server import remotes, tokens
    from labflow.store import Store

    each = int(gib * (1 << 30) / pushers)
    stores = [Store.create(work / f"pc{i}") for i in range(pushers + 1)]
    recs = [noise_record(s, f"pc{i}", each, 10 + i) for i, s in enumerate(stores)]
    server_store = Store.create(work / "server8")
    (work / "w8.token").write_text(tokens.create(server_store.root, "write", "bench")[1])
    server = Server(server_store.root)
    try:
        remote = remotes.Remote("lab", server.url, str(work / "w8.token"))
        remotes.check(remote, 60)
        one_s = timed(lambda: remotes.push(stores[-1], remote, [recs[-1].id]))
        threads = [threading.Thread(target=remotes.push, args=(stores[i], remote, [recs[i].id]))
                   for i in range(pushers)]
        t = time.perf_counter()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        all_s = time.perf_counter() - t
    finally:
        server.stop()
    assert len(Store.open(server_store.root).log()) == pushers + 1
    return {"pushers": pushers, "bytes_each": recs[0].nbytes(), "one_s": one_s, "all_s": all_s,
            "throughput_ratio": (pushers * recs[0].nbytes() / all_s) / (recs[-1].nbytes() / one_s)}


def _uptime() -> str:
    """What ``uptime`` prints (the load of the shared machine as its users see it)."""
    return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gib", type=float, default=1.0)
    parser.add_argument("--records", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--pushers", type=int, default=8)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:
        work = Path(tmp)
        result = {"command": " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
                  "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                              "load_average_at_start": os.getloadavg(), "uptime_at_start": _uptime(),
                              "note": "a machine shared with other jobs: the load is theirs and ours"},
                  "transfer": transfer(work, args.gib),
                  "records_page": records_page(work, args.records, args.repeats),
                  "first_view": first_view(work),
                  "concurrent_push": concurrent_push(work, args.gib, args.pushers)}
    result["machine"].update(load_average_at_end=os.getloadavg(), uptime_at_end=_uptime())
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
