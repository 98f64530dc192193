"""Pure pieces of the runtime and tools: Zenoh endpoint derivation, rate-limited logging,
rate meter, hz statistics, and the launcher's restart policy on real child processes."""
import json
import logging
import sys
import time

from robovie.cli.bus_tools import HzStats
from robovie.config import common_defaults
from robovie.cli.up import Child, Launcher
from robovie.bus.metrics import RateLimitedLog, RateMeter
from robovie.bus.session import free_port_base, zenoh_config
def _endpoints(cfg):
    return json.loads(cfg.get_json("listen/endpoints")), json.loads(cfg.get_json("connect/endpoints"))


def test_peer_mode_listens_on_own_slot_and_connects_to_the_others(monkeypatch):
    monkeypatch.setenv("ROBOVIE_ZENOH_PORT_BASE", "30000")
    z = common_defaults()["zenoh"]
    listen, connect = _endpoints(zenoh_config(z, "fusion"))
    assert listen == [f"tcp/127.0.0.1:{30000 + z['slots']['fusion']}"]
    assert f"tcp/127.0.0.1:{30000 + z['slots']['fusion']}" not in connect
    assert len(connect) == len(z["slots"]) - 1
    assert json.loads(zenoh_config(z, "fusion").get_json("scouting/multicast/enabled")) is False
    tool_listen, tool_connect = _endpoints(zenoh_config(z, None))
    assert tool_listen == [] and len(tool_connect) == len(z["slots"])


def test_free_port_base_skips_a_range_whose_base_port_is_taken(monkeypatch):
    """The base port itself is the secure router's (router_slot 0): a range whose base port
    is held is not handed out, and no range reaches into the kernel's ephemeral ports."""
    import random
    import socket
    assert common_defaults()["zenoh"]["router_slot"] == 0
    def free(port):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
                return True
            except OSError:
                return False
    held = socket.socket()
    # the first base whose own port we can hold and whose next range is free now (the suite's
    # other worker runs pipelines on ports of this span: a taken next range made a third pick)
    for base in range(20000, 32768 - 32, 16):
        if not all(free(p) for p in range(base + 16, base + 32)):
            continue
        try:
            held.bind(("127.0.0.1", base))
            break
        except OSError:
            continue
    held.listen()
    asked, picks = [], iter([base, base + 16])

    def randrange(lo, hi, step):
        asked.append((lo, hi, step))
        return next(picks)
    monkeypatch.setattr(random, "randrange", randrange)
    try:
        got = free_port_base()
    finally:
        held.close()
    assert got == base + 16 and len(asked) == 2
    lo, hi, step = asked[0]
    assert step == 16 and lo >= 1024 and hi - 1 + step <= 32768


def test_explicit_endpoints_replace_derived_ones():
    z = dict(common_defaults()["zenoh"], mode="client", connect=["tcp/10.0.0.2:7447"])
    listen, connect = _endpoints(zenoh_config(z, "fusion"))
    assert connect == ["tcp/10.0.0.2:7447"] and listen == []


def test_rate_limited_log_suppresses_and_reports(caplog):
    lg = logging.getLogger("t.rl")
    rl = RateLimitedLog(lg, period_s=60.0)
    with caplog.at_level(logging.WARNING, "t.rl"):
        for _ in range(5):
            rl(logging.WARNING, "nan", "bad sample")
        rl(logging.WARNING, "other", "another reason")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["bad sample", "another reason"]
    rl._last["nan"] = -1e9  # period elapsed
    with caplog.at_level(logging.WARNING, "t.rl"):
        rl(logging.WARNING, "nan", "bad sample")
    assert caplog.records[-1].getMessage() == "bad sample (+4 similar suppressed)"


def test_rate_meter():
    m = RateMeter(window_s=1.0)
    for i in range(101):
        m.mark(100.0 + i * 0.005)
    assert abs(m.rate(100.5) - 200.0) < 1e-6
    assert abs(m.rate(100.503) - 200.0) < 1e-6          # between two marks of a steady stream
    assert m.rate(200.0) == 0.0


def test_rate_meter_a_burst_is_not_a_fast_stream():
    """Two events 1.7 ms apart (a readiness flap) read 572 Hz on the health line (issue 16)."""
    m = RateMeter(window_s=2.0)
    m.mark(50.0)
    m.mark(50.0017)
    assert m.rate(51.0) < 1.1          # two events over the last second, not 572 Hz
    m2 = RateMeter(window_s=2.0)        # a 200 Hz stream that stopped 1 s ago: its average over the window
    for i in range(400):
        m2.mark(10.0 + i * 0.005)
    assert 90 < m2.rate(13.0) < 110


def test_hz_stats_counts_gaps_and_restarts():
    h = HzStats()
    for i, seq in enumerate([0, 1, 2, 5, 6, 0, 1]):
        h.add(i * 0.01, seq)
    s = h.summary()
    assert (s["gaps"], s["lost"], s["restarts"], s["count"]) == (1, 2, 1, 7)
    assert abs(s["rate_hz"] - 100.0) < 1e-6


def test_hz_stats_counts_seq_per_publisher():
    """A second publisher's own seq values interleaved with the first's are a second stream,
    not gaps of billions (issue 16); a new id under the same name is a restart."""
    h = HzStats()
    for i in range(100):
        h.add(i * 0.005, i, "a" * 16, "usb-bridge")
        h.add(i * 0.005 + 0.001, 140000959103 + i, "b" * 16, "intruder")
    h.add(0.6, 0, "c" * 16, "usb-bridge")
    s = h.summary()
    assert (s["gaps"], s["lost"], s["restarts"], s["publishers"]) == (0, 0, 1, 3)


def test_launcher_restarts_a_crashing_child_with_backoff(tmp_path):
    marker = tmp_path / "runs"
    code = f"open({str(marker)!r}, 'a').write('x'); import sys; sys.exit(3)"
    c = Child("crashy", [sys.executable, "-c", code], env=None)
    ok = Child("steady", [sys.executable, "-c", "import time; time.sleep(30)"], env=None)
    out = open(tmp_path / "launcher.log", "w")
    la = Launcher([c, ok], backoff_s=0.1, backoff_max_s=0.4, out=out)
    la.start_all()
    steady_pid = ok.pid
    deadline = time.monotonic() + 15  # generous: a loaded CI machine starts Python slowly
    while time.monotonic() < deadline and c.restarts < 3:
        la.poll()
        time.sleep(0.02)
    la.stop_all(grace_s=2)
    out.close()
    text = (tmp_path / "launcher.log").read_text()
    assert c.restarts >= 3 and c.last_exit == 3
    assert "restarting in 0.1 s" in text and "restarting in 0.2 s" in text and "restarting in 0.4 s" in text
    assert ok.pid == steady_pid and ok.restarts == 0
    assert len(marker.read_text()) >= 3  # the last restart may not have run its line yet


def test_free_port_base_draws_from_robovie_free_ports(monkeypatch):
    """One pytest-xdist worker's share (tests/conftest.py sets it): every base and its whole
    range inside LOW-HIGH, so two workers' shares never meet."""
    from conftest import _worker_port_share
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    shares = []
    for w in ("gw0", "gw1"):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", w)
        lo, hi = map(int, _worker_port_share().split("-"))
        shares.append((lo, hi))
        monkeypatch.setenv("ROBOVIE_FREE_PORTS", f"{lo}-{hi}")
        for _ in range(20):
            base = free_port_base()
            assert lo <= base and base + 16 <= hi and (base - lo) % 16 == 0
    (lo0, hi0), (lo1, hi1) = shares
    assert hi0 <= lo1 and lo0 >= 20000 and hi1 <= 32768
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "1")
    assert _worker_port_share() is None                  # one process: the whole range


def test_follow_launcher_knows_whether_its_launcher_is_still_there():
    """Run in a child (prctl changes the calling process): with the launcher's pid its parent's,
    it follows it (True); with another pid the launcher is already gone (False); without the
    variable (compose, a service started by hand) nothing is followed (True)."""
    import os
    import subprocess
    from robovie.bus.service import LAUNCHER_PID_ENV
    code = "from robovie.bus.service import follow_launcher; print(follow_launcher())"

    def ask(pid):
        env = {k: v for k, v in os.environ.items() if k != LAUNCHER_PID_ENV}
        if pid is not None:
            env[LAUNCHER_PID_ENV] = str(pid)
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              timeout=60).stdout.strip()
    assert ask(os.getpid()) == "True"
    assert ask(os.getpid() + 100000) == "False"
    assert ask(None) == "True"


def test_stop_wakes_the_loop_with_an_item_and_the_loop_skips_it():
    """stop() (the SIGTERM handler) puts a wake-up item into the service loop's queue: run as a
    handler inside the loop's SimpleQueue.get(timeout), CPython 3.11 can go on waiting with a
    negative timeout, i.e. forever, when no sample comes (an idle service never stopped). The
    item ends that wait; dispatching it does nothing."""
    from robovie import bus
    from robovie.bus.service import Service
    named = bus.identity()[0]
    try:
        svc = Service("corrector", None, "")   # (names this process as a publisher: restored below)
        svc.stop()
        assert svc._queue.get_nowait() is None and svc._queue.empty()
        svc.stop()                             # a second request: no second item
        assert svc._queue.empty()
        svc._dispatch(None)                    # skipped: nothing counted
        assert svc.counters["received"] == 0
    finally:
        bus.identify(named)
