"""The baselines: RH-LF (feedback and receding-horizon modes) and Kanayama's law.

Expected values are worked by hand from the paper's equations (14), (19),
(23) and from Kanayama et al. (1990); the closed-loop checks run the env.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import formation_env as fe
from formation_env.baselines import (
    KanayamaPolicy,
    RecedingHorizonConfig,
    RHLFPolicy,
    in_terminal_region,
    plan,
)
from formation_env.baselines.receding_horizon import PAPER_MARGINS, error_step
from formation_env.model.control import (
    PAPER_GAINS,
    law_parameters,
    law_row,
    margin_law_row,
    rhlf_action,
    rhlf_feedback,
)

V_LOW, V_HIGH, W_LOW, W_HIGH = -0.5, 0.6, -0.5, 0.5

# ------------------------------------------------------------- feedback mode

# (x_e, y_e, theta_e, v_r, omega_r) -> (v, omega), worked by hand with
# q1 = q2 = 0.1, q3 = 0.05, margin 0.1, x_eps = 0.01, y_eps = 0.1, k1_max = 10.
# cos(0.3) = 0.955336489, sin(0.3) = 0.295520207.
HAND_WORKED = [
    # law (14)/(23): k1 = 0.2 + 0.1 (0.1/0.2)^2 = 0.225, k2 = 0.1 + sin(0.3),
    # k3 = 0.15: v = 0.3 cos(0.3) + 0.225 * 0.2, w = 0.05 + k2 0.1 + 0.15 0.3
    ((0.2, 0.1, 0.3, 0.3, 0.05), (0.331600947, 0.134552021), 0, False),
    # theta_e < 0: sin(theta)/theta is even, k2 the same
    ((0.2, 0.1, -0.3, 0.3, 0.05), (0.331600947, 0.044552021), 0, False),
    # zero error: the reference velocities (k1 is then the guard's)
    ((0.0, 0.0, 0.0, 0.3, 0.1), (0.3, 0.1), 2, False),
    # y_e = 0: k1 = 0.2 exactly, v = 0.3 + 0.2 * 0.5
    ((0.5, 0.0, 0.0, 0.3, 0.0), (0.4, 0.0), 0, False),
    # v saturates: v = 0.3 + 0.2 * 2 = 0.7 -> 0.6
    ((2.0, 0.0, 0.0, 0.3, 0.0), (0.6, 0.0), 0, True),
    # switch (|x_e| <= 0.01, |y_e| >= 0.1): w = 0.4 * 0.5 = 0.2,
    # v = 0.3 + y_e w = 0.3 + 0.5 * 0.2 = 0.4 (x_e' = 0 in (6))
    ((0.005, 0.5, 0.0, 0.3, 0.0), (0.4, 0.2), 1, False),
    # switch with a clipped omega: w = 0.4 * 2 = 0.8 -> 0.5, v = 0.3 + 2 * 0.5 -> 0.6
    ((0.0, 2.0, 0.0, 0.3, 0.0), (0.6, 0.5), 1, True),
    # switch needs |y_e| >= y_eps: here y_e = 0.05, so the guard caps k1
    # (0.2 + 0.1 * 25 = 2.7 < 10: no) -> the law: v = 0.3 + 2.7 * 0.01
    ((0.01, 0.05, 0.0, 0.3, 0.0), (0.327, 0.02), 0, False),
    # guard: |x_e| = 0.02 > x_eps, k1 = 0.2 + 0.1 * 625 = 62.7 -> 10,
    # v = 0.3 + 10 * 0.02 = 0.5, w = 0.4 * 0.5 = 0.2
    ((0.02, 0.5, 0.0, 0.3, 0.0), (0.5, 0.2), 2, False),
]


@pytest.mark.parametrize(("obs", "expected", "branch", "saturated"), HAND_WORKED)
def test_feedback_mode_hand_worked(obs, expected, branch, saturated):
    out = RHLFPolicy().step(np.array(obs))
    np.testing.assert_allclose(out.action, expected, atol=1e-9)
    assert out.branch == branch
    assert bool(out.saturated) == saturated


def test_feedback_mode_parameters_are_used():
    obs = np.array([0.2, 0.1, 0.3, 0.3, 0.05])
    # q1 = 0.2, q2 = 0.3, q3 = 0.1: k1 = 0.1 + 0.2 + 0.3/4 = 0.375, k3 = 0.2
    out = RHLFPolicy(q1=0.2, q2=0.3, q3=0.1).act(obs)
    np.testing.assert_allclose(out, [0.286600947 + 0.075, 0.05 + 0.039552021 + 0.06])
    # a looser guard: k1 = 62.7 is kept and v = 0.3 + 1.254 saturates
    loose = RHLFPolicy(k1_max=100.0).step(np.array([0.02, 0.5, 0.0, 0.3, 0.0]))
    np.testing.assert_allclose(loose.action, [0.6, 0.2])
    assert loose.branch == 0 and loose.saturated
    # a wider switch band catches |x_e| = 0.02: v = 0.3 + 0.5 * 0.2
    wide = RHLFPolicy(x_eps=0.05).step(np.array([0.02, 0.5, 0.0, 0.3, 0.0]))
    np.testing.assert_allclose(wide.action, [0.4, 0.2])
    assert wide.branch == 1


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="mode"):
        RHLFPolicy(mode="mpc")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="x_eps < y_eps"):
        RHLFPolicy(x_eps=0.2, y_eps=0.1)
    with pytest.raises(ValueError, match="q1, q2, q3"):
        RHLFPolicy(q2=-0.1)
    with pytest.raises(ValueError, match="horizon"):
        RecedingHorizonConfig(horizon=0.01)
    with pytest.raises(ValueError, match="margins"):
        RecedingHorizonConfig(k1_margins=(0.1, -1.0))


def test_terminal_region_hand_worked():
    # (19) with k = (0.2, 0.4, 0.15), v_r = 0.3: x_e in [-0.8/0.2, 0.3/0.2];
    # 0.4 y_e in [-0.5 + 0.15 pi, 0.5 - 0.15 pi] = [-0.0288, 0.0288]
    k = np.array([0.2, 0.4, 0.15])
    assert in_terminal_region([0.1, 0.0, 0.0, 0.3, 0.0], k)
    assert in_terminal_region([1.49, 0.07, 0.0, 0.3, 0.0], k)
    assert not in_terminal_region([1.51, 0.0, 0.0, 0.3, 0.0], k)
    assert not in_terminal_region([-4.01, 0.0, 0.0, 0.3, 0.0], k)
    assert not in_terminal_region([0.1, 0.073, 0.0, 0.3, 0.0], k)
    # omega_r = 0.1: 0.5 - 0.1 - 0.15 pi < 0, so the y_e interval misses 0
    assert not in_terminal_region([0.1, 0.0, 0.0, 0.3, 0.1], k)
    # the policy reports it with its own gains: (0.1, 0, 0, 0.3, 0) has
    # k = (0.2, 0.4, 0.15); (0.1, 0.1, ...) has k1 = 0.3 and 0.4 * 0.1 > 0.0288
    out = RHLFPolicy().step(
        np.array([[0.1, 0.0, 0.0, 0.3, 0.0], [0.1, 0.1, 0, 0.3, 0]])
    )
    np.testing.assert_allclose(out.gains[0], k)
    assert out.terminal_region.tolist() == [True, False]


def test_policy_interfaces_agree():
    obs = {
        "robot_2": np.array([0.2, 0.1, 0.3, 0.3, 0.05], dtype=np.float32),
        "robot_3": np.array([-1.0, 0.4, -2.0, 0.5, -0.2], dtype=np.float32),
    }
    env = fe.parallel_env("paper")
    for policy in (RHLFPolicy(), RHLFPolicy("receding-horizon"), KanayamaPolicy()):
        actions = policy(obs)
        assert list(actions) == list(obs)
        stacked = policy.act(np.stack(list(obs.values())))
        for i, agent in enumerate(obs):
            assert actions[agent].dtype == np.float32
            assert env.action_space(agent).contains(actions[agent])
            np.testing.assert_allclose(actions[agent], stacked[i], rtol=1e-6)
        # leading dimensions broadcast: (2, 2, 5) -> (2, 2, 2)
        batch = np.stack([np.stack(list(obs.values()))] * 2)
        assert policy.act(batch).shape == (2, 2, 2)


def test_non_finite_observations_are_refused():
    with pytest.raises(ValueError, match="finite"):
        RHLFPolicy().act(np.array([np.nan, 0, 0, 0.3, 0]))
    with pytest.raises(ValueError, match="shape"):
        KanayamaPolicy().act(np.zeros(4))


finite = st.floats(allow_nan=False, allow_infinity=False)
observations = st.tuples(finite, finite, finite, finite, finite)


@given(obs=observations)
def test_output_is_finite_and_inside_the_limits(obs):
    array = np.array(obs)
    for policy in (RHLFPolicy(), KanayamaPolicy()):
        action = policy.act(array)
        assert np.all(np.isfinite(action))
        assert V_LOW <= action[0] <= V_HIGH and W_LOW <= action[1] <= W_HIGH


@settings(max_examples=25)
@given(obs=observations)
def test_receding_horizon_output_is_finite_and_inside_the_limits(obs):
    action = RHLFPolicy("receding-horizon").act(np.array(obs))
    assert np.all(np.isfinite(action))
    assert V_LOW <= action[0] <= V_HIGH and W_LOW <= action[1] <= W_HIGH


# ---------------------------------------------------------------- Kanayama


def test_kanayama_hand_worked():
    # Kx = 1, Ky = 4, Ktheta = 4: v = 0.2 cos(0.1) + 0.1,
    # w = 0 + 0.2 (4 * 0.05 + 4 sin(0.1)); cos(0.1) = 0.995004165,
    # sin(0.1) = 0.0998334166
    action = KanayamaPolicy().act(np.array([0.1, 0.05, 0.1, 0.2, 0.0]))
    np.testing.assert_allclose(action, [0.299000833, 0.119866733], atol=1e-9)
    # other gains: Kx = 2, Ky = 1, Ktheta = 0.5, omega_r = 0.1
    action = KanayamaPolicy(kx=2.0, ky=1.0, ktheta=0.5).act(
        np.array([0.1, 0.05, 0.1, 0.2, 0.1])
    )
    np.testing.assert_allclose(
        action, [0.199000833 + 0.2, 0.1 + 0.2 * (0.05 + 0.0499167083)], atol=1e-9
    )
    # clipped to (22): w = 0.3 (4 * 1 + 0) = 1.2 -> 0.5, v = 0.3 - 1 -> -0.5
    np.testing.assert_allclose(
        KanayamaPolicy().act(np.array([-1.0, 1.0, 0.0, 0.3, 0.0])), [-0.5, 0.5]
    )


# ------------------------------------------------------ receding-horizon mode


@given(
    error=st.tuples(
        st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi - 1e-9)
    ),
    action=st.tuples(st.floats(-0.5, 0.6), st.floats(-0.5, 0.5)),
    reference=st.tuples(st.floats(0.0, 0.6), st.floats(-0.5, 0.5)),
)
def test_error_step_is_the_exact_motion_of_both_poses(error, action, reference):
    # Independent: move the robot and its desired pose in the world frame
    # with the exact unicycle step (1) and take the Kanayama error (5) again.
    dt = 0.1
    robot = np.array([0.3, -0.2, 0.7])
    desired = robot.copy()
    c, s = math.cos(robot[2]), math.sin(robot[2])
    desired[:2] += (c * error[0] - s * error[1], s * error[0] + c * error[1])
    desired[2] = robot[2] + error[2]
    expected = fe.kanayama_error(
        fe.unicycle_step(robot, action, dt), fe.unicycle_step(desired, reference, dt)
    )
    got = error_step(*error, *action, *reference, dt)
    np.testing.assert_allclose(got[:2], expected[:2], atol=1e-12)
    assert abs(fe.wrap_angle(got[2] - expected[2])) < 1e-12
    assert -math.pi <= got[2] < math.pi


# ------------------------------------------- the one law, with margins (16)


def numpy_law(obs, margins, gains=PAPER_GAINS):
    """The law (14) with margins over (16), restated with numpy (the old form).

    ``k1 = min(m1 + q1 + q2 (y_e / x_e)^2, k1_max)``, ``k2 = m2 + v_r
    sin(theta_e) / theta_e``, ``k3 = m3 + q3``; the switch of section 3.2;
    inputs clipped to (17). Returns ``(v, omega, switch, k1, k2, k3)``.
    """
    obs, margins = np.asarray(obs, float), np.asarray(margins, float)
    x_e, y_e, theta_e, v_r, omega_r = np.moveaxis(obs, -1, 0)
    q, lim = gains.weights, gains.limits
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = np.where(x_e != 0.0, (y_e / x_e) ** 2, np.inf)
        sinc = np.where(theta_e == 0.0, 1.0, np.sin(theta_e) / theta_e)
    k1 = np.minimum(margins[..., 0] + q.q1 + q.q2 * ratio, gains.k1_max)
    k2 = margins[..., 1] + v_r * sinc
    k3 = margins[..., 2] + q.q3
    omega = np.clip(omega_r + k2 * y_e + k3 * theta_e, lim.omega_min, lim.omega_max)
    switch = (np.abs(x_e) <= gains.x_eps) & (np.abs(y_e) >= gains.y_eps)
    v = np.clip(
        v_r * np.cos(theta_e) + np.where(switch, y_e * omega, k1 * x_e),
        lim.v_min,
        lim.v_max,
    )
    return v, omega, switch, k1, k2, k3


errors_and_references = st.tuples(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-math.pi, math.pi),
    st.floats(-0.6, 0.6),
    st.floats(-0.6, 0.6),
)
margin_values = st.tuples(st.floats(1e-3, 10), st.floats(1e-3, 10), st.floats(1e-3, 10))


@given(obs=errors_and_references, margins=margin_values)
def test_margin_law_matches_the_numpy_formulas(obs, margins):
    params = law_parameters(PAPER_GAINS)
    v, omega, v_raw, omega_raw, switch, k1, k2, k3 = margin_law_row(
        *obs, *margins, params
    )
    ev, eomega, eswitch, ek1, ek2, ek3 = numpy_law(obs, margins)
    # (y/x)^2 and y^2/x^2 may differ in the last bit: hence the tolerance
    np.testing.assert_allclose([k2, k3], [ek2, ek3], rtol=1e-14)
    if obs[0] * obs[0] == 0.0:
        # x_e^2 is 0 (also where it underflows, |x_e| < 1.5e-162): the guard
        assert k1 == PAPER_GAINS.k1_max
    else:
        np.testing.assert_allclose(k1, ek1, rtol=1e-14)
    np.testing.assert_allclose([v, omega], [ev, eomega], rtol=0, atol=1e-14)
    assert switch == bool(eswitch)
    assert V_LOW <= v <= V_HIGH and W_LOW <= omega <= W_HIGH
    assert (v == v_raw) == (V_LOW <= v_raw <= V_HIGH)
    assert (omega == omega_raw) == (W_LOW <= omega_raw <= W_HIGH)


def test_margin_law_hand_worked():
    # margins (0.5, 1.0, 0.2) at (0.2, 0.1, 0.3, 0.3, 0.05):
    # k1 = 0.5 + 0.1 + 0.1 (0.1 / 0.2)^2 = 0.625, k2 = 1 + 0.3 sin(0.3) / 0.3,
    # k3 = 0.25: v = 0.3 cos(0.3) + 0.625 * 0.2, w = 0.05 + 0.1 k2 + 0.25 * 0.3
    out = margin_law_row(
        0.2, 0.1, 0.3, 0.3, 0.05, 0.5, 1.0, 0.2, law_parameters(PAPER_GAINS)
    )
    v, omega, _, _, switch, k1, k2, k3 = out
    np.testing.assert_allclose([k1, k2, k3], [0.625, 1.295520207, 0.25], atol=1e-9)
    np.testing.assert_allclose([v, omega], [0.411600947, 0.2545520207], atol=1e-9)
    assert not switch


@given(obs=errors_and_references)
def test_the_law_at_the_paper_margins_is_law_row_and_rhlf_action(obs):
    params = law_parameters(PAPER_GAINS)
    assert PAPER_MARGINS == (PAPER_GAINS.margin,) * 3
    with_margins = margin_law_row(*obs, *PAPER_MARGINS, params)
    assert law_row(*obs, params) == with_margins[:7]
    assert tuple(rhlf_action(np.array(obs))) == with_margins[:2]
    assert with_margins[7] == PAPER_GAINS.margin + PAPER_GAINS.weights.q3


@given(obs=errors_and_references, margins=margin_values)
def test_the_switch_holds_x_e_in_the_error_dynamics(obs, margins):
    # Where the switch runs and v is not clipped, x_e' = 0 in (6).
    x_e, y_e = 0.004, 0.2 + abs(obs[1])
    row = (x_e, y_e, *obs[2:])
    v, omega, v_raw, _, switch, _, _, _ = margin_law_row(
        *row, *margins, law_parameters(PAPER_GAINS)
    )
    assert switch
    if v == v_raw:
        rate = fe.error_dynamics(row[:3], row[3], row[4], [v, omega])
        assert abs(rate[0]) < 1e-14


def test_candidates_start_with_the_paper_gains():
    config = RecedingHorizonConfig(k1_margins=(0.5,), k2_margins=(0.5, 1.0))
    expected = [[0.1, 0.1, 0.1]] + [
        [0.5, m2, m3] for m2 in (0.5, 1.0) for m3 in (0.1, 0.7, 5.0)
    ]
    np.testing.assert_allclose(config.candidates, expected)
    assert config.steps == 30
    # a grid that holds the paper's margins lists them once, first
    default = RecedingHorizonConfig().candidates
    assert default.shape == (27, 3)
    assert default[0].tolist() == [0.1, 0.1, 0.1]
    assert len({tuple(row) for row in default}) == 27


@settings(max_examples=30)
@given(obs=st.lists(observations, min_size=1, max_size=3))
def test_plan_never_predicts_more_than_the_feedback_law(obs):
    array = np.clip(np.array(obs), -5.0, 5.0)
    chosen = plan(array, PAPER_GAINS, RecedingHorizonConfig())
    assert np.all(chosen.cost <= chosen.feedback_cost)


def test_plan_with_only_the_paper_gains_is_the_feedback_law():
    only_paper = RecedingHorizonConfig(
        k1_margins=(0.1,), k2_margins=(0.1,), k3_margins=(0.1,)
    )
    obs = np.array([row[0] for row in HAND_WORKED])
    chosen = plan(obs, PAPER_GAINS, only_paper)
    np.testing.assert_allclose(
        chosen.action, [row[1] for row in HAND_WORKED], atol=1e-9
    )
    assert chosen.branch.tolist() == [row[2] for row in HAND_WORKED]
    assert chosen.saturated.tolist() == [row[3] for row in HAND_WORKED]
    # the one law: bit for bit the feedback mode's
    feedback = rhlf_feedback(obs)
    np.testing.assert_array_equal(chosen.action, feedback.action)
    np.testing.assert_array_equal(chosen.gains, feedback.gains)
    np.testing.assert_array_equal(chosen.branch, feedback.branch)
    np.testing.assert_array_equal(chosen.saturated, feedback.saturated)
    np.testing.assert_array_equal(chosen.cost, chosen.feedback_cost)


def brute_force_costs(obs, config, gains=PAPER_GAINS):
    """``J`` (9) of every candidate, predicted in the world frame.

    Independent of ``error_step``: the robot starts at the origin and its
    desired pose at the error; both move by ``unicycle_step`` (1) and the
    error is ``kanayama_error`` (5) again; the law is ``numpy_law``.
    """
    margins = config.candidates  # (C, 3)
    count = margins.shape[0]
    robot = np.zeros((count, 3))
    desired = np.tile(obs[:3], (count, 1))
    reference = np.tile(obs[3:], (count, 1))
    q = gains.weights
    error = desired.copy()
    cost = np.zeros(count)
    for _ in range(config.steps):
        rows = np.concatenate((error, reference), axis=-1)
        v, omega, *_ = numpy_law(rows, margins, gains)
        robot = fe.unicycle_step(robot, np.stack((v, omega), -1), config.dt)
        desired = fe.unicycle_step(desired, reference, config.dt)
        error = fe.kanayama_error(robot, desired)
        cost += config.dt * (error**2 @ np.array([q.q1, q.q2, q.q3]))
    return cost + 0.5 * np.sum(error**2, axis=-1)


@settings(max_examples=40)
@given(obs=st.lists(errors_and_references, min_size=1, max_size=3))
def test_plan_is_the_least_j_of_a_brute_force_search(obs):
    array = np.array(obs)
    config = RecedingHorizonConfig()
    chosen = plan(array, PAPER_GAINS, config)
    for r, row in enumerate(array):
        costs = brute_force_costs(row, config)
        np.testing.assert_allclose(chosen.feedback_cost[r], costs[0], rtol=1e-9)
        np.testing.assert_allclose(chosen.cost[r], costs.min(), rtol=1e-9, atol=1e-15)
        # the chosen candidate is (to round-off) a cheapest one
        index = np.flatnonzero(np.all(config.candidates == chosen.margins[r], -1))
        assert index.size == 1
        assert costs[index[0]] <= costs.min() * (1 + 1e-9) + 1e-15
        expected = numpy_law(row, chosen.margins[r])
        np.testing.assert_allclose(chosen.action[r], expected[:2], atol=1e-14)


def test_plan_ties_go_to_the_paper_gains():
    # v and omega saturate for every candidate over the whole horizon: all
    # candidates predict the same J, and row 0 (the gains (23)) is chosen
    obs = np.array([[3.0, 3.0, 0.0, 0.6, 0.5]])
    chosen = plan(obs, PAPER_GAINS, RecedingHorizonConfig(horizon=0.3))
    costs = brute_force_costs(obs[0], RecedingHorizonConfig(horizon=0.3))
    assert np.ptp(costs) == 0.0
    np.testing.assert_array_equal(chosen.margins, [PAPER_MARGINS])
    assert chosen.cost[0] == chosen.feedback_cost[0]


def test_plan_refuses_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        plan(np.zeros(5), PAPER_GAINS, RecedingHorizonConfig())


def test_plan_cost_of_a_settled_robot_is_zero():
    # zero error and a feasible reference: every candidate predicts e = 0
    chosen = plan(np.array([[0, 0, 0, 0.3, 0.1]]), PAPER_GAINS, RecedingHorizonConfig())
    np.testing.assert_allclose(chosen.cost, 0.0, atol=1e-20)
    np.testing.assert_allclose(chosen.action, [[0.3, 0.1]])


def test_plan_prices_j_by_hand():
    # x_e = 1 ahead on a straight reference, one step of 0.1 s, margins 0.1:
    # k1 = 0.2, v = 0.3 + 0.2 -> x_e' = -0.2 for 0.1 s -> x_e = 0.98;
    # J = 0.1 * 0.1 * 0.98^2 + 0.98^2 / 2
    config = RecedingHorizonConfig(
        horizon=0.1, k1_margins=(0.1,), k2_margins=(0.1,), k3_margins=(0.1,)
    )
    chosen = plan(np.array([[1.0, 0, 0, 0.3, 0]]), PAPER_GAINS, config)
    np.testing.assert_allclose(chosen.cost, [0.01 * 0.98**2 + 0.5 * 0.98**2])
    np.testing.assert_allclose(chosen.action, [[0.5, 0.0]])


# --------------------------------------------------------------- closed loop


def run(policy, scenario="paper", **options):
    """One episode through the dict interface: times, position errors, J."""
    env = fe.parallel_env(scenario, **options)
    observations, _ = env.reset(seed=0)
    agents = list(env.agents)
    times, errors, cost = [], [], dict.fromkeys(agents, 0.0)
    step = 0
    while env.agents:
        observations, rewards, _, _, _ = env.step(policy(observations))
        step += 1
        times.append(step * env.dt)
        errors.append([math.hypot(*observations[a][:2]) for a in agents])
        for agent, reward in rewards.items():
            cost[agent] -= reward
    return np.array(times), np.array(errors), cost


@pytest.fixture(scope="module")
def paper_runs():
    return {
        "feedback": run(RHLFPolicy()),
        "receding-horizon": run(RHLFPolicy("receding-horizon")),
    }


@pytest.mark.parametrize("mode", ["feedback", "receding-horizon"])
def test_rhlf_keeps_the_paper_formation(paper_runs, mode):
    times, errors, _ = paper_runs[mode]
    late = times >= 25.0
    assert times[-1] > 70.0
    assert errors[late, 0].max() < 0.1  # R2, SBOC
    assert errors[late, 1].max() < 0.5  # R3, SSOC


def test_receding_horizon_j_is_no_more_than_the_feedback_law(paper_runs):
    _, _, feedback = paper_runs["feedback"]
    _, _, receding = paper_runs["receding-horizon"]
    assert sum(receding.values()) <= sum(feedback.values())
    for agent in feedback:
        assert receding[agent] <= feedback[agent]


GRID = list(itertools.product((-0.8, 0.8), (-0.8, 0.8), (-math.pi / 2, math.pi / 2)))


def straight_start(dx, dy, dtheta):
    env = fe.parallel_env("straight", initial_noise=(0.0, 0.0))
    env.reset(seed=0)
    assert env.sim is not None
    poses = env.sim.row("pose")[0].copy()  # the references at t = 0
    poses[1:] += (dx, dy, dtheta)
    return poses


@pytest.mark.parametrize(
    ("mode", "duration"), [("feedback", 120.0), ("receding-horizon", 30.0)]
)
def test_rhlf_converges_from_a_grid_of_starts_on_straight(mode, duration):
    # The gains (23) damp the lateral loop lightly (zeta ~ 0.2 at v_r = 0.3):
    # the feedback law needs about 100 s from 0.8 m and 90 degrees off; the
    # receding-horizon mode picks stiffer gains inside (16) and needs 30 s.
    policy = RHLFPolicy(mode)
    for start in GRID:
        _, errors, _ = run(
            policy,
            "straight",
            initial_noise=(0.0, 0.0),
            initial_poses=straight_start(*start),
            duration=duration,
        )
        assert errors[-1].max() < 0.05, (start, errors[-1])
