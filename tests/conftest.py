"""Shared test helpers: isolated Zenoh port ranges and processes that tests start and stop.

The harness, in one place: :func:`private_bus` (a pipeline on its own port range: the
processes and a bus probe, all stopped at the end; the ``procs``/``probe`` fixtures for
one test), :meth:`Procs.sim_rig` (the simulated board and the usb-bridge reaching it)."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _worker_port_share(low: int = 20000, high: int = 32768, span: int = 16) -> str | None:
    """Under pytest-xdist (``scripts/test`` runs 2 workers) each worker draws its private
    port bases from its own share of free_port_base's range, so two workers can never pick
    the same base between one's free check and its processes' binds."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER", ""), os.environ.get("PYTEST_XDIST_WORKER_COUNT", "")
    if not (worker.startswith("gw") and count.isdigit() and int(count) > 1):
        return None
    i, n = int(worker[2:]), int(count)
    slots = (high - low) // span // n
    return f"{low + i * slots * span}-{low + (i + 1) * slots * span}"


if (_share := _worker_port_share()) is not None:
    from robovie.bus.session import FREE_PORTS_ENV
    os.environ[FREE_PORTS_ENV] = _share


@pytest.fixture
def port_base(monkeypatch) -> int:
    """A Zenoh port range of our own, so tests never see another run's processes."""
    from robovie.bus.session import free_port_base
    base = free_port_base()
    monkeypatch.setenv("ROBOVIE_ZENOH_PORT_BASE", str(base))
    return base


class Procs:
    """Processes started by one test; all stopped (SIGTERM, then SIGKILL) at its end."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, name: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
        log = self.tmp / f"{name}-{len(self.procs)}.log"
        f = log.open("wb")
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=env or dict(os.environ),
                             start_new_session=True, cwd=REPO)
        self.procs.append((name, p, log))
        return p

    def service(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, str(REPO / "services" / name / "main.py"), *args])

    def robovie(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "robovie.cli", *args])

    def sim(self, sock: str, *args: str) -> subprocess.Popen:
        """``robovie sim`` on the Unix socket ``sock`` (extra ``robovie sim`` arguments)."""
        return self.robovie("sim", "sim", "--socket", str(sock), *args)

    def bridge_to(self, sock: str, *args: str) -> subprocess.Popen:
        """The usb-bridge service on the simulated board's socket (extra service arguments)."""
        return self.service("usb-bridge", "--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{sock}"', *args)

    def sim_rig(self, sock: str, sim_args=(), bridge_args=()) -> tuple[subprocess.Popen, subprocess.Popen]:
        """The simulated board and the usb-bridge reaching it through pyusb: (sim, bridge)."""
        sim = self.sim(sock, *sim_args)
        wait_for(lambda: os.path.exists(sock), 20, 0.05, "the sim socket")
        return sim, self.bridge_to(sock, *bridge_args)

    def log_of(self, name: str) -> str:
        return "\n".join(log.read_text(errors="replace") for n, _p, log in self.procs if n == name)

    def stop_all(self) -> None:
        for _n, p, _l in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5
        for _n, p, _l in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


# The longest files first (the sum of each file's test durations in s, `--durations=0` of a
# 2-worker run, bench/results/suite_time.md): with `--dist loadfile` (scripts/test) a worker
# takes the next file in collection order when it is free, so long files started last would
# leave one worker running alone at the end. Within a file the order is kept
# (test_readme_commands' lines depend on theirs). A file not listed keeps its place after these.
LONG_FILES_S = {
    "tests/integration/test_readme_commands.py": 155, "tests/integration/test_closed_loop.py": 92,
    "tests/integration/test_recorder_pipeline.py": 92, "tests/integration/test_physics_walk_60s.py": 88,
    "tests/integration/test_tune.py": 73, "tests/integration/test_physics_live.py": 58,
    "tests/integration/test_bad_input_pipeline.py": 46, "tests/integration/test_bridge_sim.py": 43,
    "tests/integration/test_faults_pipeline.py": 41, "tests/unit/test_fuzz_decoders.py": 39,
    "tests/integration/test_foxglove_live.py": 38, "tests/integration/test_calibration_wizard.py": 37,
    "tests/unit/test_stages_loop.py": 24, "tests/integration/test_first_contact.py": 24,
    "tests/integration/test_closed_loop_walk.py": 22, "tests/integration/test_up_refusal.py": 21,
    "tests/integration/test_tools_beside_up.py": 20, "tests/unit/test_physics_lockstep.py": 20,
    "tests/integration/test_security_acl.py": 20, "tests/integration/test_fusion_sim.py": 13,
    "tests/integration/test_shadow_mode.py": 13, "tests/integration/test_runtime_services.py": 13,
    "tests/integration/test_recorder_service.py": 12, "tests/integration/test_pipeline_launcher.py": 9,
    "tests/unit/test_slope_kernel.py": 8, "tests/unit/test_terms_physics.py": 8,
    "tests/golden/test_golden_traces.py": 6,
}


def pytest_configure(config):
    """pytest-xdist (3.x) reorders `--dist loadfile`'s files by their number of tests, most
    first, unless told not to: that put the one-test 46 s test_bad_input_pipeline last and the
    order below unused. Its own order (the collection's, sorted below) is the one kept."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    def file_s(item) -> float:
        try:
            rel = Path(str(item.path)).resolve().relative_to(REPO).as_posix()
        except ValueError:          # a test file outside the checkout: keeps its place
            return 0.0
        return LONG_FILES_S.get(rel, 0.0)
    items.sort(key=lambda it: -file_s(it))          # stable: each file's own order is kept


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test that started processes shows the end of each one's log in its report,
    so a CI failure says what the process said (not only what the test waited for)."""
    outcome = yield
    rep = outcome.get_result()
    group = getattr(item, "funcargs", {}).get("procs")
    if rep.when == "call" and rep.failed and isinstance(group, Procs):
        for name, p, log in group.procs:
            text = log.read_text(errors="replace") if log.exists() else "(no log)"
            rep.sections.append((f"log of {name} (pid {p.pid}, exit code {p.poll()}), last 3000 characters",
                                 text[-3000:]))


@contextlib.contextmanager
def private_bus(tmp: Path):
    """A pipeline on its own port range (for module fixtures): ``(procs, probe)``; every
    process started through ``procs`` is stopped and the range released at the end."""
    from robovie.bus.session import free_port_base
    mp = pytest.MonkeyPatch()
    mp.setenv("ROBOVIE_ZENOH_PORT_BASE", str(free_port_base()))
    procs = Procs(tmp)
    probe = BusProbe()
    try:
        yield procs, probe
    finally:
        probe.close()
        procs.stop_all()
        mp.undo()


@pytest.fixture
def procs(tmp_path, port_base):
    group = Procs(tmp_path)
    yield group
    group.stop_all()


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.05, what: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value; fail with ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class StallWatch:
    """The machine's own stalls while a test measures timing: a thread sleeps 5 ms at a time
    and records each wake-up later than ``min_s`` as a (start, end) ``time.time()`` window.

    The shared VM pauses every process at once (an idle 5 ms sleep here has waited 47 ms,
    15 times in 5 s), so a gap in a service's stream that overlaps one of these windows is
    the machine's, not the service's."""

    def __init__(self, min_s: float = 0.05):
        import threading
        self.min_s, self.windows = min_s, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        last = time.time()
        while not self._stop.is_set():
            time.sleep(0.005)
            now = time.time()
            if now - last > self.min_s:
                self.windows.append((last, now))
            last = now

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=1.0)

    def explains(self, start: float, end: float, slack_s: float = 0.02) -> bool:
        """True if a machine stall overlaps the gap [start, end] (± slack)."""
        return any(a - slack_s <= end and start <= b + slack_s for a, b in self.windows)


class BusProbe:
    """A test's own Zenoh peer: collect samples, query status, send commands."""

    def __init__(self):
        from robovie.bus.session import tool_session
        self.session = tool_session()
        self._subs = {}

    def listen(self, pattern: str):
        from robovie.bus.tools import subscribe_queue
        sub, q = subscribe_queue(self.session, pattern)
        self._subs[pattern] = (sub, q)
        return q

    def collect(self, pattern: str, n: int, timeout: float = 10.0, decode: bool = True) -> list:
        """The next ``n`` samples on ``pattern`` (decoded dicts with ``_key``/``_recv``)."""
        import queue as _queue
        from robovie import bus
        if pattern not in self._subs:
            self.listen(pattern)
        q = self._subs[pattern][1]
        out = []
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            try:
                key, payload, _zts, recv = q.get(timeout=0.05)
            except _queue.Empty:
                continue
            if decode:
                msg = bus.decode(key, payload)
                msg["_key"], msg["_recv"] = key, recv
                out.append(msg)
            else:
                out.append((key, payload, recv))
        if len(out) < n:
            raise AssertionError(f"only {len(out)} of {n} samples on {pattern} in {timeout} s")
        return out

    def drain(self, pattern: str) -> list[dict]:
        """Everything queued on ``pattern`` so far, without waiting: decoded dicts with
        ``_key``/``_recv``. ``pattern`` must be listened to already."""
        import queue as _queue
        from robovie import bus
        q = self._subs[pattern][1]
        out = []
        while True:
            try:
                key, payload, _zts, recv = q.get_nowait()
            except _queue.Empty:
                return out
            msg = bus.decode(key, payload)
            msg["_key"], msg["_recv"] = key, recv
            out.append(msg)

    def status(self, service: str, timeout: float = 1.0) -> dict | None:
        from robovie import bus
        from robovie.bus.tools import query_json
        r = query_json(self.session, bus.status_key(service), timeout_s=timeout)
        return r[0] if r else None

    def command(self, service: str, command: str, payload: dict | None = None, timeout: float = 2.0) -> dict:
        from robovie import bus
        from robovie.bus.tools import query_json
        r = query_json(self.session, bus.cmd_key(service, command), payload or {}, timeout_s=timeout)
        if not r:
            raise AssertionError(f"no reply to {service} {command}")
        return r[0]

    def publisher(self, key: str):
        from robovie.bus.tools import raw_publisher
        return raw_publisher(self.session, key)

    def close(self):
        self.session.close()


@pytest.fixture
def probe(port_base):
    p = BusProbe()
    yield p
    p.close()
