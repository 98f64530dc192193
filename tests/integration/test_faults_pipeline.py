"""Issue 9 faults, on the whole pipeline (`robovie up`, the simulated robot walking uphill on
a 5° plane, shipped defaults), real processes on a real
Zenoh bus. Each test measures what was lost and how long recovery took, prints it, and
(with ROBOVIE_WRITE_RESULTS=1) the module writes bench/results/faults.md.

* each service SIGKILLed in turn mid-walk: the launcher restarts it; while the corrector's
  inputs are gone its offsets ramp to zero, and they resume after;
* the simulated robot unplugged mid-walk and plugged back;
* a stalled stage: the recorder SIGSTOPped (a subscriber of robovie/** that stops reading)
  — the others keep their rate and nothing blocks;
* the recorder's disk filled (a tmpfs the test mounts; needs root, skipped otherwise):
  the rest of the pipeline is unaffected, and the recorder records again once there is
  room. (The recorder's own full-disk behaviour — clear ENOSPC error, exit code 4, file
  readable up to the failure — is tests/integration/test_recorder_service.py.)
"""
from __future__ import annotations

import os
import signal
import contextlib
import subprocess
import sys
import time

import pytest

from conftest import REPO, private_bus, wait_for
from robovie import bus
pytestmark = pytest.mark.integration
RESULTS: list[tuple[str, str]] = []
RATES = {bus.IMU_RAW: 200.0, bus.ORIENT: 200.0, bus.SLOPE: 200.0, bus.OFFSETS: 50.0}
OUTPUT = {"usb-bridge": bus.IMU_RAW, "fusion": bus.ORIENT, "slope-estimator": bus.SLOPE,
          "corrector": bus.OFFSETS, "recorder": None}
STAGES = tuple(OUTPUT)


class Tape:
    """Everything on robovie/**, with the probe's receive time (decoded on demand)."""

    def __init__(self, session):
        self.rows: list[tuple[float, str, bytes]] = []
        self.sub = session.declare_subscriber(
            "robovie/**", lambda s: self.rows.append((time.time(), str(s.key_expr), s.payload.to_bytes())))

    def of(self, key: str, t0: float = 0.0, t1: float = float("inf")) -> list[tuple[float, dict]]:
        return [(r, bus.decode(k, p)) for r, k, p in list(self.rows) if k == key and t0 <= r <= t1]

    def rate(self, key: str, t0: float, t1: float) -> float:
        return len(self.of(key, t0, t1)) / (t1 - t0)

    def longest_gap(self, key: str, t0: float, t1: float) -> float:
        """The longest time in [t0, t1] with no sample on ``key`` (its edges included)."""
        r = [t0] + [x for x, _k, _p in list(self.rows) if _k == key and t0 <= x <= t1] + [t1]
        return max(b - a for a, b in zip(r, r[1:]))


# "Nobody blocks" is judged by the streams themselves, not their rates against a wall clock
# (the shared 2-core box sets the pace, and pauses every process ~130 ms at a time): a stage
# that blocked on a stalled subscriber would publish nothing for the rest of the stall; one
# that keeps going has no hole of a second. The rates before → during are recorded
# (bench/results/faults.md, ROBOVIE_WRITE_RESULTS=1), not judged.
MAX_GAP_S = 1.0


def _max_abs(msg: dict) -> float:
    return max((abs(v) for v in msg["offsets_deg"].values()), default=0.0)


def correcting(tape: Tape, since: float, ramped_in: bool = False) -> bool:
    """The corrector's last 5 ticks active and correcting (and, ``ramped_in``, not ramping in:
    its envelope at 1, so a ramp to zero after a fault is judged over the whole ramp_s)."""
    offs = tape.of(bus.OFFSETS, since)
    return len(offs) >= 5 and all(m["active"] and _max_abs(m) > 0.2
                                  and not (ramped_in and "ramping in" in m["reason"]) for _r, m in offs[-5:])


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    rec_dir = tmp / "rec"
    rec_dir.mkdir()
    mounted = False
    if os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128m", "tmpfs", str(rec_dir)],
                           capture_output=True, text=True)
        mounted = r.returncode == 0
    with contextlib.ExitStack() as stack:       # undone in reverse: processes stopped, then unmounted
        stack.callback(_write_results)
        if mounted:
            stack.callback(subprocess.run, ["umount", "-l", str(rec_dir)], check=False)
        procs, probe = stack.enter_context(private_bus(tmp))
        # uphill 5°, not flat: on flat ground the offsets are noise (median 0.09°, over 0.2° in 14 %
        # of the ticks), so "correcting" (5 ticks in a row over 0.2°) came and went by chance and
        # the fixture timed out in CI runs; on the plane the ankles alone take ~5°
        up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                                "--scenario", "fixed:pitch_deg=-5", "--record-dir", str(rec_dir),
                                "--status-every", "0"])
        tape = Tape(probe.session)
        stack.callback(tape.sub.undeclare)
        wait_for(lambda: all(probe.status(s, 0.5) for s in STAGES), 40, 0.2, "every service's status")
        wait_for(lambda: correcting(tape, time.time() - 1.0), 40, 0.2, "the corrector correcting mid-walk")
        yield dict(procs=procs, probe=probe, tape=tape, up=up, rec_dir=rec_dir, mounted=mounted)


def _write_results():
    if not RESULTS:
        return
    text = "\n".join(f"* **{what}**: {detail}" for what, detail in RESULTS)
    print("\nfault results:\n" + text)
    if os.environ.get("ROBOVIE_WRITE_RESULTS"):
        (REPO / "bench" / "results" / "faults.md").write_text(
            "# Faults on the whole pipeline (issue 9)\n\n"
            "`ROBOVIE_WRITE_RESULTS=1 .venv/bin/pytest tests/integration/test_faults_pipeline.py -s`: "
            "`robovie up` on the simulated robot (kinematic body, 5° uphill plane `fixed:pitch_deg=-5`, bridge 200 Hz, "
            f"shipped defaults), {time.strftime('%Y-%m-%d %H:%M')}, on the shared 2-core dev box (times "
            "include whatever else ran on it). *Outage*: the last sample before "
            "the fault to the first from the restarted/recovered publisher, at the test's own "
            "subscriber; *lost* = samples not published in that time at the nominal rate.\n\n"
            + text + "\n")


def record(what: str, detail: str) -> None:
    RESULTS.append((what, detail))
    print(f"\n{what}: {detail}")


def _outage(tape: Tape, key: str, t_fault: float) -> float:
    """Seconds of source time between the last sample before the fault and the first the
    new publisher sent. A restarted peer reaches our probe (which listens nowhere) only
    when the probe reconnects, so its first samples may be missed here; they are dated back
    from ``seq`` (which restarts at 0) at the new publisher's own measured rate."""
    last = tape.of(key, 0, t_fault)[-1][1]
    new = [m for _r, m in tape.of(key, t_fault) if m["seq"] < last["seq"]]
    if not new:
        raise AssertionError(f"{key}: no sample from a new publisher after the fault")
    a, b = new[0], new[-1]
    if a["seq"] == 0 or b["seq"] == a["seq"] or b["t"] <= a["t"]:
        return a["t"] - a["seq"] / RATES[key] - last["t"]
    rate = (b["seq"] - a["seq"]) / (b["t"] - a["t"])
    return a["t"] - a["seq"] / rate - last["t"]


INPUT_GONE = ("stale", "no orientation", "no slope", "not ready")


def _ramp_and_resume(tape: Tape, t_fault: float, probe) -> tuple[float, float]:
    """Judge the corrector's ramp to zero after a fault from its own offsets messages (their
    ``t``, ``active``, ``reason``, ``orient_t``: the corrector's clock, which a paused process
    cannot bend), and return the seconds (the test's clock, recorded, not judged) from the
    fault until the offsets are all back at zero, and until they are active and non-zero again.

    The ramp is the run of inactive ticks that ends in the first all-zero message after the
    fault, after the last active tick ``a``:
    * every tick of it is inactive because an input is stale or missing (not another reason);
    * the offsets only go down from its first tick (ramped, not held, not jumping back; the
      balance terms, which ``a`` may carry either way, are dropped on that first tick);
    * the envelope falls by elapsed time over ramp_s, so every tick before ramp_s after ``a``
      is still above zero and zero comes at ramp_s after it (at once if it was still ramping in;
      one tick of slack for the rate limit, or for a lost message);
    * when it is the orientation that went stale: ``a`` had an orientation within max_age_s,
      the next tick's was older than that (stale judged on the first tick past max_age_s).
    """
    st = probe.status("corrector")
    ramp_s, max_age_s = st["extra"]["params"]["ramp_s"], st["extra"]["params"]["max_age_s"]
    tick_s = 1.0 / st["config"]["stage"]["rate_hz"]
    rows = tape.of(bus.OFFSETS, t_fault - 2.0)
    i_z = next((i for i, (r, m) in enumerate(rows) if r >= t_fault and _max_abs(m) < 1e-3), None)
    assert i_z is not None, "the offsets never reached zero after the fault (held?)"
    i_a = max(i for i, (_r, m) in enumerate(rows[:i_z]) if m["active"])
    a, ramp, z = rows[i_a][1], [m for _r, m in rows[i_a + 1:i_z + 1]], rows[i_z][1]
    bad = [m["reason"] for m in ramp if m["active"] or not any(w in m["reason"] for w in INPUT_GONE)]
    assert not bad, f"offsets ramped to zero for another reason: {bad[:3]}"
    mx = [_max_abs(m) for m in ramp]      # from the first inactive tick (a's balance terms go at once)
    assert all(y <= x + 1e-6 for x, y in zip(mx, mx[1:])), f"offsets rose on the way down: {mx}"
    last_nonzero_t = ramp[-2]["t"] if len(ramp) > 1 else a["t"]
    shape = [(round(m["t"] - a["t"], 3), round(_max_abs(m), 3)) for m in [a] + ramp]
    assert last_nonzero_t - a["t"] < ramp_s + tick_s, (ramp_s, shape)
    if "ramping in" not in a["reason"]:          # envelope 1 at a: a ramp over ramp_s, not a drop
        assert z["t"] - a["t"] >= ramp_s - tick_s, (ramp_s, shape)
    first = ramp[0]
    if first["reason"].startswith("orientation stale") and "orient_t" in a and "orient_t" in first:
        assert a["t"] - a["orient_t"] <= max_age_s < first["t"] - first["orient_t"], (a, first)
    t_zero = rows[i_z][0]
    t_back = next(r for r, m in tape.of(bus.OFFSETS, t_zero) if r > t_zero and m["active"] and _max_abs(m) > 0.2)
    print(f"\n[corrector ramp] its clock: last active tick → zero {(z['t'] - a['t']) * 1e3:.0f} ms "
          f"(ramp_s {ramp_s * 1e3:.0f}{', from mid ramp-in' if 'ramping in' in a['reason'] else ''}), {len(ramp)} ticks, first reason {first['reason'][:60]!r}")
    return t_zero - t_fault, t_back - t_fault


@pytest.mark.parametrize("service", STAGES)
def test_kill_each_service_mid_walk_the_launcher_restarts_it(pipeline, service):
    probe, tape, up = pipeline["probe"], pipeline["tape"], pipeline["up"]
    wait_for(lambda: correcting(tape, time.time() - 1.0, ramped_in=True), 25, 0.2,
             "the corrector correcting (ramped in) before the kill")
    old = probe.status(service)
    watchdog0 = probe.status("usb-bridge")["extra"]["watchdog_ramps"]
    t_kill = time.time()
    os.kill(old["pid"], signal.SIGKILL)
    new = wait_for(lambda: (st := probe.status(service, 0.5)) and st["pid"] != old["pid"] and st,
                   25, 0.1, f"{service} restarted")
    t_status = time.time() - t_kill
    key = OUTPUT[service]
    if key is not None:
        last_seq = tape.of(key, 0, t_kill)[-1][1]["seq"]
        wait_for(lambda: any(m["seq"] < last_seq for _r, m in tape.of(key, t_kill)), 20, 0.1,
                 f"{service} publishing again")
        time.sleep(1.0)  # a second of the new publisher's samples, to date its first one
        outage = _outage(tape, key, t_kill)
        lost = f"{outage:.2f} s without {key} (≈ {max(0, round(outage * RATES[key]) - 1)} samples not published)"
    else:  # the recorder: it records again, into a new file
        wait_for(lambda: (st := probe.status("recorder", 0.5)) and st["state"] == "recording", 15, 0.1,
                 "the recorder recording again")
        outage = time.time() - t_kill
        n = sum(RATES.values()) + 50
        lost = f"{outage:.2f} s not recorded (≈ {round(outage * n)} samples on all keys), new file"
    detail = f"restarted (new pid answering) after {t_status:.2f} s; {lost}"
    if service in ("usb-bridge", "fusion", "slope-estimator"):  # the corrector's inputs gone
        wait_for(lambda: correcting(tape, t_kill), 30, 0.2, "the corrector correcting again")
        t_zero, t_back = _ramp_and_resume(tape, t_kill, probe)    # judged in the corrector's clock
        detail += f"; corrector offsets at zero {t_zero:.2f} s after the kill, correcting again after {t_back:.2f} s"
    if service == "corrector":  # no offsets at all: the bridge's watchdog ramps the robot's to zero
        wait_for(lambda: probe.status("usb-bridge")["extra"]["watchdog_ramps"] > watchdog0, 5, 0.1,
                 "the bridge's watchdog ramp")
        wait_for(lambda: correcting(tape, t_kill), 30, 0.2, "the restarted corrector correcting")
        detail += "; bridge watchdog ramped the robot's offsets to zero meanwhile"
    assert new["state"] not in ("failed", "stopping") and up.poll() is None
    record(f"kill -9 {service}", detail)


def test_unplug_the_robot_mid_walk_and_replug(pipeline):
    probe, tape = pipeline["probe"], pipeline["tape"]
    wait_for(lambda: correcting(tape, time.time() - 1.0, ramped_in=True), 25, 0.2, "the corrector correcting (ramped in)")
    assert probe.command("sim", "unplug")["ok"]
    t_unplug = time.time()
    wait_for(lambda: probe.status("usb-bridge")["state"] == "disconnected", 5, 0.05, "the bridge disconnected")
    t_seen = time.time() - t_unplug
    time.sleep(2.0)
    assert not tape.of(bus.IMU_RAW, t_unplug + 0.5), "imu/raw while unplugged"
    t_replug = time.time()
    assert probe.command("sim", "replug")["ok"]
    t_replug_done = time.time()
    wait_for(lambda: tape.of(bus.IMU_RAW, t_replug), 10, 0.02, "imu/raw again after the replug")
    t_data = tape.of(bus.IMU_RAW, t_replug)[0][0] - t_replug
    wait_for(lambda: correcting(tape, t_replug), 30, 0.2, "the corrector correcting again")
    t_zero, _ = _ramp_and_resume(tape, t_unplug, probe)       # judged in the corrector's clock
    t_back = next(r for r, m in tape.of(bus.OFFSETS, t_replug) if m["active"] and _max_abs(m) > 0.2) - t_replug
    raw = tape.of(bus.IMU_RAW, t_unplug - 1.0)
    gap = max(b[0] - a[0] for a, b in zip(raw, raw[1:]))
    # the bridge came back on its first retry after the replug, in its own clock (its record
    # of the connect attempts; test_bridge_sim judges the retry interval): it failed only
    # while the cable was out, and the attempt after the last failure brought the link up
    st = probe.status("usb-bridge")
    since = [x for x in st["extra"]["reconnect_attempts"] if x["t"] > t_unplug]
    assert since and [x["ok"] for x in since] == [False] * (len(since) - 1) + [True], since
    assert all(x["t"] < t_replug_done for x in since[:-1]), since
    record("unplug/replug the simulated robot",
           f"bridge reported `disconnected` {t_seen:.2f} s after the unplug; imu/raw gap {gap:.2f} s "
           f"(≈ {round(gap * 200)} reads lost, 2 s unplugged); data again {t_data:.2f} s after the replug; "
           f"corrector offsets at zero {t_zero:.2f} s after the unplug, correcting {t_back:.2f} s after the replug")


def test_a_stalled_subscriber_blocks_nobody(pipeline):
    probe, tape = pipeline["probe"], pipeline["tape"]
    wait_for(lambda: correcting(tape, time.time() - 1.0), 25, 0.2, "the corrector correcting")
    rec = probe.status("recorder")
    lost0 = sum(k.get("lost", 0) for k in rec["extra"]["keys"].values())
    drops0 = {s: probe.status(s)["counters"]["dropped"] for s in ("fusion", "slope-estimator", "corrector")}
    t0 = time.time()
    time.sleep(3.0)
    before = {k: tape.rate(k, t0, t0 + 3.0) for k in RATES}
    os.kill(rec["pid"], signal.SIGSTOP)
    try:
        t1 = time.time()
        lat = []
        for s in ("usb-bridge", "fusion", "corrector"):  # the others answer promptly
            a = time.time()
            assert probe.status(s, 1.0) is not None
            lat.append(time.time() - a)
        time.sleep(max(0.0, 5.0 - (time.time() - t1)))
        during = {k: tape.rate(k, t1 + 1.0, t1 + 5.0) for k in RATES}
        gaps = {k: tape.longest_gap(k, t1 + 1.0, t1 + 5.0) for k in RATES}
    finally:
        os.kill(rec["pid"], signal.SIGCONT)
    st = wait_for(lambda: probe.status("recorder", 1.0), 15, 0.2, "the recorder answering after SIGCONT")
    assert st["pid"] == rec["pid"], "the stalled recorder was restarted (it should only have been paused)"
    time.sleep(1.0)
    st = probe.status("recorder")
    lost = sum(k.get("lost", 0) for k in st["extra"]["keys"].values()) - lost0
    drops = {s: probe.status(s)["counters"]["dropped"] - drops0[s] for s in drops0}
    for k in RATES:      # every stream flowed through the stall, the recorder's own backlog aside
        assert gaps[k] < MAX_GAP_S and during[k] > 0, (k, before[k], during[k], gaps[k])
    assert all(d == 0 for d in drops.values()), drops
    record("recorder SIGSTOPped 5 s (a subscriber that stops reading)",
           "rates at another subscriber before → during: " +
           ", ".join(f"{k.split('robovie/')[1]} {before[k]:.0f} → {during[k]:.0f} Hz" for k in RATES) +
           f"; status replies {max(lat) * 1e3:.0f} ms at worst; no service dropped a sample; "
           f"the recorder counted {lost} lost after it resumed (its own backlog, nobody else's)")


def test_the_recorders_disk_fills_up_and_the_pipeline_does_not_care(pipeline):
    if not pipeline["mounted"]:
        pytest.skip("no small tmpfs for the recording directory (needs root and mount)")
    probe, tape, rec_dir, up = pipeline["probe"], pipeline["tape"], pipeline["rec_dir"], pipeline["up"]
    old = probe.status("recorder")
    filler = rec_dir / "filler.bin"
    log = lambda: pipeline["procs"].log_of("up")  # noqa: E731
    exits0 = log().count("recorder exited with code 4")
    time.sleep(3.0)
    before = {k: tape.rate(k, time.time() - 3.0, time.time()) for k in RATES}
    t0 = time.time()
    # unbuffered: the write that hits ENOSPC raises here, and close() has nothing left to flush
    with filler.open("wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass
    t_full = time.time()
    wait_for(lambda: log().count("recorder exited with code 4") > exits0, 20, 0.1,
             "the recorder stopping on the full disk (exit code 4)")
    t_stop = time.time() - t0
    time.sleep(2.0)
    t_during = time.time()
    during = {k: tape.rate(k, t_full, t_during) for k in RATES}  # the disk full (not the filling)
    gaps = {k: tape.longest_gap(k, t_full, t_during) for k in RATES}
    filler.unlink()
    t_free = time.time()
    wait_for(lambda: (st := probe.status("recorder", 0.5)) and st["pid"] != old["pid"]
             and st["state"] == "recording", 30, 0.2, "the recorder recording again after space was freed")
    t_back = time.time() - t_free
    for k in RATES:  # every stream flowed while the disk was full
        assert gaps[k] < MAX_GAP_S and during[k] > 0, (k, before[k], during[k], gaps[k])
    assert "ENOSPC" in pipeline["procs"].log_of("up") or "No space left" in pipeline["procs"].log_of("up")
    now = time.time()
    assert up.poll() is None and tape.longest_gap(bus.OFFSETS, now - 2.0, now) < MAX_GAP_S
    record("recorder's disk filled (tmpfs)",
           f"the recorder stopped {t_stop:.2f} s after the test started filling the disk ({t_full - t0:.2f} s to fill it; ENOSPC, exit 4; the launcher "
           f"restarts it with back-off); rates before → meanwhile " +
           ", ".join(f"{k.split('robovie/')[1]} {before[k]:.0f} → {during[k]:.0f} Hz" for k in RATES) +
           f"; recording again {t_back:.2f} s after space was freed")
