"""Issue 23 §4: the Unitree H1-2 path -- its arm's kinematics, the Inspire drives in Unitree's units, the messages
the adapter reads and writes (shaped like unitree_sdk2py's), and the safety layer that stands between the two."""

from types import SimpleNamespace

import numpy as np
import pytest

from lego_min.deploy import h12 as deploy_h12
from lego_min.errors import UserError
from lego_min.sim import h12
from lego_min.sim.embodiment import INSPIRE_LEFT, floating_base_joints, floating_hand_pose

# a left arm posture reaching forward and down over a table, the hand palm-down: the tests' robot
REACH = np.array([-0.9, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0])


def _motors(n):
    return [SimpleNamespace(mode=0, q=0.0, dq=0.0, tau=0.0, kp=0.0, kd=0.0) for _ in range(n)]


def lowstate(arm=REACH, rest=0.05):
    """An H1-2 LowState_ (unitree_hg): 35 motor states, the left arm's 13-19 at `arm`."""
    states = [SimpleNamespace(q=rest * (i % 3), dq=0.0) for i in range(35)]
    for i, q in zip(range(13, 20), arm):
        states[i].q = float(q)
    return SimpleNamespace(motor_state=states, mode_machine=6)


def hand_state(left=(1.0,) * 6):
    states = [SimpleNamespace(q=0.5) for _ in range(12)]
    for i, q in zip(range(6, 12), left):
        states[i].q = float(q)
    return SimpleNamespace(states=states)


def test_the_arm_kinematics_round_trip_within_its_limits():
    rng = np.random.default_rng(0)
    lower, upper = np.asarray(h12.H12_LEFT_ARM_MIN), np.asarray(h12.H12_LEFT_ARM_MAX)
    for _ in range(20):
        q = rng.uniform(lower * 0.5, upper * 0.5)
        solution, position_error, angle_error = h12.h12_left_arm_ik(h12.h12_left_hand_pose(q), q + rng.normal(0, 0.1, 7))
        assert position_error < 1e-3 and angle_error < 5e-3
        assert np.all(solution >= lower) and np.all(solution <= upper)
    # out of reach: the errors say so instead of a silently wrong posture
    far = h12.h12_left_hand_pose(REACH)
    far[:3, 3] += [2.0, 0.0, 0.0]
    assert h12.h12_left_arm_ik(far, REACH)[1] > 0.5
    with pytest.raises(ValueError, match="7 joints"):
        h12.h12_left_hand_pose(np.zeros(6))


def test_the_two_hand_urdfs_agree_on_where_the_fingers_sit():
    mount = h12.UNITREE_HAND_FROM_SIM_HAND
    moved = h12._FINGER_BASES_MANISKILL @ mount[:3, :3].T + mount[:3, 3]
    gaps = np.linalg.norm(moved - h12._FINGER_BASES_UNITREE, axis=1)
    assert np.all(gaps[:4] < 0.003) and gaps[4] < 0.01  # four fingers within 3 mm, the thumb within 1 cm
    assert np.allclose(np.abs(mount[:3, :3]).sum(0), 1.0)  # an axis permutation: both files are axis-aligned


def test_drives_map_to_unitree_units_and_order():
    assert np.allclose(h12.drives_to_unitree(np.zeros(6)), 1.0)  # open is 1 on Unitree's side
    assert np.allclose(h12.drives_to_unitree(h12.SIM_DRIVE_CLOSED), 0.0)
    thumb_yaw_closed = np.zeros(6)
    thumb_yaw_closed[0] = h12.SIM_DRIVE_CLOSED[0]  # the simulator's first drive is Unitree's last (thumb rotation)
    assert np.allclose(h12.drives_to_unitree(thumb_yaw_closed), [1, 1, 1, 1, 1, 0])
    drives = np.array([-0.5, -0.2, -0.1, -0.3, -0.6, -1.0])
    assert np.allclose(h12.drives_from_unitree(h12.drives_to_unitree(drives)), drives)


def test_reading_and_writing_unitree_messages():
    assert np.allclose(deploy_h12.read_left_arm(lowstate()), REACH)
    assert np.allclose(deploy_h12.read_left_hand(hand_state((0.1, 0.2, 0.3, 0.4, 0.5, 0.6))), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    with pytest.raises(UserError, match="35 motor states"):
        deploy_h12.read_left_arm(SimpleNamespace(motor_state=[SimpleNamespace(q=0.0)] * 20))  # an H1's LowState_
    measured = [m.q for m in lowstate().motor_state]
    targets = REACH + 0.01

    cmd = SimpleNamespace(motor_cmd=_motors(35), mode_pr=1, mode_machine=6)
    deploy_h12.fill_arm_command(cmd, targets, measured, "arm_sdk")
    assert [m.q for m in cmd.motor_cmd[13:20]] == pytest.approx(list(targets))
    assert [m.kp for m in cmd.motor_cmd[13:20]] == [140.0] * 4 + [50.0] * 3 and all(m.mode == 1 for m in cmd.motor_cmd[13:27])
    assert [m.q for m in cmd.motor_cmd[20:27]] == pytest.approx(measured[20:27])  # the right arm is held
    assert cmd.motor_cmd[27].q == 1.0 and cmd.motor_cmd[0].kp == 0.0 and cmd.mode_pr == 0  # the legs stay the controller's

    debug = SimpleNamespace(motor_cmd=_motors(35), mode_pr=0, mode_machine=6)
    deploy_h12.fill_arm_command(debug, targets, measured, "lowcmd")
    assert [m.q for m in debug.motor_cmd[:13]] == pytest.approx(measured[:13]) and debug.motor_cmd[0].kp == 300.0
    assert debug.motor_cmd[4].kp == 140.0 and debug.motor_cmd[27].q == pytest.approx(measured[27])
    with pytest.raises(UserError, match="channel"):
        deploy_h12.fill_arm_command(cmd, targets, measured, "rt/whatever")

    hand = SimpleNamespace(cmds=[SimpleNamespace(q=0.7) for _ in range(12)])
    deploy_h12.fill_hand_command(hand, [0.0, 0.2, 0.4, 0.6, 0.8, 1.5])
    assert [c.q for c in hand.cmds] == pytest.approx([0.7] * 6 + [0.0, 0.2, 0.4, 0.6, 0.8, 1.0])  # the right hand untouched


def _safety():
    calibration = deploy_h12.table_from_hand_on_table(REACH, hand_height=0.2)
    return calibration, deploy_h12.H12Safety(calibration, measured_arm=lambda: REACH.copy())


def test_the_calibration_puts_the_hand_where_it_was_measured():
    calibration, _ = _safety()
    state = deploy_h12.h12_policy_state(REACH, np.ones(6), calibration)
    hand = floating_hand_pose(INSPIRE_LEFT, state[:6])
    assert hand[:3, 3] == pytest.approx([0.0, 0.0, 0.2], abs=1e-6)  # the workspace centre, 0.2 m up
    assert np.allclose(state[6:], 0.0)  # an open hand reads as the simulator's open drives
    assert np.allclose(floating_base_joints(INSPIRE_LEFT, hand), state[:6], atol=1e-5)


def test_the_safety_layer_passes_a_small_move_and_holds_the_rest():
    calibration, safety = _safety()
    state = deploy_h12.h12_policy_state(REACH, np.ones(6), calibration)
    action = state.copy()
    action[:3] += [0.0, 0.0, 0.005]  # the base's axes are not the table's: any small move will do
    command, events = safety.filter(action, state, 0)
    first = command.copy()
    assert command.shape == (13,) and not events
    moved = h12.h12_left_hand_pose(command[:7])[:3, 3] - h12.h12_left_hand_pose(REACH)[:3, 3]
    assert 0.003 < np.linalg.norm(moved) < 0.007 and np.allclose(command[7:], 1.0)

    far = state.copy()
    far[:3] = floating_base_joints(INSPIRE_LEFT, _table_pose(0.0, 0.0, -0.05))[:3]  # under the table top
    command, events = safety.filter(far, state, 1)
    assert [e.limit for e in events] == ["workspace"] and np.allclose(command, first)  # the previous command again

    closing = state.copy()
    closing[6:] = h12.SIM_DRIVE_CLOSED  # shut the hand in one step: only a quarter of the stroke per step
    command, events = safety.filter(closing, state, 2)
    assert "velocity" in [e.limit for e in events] and np.allclose(command[7:], 0.75)

    command, events = safety.filter(np.full(12, np.nan), state, 3)
    assert events[0].limit == "nonfinite" and np.allclose(command[:7], REACH)
    with pytest.raises(UserError, match="12 numbers"):
        safety.filter(np.zeros(8), state, 4)  # a Panda policy's action


def test_an_unreachable_hand_pose_holds_the_arm():
    calibration = deploy_h12.H12Calibration(x=1.5, y=0.0, z=-0.3)  # a table 1.5 m away: out of the arm's reach
    safety = deploy_h12.H12Safety(calibration, measured_arm=lambda: REACH.copy())
    command, events = safety.filter(np.zeros(12), np.zeros(12), 0)
    assert [e.limit for e in events] == ["reach"] and np.allclose(command[:7], REACH)


def _table_pose(x, y, z):
    pose = floating_hand_pose(INSPIRE_LEFT, np.zeros(6))
    pose[:3, 3] = x, y, z
    return pose


def test_the_robot_needs_unitrees_sdk_and_the_deploy_loop_a_hand_policy():
    from lego_min.deploy.loop import DeployConfig, _check_body

    with pytest.raises(UserError, match="unitree_sdk2py.*`lego-min eval --checkpoint"):
        deploy_h12.H12Robot(deploy_h12.H12Cameras("0", "1"), deploy_h12.H12Calibration(0.3, 0.2, -0.2))
    with pytest.raises(UserError, match="serves a policy of the panda body"):
        _check_body(DeployConfig(robot="h12"), {"checkpoint": "x"})
    _check_body(DeployConfig(robot="h12"), {"embodiment": "inspire_left"})
    with pytest.raises(UserError, match="inspire_left body"):
        _check_body(DeployConfig(robot="sim"), {"embodiment": "inspire_left"})


@pytest.mark.sim
def test_the_hint_without_unitrees_sdk_runs_the_hand_policy(tmp_path):
    """Issue 40 §3: the hint said `--robot sim`, which refuses a hand policy; the evaluation it names now runs one."""
    from helpers import make_tiny_checkpoint
    from lego_min.policy.evaluation import EvalConfig, evaluate

    checkpoint = make_tiny_checkpoint(tmp_path / "hand", body="inspire_left")
    info = evaluate(EvalConfig(checkpoint=checkpoint, objects=("061_foam_brick",), episodes_per_object=1, max_steps=4,
                               workers=1, out=tmp_path / "eval"))
    assert len(info["per_episode"]) == 1 and info["protocol"]["embodiment"] == "inspire_left"
