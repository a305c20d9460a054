"""How long ten common mistakes take to be refused: the whole ``labflow`` process, median of 5.

Run from the project root:  python benchmarks/bench_refusals.py [--repeats 5]
Writes benchmarks/results/refusals.json.

Each mistake is a command a new user types wrong (a file that is not the CSV asked for, a unit in
a ``--set`` float, a misspelt parameter, a lens whose zones alias at the design pitch, a record that
does not exist, a unit split from its number, a lens too large for the machine, a missing input
file), run in a folder with an empty store as a new ``labflow`` process: interpreter start,
imports, the check, the one-line error. Each must exit 2 with one line on stderr. The target
(issue 25) is a median <= 0.3 s each; ``load_average`` notes what else the machine ran. Once more
under ``python -X importtime``, each mistake's modules are counted and their import times summed
(``import_time_s``): the part of the latency that does not depend on how loaded the machine is
as much (it is CPU time of one thread, still slower on a busy machine, but not a queue of waits).
``tests/cli/test_refusal_imports.py`` runs the same mistakes and checks that none imports torch,
cv2, scipy or matplotlib, nor (each alone, as here) numpy, h5py, jsonschema or pydantic.
Where ``PYTHONDONTWRITEBYTECODE`` is set and no ``__pycache__`` was written before, every run
compiles labflow's modules anew: 0.03-0.1 s of each median on this machine that an installed
labflow (its bytecode compiled once) does not spend.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "refusals.json"
LENS = str(ROOT / "recipes" / "fresnel_lens.toml")
MISTAKES: dict[str, list[str]] = {
    "an image given as the index CSV": ["calibrate", "material", "design.png", "--name", "x"],
    "a missing index CSV": ["calibrate", "material", "measured-n.csv", "--name", "x"],
    "a unit in a --set float": ["run", LENS, "--set", "focal_length_m=10mm"],
    "a misspelt --set parameter": ["run", LENS, "--set", "focal_lenght_m=0.01"],
    "a lens whose zones alias": ["design", "imaging", "--focal-length", "5mm", "--aperture", "2mm"],
    "a record that does not exist": ["show", "layout:design"],
    "a unit split from its number": ["layout", "step-wedge", "--pitch", "1", "um"],
    "a lens too large for this machine": ["design", "imaging", "--aperture", "20mm"],
    "a missing AFM file": ["afm", "ingest", "scan.gsf"],
    "a missing hologram target": ["design", "hologram", "--target", "cat.png"],
}


def prepare(folder: Path) -> None:
    """An empty store (``labstore``) and a PNG's first bytes as ``design.png`` in ``folder``."""
    from labflow.store import Store

    Store.create(folder / "labstore")
    (folder / "design.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")


def labflow_command() -> list[str]:
    """The ``labflow`` console script beside this interpreter, else the same entry point through it."""
    script = Path(sys.executable).with_name("labflow")
    return [str(script)] if script.exists() else [sys.executable, "-c",
                                                  "from labflow.console import main; main()"]


def import_time(words: list[str], folder: Path, env: dict[str, str]) -> tuple[float, int]:
    """The summed self times (seconds) and the count of the modules one refusal imports."""
    entry = "from labflow.console import main; main()"
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", entry, *words], cwd=folder, env=env,
                          capture_output=True, text=True, check=False)
    selfs = [int(m.group(1)) for m in re.finditer(r"^import time:\s+(\d+) \|", done.stderr, re.M)]
    return sum(selfs) * 1e-6, len(selfs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench-refusals-"))
    env = {k: v for k, v in os.environ.items() if k != "LABFLOW_STORE"}
    rows, load_average = [], []
    try:
        prepare(folder)
        for mistake, words in MISTAKES.items():
            times, done = [], None
            for _ in range(args.repeats):
                load_average.append(os.getloadavg()[0])
                t0 = time.perf_counter()
                done = subprocess.run(labflow_command() + words, cwd=folder, env=env, capture_output=True,
                                      text=True, check=False)
                times.append(time.perf_counter() - t0)
            assert done is not None
            imports_s, modules = import_time(words, folder, env)
            rows.append({"mistake": mistake, "command": "labflow " + " ".join(
                            Path(w).name if w == LENS else w for w in words),
                         "exit_code": done.returncode, "stderr": done.stderr.strip(),
                         "stderr_lines": done.stderr.count("\n"),
                         "median_s": round(statistics.median(times), 3),
                         "times_s": [round(t, 3) for t in times],
                         "import_time_s": round(imports_s, 3), "modules_imported": modules})
            print(f"{rows[-1]['median_s']:6.3f} s  imports {imports_s:5.3f} s ({modules} modules)  "
                  f"exit {done.returncode}  {mistake}", flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    result = {"machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                          "python": platform.python_version()},
              "command": " ".join(["python", "benchmarks/bench_refusals.py", *sys.argv[1:]]),
              "repeats": args.repeats, "target_s": 0.3,
              "bytecode_cached": not os.environ.get("PYTHONDONTWRITEBYTECODE"),
              "load_average_1min": {"min": min(load_average), "max": max(load_average)},
              "uptime": subprocess.run(["uptime"], capture_output=True, text=True,
                                       check=False).stdout.strip(),
              "rows": rows}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
