"""PhysicsBody.command_due (issue 18 step 6): the simulated board builds the body's command only
when the body reads it (its 50 Hz servo update). Checked here: command_due says True exactly at
the steps that read the command, and a board whose body hides command_due (so it builds the
command at every step, as before) leaves the body in the same state, bit for bit."""
import math

import numpy as np

from robovie.physics.body import PhysicsBody
from robovie.physics.mjcf import Floor, load_physics_config
from robovie.robot_model import load_robot_model
from robovie.sim.board import SimBoard
from robovie.sim.clock import ManualClock
from robovie.sim.factory import board_spec_from_config, build_board, sim_config
from robovie.walk import load_walk

MODEL = load_robot_model()
WALK = load_walk("default", model=MODEL)


class CountingCommand(dict):
    """A command that counts the times the body reads it."""

    reads = 0

    def items(self):
        CountingCommand.reads += 1
        return super().items()


def test_command_due_is_true_exactly_when_step_reads_the_command():
    body = PhysicsBody(MODEL, load_physics_config(), Floor.fixed(math.radians(-6.0), 0.0))
    rng = np.random.default_rng(2)
    t, due_steps, read_steps = 1.0, [], []
    for k in range(900):
        t += (0.005, 0.0049, 0.0051, 0.02, 0.001)[k % 5] if k % 7 else float(rng.uniform(0.0005, 0.03))
        cmd = CountingCommand(WALK.joints_deg_at(t))
        before = CountingCommand.reads
        if body.command_due(t):
            due_steps.append(k)
        body.step(t, cmd)
        if CountingCommand.reads > before:
            read_steps.append(k)
    assert due_steps == read_steps
    assert 100 < len(due_steps) < 800          # some steps read it, many do not


class NoDue:
    """The body without command_due: the board builds the command at every step (as before)."""

    def __init__(self, inner):
        self.inner = inner

    def __getattr__(self, name):
        if name == "command_due":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def step(self, t_s, cmd):
        self.inner.step(t_s, cmd)


def _board(spec, hide):
    clock = ManualClock()
    b = build_board(spec, clock=clock, model=MODEL)
    if hide:
        b.body = NoDue(b.body)
    return b, clock


def test_board_with_and_without_command_due_steps_the_same_body():
    s = sim_config()["sim"]
    spec = board_spec_from_config(s, body="physics", scenario="incline_uphill", seed=3, slope_deg=6.0,
                                  robot="spread", walk=s["walk"], stand_s=0.5, blend_s=0.5)
    (a, ca), (b, cb) = _board(spec, False), _board(spec, True)
    assert isinstance(a, SimBoard) and hasattr(a.body, "command_due") and not hasattr(b.body, "command_due")
    var = next(iter(a.offsets.var_of.values()))
    for k in range(1, 700):
        ca.set(k * 0.005)
        cb.set(k * 0.005)
        if k % 20 == 0:            # offsets written now and then: the command moves with them
            for board in (a, b):
                board.set_var(var, (k // 20) % 7 - 3)
        a.update()
        b.update()
    pa, pb = a.physics, b.physics
    assert pa.d.qpos.tobytes() == pb.d.qpos.tobytes() and pa.d.qvel.tobytes() == pb.d.qvel.tobytes()
    assert pa.commanded_deg == pb.commanded_deg and pa.target.tobytes() == pb.target.tobytes()
    assert pa._steps == pb._steps > 1000
