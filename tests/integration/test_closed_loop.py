"""Issues 5 and 6 acceptance, standing: the whole closed loop as separate processes on a real
Zenoh bus — `robovie sim` (kinematic body, every IMU quirk on, erect pose held) → usb-bridge
→ fusion → slope-estimator → corrector → usb-bridge → the board's offset variables.

One pipeline serves the module; the plane under the robot changes through the sim's
``scenario`` command, and the corrector is switched off/on through its own commands.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from conftest import wait_for
from robovie import bus
from robovie.frames import inclination_rad
from robovie.robot_model import load_robot_model

pytestmark = pytest.mark.integration
MODEL = load_robot_model()


class Loop:
    """Handles of one running pipeline: queues of truth/slope/offsets, commands."""

    def __init__(self, procs, probe, tmp, walk: str, scenario: str, sim_sets=(), slope_sets=(), corr_sets=(),
                 listen=(bus.SIM_TRUTH, bus.SLOPE, bus.OFFSETS)):
        self.procs, self.probe = procs, probe
        sock = str(tmp / "sim.sock")
        w = f'walk.name="{walk}"'
        sim_walk = [] if walk == "default" else ["--set", f'sim.walk="{walk}"']
        procs.sim_rig(sock, ("--scenario", scenario, *sim_walk, *[x for s in sim_sets for x in ("--set", s)]))
        self.start_fusion()
        procs.service("slope-estimator", "--set", w, *[x for s in slope_sets for x in ("--set", s)])
        procs.service("corrector", "--set", w, *[x for s in corr_sets for x in ("--set", s)])
        for k in listen:     # only what the tests read: the probe shares the 2 cores too
            probe.listen(k)
        wait_for(lambda: all(probe.status(s, 0.5) for s in ("sim", "usb-bridge", "fusion", "slope-estimator",
                                                           "corrector")), 30, 0.2, "every process's status")

    def start_fusion(self):
        return self.procs.service("fusion")

    def drain(self, key) -> list[dict]:
        return self.probe.drain(key)

    def record(self, seconds: float, keys=(bus.SIM_TRUTH, bus.SLOPE, bus.OFFSETS)) -> dict:
        """Drain first, then everything on ``keys`` for ``seconds``."""
        for k in keys:
            self.drain(k)
        time.sleep(seconds)
        return {k: self.drain(k) for k in keys}

    def scenario(self, spec: str, ramp_s: float = 0.0) -> None:
        """The plane to ``spec``: at once, or tilted there smoothly over ``ramp_s``."""
        r = self.probe.command("sim", "scenario", {"scenario": spec, "ramp_s": ramp_s})
        assert r["ok"], r

    def corrector(self, on: bool) -> None:
        assert self.probe.command("corrector", "on" if on else "off")["ok"]

    def wait_ready(self, timeout=20.0):
        wait_for(lambda: any(m["ready"] for m in self.drain(bus.SLOPE)), timeout, 0.1, "slope ready")

    def board_offsets_deg(self, names=None) -> dict:
        out = {}
        for n, j in MODEL.joints.items():
            if names is not None and n not in names:
                continue
            r = self.probe.command("sim", "var", {"index": j.offset_var})
            out[n] = r["value"] / j.servo_units_per_deg
        return out


def incl_deg(truth_msg) -> float:
    return math.degrees(inclination_rad(truth_msg["torso_quat_wxyz"]))


def settle_time(truth: list[dict], t0: float, limit_deg: float) -> float | None:
    """Seconds after t0 from which the torso stays within ``limit_deg`` of vertical."""
    last_bad = None
    for m in truth:
        if m["t"] >= t0 and incl_deg(m) >= limit_deg:
            last_bad = m["t"]
    if truth and truth[-1]["t"] - (last_bad or t0) < 0.5:
        return None          # still out at the end of the record
    return 0.0 if last_bad is None else last_bad - t0


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    from conftest import private_bus
    tmp = tmp_path_factory.mktemp("closed_loop")
    with private_bus(tmp) as (procs, probe):
        # the corrector starts switched off: no offsets while fusion and the slope initialise
        lp = Loop(procs, probe, tmp, "standing", "flat", corr_sets=("stage.enabled=false", *JUDGE_CONTROL))
        lp.wait_ready()
        yield lp


PLANES = [("pitch", 5.0), ("pitch", -5.0), ("pitch", 10.0), ("pitch", -10.0),
          ("roll", 5.0), ("roll", -5.0), ("roll", 10.0), ("roll", -10.0)]
TILTS = [(10.0, 0.0), (0.0, 10.0), (10.0, 10.0), (0.0, -20.0)]     # issue 6: (pitch, roll)
TILT_S = 1.0       # the plane moves to each new tilt over this long (smoothstep)
WITHOUT_S = 3.4    # from the start of the tilt: the tilt, then the estimate converging on the still plane
WITH_S = 4.0       # corrections on: the torso settles (≤ 3 s) and the estimate with it


# These tests judge the control settling, not the staleness safety (its 100 ms max_age_s and
# the ramp to zero are test_closed_loop_walk's test_killing_fusion_...): the shared VM pauses a
# process for up to ~130 ms, which on the shipped 100 ms would start that ramp mid-visit and
# make the result the machine's. So here an input is stale only after 0.5 s.
JUDGE_CONTROL = ("safety.max_age_s=0.5",)


def corrector_off_and_zero(loop) -> None:
    loop.corrector(False)
    wait_for(lambda: (m := loop.drain(bus.OFFSETS)) and max_offset(m[-1]) < 1e-9, 5, 0.1,
             "offsets ramped to zero")


def _stale_ticks(rec) -> list[float]:
    """Times of the offsets ticks, from the corrector going active, whose inputs were stale."""
    off = rec[bus.OFFSETS]
    t_active = next((m["t"] for m in off if m["active"]), None)
    return [] if t_active is None else [m["t"] for m in off if m["t"] >= t_active and "stale" in m["reason"]]


def _as_tilt(axis, deg):
    return (deg, 0.0) if axis == "pitch" else (0.0, deg)


def max_offset(m) -> float:
    return max(abs(v) for v in m["offsets_deg"].values())


@pytest.fixture(scope="module")
def sweep(loop):
    """One visit per plane, the way a robot meets one: the corrector off, the plane tilts
    to the new angle (smoothly over TILT_S, as by hand), the robot stands still on it while
    fusion and the slope estimate converge (issue 5 without corrections), then the
    corrector goes on and straightens the torso (issue 6; issue 5 with corrections).

    Why not a step of the plane (the first version of these tests): the kinematic torso
    then turns within one 4 ms body step (≈ 2500°/s), an angular-acceleration doublet far
    past the VS-IX001's ±10000°/s² that the ADC clips, so fusion's integrated rate and
    gyro-bias state are wrong afterwards. Its orientation re-converges on the accelerometer
    within ~3 s, but measured in processes its estimate then lagged the torso by 2–2.5°
    while the corrector moved it (slope estimate overshooting to 12.6° on a 10° plane, the
    torso to −2.2°), and a step under an active corrector (pitch −10° → roll 5°) made
    fusion diverge to a 90° "fall". The in-process loop, which starts on the plane, never
    saw either. A real plane does not step.
    """
    out = {}
    for tilt in [_as_tilt(a, d) for a, d in PLANES] + [t for t in TILTS if t not in
                                                         [_as_tilt(a, d) for a, d in PLANES]]:
        pitch, roll = tilt
        corrector_off_and_zero(loop)
        loop.scenario(f"fixed:pitch_deg={pitch},roll_deg={roll}", ramp_s=TILT_S)
        without = loop.record(WITHOUT_S)
        loop.corrector(True)
        t_on = time.time()
        with_ = loop.record(WITH_S)
        last = with_[bus.OFFSETS][-1]["offsets_deg"] if with_[bus.OFFSETS] else {}
        # the board's variable of the largest offset, and what was sent around the read
        # (the offsets keep moving a little while the corrector holds the torso)
        big = max(last, key=lambda n: abs(last[n])) if last else None
        board = loop.board_offsets_deg([big]) if big else {}
        around = with_[bus.OFFSETS][-25:] + loop.drain(bus.OFFSETS)
        out[tilt] = {"without": without, "with": with_, "t_on": t_on,
                     "last_sent": last, "big": big,
                     "board": board, "sent_around_read": [m["offsets_deg"].get(big, 0.0) for m in around]}
    loop.corrector(False)
    out["bridge"] = loop.probe.status("usb-bridge")
    if os.environ.get("ROBOVIE_TEST_DUMP"):          # the raw records, for a closer look
        import pickle
        with open(os.environ["ROBOVIE_TEST_DUMP"], "wb") as f:
            pickle.dump(out, f)
    return out


def on_plane(rec: dict, tilt) -> dict:
    """The record's samples from when the truth shows the plane at ``tilt`` (pitch, roll)."""
    tr = rec[bus.SIM_TRUTH]
    first = next(m["t"] for m in tr if abs(m["plane_pitch_deg"] - tilt[0]) < 1e-6
                 and abs(m["plane_roll_deg"] - tilt[1]) < 1e-6)
    return {k: [m for m in v if m["t"] >= first] for k, v in rec.items()}


def slope_error(rec: dict, tilt, last_s: float) -> tuple[float, float]:
    """|mean error| (pitch, roll) of the ready slope samples in the record's last ``last_s``."""
    rec = on_plane(rec, tilt)
    t_end = rec[bus.SLOPE][-1]["t"]
    s = [m for m in rec[bus.SLOPE] if m["ready"] and m["t"] >= t_end - last_s]
    assert s, "no ready slope samples"
    ep = np.array([m["slope_pitch_deg"] - tilt[0] for m in s])
    er = np.array([m["slope_roll_deg"] - tilt[1] for m in s])
    return abs(float(ep.mean())), abs(float(er.mean()))


def test_slope_settles_within_half_a_degree_standing_without_corrections(sweep):
    """Issue 5: fixed planes of ±5° and ±10° in pitch and roll, corrector off."""
    worst = []
    for axis, deg in PLANES:
        tilt = _as_tilt(axis, deg)
        rec = sweep[tilt]["without"]
        assert rec[bus.SIM_TRUTH][-1][f"plane_{axis}_deg"] == deg   # the plane did change
        assert not any(m["active"] for m in rec[bus.OFFSETS])
        worst.append((axis, deg, *(round(e, 2) for e in slope_error(rec, tilt, 0.5))))
    print("without corrections |mean error| (axis, deg, pitch, roll):", worst)
    assert all(max(mp, mr) < 0.5 for _a, _d, mp, mr in worst), worst


def test_slope_settles_within_half_a_degree_standing_with_corrections(sweep):
    """Issue 5: the same planes with the corrector straightening the torso: the FK of the
    offsets in force must keep the estimate on the plane, not collapse it towards 0."""
    worst = []
    for axis, deg in PLANES:
        tilt = _as_tilt(axis, deg)
        rec = sweep[tilt]["with"]
        assert any(m["active"] for m in rec[bus.OFFSETS])
        stale = _stale_ticks(rec)
        worst.append((axis, deg, *(round(e, 2) for e in slope_error(rec, tilt, 0.5)),
                      round(incl_deg(rec[bus.SIM_TRUTH][-1]), 2), len(stale)))
    print("with corrections |mean error| (axis, deg, pitch, roll, torso incl at the end, stale ticks):", worst)
    assert all(n == 0 for *_x, n in worst), worst            # nothing tripped the safety
    assert all(max(mp, mr) < 0.5 for _a, _d, mp, mr, _i, _n in worst), worst
    assert all(i < abs(d) / 2 for _a, d, _p, _r, i, _n in worst), worst     # the torso was straightened


@pytest.mark.parametrize("pitch,roll", TILTS)
def test_torso_settles_within_1_deg_within_3_s(sweep, pitch, roll):
    """Issue 6: standing erect on a plane tilted in pitch, roll, both, and the 20° roll the
    ankle allows: the torso within 1° of vertical within 3 s of the corrector going
    active; the offsets reach the board's variables; the bridge never has to clamp."""
    v = sweep[(pitch, roll)]
    rec = v["with"]
    off = rec[bus.OFFSETS]
    t_active = next(m["t"] for m in off if m["active"])
    tr = rec[bus.SIM_TRUTH]
    tilted = incl_deg(v["without"][bus.SIM_TRUTH][-1])      # just before the corrector went on
    assert tilted > 0.8 * math.hypot(pitch, roll), tilted       # the torso stood tilted with the plane
    stale = _stale_ticks(rec)
    assert not stale, f"{len(stale)} ticks with stale inputs (more than 0.5 s old) tripped the safety"
    st = settle_time(tr, t_active, 1.0)
    print(f"plane ({pitch}, {roll}): corrector active {t_active - v['t_on']:.2f} s after 'on', "
          f"torso within 1° after {st} s, last {incl_deg(tr[-1]):.2f}°")
    assert st is not None and st <= 3.0, (st, [round(incl_deg(m), 2) for m in tr[::10]])
    # the offsets are on the board (read back through the sim): the board's variable holds
    # one of the values the corrector sent around the read, to the servo-unit resolution
    big, board, sent = v["big"], v["board"], v["sent_around_read"]
    assert abs(v["last_sent"][big]) > 3.0
    resolution = 1.0 / MODEL.joints[big].servo_units_per_deg
    assert min(abs(board[big] - x) for x in sent) <= resolution, (big, board[big], sent[-5:])
    assert sweep["bridge"]["extra"]["clamped_by_joint"] == {}
