"""The usb-bridge service process against `robovie sim` (the simulated board process) on a
real Zenoh bus: the bridge's own pyusb code path over the sim's socket backend.

Board variables are read back through the sim's ``robovie/@cmd/sim/var`` command, so
what is checked is what the board holds, not what the bridge believes it wrote.
"""
from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from robovie import bus
from robovie.robot_model import load_robot_model
from conftest import wait_for

pytestmark = pytest.mark.integration

MODEL = load_robot_model()
JOINT = "left_ankle_pitch"
VAR = MODEL.offset_var_of(JOINT)
UNITS_PER_DEG = MODEL.joints[JOINT].servo_units_per_deg


def units(deg: float, joint: str = JOINT) -> int:
    return round(deg * MODEL.joints[joint].servo_units_per_deg)


def start_rig(procs, probe, tmp_path, *bridge_sets: str, sim_args: tuple = (), sock_name: str = "sim.sock"):
    """`robovie sim` + the usb-bridge service on our own socket; returns (sock, bridge
    process) once samples flow on robovie/imu/raw."""
    sock = str(tmp_path / sock_name)
    _sim, bridge = procs.sim_rig(sock, sim_args, [x for s in bridge_sets for x in ("--set", s)])
    probe.listen(bus.IMU_RAW)
    try:
        probe.collect(bus.IMU_RAW, 5, timeout=10)
    except AssertionError:
        raise AssertionError("no samples; bridge log:\n" + procs.log_of("usb-bridge")[-3000:]) from None
    return sock, bridge


def board_var(probe, index: int) -> int:
    r = probe.command("sim", "var", {"index": index})
    assert r["ok"], r
    return r["value"]


class OffsetsSender:
    def __init__(self, probe):
        self.put = probe.publisher(bus.OFFSETS)
        self.seq = 0

    def send(self, offsets: dict, t: float | None = None) -> float:
        t = time.time() if t is None else t
        self.put(bus.encode(bus.OFFSETS, dict(seq=self.seq, t=t, offsets_deg=offsets, active=True, reason="")))
        self.seq += 1
        return t


def send_until_written(sender: OffsetsSender, probe, offsets: dict, variables: dict, what: str,
                       timeout: float = 30.0) -> float:
    """Fresh ``offsets`` at the corrector's 50 Hz until every board variable in ``variables``
    (index → units) holds its value; returns the time of the first send. As in the pipeline:
    a single message that a machine pause makes older than offset_max_age_s before the bridge
    reads it is rightly never written, and one written is ramped away by the watchdog after
    offset_timeout_s. The timeout is a hang guard, not a speed limit
    (bench/pipeline_latency.py measures the latency)."""
    stop = threading.Event()

    def keep_sending():
        while not stop.is_set():
            sender.send(offsets)
            stop.wait(0.02)
    t0 = time.time()
    th = threading.Thread(target=keep_sending, daemon=True)
    th.start()
    try:
        wait_for(lambda: all(board_var(probe, i) == u for i, u in variables.items()), timeout, 0.005, what)
    finally:
        stop.set()
        th.join(2)
    return t0


def bridge_status(probe) -> dict:
    st = probe.status("usb-bridge")
    assert st is not None, "usb-bridge does not answer its status query"
    return st


# ----------------------------------------------------------------------------- rate

def schedule_runs(off: np.ndarray, width: float) -> list[np.ndarray]:
    """``off`` cut greedily into the fewest consecutive runs each spanning at most ``width``."""
    runs, start, lo, hi = [], 0, off[0], off[0]
    for i, x in enumerate(off):
        if max(hi, x) - min(lo, x) > width:
            runs.append(off[start:i])
            start, lo, hi = i, x, x
        lo, hi = min(lo, x), max(hi, x)
    return runs + [off[start:]]


def test_bridge_publishes_consecutive_samples_at_200_hz(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    st0 = bridge_status(probe)
    period = 1.0 / st0["config"]["bridge"]["rate_hz"]
    catchup = st0["config"]["runtime"]["max_catchup_ticks"]
    probe.drain(bus.IMU_RAW)
    msgs = probe.collect(bus.IMU_RAW, 1100, timeout=30)
    resyncs = bridge_status(probe)["counters"]["tick_resyncs"] - st0["counters"]["tick_resyncs"]
    seq = np.array([m["seq"] for m in msgs])
    assert np.all(np.diff(seq) == 1), f"seq gaps at {np.nonzero(np.diff(seq) != 1)[0][:5]}"
    t = np.array([m["t"] for m in msgs])
    dt_ms = np.diff(t) * 1e3
    # The loop's pacing, judged so that a stall cannot break it: the bridge reads on a fixed
    # schedule (rate_hz) and a stall only makes reads late; a read late by at most
    # max_catchup_ticks is caught up (the schedule holds), a later one starts a new schedule,
    # which the service counts (tick_resyncs). So each sample's t minus its place on the
    # schedule (seq × period) stays within one band per schedule: (max_catchup_ticks + 2)
    # periods of lateness (a read late by that much makes the next one start a new schedule)
    # plus 10 ms of reply time. A loop 1.5 % off rate_hz either way drifts
    # out of that band over these 5.5 s with no resync to explain it; one that runs fast drifts
    # earlier, which no stall can do. (The rate, its jitter and the machine's stalls as
    # numbers: bench/protocol_bridge_rate.py.)
    off = t - (seq - seq[0]) * period
    runs = schedule_runs(off, (catchup + 2) * period + 0.010)
    print(f"\n[rate] {len(msgs)} samples: by sample t {(len(t) - 1) / (t[-1] - t[0]):.2f} Hz (interval p50 "
          f"{np.percentile(dt_ms, 50):.2f} p99 {np.percentile(dt_ms, 99):.2f} max {dt_ms.max():.2f} ms); "
          f"{resyncs} schedule resyncs, {len(runs)} run(s) on schedule, lateness spread "
          f"{(off.max() - off.min()) * 1e3:.1f} ms")
    n_runs = len(runs)
    assert n_runs <= resyncs + 1, [(round(r.min() - off[0], 4), len(r)) for r in runs]
    mins = [r.min() for r in runs]
    assert all(b > a - 1e-3 for a, b in zip(mins, mins[1:])), "a schedule started earlier than the one before"
    assert np.all(dt_ms > 0)                             # read times only move forward
    assert all(m["source"] == "usb" for m in msgs)


# ----------------------------------------------------------------------------- offsets

def test_offset_reaches_the_board_variable(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    sender = OffsetsSender(probe)
    assert board_var(probe, VAR) == 0
    latencies = []
    for deg in (3.0, -2.0, 4.5):
        t0 = send_until_written(sender, probe, {JOINT: deg}, {VAR: units(deg)}, f"variable {VAR} = {units(deg)}")
        latencies.append(time.time() - t0)
        time.sleep(0.1)
    print(f"\n[offset latency] first publish → board variable seen: {[round(x * 1e3, 1) for x in latencies]} ms "
          f"(includes the var query round trip; bench/pipeline_latency.py measures it)")
    st = bridge_status(probe)
    # how many of the fresh ones a pause made stale before the bridge read them is the machine's
    assert st["extra"]["offsets_accepted"] >= 3


def test_stale_offsets_are_not_written_and_are_counted(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    sender = OffsetsSender(probe)
    max_age = bridge_status(probe)["config"]["bridge"]["offset_max_age_s"]
    for _ in range(5):
        sender.send({JOINT: 6.0}, t=time.time() - max_age - 0.3)
        time.sleep(0.02)
    st = wait_for(lambda: (s := bridge_status(probe))["extra"]["offsets_stale"] >= 5 and s, 3,
                  what="5 stale offsets counted")
    assert st["drop_reasons"].get("stale_offsets", 0) >= 5
    assert st["extra"]["offsets_accepted"] == 0
    time.sleep(0.1)                                   # several write slots later
    assert board_var(probe, VAR) == 0
    send_until_written(sender, probe, {JOINT: 1.0}, {VAR: units(1.0)}, "the fresh offset")   # fresh ones are written


def test_watchdog_ramps_the_offset_to_zero_after_offsets_stop(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    cfg = bridge_status(probe)["config"]["bridge"]
    timeout_s, ramp_s = cfg["offset_timeout_s"], cfg["offset_ramp_s"]
    sender = OffsetsSender(probe)
    deg = 8.0
    sent = []
    for _ in range(10):                                # a corrector publishing, then dying
        sent.append(sender.send({JOINT: deg}))
        time.sleep(0.02)
    wait_for(lambda: board_var(probe, VAR) == units(deg), 1, 0.005, "the offset written")
    writes0 = bridge_status(probe)["extra"]["core"]["writes"]
    full = units(deg)
    trace = []                                         # (query sent, reply back, board value)
    t_zero_seen = None
    while t_zero_seen is None or time.time() < t_zero_seen + 0.2:    # and a while after: it stays zero
        a = time.time()
        v = board_var(probe, VAR)
        trace.append((a, time.time(), v))
        if v == 0 and t_zero_seen is None:
            t_zero_seen = trace[-1][1]
        assert a < sent[-1] + timeout_s + ramp_s + 10, "the offset never reached zero"   # a hang guard
        time.sleep(0.005)
    st = bridge_status(probe)
    wd = st["extra"]["watchdog"]
    # Judged in the bridge's own clock (its status), so a pause of either process cannot break
    # it: the ramp runs from the newest offsets the bridge accepted (a pause may have made the
    # last ones stale before it read them); it held them on every cycle up to offset_timeout_s
    # after their t and started on the first cycle past it; it was above zero on every cycle
    # before offset_ramp_s and wrote zero on the first one after.
    assert wd is not None and wd["zero_t"] is not None, wd
    assert wd["offsets_t"] in sent, wd
    assert wd["held_t"] is None or wd["held_t"] - wd["offsets_t"] <= timeout_s, wd
    assert wd["start_t"] - wd["offsets_t"] > timeout_s, wd
    assert wd["ramping_t"] is not None, f"a step to zero, not a ramp: {wd}"
    assert wd["ramping_t"] - wd["start_t"] < ramp_s <= wd["zero_t"] - wd["start_t"], wd
    # the board: full until the ramp started (a read that came back before start_t was made
    # before it), then never increasing, down to zero and kept there
    v = np.array([x[2] for x in trace])
    assert np.all(v[[x[1] < wd["start_t"] for x in trace]] == full), trace
    assert np.all(np.diff(v) <= 0) and v[-1] == 0 and np.all(v[np.argmax(v == 0):] == 0), trace
    # a ramp, not a step: the bridge wrote the variable several times on the way down (it
    # writes a variable only when its value changes)
    ramp_writes = st["extra"]["core"]["writes"] - writes0
    assert ramp_writes >= 3, ramp_writes
    seen = [x for x in trace if 0 < x[2] < full]
    print(f"\n[watchdog] bridge clock: last offsets → ramp start {(wd['start_t'] - wd['offsets_t']) * 1e3:.0f} ms "
          f"(timeout {timeout_s * 1e3:.0f}), ramp → zero {(wd['zero_t'] - wd['start_t']) * 1e3:.0f} ms "
          f"(ramp {ramp_s * 1e3:.0f}), {ramp_writes} writes; board seen at {len(set(x[2] for x in seen))} "
          f"intermediate values, zero {(trace[np.argmax(v == 0)][1] - wd['offsets_t']) * 1e3:.0f} ms after the last offsets")
    assert st["extra"]["watchdog_ramps"] == 1


def test_sigterm_zeroes_every_offset_variable(procs, probe, tmp_path):
    _sock, bridge = start_rig(procs, probe, tmp_path)
    sender = OffsetsSender(probe)
    offsets = {name: 2.0 + 0.5 * i for i, name in enumerate(MODEL.joints)}
    offsets = {n: MODEL.clamp_deg(n, v) for n, v in offsets.items()}
    variables = {MODEL.offset_var_of(n): units(v, n) for n, v in offsets.items()}
    send_until_written(sender, probe, offsets, variables, "every offset written")
    sender.send(offsets)                               # fresh, so no watchdog ramp is under way
    os.killpg(bridge.pid, signal.SIGTERM)
    assert bridge.wait(timeout=5) == 0
    assert all(board_var(probe, i) == 0 for i in variables), {i: board_var(probe, i) for i in variables}
    assert "offsets zeroed on exit: True" in procs.log_of("usb-bridge")


# ----------------------------------------------------------------------------- unplug

def unplug_for(probe, seconds: float, while_out=None) -> tuple[float, float, float, float]:
    """Pull the simulated cable for ``seconds``; returns the times (unplug sent, unplug
    acknowledged, replug sent, replug acknowledged). ``while_out()`` runs once the bridge
    reports disconnected."""
    t_unplug = time.time()
    assert probe.command("sim", "unplug")["plugged"] is False
    t_unplugged = time.time()
    wait_for(lambda: bridge_status(probe)["state"] == "disconnected", 3, what="bridge reports disconnected")
    if while_out is not None:
        while_out()
    time.sleep(max(0.0, seconds - (time.time() - t_unplugged)))
    st = bridge_status(probe)
    assert st["state"] == "disconnected" and st["extra"]["connected"] is False, st["state"]
    t_replug = time.time()
    assert probe.command("sim", "replug")["plugged"] is True
    return t_unplug, t_unplugged, t_replug, time.time()


def test_unplug_replug_cycle(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    retry_s = bridge_status(probe)["config"]["bridge"]["reconnect_interval_s"]
    probe.drain(bus.IMU_RAW)
    time.sleep(0.3)
    t_unplug, t_unplugged, t_replug, t_replugged = unplug_for(probe, 1.5)
    wait_for(lambda: bridge_status(probe)["state"] == "running", retry_s + 2, what="bridge running again")
    time.sleep(0.3)
    msgs = probe.drain(bus.IMU_RAW)
    t = np.array([m["t"] for m in msgs])
    before, after = t[t < t_unplugged], t[t > t_unplugged]
    assert len(before) > 20 and len(after) > 20
    # nothing was read while the cable was out: at most the one read in flight as the unplug
    # was acknowledged (the bridge reads one at a time; a sample's t is when its reply came back)
    assert np.count_nonzero((t > t_unplugged) & (t < t_replug)) <= 1, t[(t > t_unplugged) & (t < t_replug)]
    gap = after[0] - before[-1]
    unplugged = t_replugged - t_unplug
    st = bridge_status(probe)
    since = [a for a in st["extra"]["reconnect_attempts"] if a["t"] > t_unplug]
    print(f"\n[unplug] cable out {unplugged * 1e3:.0f} ms, sample gap {gap * 1e3:.0f} ms "
          f"(first sample {(after[0] - t_replugged) * 1e3:.0f} ms after replug; retry every {retry_s} s); attempts "
          + ", ".join(f"{(a['t'] - t_unplug) * 1e3:.0f} ms {'ok' if a['ok'] else 'failed'}" for a in since))
    # The bridge retries the link every reconnect_interval_s and comes back on the first retry
    # after the replug, judged in its own clock (its record of the attempts), which a pause
    # cannot break: it failed only while the cable was out (an attempt is dated before its
    # connect; the replug lands between the command and its reply), the attempt after the
    # last failure brought the link up, and
    # every retry waited reconnect_interval_s and came on the first cycle it was due (the
    # cycle before it was not yet due). A bridge that waited for anything else, or retried
    # more slowly, fails one of these.
    assert len(since) >= 2 and [a["ok"] for a in since] == [False] * (len(since) - 1) + [True], since
    assert all(a["t"] < t_replugged for a in since[:-1]), since
    assert all(a["waited_s"] >= retry_s for a in since), since
    assert all(a["waited_s"] - a["cycle_gap_s"] < retry_s for a in since[1:]), since
    assert np.all(np.diff([m["seq"] for m in msgs]) == 1)   # seq counts publications: no hole
    assert st["extra"]["link"]["connects"] == 2 and st["extra"]["disconnected_cycles"] > 0
    sender = OffsetsSender(probe)                      # a fresh offset after replug is written
    send_until_written(sender, probe, {JOINT: 1.5}, {VAR: units(1.5)}, "the fresh offset")


def test_offset_sent_while_unplugged_is_never_written(procs, probe, tmp_path):
    start_rig(procs, probe, tmp_path)
    retry_s = bridge_status(probe)["config"]["bridge"]["reconnect_interval_s"]
    sender = OffsetsSender(probe)

    def send_while_out():
        for _ in range(10):
            sender.send({JOINT: 5.0})
            time.sleep(0.03)

    assert board_var(probe, VAR) == 0
    _, _, _, t_replugged = unplug_for(probe, 1.0, send_while_out)
    wait_for(lambda: bridge_status(probe)["state"] == "running", retry_s + 2, what="bridge running again")
    trace = []
    while time.time() < t_replugged + 1.2 + retry_s:      # past the watchdog's timeout + ramp
        trace.append(board_var(probe, VAR))
        time.sleep(0.01)
    assert set(trace) == {0}, f"offset sent while unplugged was written after replug: {sorted(set(trace))}"


# ----------------------------------------------------------------------------- accelerometer

def test_accelerometer_through_the_bridge_points_as_the_truth_on_a_10_deg_plane(procs, probe, tmp_path):
    from robovie.frames import quat_to_matrix
    from robovie.sim.config import load_board_config
    from robovie.sim.imu_model import ImuQuirks, Vsix001Model, accel_counts_to_torso_g
    cfg = load_board_config()
    calib = Vsix001Model(cfg["imu"], np.random.default_rng(0), ImuQuirks.all_off()).nominal_calibration()
    for scenario in ("fixed:pitch_deg=10", "fixed:roll_deg=10"):
        start_rig(procs, probe, tmp_path, sock_name=f"sim-{scenario[6:11]}.sock", sim_args=("--scenario", scenario, "--walk", "standing",
                                                    "--set", 'sim.imu_quirks_off=["all"]'))
        truth = probe.collect(bus.SIM_TRUTH, 3, timeout=5)[-1]
        msgs = probe.collect(bus.IMU_RAW, 50, timeout=5)
        counts = np.array([[m["acc_x_counts"], m["acc_y_counts"], m["acc_z_counts"]] for m in msgs])
        assert np.all(counts == counts[0])             # quirks off: no noise, no dropouts
        g_torso = accel_counts_to_torso_g(counts.mean(axis=0), calib, cfg["imu"]["axes_in_torso"])
        up_torso = quat_to_matrix(truth["torso_quat_wxyz"]).T @ [0.0, 0.0, 1.0]
        err_deg = math.degrees(math.acos(min(1.0, float(np.dot(g_torso, up_torso) / np.linalg.norm(g_torso)))))
        tilt = truth["plane_pitch_deg"] if "pitch" in scenario else truth["plane_roll_deg"]
        print(f"\n[accel] {scenario}: truth tilt {tilt:.3f}°, accel vs truth up {err_deg:.4f}°")
        assert abs(tilt - 10.0) < 1e-6
        assert abs(max(abs(truth["torso_pitch_deg"]), abs(truth["torso_roll_deg"])) - 10.0) < 0.5
        assert err_deg < 0.1
        procs.stop_all()
        procs.procs.clear()
        probe._subs.pop(bus.IMU_RAW)[0].undeclare()
        probe._subs.pop(bus.SIM_TRUTH)[0].undeclare()
