"""The compiled step kernels against the array functions and independent math.

The kernels (``formation_env.sim.kernels``) evaluate, per robot, the formulas of
the array functions of ``unicycle``, ``geometry`` and ``tracking``; here
they are held to those functions on random and edge-case input (SSOC with
coincident leaders, collinear references, disjoint and tangent circles), and
to a fine RK4 of eq. (1) and hand-worked cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_env.model.geometry import (
    formation_parameters,
    sboc_desired_pose,
    ssoc_desired_position,
    ssoc_point_row,
)
from formation_env.model.tracking import CostWeights, kanayama_error, stage_cost
from formation_env.model.unicycle import (
    PAPER_LIMITS,
    unicycle_derivative,
    unicycle_step,
    wrap_angle,
)
from formation_env.sim import kernels

RNG = np.random.default_rng(20261213)


def angle_gap(a, b):
    """``|a - b|`` on the circle."""
    return np.abs(np.remainder(np.asarray(a) - b + np.pi, 2.0 * np.pi) - np.pi)


def soa(array):
    """``(B, n, c)`` as the kernels' component-first ``(c, B, n)``."""
    return np.ascontiguousarray(np.moveaxis(array, -1, 0))


def random_poses(batch, n, spread=5.0):
    poses = RNG.uniform(-spread, spread, size=(batch, n, 3))
    poses[..., 2] = RNG.uniform(-np.pi, np.pi, size=(batch, n))
    return poses


# ------------------------------------------------------------------ (22)


def test_clip_actions_bounds_and_flags_like_numpy():
    wanted = RNG.uniform(-1.5, 1.5, size=(2, 7, 4))
    wanted[:, 0, :2] = 0.0
    wanted[0, 0, 0] = PAPER_LIMITS.v_max + 1e-9  # round-off: not clipping
    wanted[1, 0, 1] = PAPER_LIMITS.omega_min - 1e-3  # clipping
    act = np.empty_like(wanted)
    clipped = np.empty(wanted.shape[1:], dtype=bool)
    low, high = PAPER_LIMITS.low, PAPER_LIMITS.high
    for b in range(wanted.shape[1]):
        kernels._clip_range(b, b + 1, wanted, low, high, 1e-6, act, clipped)
    expected = np.clip(wanted, low[:, None, None], high[:, None, None])
    np.testing.assert_array_equal(act, expected)
    np.testing.assert_array_equal(
        clipped, (np.abs(expected - wanted) > 1e-6).any(axis=0)
    )
    assert not clipped[0, 0] and clipped[0, 1]


# ------------------------------------------------------------------- (1)


def rk4(pose, action, dt, steps=2000):
    h = dt / steps
    state = np.array(pose, dtype=np.float64)
    for _ in range(steps):
        k1 = unicycle_derivative(state, action)
        k2 = unicycle_derivative(state + 0.5 * h * k1, action)
        k3 = unicycle_derivative(state + 0.5 * h * k2, action)
        k4 = unicycle_derivative(state + h * k3, action)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


def test_advance_matches_unicycle_step_and_a_fine_rk4():
    poses = random_poses(16, 3)
    actions = RNG.uniform(-0.6, 0.6, size=(16, 3, 2))
    actions[0, 0, 1] = 0.0  # the straight-line limit
    actions[0, 1, 1] = 1e-12
    out = np.empty((3, 16, 3))
    kernels.advance(soa(poses), soa(actions), 0.1, out)
    got = np.moveaxis(out, 0, -1)
    expected = unicycle_step(poses, actions, 0.1)
    np.testing.assert_allclose(got[..., :2], expected[..., :2], rtol=0, atol=1e-13)
    assert angle_gap(got[..., 2], expected[..., 2]).max() < 1e-13
    assert np.all((got[..., 2] >= -np.pi) & (got[..., 2] < np.pi))
    for b, j in [(0, 0), (0, 1), (3, 2), (9, 1)]:
        fine = rk4(poses[b, j], actions[b, j], 0.1)
        np.testing.assert_allclose(got[b, j, :2], fine[:2], atol=1e-11)
        assert angle_gap(got[b, j, 2], fine[2]) < 1e-11


def test_advance_hand_case_quarter_circle():
    # v = pi/2 m/s, omega = pi/2 rad/s for 1 s: a quarter of the unit circle.
    pose = np.zeros((3, 1, 1))
    act = np.array([math.pi / 2, math.pi / 2]).reshape(2, 1, 1)
    out = np.empty_like(pose)
    kernels.advance(pose, act, 1.0, out)
    np.testing.assert_allclose(out.ravel(), [1.0, 1.0, math.pi / 2], atol=1e-15)


# --------------------------------------------- (4), SSOC, (5), (13) at once


def reference_track(poses, rows, first, second, ssoc, weights):
    """The tracking state from the array functions, robot by robot."""
    batch, n, _ = poses.shape
    desired = np.empty((batch, n, 3))
    for b in range(batch):
        for j in range(n):
            if j == 0:
                desired[b, 0] = rows[b, 0, :3]
                continue
            lead_i, lead_k = poses[b, first[b, j]], poses[b, second[b, j]]
            sep, bear, dev, sep2 = rows[b, j, 5:9]
            desired[b, j] = sboc_desired_pose(lead_i, sep, bear, dev)
            if ssoc[b, j]:
                desired[b, j, :2] = ssoc_desired_position(
                    lead_i, lead_k, sep, sep2, desired[b, j]
                )
    error = kanayama_error(poses, desired)
    return desired, error, stage_cost(error, weights)


def run_track(poses, rows, first, second, ssoc, weights):
    batch, n, _ = poses.shape
    desired = np.empty((3, batch, n))
    observation = np.empty((5, batch, n))
    cost = np.empty((batch, n))
    kernels.track(
        soa(poses),
        soa(rows),
        first,
        second,
        ssoc,
        weights.as_array(),
        desired,
        observation,
        cost,
    )
    return np.moveaxis(desired, 0, -1), np.moveaxis(observation, 0, -1), cost


def random_case(batch, n):
    poses = random_poses(batch, n)
    rows = np.zeros((batch, n, 10))
    rows[..., :3] = random_poses(batch, n)
    rows[..., 3] = RNG.uniform(0.0, 0.6, size=(batch, n))
    rows[..., 4] = RNG.uniform(-0.5, 0.5, size=(batch, n))
    rows[..., 5] = RNG.uniform(0.0, 3.0, size=(batch, n))
    rows[..., 6] = RNG.uniform(-np.pi, np.pi, size=(batch, n))
    rows[..., 7] = RNG.uniform(-1.0, 1.0, size=(batch, n))
    rows[..., 8] = RNG.uniform(0.0, 3.0, size=(batch, n))
    rows[..., 9] = RNG.choice([-1.0, 0.0, 1.0], size=(batch, n))
    first = np.zeros((batch, n), dtype=np.intp)
    second = np.zeros((batch, n), dtype=np.intp)
    for j in range(1, n):
        first[:, j] = RNG.integers(0, j, size=batch)
        second[:, j] = RNG.integers(0, j, size=batch)
    ssoc = RNG.random((batch, n)) < 0.5
    ssoc[:, 0] = False
    return poses, rows, first, second, ssoc


def assert_tracking_matches(poses, rows, first, second, ssoc, weights):
    desired, observation, cost = run_track(poses, rows, first, second, ssoc, weights)
    want_desired, want_error, want_cost = reference_track(
        poses, rows, first, second, ssoc, weights
    )
    np.testing.assert_allclose(desired[..., :2], want_desired[..., :2], atol=1e-12)
    assert angle_gap(desired[..., 2], want_desired[..., 2]).max() < 1e-12
    np.testing.assert_allclose(observation[..., :2], want_error[..., :2], atol=1e-12)
    assert angle_gap(observation[..., 2], want_error[..., 2]).max() < 1e-12
    np.testing.assert_array_equal(observation[..., 3:], rows[..., 3:5])
    # The cost is continuous in theta_e but for its wrap at +-pi.
    near_pi = np.abs(np.abs(want_error[..., 2]) - np.pi) < 1e-9
    np.testing.assert_allclose(cost[~near_pi], want_cost[~near_pi], rtol=1e-12)


def test_track_matches_the_array_functions_on_random_formations():
    weights = CostWeights(0.3, 0.2, 0.7)
    for n in (2, 3, 6):
        assert_tracking_matches(*random_case(64, n), weights)


def test_track_ssoc_edge_cases_match():
    poses, rows, first, second, ssoc = random_case(5, 3)
    first[:, 2], second[:, 2], ssoc[:, 2] = 0, 1, True
    # 0: coincident leaders; 1: collinear reference (side 0);
    # 2: disjoint circles; 3: tangent circles; 4: one leader on the other.
    poses[0, 1, :2] = poses[0, 0, :2]
    rows[1, 2, 9] = 0.0
    poses[2, 1, :2] = poses[2, 0, :2] + [10.0, 0.0]
    rows[2, 2, 5], rows[2, 2, 8] = 1.0, 1.0
    poses[3, 1, :2] = poses[3, 0, :2] + [2.0, 0.0]
    rows[3, 2, 5], rows[3, 2, 8] = 1.0, 1.0
    poses[4, 1, :2] = poses[4, 0, :2] + [1e-12, 0.0]
    assert_tracking_matches(poses, rows, first, second, ssoc, CostWeights())


def test_track_hand_case():
    # R1 at the origin heading +x; R2 1 m to its left wanted (psi = pi/2),
    # standing at (0, 0.5) heading +y: the desired point is 0.5 m ahead.
    poses = np.array([[[0.0, 0.0, 0.0], [0.0, 0.5, np.pi / 2]]])
    rows = np.zeros((1, 2, 10))
    rows[0, 1, 5:8] = (1.0, np.pi / 2, -np.pi / 2)  # theta_d = 0 + pi/2
    rows[0, 1, 3:5] = (0.25, 0.1)
    index = np.zeros((1, 2), dtype=np.intp)
    ssoc = np.zeros((1, 2), dtype=bool)
    desired, observation, cost = run_track(
        poses, rows, index, index, ssoc, CostWeights()
    )
    np.testing.assert_allclose(desired[0, 1], [0.0, 1.0, np.pi / 2], atol=1e-15)
    np.testing.assert_allclose(
        observation[0, 1], [0.5, 0.0, 0.0, 0.25, 0.1], atol=1e-15
    )
    assert cost[0, 1] == pytest.approx(0.1 * 0.25)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=6, max_size=6),
    st.floats(0.0, 5.0),
    st.floats(0.0, 5.0),
)
def test_ssoc_point_matches_ssoc_desired_position(coords, r_i, r_k):
    xi, yi, xk, yk, gx, gy = coords
    got = ssoc_point_row(xi, yi, xk, yk, r_i, r_k, gx, gy)
    want = ssoc_desired_position([xi, yi], [xk, yk], r_i, r_k, [gx, gy])
    np.testing.assert_allclose(got, want, atol=1e-9)


# ---------------------------------------------------------- formation


def test_formation_matches_formation_parameters():
    poses, _, first, second, _ = random_case(32, 4)
    out = np.empty((4, 32, 4))
    kernels.formation(soa(poses), first, second, out)
    got = np.moveaxis(out, 0, -1)
    lead_i = np.take_along_axis(poses, first[..., None], axis=1)
    lead_k = np.take_along_axis(poses, second[..., None], axis=1)
    sep, psi, beta = formation_parameters(lead_i, poses)
    np.testing.assert_allclose(got[..., 0], sep, atol=1e-12)
    assert angle_gap(got[..., 1], psi).max() < 1e-12
    assert angle_gap(got[..., 2], beta).max() < 1e-12
    np.testing.assert_allclose(
        got[..., 3], np.hypot(*(poses[..., :2] - lead_k[..., :2]).T).T, atol=1e-12
    )


def test_wrap_matches_wrap_angle():
    angles = np.concatenate(
        (RNG.uniform(-50, 50, 1000), [np.pi, -np.pi, 3 * np.pi, 0.0, -1e-300])
    )
    got = np.array([kernels._wrap(a) for a in angles])
    np.testing.assert_array_equal(got, wrap_angle(angles))
    assert np.all((got >= -np.pi) & (got < np.pi))


# ------------------------------------- the fused step and the separate kernels


def test_fused_step_matches_the_realism_step_built_from_the_separate_kernels():
    # safety_radius alone switches the simulator to its realism step (numpy
    # clipping, the law through control.rhlf_action, then advance and track),
    # without changing the motion; the plain step is the fused kernels.step.
    import formation_env as fe

    rng = np.random.default_rng(3)
    actions = rng.uniform([-0.6, -0.6], [0.7, 0.6], size=(300, 2, 2))
    runs = []
    for options in ({}, {"safety_radius": 1e-4}):
        env = fe.parallel_env("random", n_robots=3, **options)
        env.reset(seed=8)
        assert (env.sim._real is None) == (not options)
        poses = []
        for action in actions:
            if not env.agents:
                env.reset()
            env.step(dict(zip(env.agents, action, strict=True)))
            poses.append(env.sim.poses.copy())
        runs.append(np.array(poses))
    np.testing.assert_allclose(runs[1][..., :2], runs[0][..., :2], atol=1e-12)
    assert angle_gap(runs[1][..., 2], runs[0][..., 2]).max() < 1e-12


def test_one_kernel_step_gives_the_outputs_of_the_separate_kernels():
    # Without realism BatchedFormationEnv steps by kernels.agent_step (command,
    # step and outputs in one call); with safety_radius alone (the same motion)
    # by agent_command, the simulator's stages and agent_outputs one by one.
    from formation_env.batch import BatchedFormationEnv

    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.5, 1.5, size=(40, 6, 2, 2))
    actions[::7, :, :, 0] = 4.0  # clipped to the limits (22)
    outputs = []
    for options in ({}, {"safety_radius": 1e-4}):
        env = BatchedFormationEnv(6, "paper", max_cycles=15, **options)
        env.reset(seed=2)
        steps = [env.step(action) for action in actions]
        outputs.append(steps)
    for fused, separate in zip(*outputs, strict=True):
        np.testing.assert_allclose(fused.observation, separate.observation, atol=1e-6)
        np.testing.assert_allclose(fused.reward, separate.reward, rtol=1e-12)
        np.testing.assert_array_equal(fused.clipped, separate.clipped)
        np.testing.assert_array_equal(fused.truncated, separate.truncated)
    assert any(step.truncated.all() for step in outputs[0])  # auto-resets ran
    assert any(step.clipped.any() for step in outputs[0])
