"""The optional `state` observation entry of the insertion task: its values against MuJoCo's own data
and against rotations worked out independently, its refusal on the real robot, and its recording."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.spatial.transform import Rotation

import py_envs  # noqa: F401 - registers the ids
from py_envs.baxter import arm
from py_envs.baxter.backend import StateUnavailable
from py_envs.baxter.collect import collect
from py_envs.baxter.demo import ScriptedDemonstrator
from py_envs.baxter.real import BaxterInsertionRealEnv, RealBaxterBackend
from py_envs.baxter.task import STATE_LAYOUT, STATE_SIZE, BaxterInsertionEnv
from py_envs.baxter.twin import BaxterInsertionTwinEnv
from test_baxter_real import FakeBaxter

MEAN = {"start_pose": arm.MEAN_POSE.tolist()}
SLICES = {}
_at = 0
for _name, _n, _ in STATE_LAYOUT:
    SLICES[_name] = slice(_at, _at + _n)
    _at += _n


def hand_frame(q) -> tuple[np.ndarray, np.ndarray]:
    """The hand's rotation and origin from arm.py's URDF table with scipy's rotations (not kinematics.py)."""

    def rpy(r) -> np.ndarray:  # URDF: Rz(yaw) · Ry(pitch) · Rx(roll), intrinsic Z-Y-X
        return Rotation.from_euler("ZYX", [r[2], r[1], r[0]]).as_matrix()

    rot, pos = rpy(arm.MOUNT.rpy), np.array(arm.MOUNT.xyz)
    for joint, angle in zip(arm.JOINTS, q, strict=True):
        pos = pos + rot @ np.array(joint.xyz)
        rot = rot @ rpy(joint.rpy) @ Rotation.from_euler("z", angle).as_matrix()
    pos = pos + rot @ np.array(arm.W2.xyz)
    rot = rot @ rpy(arm.W2.rpy) @ Rotation.from_euler("z", arm.W2_ANGLE).as_matrix()
    return rot, pos + rot @ np.array(arm.HAND_XYZ)


@pytest.fixture(scope="module")
def twin():
    env = BaxterInsertionTwinEnv(state=True, dwell_s=0.0)  # no dwell: the peg still swings when observed
    yield env
    env.close()


def test_the_state_entry_is_off_by_default_and_its_layout_adds_up():
    env = BaxterInsertionTwinEnv()
    try:
        assert list(env.observation_space.spaces) == ["image", "joints"]
        obs, _ = env.reset(options=MEAN)
        assert list(obs) == ["image", "joints"]
    finally:
        env.close()
    assert STATE_SIZE == 18 and [n for _, n, _ in STATE_LAYOUT] == [6, 3, 3, 3, 3]


def test_check_env_passes_with_the_state_entry():
    env = gymnasium.make("py_envs/BaxterInsertionTwin-v0", state=True)
    check_env(env.unwrapped)
    assert env.observation_space["state"].shape == (18,) and env.observation_space["state"].dtype == np.float64
    env.close()


def test_state_values_are_mujocos_own_at_every_step(twin):
    obs, _ = twin.reset(options=MEAN)
    m, d = twin.backend.model, twin.backend.data
    peg = m.body("peg").id
    demo = ScriptedDemonstrator(twin.geometry)
    speeds = []
    for _ in range(6):
        s = obs["state"]
        assert np.array_equal(s[SLICES["joints"]], obs["joints"])
        assert np.array_equal(s[SLICES["peg_position"]], d.xpos[peg])
        # The velocity is the peg origin's, world frame: mj_objectVelocity's linear part...
        v6 = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, peg, v6, 0)
        assert s[SLICES["peg_velocity"]] == pytest.approx(v6[3:], abs=1e-12)
        # ...and the time derivative of the peg's position: positions integrated ±h along the
        # current velocities (mj_integratePos), forward kinematics, central differences.
        h, moved = 1e-6, []
        for sign in (1.0, -1.0):
            probe = mujoco.MjData(m)
            probe.qpos[:] = d.qpos
            mujoco.mj_integratePos(m, probe.qpos, sign * d.qvel, h)
            mujoco.mj_kinematics(m, probe)
            moved.append(probe.xpos[peg].copy())
        assert s[SLICES["peg_velocity"]] == pytest.approx((moved[0] - moved[1]) / (2 * h), abs=1e-6)
        speeds.append(np.linalg.norm(s[SLICES["peg_velocity"]]))
        obs, *_ = twin.step(demo.act(obs["joints"]))
    assert max(speeds) > 0.05, "the peg moved between steps: the velocity test tested something"


def test_tube_rim_and_axis_in_the_hand_frame_match_rotations_computed_by_hand(twin):
    obs, _ = twin.reset(options=MEAN)
    s, g = obs["state"], twin.geometry
    rot, origin = hand_frame(obs["joints"])
    rim = np.array([*g.tube_xy, g.tube_bottom_z + g.tube_depth])
    assert s[SLICES["tube_axis_in_hand"]] == pytest.approx(rot.T @ [0.0, 0.0, 1.0], abs=1e-9)
    assert s[SLICES["tube_rim_in_hand"]] == pytest.approx(rot.T @ (rim - origin), abs=1e-9)
    # By hand at the mean pose: the hand's z axis is (0.020, −0.038, −0.999) in the torso frame, so
    # the upright tube's axis has hand-z component −0.999; the rim, seen from the hand at
    # (0.637, −0.516, 0.412), is (−0.030, 0.030, −0.260) away: 0.2634 m, 0.258 m along the hand's z.
    axis, to_rim = s[SLICES["tube_axis_in_hand"]], s[SLICES["tube_rim_in_hand"]]
    assert np.linalg.norm(axis) == pytest.approx(1.0, abs=1e-12) and axis[2] == pytest.approx(-0.999, abs=0.001)
    assert np.linalg.norm(to_rim) == pytest.approx(0.2634, abs=0.002)
    assert to_rim[2] == pytest.approx(0.258, abs=0.002)
    # A pose with w1 turned by 0.3 rad more: the hand turns about w1's axis, so in the hand frame
    # the (fixed) tube axis turns by 0.3 rad about the same axis, the other way.
    q = arm.MEAN_POSE + np.array([0, 0, 0, 0, 0, 0.3])
    obs2, _ = twin.reset(options={"start_pose": q.tolist()})
    # The hand is w1's frame turned by w2's origin rpy (w2 at 0, the hand's origin has no rotation):
    # R' = R · Rot(u, 0.3) with u = w1's axis in the hand frame, so v_hand' = Rot(u, −0.3) · v_hand.
    w2_rot = Rotation.from_euler("ZYX", [arm.W2.rpy[2], arm.W2.rpy[1], arm.W2.rpy[0]]).as_matrix()
    w1_axis_in_hand = w2_rot.T @ [0.0, 0.0, 1.0]
    turned = Rotation.from_rotvec(-0.3 * w1_axis_in_hand).as_matrix() @ axis
    # The measured joints sit within ≈ 1e-4 rad of the commanded start poses, hence the tolerance.
    assert np.abs(obs2["joints"] - q).max() < 2e-4 and np.abs(obs["joints"] - arm.MEAN_POSE).max() < 2e-4
    assert obs2["state"][SLICES["tube_axis_in_hand"]] == pytest.approx(turned, abs=5e-4)
    assert np.linalg.norm(obs2["state"][SLICES["tube_axis_in_hand"]] - axis) > 0.25  # it did turn


def test_the_real_robot_refuses_the_state_entry_with_a_typed_error():
    with pytest.raises(StateUnavailable, match="nothing tracks the peg"):
        BaxterInsertionRealEnv(hardware=FakeBaxter(), state=True)
    with pytest.raises(StateUnavailable, match="nothing tracks the peg"):
        gymnasium.make("py_envs/BaxterInsertion-v0", state=True, port=1)  # before any connection is tried
    fake = FakeBaxter()
    with pytest.raises(StateUnavailable, match="RealBaxterBackend does not"):
        BaxterInsertionEnv(RealBaxterBackend(fake, start_watchdog=False), state=True)
    env = BaxterInsertionRealEnv(hardware=FakeBaxter())  # and without it, the robot's env is as before
    assert list(env.observation_space.spaces) == ["image", "joints"]
    env.close()


def test_demonstrations_record_the_state_entry_through_the_server(tmp_path):
    outcomes = collect(tmp_path, episodes=1, seed=0, noise_std=0.003, aim_std=0.0, log=lambda _: None, state=True)
    assert outcomes[0]["success"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["state"] is True
    (path,) = tmp_path.glob("episode_*.npz")
    g = BaxterInsertionTwinEnv().geometry
    with np.load(path) as npz:
        steps = outcomes[0]["steps"]
        state = npz["obs.state"]
        assert state.shape == (steps + 1, 18) and state.dtype == np.float64
        assert np.array_equal(state[:, SLICES["joints"]], npz["obs.joints"])
        # The last observation has the peg in the tube: within the clearance of its axis, below the rim.
        peg = state[-1, SLICES["peg_position"]]
        assert np.linalg.norm(peg[:2] - np.asarray(g.tube_xy)) < g.tube_inner_radius - g.peg_radius + 1e-3
        assert peg[2] < g.tube_bottom_z + g.tube_depth
        assert np.all(np.abs(np.linalg.norm(state[:, SLICES["tube_axis_in_hand"]], axis=1) - 1) < 1e-12)
