"""Interleaved before/after runs of ``bench_handoff.py`` cases: one labflow tree against another.

Run from the project root, with the other tree checked out elsewhere (e.g. ``git worktree add
/tmp/main main``)::

    BENCH_WORST=1 python benchmarks/compare_handoff.py --other /tmp/main --side 3162 \\
        --cases worst-oasis,worst-gds --rounds 2 --out benchmarks/results/X.json

Each round runs the cases with the other tree's ``labflow`` and then with this one's (each in its
own ``bench_handoff.py`` run, each case in its own subprocess), so that both see the same machine
load; the other tree is put first on ``sys.path`` by a ``sitecustomize`` that also drops this
checkout's editable-install finder. The JSON keeps every run and, per case and tree, the median
of the rounds' write and verify times and of verify / write.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
SHIM = """import importlib.util
import sys

TREE = {tree!r}


class _Schemas:  # labflow.data_schema is the tree's top-level data_schema/ folder
    @staticmethod
    def find_spec(name, path=None, target=None):
        if name != "labflow.data_schema":
            return None
        return importlib.util.spec_from_file_location(name, TREE + "/data_schema/__init__.py",
                                                      submodule_search_locations=[TREE + "/data_schema"])


sys.meta_path[:] = [_Schemas] + [f for f in sys.meta_path
                                 if "editable" not in (getattr(f, "__module__", "") + repr(f)).lower()]
sys.path.insert(0, TREE)
"""


def run(tree: Path | None, args: argparse.Namespace, out: Path, shim: Path) -> dict:
    env = dict(os.environ)
    if tree is not None:
        (shim / "sitecustomize.py").write_text(SHIM.format(tree=str(tree)))
        env["PYTHONPATH"] = str(shim)
    cmd = [sys.executable, str(HERE / "bench_handoff.py"), "--side", str(args.side), "--cases", args.cases,
           "--out", str(out)]
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--other", required=True, help="The labflow tree to compare with (its root).")
    ap.add_argument("--side", type=int, default=3162)
    ap.add_argument("--cases", default="worst-oasis,worst-gds")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--label", default="", help="What the other tree is (e.g. its commit).")
    args = ap.parse_args()
    other = Path(args.other).resolve()
    runs: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        shim = Path(tmp) / "shim"
        shim.mkdir()
        for r in range(args.rounds):
            for name, tree in (("other", other), ("this", None)):
                doc = run(tree, args, Path(tmp) / f"{name}-{r}.json", shim)
                runs.append({"tree": name, "round": r, "started": doc["runs"][-1]["started"],
                             "load_at_start": doc["runs"][-1]["load_at_start"], "cases": doc["cases"]})
                print(name, r, {k: (v.get("write_s"), v.get("verify_s")) for k, v in doc["cases"].items()},
                      file=sys.stderr, flush=True)
    summary: dict = {}
    for case in args.cases.split(","):
        for name in ("other", "this"):
            got = [x["cases"][case] for x in runs
                   if x["tree"] == name and "verify_s" in x["cases"].get(case, {})]
            if got:
                med = {k: statistics.median(g[k] for g in got) for k in ("write_s", "verify_s", "wall_s")}
                med["verify_over_write"] = statistics.median(g["verify_s"] / g["write_s"] for g in got)
                med["verify_over_write_target_1_5_met"] = med["verify_over_write"] <= 1.5
                summary.setdefault(case, {})[name] = med
    doc = {"command": " ".join(["python benchmarks/compare_handoff.py", *sys.argv[1:]]),
           "env": {k: os.environ.get(k) for k in ("BENCH_WORST", "OMP_NUM_THREADS")},
           "other_tree": str(other), "other_label": args.label,
           "side_px": args.side, "pixels": args.side ** 2,
           "machine_cpus": os.cpu_count(),
           "note": "shared machine (2 cores, other jobs running): absolute times vary between runs; the "
                   "trees alternate so that each round sees about the same load",
           "summary": summary, "runs": runs}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
