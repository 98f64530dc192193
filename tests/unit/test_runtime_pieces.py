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
    held = socket.socket()
    for base in range(20000, 32768, 16):  # the first base whose own port we can hold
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
    assert m.rate(200.0) == 0.0


def test_hz_stats_counts_gaps_and_restarts():
    h = HzStats()
    for i, seq in enumerate([0, 1, 2, 5, 6, 0, 1]):
        h.add(i * 0.01, seq)
    s = h.summary()
    assert (s["gaps"], s["lost"], s["restarts"], s["count"]) == (1, 2, 1, 7)
    assert abs(s["rate_hz"] - 100.0) < 1e-6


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
