"""Shadow mode (issue 21): `robovie up --shadow` on the simulated robot standing on a 5°
plane. The whole pipeline runs and the corrector's offsets on the bus are non-zero, while
the board's offset variables (read back through the sim's ``var`` command: what the board
holds) stay at zero; `robovie bridge arm` brings them in (within the first-run limit),
`robovie bridge disarm` takes them out again. The launcher's health line says SHADOW."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import REPO, wait_for
from robovie import bus
from robovie.robot_model import load_robot_model

pytestmark = pytest.mark.integration
MODEL = load_robot_model()
LIMIT_DEG = 3.0


def board_offsets(probe) -> dict:
    """joint → the servo units its offset variable holds on the board."""
    out = {}
    for name, j in MODEL.joints.items():
        r = probe.command("sim", "var", {"index": j.offset_var})
        assert r["ok"], r
        out[name] = r["value"]
    return out


def bus_offsets(probe, n: int = 10) -> dict:
    """The latest offsets the corrector published (deg)."""
    probe.drain(bus.OFFSETS)
    return probe.collect(bus.OFFSETS, n, timeout=15)[-1]["offsets_deg"]


def robovie(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robovie.cli", *args], capture_output=True, text=True,
                          timeout=60, cwd=REPO, env=dict(os.environ))


def test_shadow_writes_zero_and_arming_brings_the_offsets_in(procs, probe, tmp_path):
    up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--shadow", "--max-offset-deg", str(LIMIT_DEG),
                            "--sim-socket", str(tmp_path / "sim.sock"), "--walk", "standing",
                            "--scenario", "fixed:pitch_deg=5", "--sim-set", "sim.stand_s=1.0",
                            "--without", "recorder", "--status-every", "1"])
    probe.listen(bus.OFFSETS)
    probe.listen(bus.BRIDGE_ARMING)
    wait_for(lambda: (probe.status("usb-bridge", 0.5) or {}).get("state") == "running", 40, 0.2, "the bridge running")

    # shadow: the corrector's offsets grow on the bus, the board keeps zeros
    def big_offsets():
        off = bus_offsets(probe)
        return off if off and max(abs(v) for v in off.values()) > 1.0 else None
    off = wait_for(big_offsets, 40, 0.2, "offsets above 1° on the bus (5° plane)")
    # what the bridge writes of them is on the bus, and the slope estimate stays on the plane: its
    # FK reads the legs the board drives, not offsets the board never received (it wound up to
    # 35° on a 5° plane in 10 s when it took the corrector's offsets as in force)
    arming = probe.collect(bus.BRIDGE_ARMING, 1, timeout=5)[-1]
    assert arming["gain_to"] == 0.0 and arming["max_offset_deg"] == LIMIT_DEG
    slopes = [m for m in probe.collect(bus.SLOPE, 400, timeout=20) if m["ready"]]   # 2 s at 200 Hz
    assert slopes and all(abs(abs(m["slope_pitch_deg"]) - 5.0) < 1.5 for m in slopes), \
        [round(m["slope_pitch_deg"], 2) for m in slopes[::40]]
    for _ in range(3):
        assert set(board_offsets(probe).values()) == {0}
    st = probe.status("usb-bridge")["extra"]
    assert st["offsets_mode"] == "shadow" and st["writes_zero"] and st["offsets_accepted"] > 0
    wait_for(lambda: "SHADOW" in procs.log_of("up"), 15, 0.2, "SHADOW on the launcher's health line")

    # arm: the offsets come in, clamped to the first-run limit
    r = robovie("bridge", "arm")
    assert r.returncode == 0 and '"armed": true' in r.stdout, r.stdout + r.stderr
    wait_for(lambda: (probe.status("usb-bridge") or {})["extra"]["offsets_mode"] == "armed", 15, 0.1, "armed")
    off = bus_offsets(probe)
    # the joint with the largest offset on the bus: on the board, same sign, within the limit
    name = max(off, key=lambda n: abs(off[n]))
    upd = MODEL.joints[name].servo_units_per_deg

    def brought_in():
        b = board_offsets(probe)
        return b if b[name] != 0 else None
    b = wait_for(brought_in, 15, 0.2, f"{name}'s offset on the board after arming")
    assert (b[name] > 0) == (off[name] > 0)
    assert all(abs(v) <= round(LIMIT_DEG * upd) for v in b.values()), b
    small = [n for n, v in off.items() if 0.3 < abs(v) < LIMIT_DEG - 0.5]
    for n in small:   # under the limit: what the corrector sends (it moves a little meanwhile)
        assert abs(b[n] / upd - off[n]) < 0.5, (n, b[n], off[n])
    if abs(off[name]) > LIMIT_DEG + 0.5:
        assert abs(b[name]) == round(LIMIT_DEG * upd)
        assert probe.status("usb-bridge")["extra"]["offsets_limited"] > 0

    # disarm: back to zeros on the board, the offsets still on the bus
    r = robovie("bridge", "disarm")
    assert r.returncode == 0 and '"armed": false' in r.stdout, r.stdout
    wait_for(lambda: set(board_offsets(probe).values()) == {0}, 15, 0.2, "zeros on the board after disarming")
    assert max(abs(v) for v in bus_offsets(probe).values()) > 1.0
    assert up.poll() is None


def test_bridge_command_without_a_bridge_says_so(port_base):
    r = robovie("bridge", "arm", "--timeout", "0.5")
    assert r.returncode == 1 and "no reply from usb-bridge" in r.stdout
    assert "Traceback" not in r.stderr


def test_bad_first_run_limit_is_one_line(port_base):
    r = robovie("up", "--max-offset-deg", "-2", "--duration", "1")
    assert r.returncode != 0 and "--max-offset-deg" in r.stderr and "Traceback" not in r.stderr
