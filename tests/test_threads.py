"""Thread counts from the CPUs this process may use, a passive wait policy, LABFLOW_THREADS to override."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from labflow.threads import cgroup_cpu_limit, configure, thread_count, usable_cpus


@pytest.mark.parametrize(("text", "cpus"), [("max 100000\n", None), ("150000 100000\n", 2),
                                            ("100000 100000", 1), ("20000 100000", 1), ("400000 50000", 8),
                                            ("", None), ("max", None), ("a b", None), ("0 100000", None)])
def test_a_cgroup_quota_is_whole_cpus_rounded_up(text, cpus):
    assert cgroup_cpu_limit(text) == cpus


def test_a_quota_bounds_the_affinity_mask(tmp_path):
    cpu_max = tmp_path / "cpu.max"
    cpu_max.write_text("100000 100000\n")
    assert usable_cpus(cpu_max) == 1
    cpu_max.write_text("max 100000\n")
    assert usable_cpus(cpu_max) == len(os.sched_getaffinity(0))
    assert usable_cpus(tmp_path / "absent") == len(os.sched_getaffinity(0))


def test_labflow_threads_overrides_and_a_bad_value_is_named():
    assert thread_count({"LABFLOW_THREADS": "3", "OMP_NUM_THREADS": "5"}, 2) == (3, None)
    assert thread_count({"OMP_NUM_THREADS": "5"}, 2) == (5, None)
    assert thread_count({}, 2) == (2, None)
    count, warning = thread_count({"LABFLOW_THREADS": "many"}, 2)
    assert count == 2 and warning is not None and "LABFLOW_THREADS='many'" in warning


def test_configure_sets_every_library_and_a_passive_wait_unless_told(tmp_path):
    cpu_max = tmp_path / "cpu.max"
    cpu_max.write_text("100000 100000\n")
    env: dict[str, str] = {}
    assert configure(env, cpu_max, modules={}) == 1
    assert env == {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                   "OMP_WAIT_POLICY": "PASSIVE"}
    env = {"OMP_NUM_THREADS": "4", "OMP_WAIT_POLICY": "ACTIVE"}
    configure(env, cpu_max, modules={})
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "4" and env["OMP_WAIT_POLICY"] == "ACTIVE"
    env = {"OMP_NUM_THREADS": "4", "LABFLOW_THREADS": "2"}
    configure(env, cpu_max, modules={})
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "2"
    env = {}
    assert configure(env, cpu_max, modules={"torch": object()}) is None and env == {}


def test_torch_imported_after_labflow_takes_its_count_and_waits_passively():
    """torch alone starts a thread per CPU of its mask and lets them spin; after labflow, as told."""
    code = "import os, labflow, torch; print(torch.get_num_threads(), os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env | {"LABFLOW_THREADS": "1"})
    assert out.stdout.split() == ["1", "PASSIVE"]
