"""Domain randomisation of the physics robot (issue 19): the draw is the seed's alone, its
ranges come from randomisation.toml, each drawn value reaches the MuJoCo model in a field
MuJoCo reads at every step (checked by its effect, not by the field's value alone), the
nominal robot is every seed's same robot, and the jittered bus hop keeps each key's order."""
import math

import mujoco
import numpy as np
import pytest

from robovie.config import ConfigError
from robovie.physics.factory import physics_body
from robovie.physics.mjcf import link_names
from robovie.physics.randomisation import BusJitter, draw_robot, load_randomisation_config
from robovie.robot_model import load_robot_model
from robovie.stages.pipeline import FunctionStage, Pipeline

FLAT = {"kind": "fixed", "pitch_deg": 0.0, "roll_deg": 0.0}


@pytest.fixture(scope="module")
def model():
    return load_robot_model()


@pytest.fixture(scope="module")
def cfg():
    return load_randomisation_config()


def _body(model, seed, robot="randomised"):
    return physics_body(FLAT, seed, model, robot=robot)[0]


def test_the_draw_is_the_seeds_alone_and_within_the_configured_ranges(model, cfg):
    draws = [draw_robot(cfg, s, model.joints, link_names()) for s in range(16)]
    assert draw_robot(cfg, 7, model.joints, link_names()) == draws[7]
    assert all(draws[i] != draws[j] for i in range(16) for j in range(i))
    for d in draws:
        assert 0.5 <= d["ground_friction"] <= 1.0
        assert set(d["link_mass_scale"]) == set(link_names()) - {"torso"}
        assert all(0.9 <= v <= 1.1 for v in d["link_mass_scale"].values())
        assert -0.020 <= d["torso_mass_delta_kg"] <= 0.020
        for k in ("kp_scale", "damping_scale"):
            assert set(d[k]) == set(model.joints) and all(0.8 <= v <= 1.2 for v in d[k].values())
        assert 0.0002 <= d["bus_jitter_mean_s"] <= 0.001
    offsets = np.array([v for d in draws for v in d["offset_deg"].values()])
    assert 0.4 < offsets.std() < 0.6            # σ 0.5° over 16 × 17 draws
    mus = [d["ground_friction"] for d in draws]
    assert min(mus) < 0.6 and max(mus) > 0.9     # the tuning seeds span the friction range


def test_the_ranges_are_config_not_code(model, cfg):
    narrow = load_randomisation_config(overrides={"ground": {"friction": [0.7, 0.7]},
                                                  "mass": {"link_rel": [0.0, 0.0]}})
    d = draw_robot(narrow, 3, model.joints, link_names())
    assert d["ground_friction"] == 0.7 and set(d["link_mass_scale"].values()) == {1.0}
    assert d["kp_scale"] == draw_robot(cfg, 3, model.joints, link_names())["kp_scale"]   # own streams
    with pytest.raises(ConfigError, match="ground.friction"):
        load_randomisation_config(overrides={"ground": {"friction": [1.0, 0.5]}})
    with pytest.raises(ConfigError, match="servo.kp_rel"):
        load_randomisation_config(overrides={"servo": {"kp_rel": [0.1]}})


def test_same_seed_same_mujoco_model_bit_for_bit_and_the_nominal_robot_is_every_seeds(model):
    fields = ("body_mass", "body_inertia", "geom_friction", "dof_damping", "actuator_ctrlrange")
    a, b, c = _body(model, 5), _body(model, 5), _body(model, 6)
    for f in fields:
        assert np.array_equal(getattr(a.m, f), getattr(b.m, f)), f
    assert np.array_equal(a.kp, b.kp) and np.array_equal(a.cal_offset, b.cal_offset)
    assert not np.array_equal(a.m.body_mass, c.m.body_mass) and not np.array_equal(a.kp, c.kp)
    assert a.robot_params == b.robot_params != c.robot_params
    n3, n4 = _body(model, 3, "nominal"), _body(model, 4, "nominal")
    for f in fields:
        assert np.array_equal(getattr(n3.m, f), getattr(n4.m, f)), f
    assert np.array_equal(n3.kp, n4.kp) and not n3.cal_offset.any()
    assert n3.robot_params == {"robot": "nominal", "seed": None, "total_mass_kg": pytest.approx(model.mass_kg)}
    assert _body(model, 3, "spread").robot_params["robot"] == "spread"


def test_link_names_are_the_models_bodies(model):
    assert _body(model, 0, "nominal").link_names() == link_names()


def _contact_forces(body):
    """(sum of the normal forces of the soles' contacts with the floor, their friction μ)."""
    m, d = body.m, body.d
    total, mus = 0.0, set()
    f6 = np.zeros(6)
    feet = set(body._foot_geom.values())
    for i in range(d.ncon):
        c = d.contact[i]
        if {c.geom1, c.geom2} & feet and {c.geom1, c.geom2} & body._floor_geoms:
            mujoco.mj_contactForce(m, d, i, f6)
            total += f6[0]
            mus.add(round(float(c.friction[0]), 12))
    return total, mus


def test_drawn_masses_and_friction_are_what_the_contacts_carry(model):
    """After the settling at placement, the soles carry the drawn robot's weight (so the
    solver uses the new masses) and their contacts the drawn μ (MuJoCo reads geom_friction
    when it makes a contact)."""
    nominal = _body(model, 2, "nominal")
    for seed in (2, 9):
        b = _body(model, seed)
        mass = b.robot_mass_kg()
        drawn = b.robot_params
        expect = sum(float(nominal.m.body_mass[mujoco.mj_name2id(b.m, mujoco.mjtObj.mjOBJ_BODY, n)])
                     * drawn["link_mass_scale"].get(n, 1.0) for n in link_names()) + drawn["torso_mass_delta_kg"]
        assert mass == pytest.approx(expect, rel=1e-12) and abs(mass - model.mass_kg) > 1e-4
        assert drawn["total_mass_kg"] == mass
        for _ in range(40):                 # 0.1 s more at rest: contacts as they settled
            b._physics_step(0.0)
        fz, mus = _contact_forces(b)
        assert fz == pytest.approx(mass * 9.80665, rel=0.03)
        assert mus == {round(drawn["ground_friction"], 12)}


def test_drawn_damping_acts_at_the_next_step(model):
    """dof_damping changed after the compile slows a spinning joint more, in mj_step."""
    b = _body(model, 4)
    nominal = _body(model, 4, "nominal")
    j = int(np.argmax([b.robot_params["damping_scale"][n] for n in b.names]))
    ratio = b.robot_params["damping_scale"][b.names[j]]
    assert ratio > 1.0
    dv = []
    for body in (nominal, b):
        m, d = body.m, mujoco.MjData(body.m)
        d.qpos[:] = body.d.qpos
        d.qvel[body._vadr[j]] = 2.0                   # rad/s, no torque
        mujoco.mj_forward(m, d)
        assert d.qfrc_damper[body._vadr[j]] == pytest.approx(-2.0 * m.dof_damping[body._vadr[j]])
        mujoco.mj_step(m, d)
        dv.append(2.0 - d.qvel[body._vadr[j]])
    assert nominal.m.dof_damping[b._vadr[j]] * ratio == pytest.approx(b.m.dof_damping[b._vadr[j]])
    assert dv[1] > dv[0] > 0                          # more damping, more slowing


def test_drawn_servo_gain_and_offset_drive_the_torque(model):
    """The servo model's torque for one small error, randomised against nominal: the drawn
    gain's ratio; the drawn offset shifts the position the servo holds."""
    b, nominal = _body(model, 8), _body(model, 8, "nominal")
    p = b.robot_params
    assert np.allclose(np.degrees(b.cal_offset), [p["offset_deg"][n] for n in b.names])
    torques = []
    for body in (nominal, b):
        body.target = body._joints_rad(body.d.qpos) + 0.01 - body.cal_offset   # 0.01 rad short, offset included
        body._physics_step(0.0)
        torques.append(body.d.ctrl[body._act].copy())
    ratio = torques[1] / torques[0]
    assert np.allclose(ratio, [p["kp_scale"][n] for n in b.names], rtol=0.02)   # ±20 % draws, well resolved


def test_bus_jitter_is_deterministic_ordered_and_bounded():
    a, b = BusJitter(0.001, 0.0005, 0.005, seed=3), BusJitter(0.001, 0.0005, 0.005, seed=3)
    times = [k * 0.005 for k in range(2000)]
    da = [a(t, "fusion", "robovie/imu/raw") for t in times]
    assert da == [b(t, "fusion", "robovie/imu/raw") for t in times]
    assert all(y >= x for x, y in zip(da, da[1:]))                     # in order per key and subscriber
    extra = np.array(da) - np.array(times) - 0.001
    assert extra.min() >= 0.0 and extra.max() <= 0.005 + 1e-12
    assert 0.0004 < extra.mean() < 0.0006 and a.extra_max_s > 0.001
    fifo = BusJitter(0.001, 0.004, 0.02, seed=1)                      # jitter beyond the period
    d = [fifo(k * 0.001, "s", "k") for k in range(500)]
    assert all(y >= x for x, y in zip(d, d[1:]))
    assert BusJitter(0.001, 0.0, 0.005, seed=0)(2.0, "s", "k") == 2.001
    with pytest.raises(ValueError):
        BusJitter(0.001, -1.0, 0.005, seed=0)


def test_the_pipeline_delivers_at_the_hops_time():
    got, holder = [], {}
    src = FunctionStage(lambda k, m: [], inputs=(), outputs=("robovie/orient",), name="src")
    sink = FunctionStage(lambda k, m: got.append((m["t"], holder["p"].now())) or [], inputs=("robovie/orient",),
                         name="sink")
    seen = []

    def hop(t, sub, key):
        seen.append((sub, key))
        return t + 0.003

    p = holder["p"] = Pipeline([src, sink], hop=hop, encode=False)
    p.publish(p.t0_s + 0.01, "robovie/orient", {"t": p.t0_s + 0.01}, source="src")
    p.run_until(p.t0_s + 0.0125)
    assert got == [] and seen == [("sink", "robovie/orient")]
    p.run_until(p.t0_s + 0.0131)
    assert len(got) == 1 and got[0][0] == pytest.approx(p.t0_s + 0.01)
    assert math.isclose(got[0][1], p.t0_s + 0.013)             # delivered at the hop's time, not t + 1 ms


def test_a_bad_robot_kind_is_refused(model):
    from robovie.sim.factory import sim_config
    with pytest.raises(ConfigError, match="sim.robot"):
        sim_config(["sim.robot='random'"])
    with pytest.raises(ConfigError):
        physics_body(FLAT, 0, model, robot="random")


def _run(seed, robot, **kw):
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep("incline_uphill", seed, slope_deg=3.0, robot=robot, duration_s=1.0, stand_s=1.2,
                     blend_s=0.3, **kw).as_dict()
    s.pop("wall_s")
    s.pop("cpu_s")
    s.pop("build_s")
    return s


def test_a_randomised_lockstep_run_is_the_seeds_and_says_which_robot_it_was():
    """A short physics run (2.5 s simulated): same seed, same run bit for bit; its summary
    carries the drawn robot and the jittered hops it ran on; the nominal robot's run differs."""
    a, b = _run(3, "randomised"), _run(3, "randomised")
    assert a == b
    r = a["robot"]
    assert r["robot"] == "randomised" and r["seed"] == 3 and 0.5 <= r["ground_friction"] <= 1.0
    assert r["bus_deliveries"] > 1000 and 0.0 < r["bus_jitter_extra_max_s"] <= r["bus_jitter_max_s"]
    assert a["max_offset_deg"] > 0.1                  # the corrector ran through the jittered bus
    assert sum(a["extra"]["dropped"].values()) == 0   # no delivery refused as stale or out of order
    n = _run(3, "nominal")
    assert n["robot"] == {"robot": "nominal", "seed": None, "total_mass_kg": pytest.approx(1.3)}
    assert n["torso_pitch_mean_deg"] != a["torso_pitch_mean_deg"]


def test_sim_run_json_names_the_robot(capsys):
    import json

    from robovie.cli.main import main
    assert main(["sim-run", "--scenario", "flat", "--seed", "5", "--robot", "randomised", "--duration", "0.5",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out.strip())
    draw = draw_robot(load_randomisation_config(), 5, load_robot_model().joints, link_names())
    assert d["robot"]["robot"] == "randomised" and d["robot"]["ground_friction"] == draw["ground_friction"]
    assert d["robot"]["kp_scale"] == draw["kp_scale"]
    assert main(["sim-run", "--scenario", "flat", "--duration", "0.5"]) == 0
    assert "robot spread, seed 0" in capsys.readouterr().out       # config/sim.toml's robot by default
