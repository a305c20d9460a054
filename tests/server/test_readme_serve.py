"""The README's two-machine walk-through runs as written: a server, a workstation pushing, a PC pulling."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from labflow.store import Store
from tests.test_readme import ROOT, readme_block


@pytest.mark.slow  # ~15 s: a dozen labflow commands, each a new process, and a server
def test_the_serve_walk_through_runs_as_written(tmp_path):
    with socket.socket() as s:  # the README's port, unless something here uses it
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    lines = [line.replace("8765", port) for line in readme_block("serve")]
    (tmp_path / "recipes").symlink_to(ROOT / "recipes")
    script = "set -euo pipefail\ntrap 'kill $(jobs -p) 2>/dev/null || true' EXIT\n" + "\n".join(lines)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("LABFLOW_STORE", None)
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "remote lab at http://127.0.0.1:" + port + ": this token may read" in done.stdout
    server, ws, pc = (Store.open(tmp_path / n) for n in ("lab-server", "design-ws", "writer-pc"))
    ids = {r.id for r in ws.log()}
    assert {r.id for r in server.log()} == ids == {r.id for r in pc.log()}  # layout, its run
    assert {r.kind for r in pc.log()} == {"layout", "run"}
    assert server.verify() and pc.verify()
