"""A refusal is quick because it comes before the heavy imports: no common mistake imports torch.

The ten mistakes of ``benchmarks/bench_refusals.py`` run one after another in one new interpreter
(as the CLI runs them); after each, the modules it brought in are compared with the heavy ones.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "cv2", "scipy", "matplotlib")

PROBE = """
import json, sys
from typer.testing import CliRunner
from labflow.cli import app
mistakes = json.loads(sys.argv[1])
result = {"start-up": [m for m in HEAVY if m in sys.modules]}
for mistake, words in mistakes.items():
    out = CliRunner().invoke(app, words)
    result[mistake] = {"exit": out.exit_code, "stderr": out.stderr,
                       "heavy": [m for m in HEAVY if m in sys.modules]}
print(json.dumps(result))
"""


def bench_refusals():
    spec = importlib.util.spec_from_file_location("bench_refusals", ROOT / "benchmarks" / "bench_refusals.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_common_mistake_imports_torch_cv2_scipy_or_matplotlib(tmp_path):
    bench = bench_refusals()
    bench.prepare(tmp_path)
    code = f"HEAVY = {HEAVY!r}\n{PROBE}"
    done = subprocess.run([sys.executable, "-c", code, json.dumps(bench.MISTAKES)], cwd=tmp_path,
                          capture_output=True, text=True, check=True, timeout=600,
                          env={k: v for k, v in os.environ.items() if k != "LABFLOW_STORE"})
    result = json.loads(done.stdout)
    assert result.pop("start-up") == []
    assert len(result) == 10
    for mistake, seen in result.items():
        assert seen["exit"] == 2 and seen["stderr"].count("\n") == 1, (mistake, seen)
        assert seen["heavy"] == [], f"{mistake}: {seen['stderr'].strip()} -- imported {seen['heavy']}"
