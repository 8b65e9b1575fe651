"""pytest plugin: CPU seconds (user + sys, all threads of the worker) and wall seconds of every
test, one JSON line per test, so a suite's cost can be read per test even on a shared machine
(CPU time barely depends on what else runs; wall time does):

    PYTHONPATH=benchmarks CPU_DURATIONS_OUT=/tmp/cpu.jsonl python -m pytest -n 2 -q -p cpu_durations
"""
import json
import os
import resource
import time

import pytest

OUT = os.environ.get("CPU_DURATIONS_OUT", "cpu_durations.jsonl")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.time()
    yield
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.time()
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    with open(OUT, "a") as f:
        f.write(json.dumps({"test": item.nodeid, "cpu": cpu, "wall": t1 - t0, "pid": os.getpid()}) + "\n")
