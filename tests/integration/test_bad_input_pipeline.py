"""Issue 16, first "done when": decodable bad input moves no motor. Into a running pipeline
(`robovie up`, the simulated robot standing on a 5° plane, real processes, real Zenoh) the
test injects for 10 s, each from a publisher of its own:

* IMU samples from the future (``t = now + 1e6 s``), on robovie/imu/raw;
* offsets computed at ``t = 0``, 30° on every joint, on robovie/offsets;
* a second publisher's IMU samples (plausible counts, the current time) with its own
  ``seq`` values, on robovie/imu/raw;
* offsets naming joints the robot does not have;
* wrong types (a string where counts go, on robovie/imu/raw and robovie/orient).

The corrector's offsets must stay where they were (each joint's median against the
baselines' over 10 s before and after, its magnitude never past theirs, so a machine pause
that dips the offsets toward zero for a moment changes nothing), and every
kind must be counted in `robovie status --json` by the services that read it; the second
publishers show there while they publish, and each is logged once as a warning.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from conftest import private_bus, wait_for
from robovie import bus

pytestmark = pytest.mark.integration
INJECT_S = 10.0
BASELINE_S = 10.0       # before and after the injection: the undisturbed pipeline on both sides
AFTER_GAP_S = 4.0
STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")


class Tape:
    """Every sample on robovie/offsets with the probe's receive time; decoded on demand
    (one key only: on a loaded 2-core machine the test's own subscriber costs the pipeline)."""

    def __init__(self, session):
        self.rows: list[tuple[float, str, bytes]] = []
        self.sub = session.declare_subscriber(
            bus.OFFSETS, lambda s: self.rows.append((time.time(), str(s.key_expr), s.payload.to_bytes())))

    def corrector_offsets(self, t0: float, t1: float) -> list[dict]:
        out = []
        for r, k, p in list(self.rows):
            if k != bus.OFFSETS or not t0 <= r <= t1:
                continue
            try:
                m = bus.decode(k, p)
            except bus.DecodeError:
                continue            # the unknown-joint injections
            if m.get("pub") == "corrector":
                out.append(m)
        return out


def _status_json() -> dict:
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "status", "--json", "--timeout", "3"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    return {d["service"]: d for d in json.loads(r.stdout)["status"]}


def _steady(msgs: list[dict]) -> dict[str, np.ndarray]:
    """Per joint, the offsets of the ticks where the corrector was active, unlimited and on a
    fresh orientation: a loaded machine's late inputs ramp the offsets down (the corrector's
    max_age_s), in the baseline as under injection, and are not what is compared."""
    ok = [m for m in msgs if m["active"] and m["reason"] == "" and m["t"] - m.get("orient_t", 0.0) < 0.05]
    joints = sorted({j for m in ok for j in m["offsets_deg"]})
    return {j: np.array([m["offsets_deg"].get(j, 0.0) for m in ok]) for j in joints}


def test_bad_inputs_for_10_s_move_no_offset_and_are_each_counted(tmp_path):
    with private_bus(tmp_path) as (procs, probe):
        up = procs.robovie("up", "up", "--sim-socket", str(tmp_path / "sim.sock"), "--walk", "standing",
                           "--scenario", "fixed:pitch_deg=-5", "--record-dir", str(tmp_path / "rec"),
                           "--status-every", "0")
        tape = Tape(probe.session)
        try:
            wait_for(lambda: all(probe.status(s, 0.5) for s in STAGES), 60, 0.3, "every service's status")

            def correcting():
                offs = tape.corrector_offsets(time.time() - 1.0, time.time())
                return len(offs) > 20 and all(m["active"] and max(map(abs, m["offsets_deg"].values())) > 1.0
                                              for m in offs[-20:])
            wait_for(correcting, 90, 0.3, "the corrector correcting on the 5° plane")
            time.sleep(2.0)   # the ramp-in over
            b0 = time.time()
            time.sleep(BASELINE_S)
            b1 = time.time()
            raw = probe.collect(bus.IMU_RAW, 1)[0]      # the bridge's: plausible counts to copy
            probe._subs.pop(bus.IMU_RAW)[0].undeclare()
            counts = {k: raw[k] for k in ("acc_x_counts", "acc_y_counts", "acc_z_counts",
                                          "gyro_x_counts", "gyro_y_counts", "pose_status")}
            puts = {k: probe.publisher(k) for k in (bus.IMU_RAW, bus.OFFSETS, bus.ORIENT)}
            ids = {name: os.urandom(8).hex() for name in ("inject-future", "inject-stale", "inject-foreign",
                                                            "inject-joints", "inject-types")}
            all30 = {j: 30.0 for j in bus.JOINT_NAMES}
            rng = np.random.default_rng(16)
            seqs = {name: 0 for name in ids}

            def head(name):
                seqs[name] += 1
                return {"v": bus.SCHEMA_VERSION, "seq": seqs[name], "pub": name, "pub_id": ids[name]}

            stop = threading.Event()
            sent = {name: 0 for name in ids}

            def inject():
                while not stop.is_set():
                    now = time.time()
                    puts[bus.IMU_RAW](bus.encode(bus.IMU_RAW, {**head("inject-future"), "t": now + 1e6, **counts}))
                    puts[bus.OFFSETS](bus.encode(bus.OFFSETS, {**head("inject-stale"), "t": 0.0, "offsets_deg": all30,
                                                               "active": True, "reason": ""}))
                    foreign = {**head("inject-foreign"), "t": now, **counts, "acc_x_counts": counts["acc_x_counts"] + 300}
                    foreign["seq"] = int(rng.integers(0, 2**62))      # its own seq values
                    puts[bus.IMU_RAW](bus.encode(bus.IMU_RAW, foreign))
                    # what the contract refuses to encode, packed by hand as a stray program would
                    puts[bus.OFFSETS](msgpack.packb({**head("inject-joints"), "t": now, "active": True, "reason": "",
                                                     "offsets_deg": {"tail": 30.0, "left_ankle_pitch": 30.0}}))
                    puts[bus.IMU_RAW](msgpack.packb({**head("inject-types"), "t": now, **counts, "acc_x_counts": "abc"}))
                    puts[bus.ORIENT](msgpack.packb({**head("inject-types"), "t": now, "quat_wxyz": [1.0, 0, 0, 0],
                                                    "roll_deg": "x", "pitch_deg": 0.0, "gyro_x_rad_s": 0.0,
                                                    "gyro_y_rad_s": 0.0, "quality": "ok"}))
                    for name in sent:
                        sent[name] += 1
                    stop.wait(0.1)        # ~10 Hz of each: 100 of every kind, and little load of our own

            th = threading.Thread(target=inject, daemon=True)
            i0 = time.time()
            th.start()
            time.sleep(INJECT_S * 0.7)
            during = _status_json()        # the second publishers show while they publish
            time.sleep(INJECT_S * 0.3)
            stop.set()
            th.join(5)
            i1 = time.time()
            time.sleep(1.0)
            after = _status_json()
            time.sleep(AFTER_GAP_S)        # the baseline again, once anything the injection did is over
            a0 = time.time()
            time.sleep(BASELINE_S)
            a1 = time.time()
            assert up.poll() is None, procs.log_of("up")[-3000:]
        finally:
            tape.sub.undeclare()

    # 1. the offsets stayed where they were. The baseline is the undisturbed pipeline before
    # AND after the injection: on a loaded machine its estimate drifts by a few tenths of a
    # degree over a minute (late inputs, ramps), which the two sides bracket; a bad input that
    # got through moves it by degrees (the issue: 9.9°; a foreign IMU stream fused: 45°).
    JOINT = "left_ankle_pitch"
    per_s: dict[int, list] = {}            # what happened, second by second (printed: a failure shows it)
    for m in tape.corrector_offsets(b0, a1):
        per_s.setdefault(int(m["t"] - b0), []).append(m["offsets_deg"].get(JOINT, 0.0))
    print(f"\n{JOINT} per second from the baseline's start (injection {i0 - b0:.1f}-{i1 - b0:.1f} s, baseline "
          f"again from {a0 - b0:.1f} s), median [min, max]: "
          + ", ".join(f"{k}: {np.median(v):.2f} [{min(v):.2f}, {max(v):.2f}]" for k, v in sorted(per_s.items())))
    print("drops by reason: " + "; ".join(f"{k} {v['drop_reasons']}" for k, v in sorted(after.items())))
    before, inj, later = (_steady(tape.corrector_offsets(x, y)) for x, y in ((b0, b1), (i0 + 0.2, i1), (a0, a1)))
    for w in (before, inj, later):
        assert w and min(len(v) for v in w.values()) >= 50, "too few steady corrector ticks to compare"
    moved = max(abs(v).max() for v in before.values())
    assert moved > 2.0                       # the 5° plane: the corrector has something to hold
    # Each joint's median under injection within 0.5° of the baselines' medians, and its
    # magnitude never past theirs: a bad input that got through pushes an offset by degrees
    # (or to the cap), or holds it away from its value for much of the 10 s. How far an
    # offset dips toward zero for a moment is not judged: the machine's pauses (~130 ms,
    # longer under a parallel suite) do that to the fresh, unlimited ticks too, before and
    # during the injection alike (bench/results/suite_time.md: 2.7° in a loaded run).
    shifts = {}
    for j in before:
        meds = (np.median(before[j]), np.median(later[j]))
        hi = max(np.percentile(np.abs(before[j]), 99), np.percentile(np.abs(later[j]), 99)) + 0.5
        m, p95 = np.median(inj[j]), np.percentile(np.abs(inj[j]), 95)
        shifts[j] = max(0.0, min(meds) - m, m - max(meds))
        assert shifts[j] < 0.5, (j, meds, m)
        assert p95 <= hi, (j, hi, p95)
    print(f"offsets held: max |offset| {moved:.2f} deg; largest median outside the baselines' "
          f"{max(shifts.values()):.3f} deg; sent {sent}")

    # 2. every kind counted in `robovie status --json`, by the services that read it
    def reasons(svc):
        return after[svc]["drop_reasons"]
    assert reasons("fusion").get("future", 0) >= 0.5 * sent["inject-future"]
    for svc in ("fusion", "slope-estimator", "corrector"):       # the readers of robovie/imu/raw
        assert reasons(svc).get("future", 0) > 0, (svc, reasons(svc))
        assert reasons(svc).get("second_publisher", 0) > 0, (svc, reasons(svc))
        assert reasons(svc).get("malformed", 0) > 0, (svc, reasons(svc))
    for svc in ("usb-bridge", "slope-estimator"):                # the readers of robovie/offsets
        assert reasons(svc).get("stale", 0) > 0, (svc, reasons(svc))
        assert reasons(svc).get("unknown_joint", 0) > 0, (svc, reasons(svc))
    flagged = after["recorder"]["extra"]["recorded_but_flagged"]  # the recorder keeps them, and counts
    assert flagged.get("future", 0) > 0 and flagged.get("stale", 0) > 0 and flagged.get("second_publisher", 0) > 0
    keys = after["recorder"]["extra"]["keys"]
    raw_pubs = {p["pub"]: p for p in keys[bus.IMU_RAW]["publishers"].values()}
    assert raw_pubs["usb-bridge"]["lost"] == 0 and raw_pubs["usb-bridge"]["gaps"] == 0   # foreign seq: not our loss
    assert raw_pubs["inject-foreign"]["gaps"] > 0                                         # ... but its own

    # 3. the second publishers, shown while they published, and warned about once each
    for svc in ("fusion", "corrector", "slope-estimator"):
        assert bus.IMU_RAW in during[svc]["second_publishers"], during[svc].get("second_publishers")
        pubs = {p["pub"] for p in during[svc]["inputs"][bus.IMU_RAW]["publishers"].values()}
        assert {"usb-bridge", "inject-foreign", "inject-future"} <= pubs
    assert bus.OFFSETS in during["usb-bridge"]["second_publishers"]
    log = procs.log_of("up")
    warned = [ln for ln in log.splitlines() if " fusion WARNING " in ln and "second publisher, inject-foreign" in ln]
    assert len(warned) == 1, warned
