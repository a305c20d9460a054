"""Reader children are limited by the kernel: memory (RLIMIT_AS), CPU time (RLIMIT_CPU), and death with
their parent (PR_SET_PDEATHSIG), each reported in one line naming the limit."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from labflow.child_process import GIB, MIN_MEMORY_LIMIT, ask_child
from labflow.errors import InputError
from labflow.store import Store

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")


def _ask(code: str, **limits):
    return ask_child([sys.executable, "-c", code], {}, 60, "file x", "the reader", "the file is damaged",
                     **limits)


LIMITS = ("import json, resource as r; print(json.dumps({'status': 'ok', 'as': r.getrlimit(r.RLIMIT_AS), "
          "'cpu': r.getrlimit(r.RLIMIT_CPU), 'core': r.getrlimit(r.RLIMIT_CORE)}))")


def test_a_child_reader_gets_one_thread_whatever_its_parent_uses(monkeypatch):
    """Each thread's reserved memory counts against RLIMIT_AS: one thread, even with LABFLOW_THREADS."""
    monkeypatch.setenv("LABFLOW_THREADS", "4")
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    code = ("import json, os, labflow; print(json.dumps({'status': 'ok', 'threads': "
            "[os.environ[k] for k in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'OPENBLAS_NUM_THREADS')]}))")
    assert _ask(code)["threads"] == ["1", "1", "1"]


def test_a_child_gets_every_limit_by_default():
    reply = _ask(LIMITS)
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    assert MIN_MEMORY_LIMIT <= reply["as"][0] <= max(physical // 2, MIN_MEMORY_LIMIT)  # half of what is free
    assert reply["cpu"][0] == 60 and reply["core"] == [0, 0]
    assert _ask(LIMITS, memory_bytes=3 * GIB)["as"] == [3 * GIB, 3 * GIB]


def test_a_child_over_its_memory_limit_is_named():
    serve = ("from labflow.child_process import serve; "
             "serve(lambda r: {'n': len(bytearray(3 << 30))}, lambda r, d: 'damaged ' + d)")
    with pytest.raises(InputError, match=r"^reading file x needs more than 1 GiB of memory, the limit of its "
                                         r"reader \(the reader\)"):
        _ask(serve, memory_bytes=GIB)
    with pytest.raises(InputError, match=r"needs more than 1 GiB of memory"):  # an uncaught MemoryError
        _ask("bytearray(3 << 30)", memory_bytes=GIB)
    with pytest.raises(InputError, match=r"needs more than 1 GiB of memory"):  # C++'s abort on bad_alloc
        _ask("import os, sys; sys.stderr.write(\"terminate called after throwing an instance of "
             "'std::bad_alloc'\\n\"); sys.stderr.flush(); os.abort()", memory_bytes=GIB)


def test_a_child_over_its_cpu_limit_is_ended_by_the_kernel_and_named():
    with pytest.raises(InputError, match=r"^reading file x took more than 1 s of CPU, the limit of its "
                                         r"reader \(the reader, scaled to the file's size\); the file is "
                                         r"damaged$"):
        _ask("while True: pass", cpu_s=0.5)


def test_a_crash_is_still_named_as_a_crash():
    with pytest.raises(InputError, match=r"crashed the reader \(signal SIGSEGV\); the file is damaged"):
        _ask("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)")


def _gone(pid: int) -> bool:
    """The process has ended (absent, or a zombie waiting for init to reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return True


def _kill_parent_and_watch(parent: subprocess.Popen, pid_file: Path) -> None:
    """Wait for the child to write its pid, SIGKILL the parent, assert the child ends with it."""
    for _ in range(600):  # the child starts in well under a minute even on a loaded machine
        if pid_file.exists() and pid_file.read_text().strip():
            break
        assert parent.poll() is None, parent.communicate()
        time.sleep(0.1)
    child = int(pid_file.read_text())
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        for _ in range(100):  # the kernel signals it at once; allow a loaded machine some seconds
            if _gone(child):
                break
            time.sleep(0.1)
        assert _gone(child), f"reader child {child} outlived its killed parent"
    finally:
        if not _gone(child):
            os.kill(child, signal.SIGKILL)


def _hanging_child(pid_file: Path) -> list[str]:
    return [sys.executable, "-c", f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); "
                                  f"time.sleep(600)"]


@linux
def test_a_child_dies_with_its_killed_parent(tmp_path):
    pid_file = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        from labflow.child_process import ask_child
        ask_child({_hanging_child(pid_file)!r}, {{}}, 600, "file x", "the reader", "damaged")
        """)])
    _kill_parent_and_watch(parent, pid_file)


@linux
def test_no_reader_child_remains_when_layout_import_is_killed(tmp_path):
    from tests.handoff.test_handoff_import_damaged import _klayout_gds

    path = _klayout_gds(tmp_path / "chip.gds")
    store = Store.create(tmp_path / "labstore")
    pid_file = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        from labflow.handoff import import_vector
        from labflow.cli import app
        import_vector.READER = {_hanging_child(pid_file)!r}  # a reader that hangs as gdstk can
        app(["layout", "import", {str(path)!r}, "--pitch", "1um", "--store", {str(store.root)!r}])
        """)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _kill_parent_and_watch(parent, pid_file)


CPU_LIMIT = ("import json, resource; "
             "print(json.dumps({'status': 'ok', 'cpu': resource.getrlimit(resource.RLIMIT_CPU)[0]}))")


def test_the_cpu_limit_defaults_to_the_timeout_and_rounds_up():
    assert ask_child([sys.executable, "-c", CPU_LIMIT], {}, 2.2, "x", "y", "z")["cpu"] == math.ceil(2.2)
    assert ask_child([sys.executable, "-c", CPU_LIMIT], {}, 5, "x", "y", "z", cpu_s=7.5)["cpu"] == 8
