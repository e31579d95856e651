"""The real robot's driver logic (`RealBaxterBackend`) and task wiring, against a fake Baxter.

There is no robot here: `FakeBaxter` implements `Hardware` on a virtual clock. Its joints move
toward the last command at a bounded speed while the driver sleeps, and it records every command
with the virtual time it was sent, so the tests check what a robot would have been told.
"""

from __future__ import annotations

import base64
import importlib.util
import threading
import time

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import py_envs  # noqa: F401 - registers the ids
from py_envs.baxter import arm, camera, kinematics
from py_envs.baxter.geometry import TaskGeometry
from py_envs.baxter.hardware import BaxterUnavailable
from py_envs.baxter.real import BaxterInsertionRealEnv, RealBaxterBackend
from py_envs.baxter.rosbridge import image_from_ros
from py_envs.baxter.tof import parse_line
from py_envs.imaging import write_png

GEOMETRY = TaskGeometry()


class FakeBaxter:
    """A right arm that moves toward its last command at `speed` rad/s, on a virtual clock."""

    def __init__(self, q0=arm.MEAN_POSE, speed: float = 1.0, stuck: bool = False):
        self.t = 0.0
        self.q = dict(zip(arm.ALL_NAMES, [*map(float, q0), 0.0], strict=True))
        self.target = dict(self.q)
        self.speed = speed
        self.stuck = stuck
        self.commands: list[tuple[float, tuple[str, ...], list[float]]] = []
        self.lock = threading.Lock()
        self.closed = False

    # -- Hardware
    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        with self.lock:
            self.t += seconds
            if not self.stuck:
                step = self.speed * seconds
                for name, goal in self.target.items():
                    self.q[name] += float(np.clip(goal - self.q[name], -step, step))

    def publish_joint_command(self, names, positions) -> None:
        with self.lock:
            self.commands.append((self.t, tuple(names), list(positions)))
            self.target = dict(zip(names, positions, strict=True))

    def joint_states(self):
        with self.lock:
            return dict(self.q)

    def camera_frame(self):
        # A 320×200 frame whose colour follows the hand: deterministic, so check_env's seeding holds.
        hand = kinematics.hand_position(np.array([self.q[n] for n in arm.NAMES]))
        frame = np.zeros((camera.HEIGHT, camera.WIDTH, 3), np.uint8)
        frame[..., 0] = int(hand[0] * 255) % 256
        frame[..., 1] = int(-hand[1] * 255) % 256
        frame[:, : camera.WIDTH // 2, 2] = int(hand[2] * 255) % 256
        return frame

    def tof_mm(self):
        # The peg's bottom above the tube's floor when the hand is over the tube's axis.
        hand = kinematics.hand_position(np.array([self.q[n] for n in arm.NAMES]))
        if np.linalg.norm(hand[:2] - np.asarray(GEOMETRY.tube_xy)) > 0.005:
            return None
        depth = hand[2] - GEOMETRY.string_length - GEOMETRY.peg_length - GEOMETRY.tube_bottom_z
        return max(depth, 0.0) * 1000.0

    def close(self) -> None:
        self.closed = True

    # -- for the tests
    def joints6(self) -> np.ndarray:
        return np.array([self.q[n] for n in arm.NAMES])

    def command_times(self, since: int = 0) -> np.ndarray:
        return np.array([c[0] for c in self.commands[since:]])


def backend(fake: FakeBaxter, **kw) -> RealBaxterBackend:
    kw.setdefault("start_watchdog", False)
    return RealBaxterBackend(fake, **kw)


def fake_env(fake: FakeBaxter | None = None, **kw) -> BaxterInsertionRealEnv:
    return BaxterInsertionRealEnv(hardware=fake or FakeBaxter(), **kw)


def test_check_env_passes_with_the_fake_robot():
    env = fake_env()
    check_env(env, skip_render_check=False)
    env.close()


def test_move_publishes_position_commands_at_100_hz_until_within_threshold():
    fake = FakeBaxter(speed=0.5)
    b = backend(fake)
    target = arm.MEAN_POSE + np.array([0.05, -0.05, 0.05, -0.05, 0.05, -0.05])
    result = b.move_to(target, lambda q: True)
    assert result.reached and not result.stopped_by_guard
    times = fake.command_times()
    assert np.allclose(np.diff(times), 0.01)  # one JointCommand every 10 ms
    # 0.05 rad at 0.5 rad/s is 100 ms; it stops at the first reading within 0.0087 rad.
    assert len(fake.commands) == pytest.approx(int(np.ceil((0.05 - arm.SETTLE_THRESHOLD) / 0.005)), abs=1)
    for _, names, positions in fake.commands:
        assert names == arm.ALL_NAMES
        assert positions[:6] == pytest.approx(target.tolist())
        assert positions[6] == arm.W2_ANGLE  # w2 is held at 0
    assert np.max(np.abs(fake.joints6() - target)) < arm.SETTLE_THRESHOLD


def test_move_gives_up_at_the_timeout_and_holds_where_the_arm_is():
    fake = FakeBaxter(stuck=True)
    b = backend(fake, move_timeout_s=0.5)
    result = b.move_to(arm.MEAN_POSE + 0.05, lambda q: True)
    assert not result.reached and not result.stopped_by_guard
    assert fake.t == pytest.approx(0.5, abs=0.011)
    assert len(fake.commands) == pytest.approx(50, abs=1)
    fake.t += 5.0
    assert b.watchdog_tick()
    assert fake.commands[-1][2][:6] == pytest.approx(arm.MEAN_POSE.tolist())  # the measured pose, not the target


def test_guard_stops_the_motion_and_holds_the_measured_pose():
    fake = FakeBaxter(speed=0.5)
    b = backend(fake)
    start = fake.joints6()
    target = start + np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])
    stop_at = start[1] + 0.02
    result = b.move_to(target, lambda q: q[1] < stop_at)
    assert result.stopped_by_guard and not result.reached
    last = fake.commands[-1][2]
    assert last[1] >= stop_at and last[1] < target[1]  # commanded to stay where it was measured
    assert last[:6] == pytest.approx(fake.joints6().tolist())


def test_reset_moves_to_the_start_pose_at_bounded_speed_then_rests():
    start = arm.MEAN_POSE + np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.25])
    fake = FakeBaxter(q0=start, speed=2.0)
    b = backend(fake, reset_speed=0.3, rest_s=0.5)
    b.go_to_start(arm.MEAN_POSE)
    waypoints = np.array([c[2][:6] for c in fake.commands])
    assert np.max(np.abs(np.diff(waypoints, axis=0))) <= 0.3 * 0.01 + 1e-12  # ≤ 0.3 rad/s per joint
    assert np.max(np.abs(waypoints[0] - start)) <= 0.003 + 1e-12
    assert fake.commands[-1][2][:6] == pytest.approx(arm.MEAN_POSE.tolist())
    # 0.3 rad at 0.3 rad/s: at least 1 s of travel, then 0.5 s of rest.
    assert fake.t >= 1.5
    assert fake.joints6() == pytest.approx(arm.MEAN_POSE, abs=1e-12)


def test_watchdog_holds_the_pose_only_when_no_step_comes():
    fake = FakeBaxter()
    b = backend(fake, watchdog_s=1.0)
    target = arm.MEAN_POSE + 0.02
    b.move_to(target, lambda q: True)
    b.step_done()
    sent = len(fake.commands)
    fake.t += 0.5
    assert not b.watchdog_tick() and len(fake.commands) == sent  # a step is still expected
    fake.t += 0.6
    assert b.watchdog_tick()
    assert fake.commands[-1][2][:6] == pytest.approx(target.tolist())  # holds the reached target


def test_watchdog_thread_commands_the_hold_on_its_own():
    fake = FakeBaxter()
    b = RealBaxterBackend(fake, watchdog_s=1.0, hold_hz=100.0, start_watchdog=True)
    try:
        b.move_to(arm.MEAN_POSE + 0.01, lambda q: True)
        b.step_done()
        sent = len(fake.commands)
        with fake.lock:
            fake.t += 2.0  # the agent went quiet for 2 s
        deadline = time.monotonic() + 2.0
        while len(fake.commands) == sent and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(fake.commands) > sent
    finally:
        b.close()
    assert fake.closed


def ceiling_env(fake: FakeBaxter, hard_z: float | None = None):
    """A box whose ceiling is 2.1 cm above the mean pose's hand: one step raising the hand leaves it.
    `hard_z`: the hard envelope's margin above the ceiling (x, y keep the default)."""
    ceiling = round(float(kinematics.hand_position(arm.MEAN_POSE)[2]) + 0.021, 4)
    geometry = {"box_upper": [0.79, -0.37, ceiling]}
    if hard_z is not None:
        geometry["hard_margin"] = [GEOMETRY.hard_margin[0], GEOMETRY.hard_margin[1], hard_z]
    env = fake_env(fake, geometry=geometry)
    obs, _ = env.reset(options={"start_pose": arm.MEAN_POSE.tolist()})
    action = (0.05 * np.sign(kinematics.position_jacobian(obs["joints"])[2])).astype(np.float32)  # straight up
    return env, obs, action, ceiling


def test_a_step_leaving_the_box_is_sent_to_the_robot_and_observed_outside():
    fake = FakeBaxter()
    env, obs, action, ceiling = ceiling_env(fake)
    target = obs["joints"] + action
    assert ceiling < kinematics.hand_position(target)[2] < env.geometry.hard_upper[2]
    sent = len(fake.commands)
    obs2, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info["termination"] == "workspace" and info["is_success"] is False
    assert info["violation"].startswith("ee_box") and info["reached"] is True
    assert len(fake.commands) > sent and fake.commands[-1][2][:6] == pytest.approx(target.tolist())
    assert np.max(np.abs(obs2["joints"] - target)) < arm.SETTLE_THRESHOLD  # the robot went there
    assert np.array_equal(obs2["joints"], fake.joints6())
    hand = kinematics.hand_position(obs2["joints"])
    assert hand[2] > ceiling + 0.01 and not env.geometry.in_box(hand)
    meta = env.metadata["envserver_constraints"][1]
    assert meta["upper"][2] == ceiling and meta["hard_upper"][2] == pytest.approx(ceiling + GEOMETRY.hard_margin[2])
    env.close()


def test_a_target_beyond_the_hard_envelope_sends_no_command_and_ends_the_episode():
    fake = FakeBaxter()
    env, obs, action, ceiling = ceiling_env(fake, hard_z=0.005)
    assert kinematics.hand_position(obs["joints"] + action)[2] > ceiling + 0.005
    sent, before = len(fake.commands), fake.joints6()
    obs2, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info["termination"] == "workspace" and info["is_success"] is False
    assert info["violation"].startswith("hard_box") and "not executed" in info["violation"]
    assert len(fake.commands) == sent  # nothing was sent to the robot
    assert np.array_equal(fake.joints6(), before)
    assert np.array_equal(obs2["joints"], obs["joints"])
    assert env.metadata["envserver_constraints"][1]["hard_upper"][2] == pytest.approx(ceiling + 0.005)
    env.close()


def test_a_hand_leaving_the_hard_envelope_while_moving_is_stopped_and_held():
    # A faulty robot: once armed, it drives s1 0.3 rad away from every commanded position, the way
    # that raises the hand (s1 down: dz/ds1 = -0.55 m/rad at the mean pose), as a servo fault might.
    class Faulty(FakeBaxter):
        offset = 0.0

        def publish_joint_command(self, names, positions):
            super().publish_joint_command(names, positions)
            self.target[arm.NAMES[1]] = positions[1] - self.offset

    fake = Faulty(speed=1.0)  # 0.01 rad, 5.5 mm of hand per 10 ms tick
    env, *_ = ceiling_env(fake, hard_z=0.03)
    fake.offset = 0.3
    obs2, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))  # "stay where you are"
    assert (reward, terminated, truncated, info["termination"]) == (-1.0, True, False, "workspace")
    assert info["violation"].startswith("hard_box: the measured hand left the hard envelope")
    hand = kinematics.hand_position(obs2["joints"])
    # Stopped at the first reading beyond the envelope's 1 cm tolerance: one tick's travel past it.
    guard_z = env.geometry.hard_upper[2] + 0.01
    assert guard_z < hand[2] < guard_z + 0.006
    assert fake.commands[-1][2][:6] == pytest.approx(obs2["joints"].tolist())  # held where it was measured
    env.close()


def test_insertion_reward_and_success_from_the_tof_reading():
    fake = FakeBaxter()
    env = fake_env(fake)
    env.reset(options={"start_pose": arm.MEAN_POSE.tolist()})
    from py_envs.baxter.demo import ScriptedDemonstrator

    demo = ScriptedDemonstrator()
    rewards = []
    obs = {"joints": fake.joints6()}
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(demo.act(obs["joints"]))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and info["termination"] == "success" and info["is_success"] is True
    assert rewards[-1] >= 0.9
    assert all(0.0 <= r < 0.9 for r in rewards[:-1])
    # The reward is the inserted fraction the ToF reading implies, from the task layer's formula.
    depth_m = info["range_mm"] / 1000.0
    assert rewards[-1] == pytest.approx(min(max((GEOMETRY.tube_depth - depth_m) / GEOMETRY.peg_length, 0.0), 1.0))
    env.close()


def test_observation_image_is_the_shared_preprocessing_of_the_camera_frame(tmp_path):
    fake = FakeBaxter()
    env = fake_env(fake)
    obs, _ = env.reset(seed=3)
    write_png(tmp_path / "baxter_real_fake_obs.png", obs["image"])
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert np.array_equal(obs["image"], camera.preprocess(fake.camera_frame()))
    assert np.array_equal(env.render(), fake.camera_frame())
    env.close()


def test_spec_metadata_carries_the_real_timeouts_and_the_same_constraints_as_the_twin():
    env = fake_env()
    meta = env.metadata
    assert meta["envserver_timeouts"]["step_s"] == pytest.approx(10.0)  # 5 s settle timeout + 5 s
    assert meta["envserver_timeouts"]["reset_s"] > 20.0  # a slow move across the range
    kinds = [c["type"] for c in meta["envserver_constraints"]]
    assert kinds == ["joint_box", "ee_box"]
    assert meta["envserver_constraints"][1]["lower"] == list(GEOMETRY.box_lower)
    assert meta["envserver_constraints"][1]["hard_lower"] == list(GEOMETRY.hard_lower)
    assert meta["envserver_constraints"][1]["hard_upper"] == list(GEOMETRY.hard_upper)
    env.close()


def test_without_ros_making_the_env_names_what_is_missing():
    has_roslibpy = importlib.util.find_spec("roslibpy") is not None
    with pytest.raises(BaxterUnavailable) as err:
        gymnasium.make("py_envs/BaxterInsertion-v0", port=1)  # nothing listens on port 1
    message = str(err.value)
    if has_roslibpy:
        assert "rosbridge" in message and "ws://localhost:1" in message
    else:
        assert "roslibpy is not installed" in message and "pip install" in message


def test_rosbridge_images_decode_to_rgb():
    bgra = np.zeros((2, 3, 4), np.uint8)
    bgra[..., 0], bgra[..., 1], bgra[..., 2], bgra[..., 3] = 10, 20, 30, 255  # B, G, R, A
    padded = np.concatenate([bgra.reshape(2, 12), np.full((2, 4), 99, np.uint8)], axis=1)  # step 16 > 12
    msg = {
        "height": 2,
        "width": 3,
        "encoding": "bgra8",
        "step": 16,
        "data": base64.b64encode(padded.tobytes()).decode(),
    }
    rgb = image_from_ros(msg)
    assert rgb.shape == (2, 3, 3)
    assert rgb[0, 0].tolist() == [30, 20, 10]
    mono = image_from_ros({"height": 1, "width": 2, "encoding": "mono8", "step": 2, "data": [7, 9]})
    assert mono.tolist() == [[[7, 7, 7], [9, 9, 9]]]
    with pytest.raises(ValueError, match="unsupported image encoding"):
        image_from_ros({**msg, "encoding": "16UC1"})


def test_tof_lines_parse_to_millimetres_or_nothing():
    assert parse_line(b"42\r\n") == 42.0
    assert parse_line("0") == 0.0
    assert parse_line(b"255\n") is None  # the VL6180's "no target"
    assert parse_line(b"") is None
    assert parse_line(b"garbage") is None
