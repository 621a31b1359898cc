"""The A3 avoidance layer: hand-worked overrides, and no contact in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env as fe
from formation_env.sim.avoidance import avoidance_override
from formation_env.sim.obstacles import pack_polygons, polygon_distance

WALL = np.array([[1.0, -1.0], [2.0, -1.0], [2.0, 1.0], [1.0, 1.0]])
DT = 0.1


def layer(poses, commands, radius=0.2, distance=0.5, turn=0.5, walls=(WALL,)):
    vertices, valid = pack_polygons(list(walls)) if walls else (None, None)
    return avoidance_override(
        np.asarray(poses, float),
        np.asarray(commands, float),
        DT,
        radius,
        distance,
        turn,
        vertices,
        valid,
    )


def test_braking_and_steering_in_front_of_a_wall_by_hand():
    # 0.25 m from the wall, radius 0.2: gap 0.05 m. An obstacle may take half
    # the gap per step: 0.025 m in 0.1 s, so v <= 0.25 m/s. The wall is dead
    # ahead: turn right at 0.5 (1 - 0.05 / 0.5) = 0.45 rad/s.
    out = layer([[0.75, 0.0, 0.0], [-5.0, 0.0, 0.0]], [[0.5, 0.1], [0.5, 0.1]])
    np.testing.assert_allclose(out.command[0], [0.25, 0.1 - 0.45])
    np.testing.assert_allclose(out.command[1], [0.5, 0.1])  # far: unchanged
    assert out.active.tolist() == [True, False]


def test_moving_away_or_slow_enough_is_left_alone():
    # Backing away from the wall, and a crawl that closes less than half the gap.
    out = layer([[0.75, 0.0, 0.0], [0.75, 5.0, 0.0]], [[-0.5, 0.2], [0.5, 0.0]])
    np.testing.assert_allclose(out.command, [[-0.5, 0.2], [0.5, 0.0]])
    # Heading along the wall (no closing speed): unchanged too.
    out = layer([[0.5, -1.5, 0.0]], [[0.6, 0.0]])
    np.testing.assert_allclose(out.command, [[0.6, 0.0]])
    assert not out.active.any()


def test_a_hazard_on_the_left_turns_the_robot_right_and_behind_when_reversing():
    # 0.25 m left of the wall's edge x = 1, heading 45 degrees right of it:
    # the wall is on the left of the heading; the closing speed is
    # v cos(45) = 0.424 > 0.5 * 0.05 / 0.1 = 0.25, so v = 0.25 / cos(45).
    out = layer([[0.75, 0.0, -np.pi / 4]], [[0.6, 0.0]])
    np.testing.assert_allclose(out.command[0], [0.25 / np.cos(np.pi / 4), -0.45])
    # Reversing south-west towards the wall's edge x = 2 on the west: it is on
    # the right of the motion, so the robot turns left (+).
    out = layer([[2.25, 0.0, np.pi / 4]], [[-0.6, 0.0]])
    np.testing.assert_allclose(out.command[0], [-0.25 / np.cos(np.pi / 4), 0.45])


def test_two_robots_head_on_share_the_gap():
    # 1 m apart, radius 0.4: gap 0.2; each may close a quarter: 0.05 m per step.
    out = layer(
        [[0.0, 0.0, 0.0], [1.0, 0.0, np.pi]],
        [[0.6, 0.0], [0.6, 0.0]],
        0.4,
        0.5,
        0.5,
        (),
    )
    np.testing.assert_allclose(out.command[:, 0], [0.5, 0.5])
    # Dead ahead: both turn right (and so pass each other on the left).
    assert np.all(out.command[:, 1] < 0)


def test_inside_an_obstacle_only_moving_out_is_allowed():
    out = layer([[1.2, 0.0, 0.0], [1.2, 0.0, np.pi]], [[0.5, 0.0], [0.5, 0.0]], 0.0)
    assert out.command[0, 0] == 0.0  # deeper: stopped
    assert out.command[1, 0] == 0.5  # out through the near edge: free


def test_a_robot_driven_at_a_wall_never_touches_it():
    pose = np.array([[-1.0, 0.3, 0.05]])
    for _ in range(400):
        command = layer(pose, [[0.6, 0.0]], turn=0.0).command
        pose = fe.unicycle_step(pose, np.clip(command, fe.PAPER_LIMITS.low, 0.6), DT)
        assert polygon_distance(pose[0, :2], WALL).distance > 0.2
    assert polygon_distance(pose[0, :2], WALL).distance < 0.2 + 1e-3  # it got there


def straight_at_a_wall(avoidance: bool):
    wall = [[3.0, -4.0], [4.0, -4.0], [4.0, 4.0], [3.0, 4.0]]
    env = fe.parallel_env(
        "straight",
        obstacles=[wall],
        initial_noise=(0.0, 0.0),
        safety_radius=0.2,
        avoidance=avoidance,
    )
    env.reset(seed=0)
    contact = []
    while env.agents:
        _, _, _, _, infos = env.step({a: np.array([0.6, 0.0]) for a in env.agents})
        contact.append([infos[a]["contact"] for a in infos])
        assert ("avoiding" in infos["robot_2"]) == avoidance
        assert all(isinstance(infos[a].get("avoiding", False), bool) for a in infos)
        assert all(isinstance(infos[a]["obstacle_distance"], float) for a in infos)
    return np.array(contact), env


def test_the_layer_keeps_the_whole_formation_off_the_wall():
    contact, env = straight_at_a_wall(avoidance=False)
    assert contact.any()  # without the layer, the followers drive into it
    contact, env = straight_at_a_wall(avoidance=True)
    assert not contact.any()
    assert env.sim.safety is not None and not env.sim.safety.contact.any()
    assert env.sim.poses[0, :, 0].max() < 3.0


def test_avoidance_flags_in_the_infos():
    env = fe.parallel_env("paper", avoidance=True)
    _, infos = env.reset(seed=0)
    assert {infos[a]["avoiding"] for a in infos} == {False}
    assert "contact" not in infos["robot_2"]  # no safety radius: not reported
    with pytest.raises(ValueError, match="avoidance must be True or False"):
        fe.parallel_env("paper", avoidance="yes")
