"""NMPC (baselines.NMPCPolicy): its prediction, its optimality, its interface."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import formation_env
from formation_env.baselines import NMPCConfig, NMPCPolicy, RecedingHorizonConfig, plan
from formation_env.evaluation import resolve_policy
from formation_env.model.control import RHLFGains
from formation_env.model.symbolic import require_casadi
from formation_env.model.tracking import PAPER_WEIGHTS, error_dynamics

ca = pytest.importorskip("casadi")

from formation_env.baselines.nmpc import (  # noqa: E402
    goal_trajectory,
    horizon_cost,
    measured_twist,
    twist_step,
)
from formation_env.model.tracking import kanayama_error  # noqa: E402
from formation_env.model.unicycle import unicycle_step  # noqa: E402


def rk4_twist(pose, twist, dt, substeps=400):
    """A pose after ``dt`` of a constant body twist, by a fine RK4 of its ODE."""
    u, w, omega = twist

    def derivative(p):
        c, s = np.cos(p[2]), np.sin(p[2])
        return np.array([u * c - w * s, u * s + w * c, omega])

    p = np.array(pose, dtype=float)
    h = dt / substeps
    for _ in range(substeps):
        k1 = derivative(p)
        k2 = derivative(p + h / 2 * k1)
        k3 = derivative(p + h / 2 * k2)
        k4 = derivative(p + h * k3)
        p = p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return p


def rk4_horizon_cost(obs, inputs, step, substeps=400):
    """``J`` (9) of an input sequence by a fine RK4 of the error dynamics (6)."""
    error = np.array(obs[:3], dtype=float)
    v_r, omega_r = obs[3], obs[4]
    q = PAPER_WEIGHTS.as_array()
    h = step / substeps
    cost = 0.0
    for action in inputs:
        for _ in range(substeps):
            k1 = error_dynamics(error, v_r, omega_r, action)
            k2 = error_dynamics(error + h / 2 * k1, v_r, omega_r, action)
            k3 = error_dynamics(error + h / 2 * k2, v_r, omega_r, action)
            k4 = error_dynamics(error + h * k3, v_r, omega_r, action)
            error = error + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        cost += step * float(q @ error**2)
    return cost + 0.5 * float(error @ error)


def test_the_prediction_is_the_exact_solution_of_the_error_dynamics():
    rng = np.random.default_rng(3)
    steps, step = 6, 0.2
    for _ in range(3):
        obs = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-2, 2), 0.3, 0.2])
        inputs = np.column_stack(
            [rng.uniform(-0.5, 0.6, steps), rng.uniform(-0.5, 0.5, steps)]
        )
        # the reference velocities held: the desired pose moves as a unicycle
        goals = goal_trajectory(obs[:3], np.array([obs[3], 0.0, obs[4]]), steps, step)
        u = ca.SX.sym("u", 2 * steps)
        g = ca.SX.sym("g", 3 * steps)
        f = ca.Function("J", [u, g], [horizon_cost(u, g, steps, step, PAPER_WEIGHTS)])
        predicted = float(f(inputs.reshape(-1), goals.reshape(-1)))
        assert predicted == pytest.approx(rk4_horizon_cost(obs, inputs, step), rel=1e-9)


def test_the_twist_step_is_the_exact_solution_of_a_constant_twist():
    rng = np.random.default_rng(5)
    for _ in range(4):
        pose = rng.uniform(-2, 2, 3)
        twist = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-2, 2)])
        np.testing.assert_allclose(
            twist_step(pose, twist, 0.3), rk4_twist(pose, twist, 0.3), atol=1e-12
        )
    # without the sideways velocity it is the unicycle's exact step (1)
    pose, action = np.array([0.2, -0.1, 0.4]), np.array([0.3, -0.45])
    unicycle = unicycle_step(pose, action, 0.1)
    np.testing.assert_allclose(
        twist_step(pose, np.array([0.3, 0.0, -0.45]), 0.1), unicycle, atol=1e-15
    )


def test_the_measured_twist_is_the_desired_poses_motion_over_the_step():
    # A robot under some input and a desired pose under some twist, both in
    # the world (fine RK4); from the two errors (5) and the input alone the
    # twist comes back.
    rng = np.random.default_rng(11)
    dt = 0.1
    for _ in range(4):
        robot = rng.uniform(-2, 2, 3)
        goal = rng.uniform(-2, 2, 3)
        action = np.array([rng.uniform(-0.5, 0.6), rng.uniform(-0.5, 0.5)])
        twist = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)])
        before = kanayama_error(robot, goal)
        after = kanayama_error(
            rk4_twist(robot, [action[0], 0.0, action[1]], dt),
            rk4_twist(goal, twist, dt),
        )
        np.testing.assert_allclose(
            measured_twist(before, after, action, dt), twist, atol=1e-9
        )


def test_measuring_the_desired_poses_motion_predicts_the_ssoc_follower_better():
    # On paper's transient robot_3's desired point moves with robot_2's
    # errors, not with robot_3's reference velocities: the measured twist
    # predicts its next error better than the reference velocities do.
    env = formation_env.parallel_env(scenario="paper", max_cycles=25)
    policy = NMPCPolicy(NMPCConfig(horizon=0.5, measured_jump=None))
    observations, _ = env.reset(seed=0)
    policy.reset()
    misses = {"measured": [], "observed": []}
    while env.agents:
        obs = np.stack([observations[a] for a in env.agents]).astype(float)
        twists = {
            "measured": policy._twist(obs),
            "observed": np.column_stack((obs[:, 3], 0 * obs[:, 3], obs[:, 4])),
        }
        action = policy.act(obs)
        observations, *_ = env.step(dict(zip(env.agents, action, strict=True)))
        if not env.agents:
            break
        actual = np.stack([observations[a] for a in env.agents])[1, :2]
        moved = unicycle_step(np.zeros(3), action[1], 0.1)
        for name, twist in twists.items():
            goal = twist_step(obs[1, :3], twist[1], 0.1)
            predicted = kanayama_error(moved, goal)[:2]
            misses[name].append(np.hypot(*(predicted - actual)))
    # from the second step on (the first has no earlier observation)
    assert np.mean(misses["measured"][2:]) < 0.5 * np.mean(misses["observed"][2:])


def test_on_the_reference_it_applies_the_reference_velocities():
    # Zero error, feasible (v_r, omega_r): J = 0 exactly there, and only there.
    policy = NMPCPolicy(NMPCConfig(tolerance=1e-10))
    action = policy.act([0.0, 0.0, 0.0, 0.3, 0.1])
    np.testing.assert_allclose(action, [0.3, 0.1], atol=1e-5)
    assert policy.last_cost < 1e-9


def test_its_plan_is_no_worse_than_the_rhlf_candidates():
    # The closed loop of every RH-LF candidate is one input sequence of the
    # same horizon: the optimum over all sequences cannot predict more (on
    # RH-LF's problem: the terminal cost (12), no rate penalty).
    config = RecedingHorizonConfig(horizon=1.0)
    observations = np.array(
        [[0.5, -0.4, 0.3, 0.3, 0.05], [-0.2, 0.8, -1.0, 0.25, -0.1]]
    )
    chosen = plan(observations, RHLFGains(), config)
    policy = NMPCPolicy(
        NMPCConfig(horizon=1.0, terminal_time=None, rate_weight=0.0, tolerance=1e-10)
    )
    for obs, rh_cost in zip(observations, chosen.cost, strict=True):
        policy.reset()
        action = policy.act(obs)
        assert policy.last_status == "Solve_Succeeded"
        assert policy.last_cost <= rh_cost + 1e-9
        assert policy.last_cost < 0.999 * rh_cost  # and strictly better here
        assert np.all(action >= [-0.5, -0.5]) and np.all(action <= [0.6, 0.5])


def test_it_runs_in_the_env_by_name_inside_the_limits_and_warm_starts():
    env = formation_env.parallel_env(scenario="paper", max_cycles=8)
    policy = resolve_policy("nmpc")
    assert isinstance(policy, NMPCPolicy)
    observations, _ = env.reset(seed=0)
    policy.reset()
    iterations = []
    while env.agents:
        actions = policy(observations)
        iterations.append(policy.last_iterations)
        for action in actions.values():
            assert action.dtype == np.float32
            assert -0.5 <= action[0] <= 0.6 and -0.5 <= action[1] <= 0.5
        observations, *_ = env.step(actions)
    # the shifted previous plan is a good start: later solves take few steps
    assert max(iterations[3:]) < iterations[0]
    policy.reset()
    assert not policy._guess


def test_batch_shapes_and_bad_input():
    policy = NMPCPolicy(NMPCConfig(horizon=0.5))
    obs = np.zeros((2, 3, 5))
    obs[..., 3] = 0.3
    assert policy.act(obs).shape == (2, 3, 2)
    assert policy.act(np.zeros((0, 5))).shape == (0, 2)
    with pytest.raises(ValueError, match="shape"):
        policy.act(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        policy.act([np.nan, 0, 0, 0.3, 0])


@pytest.mark.parametrize(("noise", "low", "high"), [(0.0, 0.8, 1.0), (0.02, 0.0, 0.1)])
def test_a_measured_twist_that_jumps_is_not_used(noise, low, high):
    # On paper the measured twist moves smoothly and is used on most steps;
    # measured from poses with 2 cm of noise it jumps, and the reference
    # velocities are used instead.
    env = formation_env.parallel_env(scenario="paper", max_cycles=30, pose_noise=noise)
    policy = NMPCPolicy(NMPCConfig(horizon=0.5))
    observations, _ = env.reset(seed=0)
    policy.reset()
    used = []
    while env.agents:
        obs = np.stack([observations[a] for a in env.agents]).astype(float)
        observed = np.column_stack((obs[:, 3], 0 * obs[:, 3], obs[:, 4]))
        used.append(np.any(policy._twist(obs) != observed, axis=-1))
        action = policy.act(obs)
        observations, *_ = env.step(dict(zip(env.agents, action, strict=True)))
    share = np.mean(used[2:])  # from the third step on (two measurements)
    assert low <= share <= high


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"step": 0.0}, "step"),
        ({"horizon": 0.05}, "horizon"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"reference_motion": "held"}, "reference_motion"),
        ({"terminal_time": -1.0}, "terminal_time"),
        ({"rate_weight": -0.1}, "rate_weight"),
        ({"measured_jump": 0.0}, "measured_jump"),
    ],
)
def test_bad_config_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NMPCConfig(**kwargs)


def test_without_casadi_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match=r"\.\[mpc\]"):
        require_casadi()
