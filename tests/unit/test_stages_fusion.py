"""FusionStage: the bias mode (and with it β) follows the gait seen in the pose status."""
from robovie.stages.config import service_config
from robovie.stages.fusion import FusionStage


def _raw(t, status):
    return dict(t=t, acc_x_counts=14, acc_y_counts=-22, acc_z_counts=31 - 1000, gyro_x_counts=3,
                gyro_y_counts=-2, pose_status=status)


def _run(statuses, dt=0.005):
    st = FusionStage(service_config("fusion"))
    modes = []
    for i, s in enumerate(statuses):
        st.on_raw(_raw(1000.0 + i * dt, s))
        modes.append((st.core.bias_mode, st.core.filter.beta))
    return st, modes


def test_a_held_pose_starting_is_not_walking_but_a_gait_is():
    cfg = service_config("fusion")["filter"]
    # the standing and walking β of the configured mode (the tilt EKF has its own,
    # filter.tilt_beta_standing / tilt_beta_walking)
    tilt = cfg["mode"] == "tilt"
    standing_beta = cfg["tilt_beta_standing"] if tilt else cfg["beta_standing"]
    walking_beta = cfg["tilt_beta_walking"] if tilt else cfg["beta"]
    # 0 (not started) then status 1 held: one change only → standing, β_standing
    _st, modes = _run([0] * 100 + [1] * 500)
    assert {m for m, _b in modes} == {"standing"}
    assert modes[-1][1] == standing_beta
    # a gait: the status changes every 25 samples (125 ms) → walking with the walking β
    gait = [1 + (i // 25) % 8 for i in range(600)]
    _st, modes = _run([0] * 100 + gait)
    assert modes[-1] == ("walking", walking_beta)
    # the gait stops: back to standing once walking_hold_s has passed without changes
    hold = service_config("fusion")["fusion"]["walking_hold_s"]
    _st, modes = _run(gait + [gait[-1]] * int(hold / 0.005 + 50))
    assert modes[-1] == ("standing", standing_beta)


def test_beta_reaches_the_filter_the_visual_gyro_wraps():
    st = FusionStage(service_config("fusion", ["fusion.use_vgyro=true"]))
    st.core.filter.beta = 0.123
    assert st.vgyro.filter.beta == 0.123
