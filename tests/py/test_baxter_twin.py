"""The MuJoCo insertion twin: geometry, physics, the task's rules, its spec and its serving."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json
import subprocess
import sys

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.spatial.transform import Rotation

import py_envs  # noqa: F401 - registers the ids
from conftest import running
from envserver import launch
from py_envs.baxter import arm, camera, envelope, kinematics
from py_envs.baxter.collect import collect
from py_envs.baxter.demo import ScriptedDemonstrator
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.task import sample_start_pose, start_pose_problem, violation
from py_envs.baxter.twin import BaxterInsertionTwinEnv
from py_envs.imaging import write_png

PAPER_HAND = np.array([0.637, -0.516, 0.412])
MEAN = {"start_pose": arm.MEAN_POSE.tolist()}


@pytest.fixture(scope="module")
def twin():
    env = BaxterInsertionTwinEnv()
    yield env
    env.close()


def spec_fk(chain: list[dict], tool: dict, q) -> np.ndarray:
    """The tool point by PROTOCOL.md §5, written independently of py_envs (scipy's rotations)."""

    def frame(xyz, rotation) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = rotation
        t[:3, 3] = xyz
        return t

    def rpy(r) -> np.ndarray:  # Rz(yaw) · Ry(pitch) · Rx(roll): intrinsic Z-Y-X
        return Rotation.from_euler("ZYX", [r[2], r[1], r[0]]).as_matrix()

    t, k = np.eye(4), 0
    for link in chain:
        t = t @ frame(link["origin_xyz"], rpy(link["origin_rpy"]))
        if link["type"] == "revolute":
            t = t @ frame([0, 0, 0], Rotation.from_rotvec(np.asarray(link["axis"]) * q[k]).as_matrix())
            k += 1
    assert k == len(q)
    return (t @ frame(tool["origin_xyz"], rpy(tool["origin_rpy"])))[:3, 3]


def colour_mask(image: np.ndarray, colour: str) -> np.ndarray:
    r, g, b = (image[..., i].astype(int) for i in range(3))
    if colour == "orange":  # the peg
        return (r > 180) & (g > 90) & (g < 190) & (b < 90)
    return (b > 150) & (r < 140) & (b - r > 60)  # the tube's blue


def crop_pixel(uv) -> np.ndarray:
    """A 320×200 frame pixel in the 64×64 observation (centre crop 200×200, then ×64/200)."""
    return np.array([(uv[0] - (camera.WIDTH - camera.HEIGHT) / 2), uv[1]]) * camera.OBS_SIZE / camera.HEIGHT


def test_check_env_passes():
    env = gymnasium.make("py_envs/BaxterInsertionTwin-v0")
    check_env(env.unwrapped)
    env.close()


def test_hand_sits_where_the_paper_says_at_the_mean_pose(twin):
    _, info = twin.reset(options=MEAN)
    hand = twin.backend.hand_position()
    assert hand == pytest.approx(PAPER_HAND, abs=1e-3)
    assert info["hand_xyz"] == pytest.approx(hand, abs=1e-3)  # FK of the measured joints
    z_axis = twin.backend.data.site_xmat[twin.backend.model.site("hand").id].reshape(3, 3)[:, 2]
    assert z_axis == pytest.approx([0.02, -0.038, -0.999], abs=0.002)  # pointing down (docs/BAXTER.md)


def test_peg_hangs_under_the_camera(twin, tmp_path):
    obs, info = twin.reset(options=MEAN)
    hand, peg = twin.backend.hand_position(), twin.backend.peg_position()
    g = twin.geometry
    assert peg[:2] == pytest.approx(hand[:2], abs=0.002)  # straight below the anchor
    assert peg[2] == pytest.approx(hand[2] - g.string_length - g.peg_length / 2, abs=0.002)  # string taut
    write_png(tmp_path / "baxter_twin_obs.png", obs["image"])
    write_png(tmp_path / "baxter_twin_frame.png", twin.render())
    # The peg shows where the camera model projects its top, the tube where its rim is.
    cam = kinematics.camera_pose(obs["joints"])
    for colour, point in (("orange", peg + np.array([0.0, 0.0, g.peg_length / 2])), ("blue", g.tube_rim_centre())):
        mask = colour_mask(obs["image"], colour)
        assert mask.sum() >= 15, f"too few {colour} pixels in the observation"
        rows, cols = np.nonzero(mask)
        expected = crop_pixel(camera.project(cam, point))
        assert np.array([cols.mean(), rows.mean()]) == pytest.approx(expected, abs=4.0)
    assert info["range_mm"] > g.tube_depth * 1000  # nothing in the tube: the sensor sees past the rim


def test_scripted_insertion_from_the_mean_pose_reaches_success(twin):
    obs, _ = twin.reset(options=MEAN)
    demo = ScriptedDemonstrator(twin.geometry)
    rewards = []
    for _ in range(20):
        obs, reward, terminated, truncated, info = twin.step(demo.act(obs["joints"]))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["termination"] == "success" and info["is_success"] is True
    assert rewards[-1] >= 0.9 and all(0.0 <= r < 0.9 for r in rewards[:-1])
    g, peg = twin.geometry, twin.backend.peg_position()
    assert np.linalg.norm(peg[:2] - np.asarray(g.tube_xy)) < g.tube_inner_radius - g.peg_radius + 1e-3
    assert peg[2] - g.peg_length / 2 < g.tube_rim_z - 0.9 * g.peg_length + 1e-3  # 90 % of the peg is in


def test_rangefinder_reading_falls_monotonically_as_the_peg_goes_in(twin):
    twin.reset(options=MEAN)
    b, g = twin.backend, twin.geometry
    demo = ScriptedDemonstrator(g, max_move=0.006)  # small steps: many readings on the way down
    readings, truth = [], []
    for _ in range(60):
        q = b.joints()
        b.move_to(q + demo.act(q), lambda _: True)
        peg_bottom = b.peg_position()[2] - g.peg_length / 2
        if peg_bottom < g.tube_rim_z + 0.01 and b.range_m() is not None:
            readings.append(b.range_m())
            truth.append(peg_bottom - g.tube_bottom_z)
        if peg_bottom < g.tube_bottom_z + 0.02:
            break
    assert len(readings) >= 6
    assert np.all(np.diff(readings) < 0), f"readings did not fall: {np.round(readings, 4)}"
    assert readings == pytest.approx(truth, abs=1e-3)  # it measures the peg's bottom face


def pose_under_the_ceiling(g: TaskGeometry, depth: float = 0.025) -> np.ndarray:
    """A start pose with the hand `depth` under the box's ceiling, by Gauss-Newton on the hand position."""
    q = arm.MEAN_POSE.copy()
    goal = kinematics.hand_position(q)
    goal[2] = g.box_upper[2] - depth
    for _ in range(20):
        q += np.linalg.pinv(kinematics.position_jacobian(q)) @ (goal - kinematics.hand_position(q))
    assert start_pose_problem(q, g, need_view=False) is None
    return q


def up(joints) -> np.ndarray:
    """The action raising the hand fastest: ±0.05 on every joint by the sign of its z lever."""
    return (0.05 * np.sign(kinematics.position_jacobian(joints)[2])).astype(np.float32)


def test_a_step_leaving_the_box_is_executed_and_observed_outside_then_ends_the_episode(twin):
    g = twin.geometry
    obs, _ = twin.reset(options={"start_pose": pose_under_the_ceiling(g).tolist()})
    action = up(obs["joints"])
    target = obs["joints"] + action
    target_z = kinematics.hand_position(target)[2]
    assert g.box_upper[2] + 0.02 < target_z < g.hard_upper[2]  # out of the box, inside the envelope
    d = twin.backend.data
    sim_time = d.time
    obs2, reward, terminated, truncated, info = twin.step(action)
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info["termination"] == "workspace" and info["is_success"] is False
    assert info["violation"].startswith("ee_box") and info["reached"] is True
    assert d.time > sim_time  # the simulation ran: the step was executed
    # The observation shows the arm at the target, within the servo's settle threshold...
    assert np.max(np.abs(obs2["joints"] - target)) < arm.SETTLE_THRESHOLD
    # ...and the hand outside the box: by the spec's chain, by MuJoCo's hand frame, in info.
    for hand in (kinematics.hand_position(obs2["joints"]), twin.backend.hand_position(), info["hand_xyz"]):
        assert not g.in_box(hand) and hand[2] > g.box_upper[2] + 0.015
        assert hand[2] == pytest.approx(target_z, abs=0.005)


def test_a_target_beyond_the_hard_envelope_is_not_executed():
    # A hard envelope only 1 cm above the box's ceiling: one step up from 2.5 cm under it crosses it.
    env = BaxterInsertionTwinEnv(geometry={"hard_margin": [0.1, 0.12, 0.01]})
    try:
        g = env.geometry
        assert g.hard_upper[2] == pytest.approx(g.box_upper[2] + 0.01)
        obs, _ = env.reset(options={"start_pose": pose_under_the_ceiling(g).tolist()})
        action = up(obs["joints"])
        assert kinematics.hand_position(obs["joints"] + action)[2] > g.hard_upper[2]
        d = env.backend.data
        qpos, sim_time = d.qpos.copy(), d.time
        obs2, reward, terminated, truncated, info = env.step(action)
        assert (reward, terminated, truncated) == (-1.0, True, False)
        assert info["termination"] == "workspace" and info["is_success"] is False
        assert info["violation"].startswith("hard_box") and "not executed" in info["violation"]
        assert "reached" not in info
        assert d.time == sim_time and np.array_equal(d.qpos, qpos)  # not one simulation step ran
        assert np.array_equal(obs2["joints"], obs["joints"])
        assert env.metadata["envserver_constraints"][1]["hard_upper"][2] == pytest.approx(g.box_upper[2] + 0.01)
    finally:
        env.close()


def test_the_hard_margin_covers_one_steps_reach_from_any_pose_in_the_box():
    g = TaskGeometry()
    reach = envelope.one_step_reach(g.box_lower, g.box_upper, samples=100_000, seed=3)
    assert reach["poses"] > 1000
    total = reach["total"]
    assert np.all(total <= np.array(g.hard_margin)), (total, g.hard_margin)
    assert np.all(np.array(g.hard_margin) - total < 0.01), "the margin is the reach rounded up, not more"
    # The analytic Jacobian it uses is the derivative of the chain's forward kinematics.
    q = arm.MEAN_POSE + np.random.default_rng(2).normal(0.0, 0.3, (8, 6))
    for analytic, pose in zip(envelope.batch_jacobian(q), q, strict=True):
        assert analytic == pytest.approx(kinematics.position_jacobian(pose), abs=1e-8)
    # One step of the fastest upward action from the mean pose moves the hand by a few cm, less than z's reach.
    dz = kinematics.hand_position(arm.MEAN_POSE + up(arm.MEAN_POSE))[2] - kinematics.hand_position(arm.MEAN_POSE)[2]
    assert 0.03 < dz <= reach["motion"][2]


def test_a_target_outside_the_joint_limits_is_refused():
    target = arm.MEAN_POSE.copy()
    target[3] = arm.UPPER[3] + 0.01
    assert violation(target, TaskGeometry()).startswith("joint_limit: right_e1")
    assert violation(arm.MEAN_POSE, TaskGeometry()) is None


def test_episodes_are_truncated_after_20_steps(twin):
    twin.reset(options=MEAN)
    for t in range(1, 21):
        _, reward, terminated, truncated, info = twin.step(np.zeros(6, np.float32))
        assert reward == 0.0 and not terminated
        assert truncated == (t == 20)
    assert info["termination"] == "time_limit"


def test_resets_are_reproducible_and_start_poses_follow_the_paper(twin):
    first, _ = twin.reset(seed=5)
    again, _ = twin.reset(seed=5)
    assert np.array_equal(first["joints"], again["joints"])
    assert np.array_equal(first["image"], again["image"])
    rng = np.random.default_rng(0)
    poses = np.array([sample_start_pose(rng, twin.geometry) for _ in range(300)])
    assert np.abs(poses.mean(axis=0) - arm.MEAN_POSE).max() < 0.015
    assert poses.std(axis=0) == pytest.approx(arm.POSE_STD, rel=0.3)
    for pose in poses[:50]:
        assert camera.in_crop(kinematics.camera_pose(pose), twin.geometry.tube_rim_centre())


def test_served_spec_constraints_match_mujoco_and_the_task(twin):
    from envserver import RemoteEnv

    with running("py_envs/BaxterInsertionTwin-v0") as served:
        remote = RemoteEnv(served.prefix, connect=[served.endpoint])
        try:
            spec = remote.remote_spec
            obs, _ = remote.reset(seed=11)
            _, reward, *_ = remote.step(np.zeros(6, np.float32))
        finally:
            remote.close()
    assert spec.max_episode_steps == 20
    assert spec.timeouts.reset_s == 10.0 and spec.timeouts.step_s == 5.0
    joint_box, ee_box = spec.constraints
    assert joint_box["type"] == "joint_box" and joint_box["obs_key"] == "joints"
    assert joint_box["lower"] == arm.LOWER.tolist() and joint_box["upper"] == arm.UPPER.tolist()
    assert joint_box["action_integrates"] is True
    assert ee_box["type"] == "ee_box" and ee_box["obs_key"] == "joints"
    assert ee_box["lower"] == list(twin.geometry.box_lower) and ee_box["upper"] == list(twin.geometry.box_upper)
    assert ee_box["hard_lower"] == pytest.approx(np.subtract(twin.geometry.box_lower, twin.geometry.hard_margin))
    assert ee_box["hard_upper"] == pytest.approx(np.add(twin.geometry.box_upper, twin.geometry.hard_margin))
    # The advertised chain puts the hand where MuJoCo does, to 1e-6 m, over the whole joint range.
    model = twin.backend.model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(arm.LOWER, arm.UPPER)
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        worst = max(worst, np.abs(spec_fk(ee_box["chain"], ee_box["tool"], q) - data.site("hand").xpos).max())
    assert worst < 1e-6
    # The served env is the local one: the same seed gives the same first observation.
    local, _ = twin.reset(seed=11)
    assert np.array_equal(obs["joints"], local["joints"]) and np.array_equal(obs["image"], local["image"])
    assert reward == 0.0


def test_demonstrations_are_recorded_through_the_server(tmp_path):
    outcomes = collect(tmp_path, episodes=3, seed=0, noise_std=0.003, aim_std=0.0, log=lambda _: None)
    files = sorted(tmp_path.glob("episode_*.npz"))
    assert len(files) == 3
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["successes"] == sum(o["success"] for o in outcomes) == 3  # no aim error: all succeed
    for path, outcome in zip(files, outcomes, strict=True):  # episode ids count up, as the files sort
        with np.load(path) as npz:
            steps = outcome["steps"]
            assert npz["obs.image"].shape == (steps + 1, 64, 64, 3)
            assert npz["obs.joints"].shape == (steps + 1, 6)
            assert npz["action"].shape == (steps, 6) and npz["action"].dtype == np.float32
            assert bool(npz["is_success"][-1]) and npz["reward"][-1] >= 0.9
            meta = json.loads(bytes(npz["meta_json"]).decode())
            assert meta["termination"] == "success" and meta["seed"] == outcome["seed"]


def test_serving_the_real_env_without_a_robot_fails_naming_what_is_missing():
    port = launch.free_port()
    argv = ["serve", "py_envs/BaxterInsertion-v0", "--key", "rlenv/no-robot", "--listen", f"tcp/127.0.0.1:{port}"]
    argv += ["--env-kwargs", json.dumps({"port": 1})]
    done = subprocess.run([sys.executable, "-m", "envserver", *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "BaxterUnavailable" in done.stderr
    assert "roslibpy is not installed" in done.stderr or "no rosbridge server" in done.stderr
