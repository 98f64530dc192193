"""A pytest plugin that writes each test's wall time and CPU time (this process and its
waited-for children: the services a test starts and stops) as JSON lines.

Used by bench/suite_time.py; alone: ``PYTHONPATH=bench SUITE_TIME_OUT=t.jsonl
.venv/bin/python -m pytest -p suite_time_plugin``. A module fixture's set-up is counted in
the first test that uses it."""
from __future__ import annotations

import json
import os
import resource
import time

import pytest

_out = None


def _cpu() -> tuple[float, float]:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    global _out
    if _out is None:
        _out = open(os.environ.get("SUITE_TIME_OUT", "suite_time.jsonl"), "a")
    w0, (s0, c0) = time.monotonic(), _cpu()
    yield
    s1, c1 = _cpu()
    _out.write(json.dumps({"id": item.nodeid, "wall_s": time.monotonic() - w0, "cpu_self_s": s1 - s0,
                           "cpu_children_s": c1 - c0}) + "\n")
    _out.flush()
