import math, sys
from robovie.sim.clock import ManualClock
from robovie.simproc import build_board
from robovie.robot_model import load_robot_model
from robovie.stages.fusion import FusionStage
from robovie.stages.common import stage_config
from robovie import protocol as P
from robovie.config import load_toml
import robovie.sim.factory as F
clock = ManualClock()
orig = F.build_sim_board
F.build_sim_board = lambda **kw: orig(clock=clock, **kw)
s = dict(load_toml("src/robovie/config/sim.toml")["sim"]); s["scenario"] = sys.argv[1] if len(sys.argv) > 1 else "flat"
board = build_board(s)
fs = FusionStage(stage_config("fusion", sys.argv[2:]))
model = load_robot_model()
err = []
for k in range(200*15):
    clock.advance(0.005)
    ax, ay, az, gx, gy = P.parse_imu_reply(board.handle(P.read_imu_packet())[0])
    status = P.parse_var_reply(board.handle(P.read_var_packet(model.status_var))[0])[1]
    t = 1000.0 + k*0.005
    o = fs.on_raw(dict(t=t, acc_x_counts=ax, acc_y_counts=ay, acc_z_counts=az, gyro_x_counts=gx, gyro_y_counts=gy, pose_status=status))
    tr = board.truth()
    er, ep = o['roll_deg']-math.degrees(tr['torso_roll_rad']), o['pitch_deg']-math.degrees(tr['torso_pitch_rad'])
    err.append((er*er+ep*ep))
    if k % 200 == 0:
        print(f"{t-1000:5.2f} st={status} counts={ax,ay,az,gx,gy} est r/p={o['roll_deg']:.2f}/{o['pitch_deg']:.2f} truth r/p={math.degrees(tr['torso_roll_rad']):.2f}/{math.degrees(tr['torso_pitch_rad']):.2f} w={o['gyro_x_rad_s']:.3f},{o['gyro_y_rad_s']:.3f} bias={fs.core.bias_mode}")
print("rms err deg", math.sqrt(sum(err)/len(err)))
