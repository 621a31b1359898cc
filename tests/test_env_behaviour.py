"""Behaviour of the PettingZoo env beyond the API: physics, rewards, seeds, errors."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest

import formation_env

Q = (0.1, 0.1, 0.05)
DT = 0.1
LOW = np.array([-0.5, -0.5])
HIGH = np.array([0.6, 0.5])


# ------------------------------------------------------- independent maths


def wrap(a):
    return np.remainder(np.asarray(a) + np.pi, 2.0 * np.pi) - np.pi


def my_error(pose, desired):
    """Eq. (5), written out."""
    dx, dy = desired[0] - pose[0], desired[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [c * dx + s * dy, -s * dx + c * dy, float(wrap(desired[2] - pose[2]))]
    )


def my_cost(e):
    return Q[0] * e[0] ** 2 + Q[1] * e[1] ** 2 + Q[2] * e[2] ** 2


def my_step(pose, v, w, dt=DT):
    """Exact arc (straight line for w = 0)."""
    x, y, th = pose
    if abs(w) < 1e-12:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    r = v / w
    return np.array(
        [
            x + r * (math.sin(th + w * dt) - math.sin(th)),
            y - r * (math.cos(th + w * dt) - math.cos(th)),
            th + w * dt,
        ]
    )


def robot(agent):
    return int(agent.split("_")[1]) - 1


def random_actions(env, rng, spread=1.3):
    """Actions around the box, some outside it (to exercise the clipping)."""
    out = {}
    for a in env.agents:
        space = env.action_space(a)
        centre = 0.5 * (space.high + space.low)
        half = 0.5 * (space.high - space.low) * spread
        out[a] = (centre + half * rng.uniform(-1, 1, size=2)).astype(np.float32)
    return out


def assert_same(a, b):
    """Bit-identical nested dicts of arrays / numbers."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    else:
        assert type(a) is type(b)
        np.testing.assert_array_equal(a, b, strict=True)


def run(env, seed, action_seed, steps=None):
    """Run an episode with seeded random actions; record everything.

    Returns one record per instant: ``(observations, rewards, terminations,
    truncations, infos, poses)``, the first from ``reset``.
    """
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    log = [(obs, {}, {}, {}, infos, env.sim.poses.copy())]
    while env.agents and (steps is None or len(log) <= steps):
        log.append((*env.step(random_actions(env, rng)), env.sim.poses.copy()))
    return log


# ------------------------------------------------------------ determinism


@pytest.mark.parametrize(
    ("scenario", "options"),
    [
        ("paper", {}),
        ("random", {}),
        ("random", {"n_robots": 5, "leader": "agent", "normalize_actions": True}),
        ("circle", {}),
    ],
)
def test_same_seed_gives_bit_identical_episodes(scenario, options):
    first = run(formation_env.parallel_env(scenario, **options), 7, 99)
    second = run(formation_env.parallel_env(scenario, **options), 7, 99)
    assert len(first) == len(second) > 300
    for a, b in zip(first, second, strict=True):
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    # The same env, reset with the same seed again, replays the episode.
    env = formation_env.parallel_env(scenario, **options)
    run(env, 3, 1, steps=20)
    again = run(env, 7, 99)
    assert len(again) == len(first)
    for x, y in zip(again[-1], first[-1], strict=True):
        assert_same(x, y)


def test_different_seeds_differ_for_random():
    env = formation_env.parallel_env("random")
    obs0, _ = env.reset(seed=0)
    poses0 = env.sim.poses.copy()
    path0 = env.scenario.path
    obs1, _ = env.reset(seed=1)
    assert not np.array_equal(poses0, env.sim.poses)
    assert path0 != env.scenario.path
    assert any(not np.array_equal(obs0[a], obs1[a]) for a in obs0)


def test_seeded_reset_ignores_the_global_generators():
    import random as pyrandom

    env1, env2 = (
        formation_env.parallel_env("random"),
        formation_env.parallel_env("random"),
    )
    np.random.seed(0)
    pyrandom.seed(0)
    obs1, _ = env1.reset(seed=5)
    np.random.seed(12345)
    pyrandom.seed(12345)
    obs2, _ = env2.reset(seed=5)
    assert_same(obs1, obs2)
    # Unseeded resets continue the env's own generator reproducibly.
    assert_same(env1.reset()[0], env2.reset()[0])


def test_straight_noise_is_drawn_at_reset():
    env = formation_env.parallel_env("straight")
    env.reset(seed=0)
    a = env.sim.poses.copy()
    env.reset(seed=0)
    np.testing.assert_array_equal(a, env.sim.poses)
    env.reset()
    assert not np.array_equal(a, env.sim.poses)


# ------------------------------------------------ physics, rewards, infos


@pytest.mark.parametrize(
    ("scenario", "options"),
    [
        ("paper", {}),
        ("paper", {"leader": "agent"}),
        ("random", {"n_robots": 4}),
        ("s_curve", {"leader": "ideal"}),
    ],
)
def test_rewards_observations_and_motion_from_first_principles(scenario, options):
    env = formation_env.parallel_env(scenario, **options)
    rng = np.random.default_rng(4)
    obs, infos = env.reset(seed=2)
    steps = 0
    while env.agents and steps < 250:
        before = env.sim.poses[0].copy()
        actions = random_actions(env, rng)
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        poses = env.sim.poses[0]
        for a, act in actions.items():
            j = robot(a)
            # The robot moved along the exact arc of its clipped action.
            v, w = np.clip(act.astype(np.float64), LOW, HIGH)
            np.testing.assert_allclose(infos[a]["action_applied"], [v, w])
            expected = my_step(before[j], v, w)
            np.testing.assert_allclose(poses[j, :2], expected[:2], atol=1e-12)
            assert abs(float(wrap(poses[j, 2] - expected[2]))) < 1e-12
            # Observation and reward from the desired pose in the infos.
            e = my_error(poses[j], infos[a]["desired_pose"])
            np.testing.assert_allclose(obs[a][:3], e, rtol=1e-6, atol=1e-6)
            assert obs[a][3] == np.float32(infos[a]["v_r"])
            assert obs[a][4] == np.float32(infos[a]["omega_r"])
            assert rewards[a] == pytest.approx(-my_cost(e) * DT, rel=1e-10, abs=1e-15)
            assert infos[a]["cost"] == pytest.approx(my_cost(e), rel=1e-10, abs=1e-14)
        if options.get("leader") == "ideal":
            np.testing.assert_allclose(poses[0], env.sim.row("pose")[0, 0], atol=1e-12)


def test_desired_poses_come_from_the_leaders_actual_poses():
    """SBOC (4) for R2 on R1 and SSOC for R3 on R1, R2, with actual poses."""
    env = formation_env.parallel_env("paper")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    checked = 0
    for _ in range(200):
        _, _, _, _, infos = env.step(random_actions(env, rng, spread=0.8))
        p1, p2, p3 = env.sim.poses[0]
        sep, psi, beta, _ = infos["robot_2"]["formation_desired"]
        d2 = infos["robot_2"]["desired_pose"]
        np.testing.assert_allclose(
            d2[:2], p1[:2] + sep * np.array([np.cos(p1[2] + psi), np.sin(p1[2] + psi)])
        )
        assert abs(float(wrap(d2[2] - (p1[2] - beta)))) < 1e-12
        l13, psi13, beta13, l23 = infos["robot_3"]["formation_desired"]
        d3 = infos["robot_3"]["desired_pose"]
        # Where the circles meet well and the leader frame's prediction is
        # clearly on one side of the line R1 R2: the intersection on its side.
        gap = np.hypot(*(p2[:2] - p1[:2]))
        foot = (gap**2 + l13**2 - l23**2) / (2.0 * gap)
        half_chord = np.sqrt(max(l13**2 - foot**2, 0.0))
        guess = p1[:2] + l13 * np.array([np.cos(p1[2] + psi13), np.sin(p1[2] + psi13)])
        u = (p2[:2] - p1[:2]) / gap
        offset = u[0] * (guess[1] - p1[1]) - u[1] * (guess[0] - p1[0])
        if half_chord > 0.2 * l13 and abs(offset) > 0.2 * l13 and gap > 0.2 * l13:
            assert np.hypot(*(d3[:2] - p1[:2])) == pytest.approx(l13, abs=1e-9)
            assert np.hypot(*(d3[:2] - p2[:2])) == pytest.approx(l23, abs=1e-9)
            side = u[0] * (d3[1] - p1[1]) - u[1] * (d3[0] - p1[0])
            assert np.sign(side) == np.sign(offset)
            checked += 1
        assert abs(float(wrap(d3[2] - (p1[2] - beta13)))) < 1e-12
        # The actual formation parameters, by hand.
        for agent, pose in (("robot_2", p2), ("robot_3", p3)):
            d = pose[:2] - p1[:2]
            c, s = np.cos(p1[2]), np.sin(p1[2])
            fwd, left = c * d[0] + s * d[1], -s * d[0] + c * d[1]
            got = infos[agent]["formation"]
            assert got[0] == pytest.approx(np.hypot(fwd, left))
            assert abs(float(wrap(got[1] - np.arctan2(left, fwd)))) < 1e-9
            assert abs(float(wrap(got[2] - (p1[2] - pose[2])))) < 1e-12
        assert infos["robot_3"]["formation"][3] == pytest.approx(
            np.hypot(*(p3[:2] - p2[:2]))
        )
    assert checked >= 30  # the exact case is met often enough to mean something


def test_infos_keep_their_keys_shapes_and_types():
    for scenario, options in (
        ("paper", {}),
        ("random", {"n_robots": 6}),
        ("paper", {"leader": "agent"}),
    ):
        env = formation_env.parallel_env(scenario, max_cycles=60, **options)
        rng = np.random.default_rng(1)
        _, infos = env.reset(seed=1)
        assert set(infos) == set(env.agents) == set(env.possible_agents)
        layout = {k: np.shape(v) for k, v in infos[env.agents[0]].items()}
        kinds = {k: type(v) for k, v in infos[env.agents[0]].items()}
        assert {"desired_pose", "v_r", "omega_r", "formation", "clipped"} <= set(layout)
        assert kinds["clipped"] is bool
        for k in range(60):  # to the end of the episode, the last step included
            obs, rewards, terms, truncs, infos = env.step(random_actions(env, rng))
            assert set(infos) == set(obs) == set(rewards) == set(env.possible_agents)
            for a, info in infos.items():
                assert {k: np.shape(v) for k, v in info.items()} == layout, a
                assert {k: type(v) for k, v in info.items()} == kinds, a
                for v in info.values():
                    assert np.ndim(v) <= 1 and np.size(v) <= 8  # flat
                assert type(rewards[a]) is float
                assert terms[a] is False and truncs[a] is (k == 59)
        assert env.agents == []


@pytest.mark.parametrize(
    ("scenario", "options"),
    [("paper", {}), ("random", {"safety_radius": 0.1, "avoidance": True})],
)
def test_what_a_step_returns_is_never_written_by_a_later_one(scenario, options):
    # A user may keep the dicts and arrays of any step (a replay buffer): the
    # env builds new ones every step and never writes into those it returned.
    env = formation_env.parallel_env(scenario, max_cycles=30, **options)
    rng = np.random.default_rng(2)
    kept = [env.reset(seed=2)]
    while env.agents:
        actions = random_actions(env, rng)
        given = copy.deepcopy(actions)
        kept.append(env.step(actions))
        assert_same(actions, given)  # the actions are only read
    copies = copy.deepcopy(kept)
    for _ in range(2):  # another episode and its steps
        env.reset(seed=3)
        while env.agents:
            env.step(random_actions(env, rng))
    for outputs, copied in zip(kept, copies, strict=True):
        for x, y in zip(outputs, copied, strict=True):
            assert_same(x, y)


def test_episode_ends_by_truncation_at_the_scenario_end():
    env = formation_env.parallel_env("paper", leader="ideal")
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, terms, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
        assert not any(terms.values())
        assert all(truncs.values()) == (steps == 705)
    assert steps == 705 and env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    short = formation_env.parallel_env("paper", max_cycles=12)
    short.reset(seed=0)
    for k in range(12):
        _, _, _, truncs, _ = short.step({a: np.zeros(2) for a in short.agents})
        assert all(truncs.values()) == (k == 11)
    assert short.agents == []


def test_state_matches_state_space():
    for scenario, options in (("paper", {}), ("random", {"n_robots": 6})):
        env = formation_env.parallel_env(scenario, **options)
        rng = np.random.default_rng(2)
        obs, _ = env.reset(seed=3)
        n = env.n_robots
        for _ in range(5):
            state = env.state()
            assert state.dtype == np.float32 and state.shape == (8 * n,)
            assert env.state_space.contains(state)
            np.testing.assert_array_equal(
                state[: 3 * n], env.sim.poses[0].ravel().astype(np.float32)
            )
            errors = state[3 * n : 6 * n].reshape(n, 3)
            for a in obs:
                np.testing.assert_array_equal(errors[robot(a)], obs[a][:3])
                assert state[6 * n + robot(a)] == obs[a][3]
                assert state[7 * n + robot(a)] == obs[a][4]
            obs, *_ = env.step(random_actions(env, rng))


def test_rgb_array_frames():
    env = formation_env.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and min(frame.shape[:2]) > 100
    assert frame.min() < frame.max()  # something is drawn
    for _ in range(10):
        env.step({a: np.array([0.3, 0.0]) for a in env.agents})
    later = env.render()
    assert later.shape == frame.shape and later.dtype == np.uint8
    assert not np.array_equal(later, frame)
    env.close()
    quiet = formation_env.parallel_env("paper")
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None


# ---------------------------------------------------------------- bad input

GOOD = np.array([0.2, 0.05], dtype=np.float32)


def good_actions(env):
    return {a: GOOD for a in env.agents}


def snapshot(env):
    return copy.deepcopy(
        (env.sim.poses, env.sim.step_index, list(env.agents), env.state(), env.sim.time)
    )


BAD_VALUES = [
    (np.array([np.nan, 0.1]), "nan"),
    (np.array([0.1, np.inf]), "inf"),
    ([-np.inf, 0.0], "inf"),
    (np.array([0.1, 0.2, 0.3]), r"\(3,\)"),
    (0.1, r"\(\)"),
    ([[0.1, 0.2]], r"\(1, 2\)"),
    ("fast", "fast"),
    (None, "None"),
    (["a", "b"], "'a'"),
    ({"v": 0.1}, "'v'"),
    (np.array([], dtype=np.float32), r"\(0,\)"),
]


@pytest.mark.parametrize(
    ("scenario", "options"),
    [("paper", {}), ("random", {"normalize_actions": True, "leader": "agent"})],
)
@pytest.mark.parametrize(("value", "shown"), BAD_VALUES)
def test_bad_action_is_refused_and_leaves_the_state_alone(
    scenario, options, value, shown
):
    env = formation_env.parallel_env(scenario, **options)
    twin = formation_env.parallel_env(scenario, **options)
    env.reset(seed=4)
    twin.reset(seed=4)
    for _ in range(3):
        env.step(good_actions(env))
        twin.step(good_actions(twin))
    victim = env.agents[-1]
    before = snapshot(env)
    actions = good_actions(env)
    actions[victim] = value
    with pytest.raises(ValueError) as info:
        env.step(actions)
    message = str(info.value)
    assert victim in message
    assert re.search(shown, message), message
    after = snapshot(env)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)
    # The next step is the one the twin, which never saw the bad action, takes.
    for x, y in zip(
        env.step(good_actions(env)), twin.step(good_actions(twin)), strict=True
    ):
        assert_same(x, y)


@pytest.mark.parametrize(
    ("make_actions", "shown"),
    [
        (lambda env: {**good_actions(env), "robot_9": GOOD}, "robot_9"),
        (lambda env: {**good_actions(env), "robot_1": GOOD}, "robot_1"),
        (lambda env: {"robot_2": GOOD}, "robot_3"),
        (lambda env: {}, "robot_2"),
        (lambda env: [GOOD, GOOD], "dict"),
    ],
)
def test_unknown_or_missing_agents_are_refused(make_actions, shown):
    env = formation_env.parallel_env("paper")
    twin = formation_env.parallel_env("paper")
    env.reset(seed=0)
    twin.reset(seed=0)
    env.step(good_actions(env))
    twin.step(good_actions(twin))
    before = snapshot(env)
    with pytest.raises(ValueError, match=shown):
        env.step(make_actions(env))
    for x, y in zip(before, snapshot(env), strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(
        env.step(good_actions(env)), twin.step(good_actions(twin)), strict=True
    ):
        assert_same(x, y)


def test_unknown_scenario_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown scenario") as info:
        formation_env.parallel_env("spiral")
    for name in formation_env.SCENARIOS:
        assert repr(name) in str(info.value)
    with pytest.raises(ValueError, match="spiral"):
        formation_env.env("spiral")


@pytest.mark.parametrize("scenario", list(formation_env.SCENARIOS))
def test_unknown_option_lists_the_valid_ones(scenario):
    with pytest.raises(ValueError, match="colour") as info:
        formation_env.parallel_env(scenario, colour="red")
    message = str(info.value)
    for option in formation_env.scenario_options(scenario):
        assert option in message
    for option in ("leader", "normalize_actions", "max_cycles", "dt"):
        assert option in message


@pytest.mark.parametrize(
    ("options", "shown"),
    [
        ({"leader": "boss"}, "rhlf"),
        ({"render_mode": "ascii"}, "rgb_array"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"max_cycles": 2.5}, "max_cycles"),
        ({"weights": (0.1, -0.1, 0.05)}, "q1, q2, q3"),
    ],
)
def test_bad_env_options_are_refused(options, shown):
    with pytest.raises(ValueError, match=re.escape(shown)):
        formation_env.parallel_env("paper", **options)


# ----------------------------------------------------------------- clipping


def step_one(env, action):
    env.reset(seed=0)
    agent = env.agents[0]
    before = env.sim.poses[0, robot(agent)].copy()
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions[agent] = np.asarray(action, dtype=np.float32)
    _, _, _, _, infos = env.step(actions)
    return before, env.sim.poses[0, robot(agent)].copy(), infos[agent]


@pytest.mark.parametrize(
    ("action", "applied", "clipped"),
    [
        ([0.3, 0.1], [0.3, 0.1], False),
        ([1.0, -2.0], [0.6, -0.5], True),
        ([-3.0, 0.2], [-0.5, 0.2], True),
        ([0.2, 0.7], [0.2, 0.5], True),
        ([-0.5, -0.5], [-0.5, -0.5], False),
        # The box's own corner (float32 0.6 is a hair above 0.6) is in the box.
        ([0.6, 0.5], [0.6, 0.5], False),
    ],
)
def test_out_of_range_actions_are_clipped_and_flagged(action, applied, clipped):
    env = formation_env.parallel_env("paper")
    before, after, info = step_one(env, action)
    assert info["clipped"] is clipped
    np.testing.assert_allclose(info["action_applied"], applied, atol=1e-7)
    expected = my_step(before, *info["action_applied"])
    np.testing.assert_allclose(after[:2], expected[:2], atol=1e-12)
    assert np.all(info["action_applied"] >= LOW) and np.all(
        info["action_applied"] <= HIGH
    )
    # An action the space itself produces is never reported as clipped.
    space = env.action_space(env.possible_agents[0])
    assert space.contains(np.asarray(action, np.float32)) == (not clipped)


@pytest.mark.parametrize(
    ("action", "applied", "clipped"),
    [
        ([1.0, 1.0], [0.6, 0.5], False),
        ([-1.0, -1.0], [-0.5, -0.5], False),
        ([0.0, 0.0], [0.05, 0.0], False),
        ([0.5, -0.5], [0.325, -0.25], False),
        ([2.0, 0.0], [0.6, 0.0], True),
        ([0.0, -1.5], [0.05, -0.5], True),
    ],
)
def test_normalized_actions_map_onto_the_limits(action, applied, clipped):
    env = formation_env.parallel_env("paper", normalize_actions=True)
    space = env.action_space("robot_2")
    np.testing.assert_array_equal(space.low, [-1, -1])
    np.testing.assert_array_equal(space.high, [1, 1])
    before, after, info = step_one(env, action)
    assert info["clipped"] is clipped
    np.testing.assert_allclose(info["action_applied"], applied, atol=1e-12)
    expected = my_step(before, *applied)
    np.testing.assert_allclose(after[:2], expected[:2], atol=1e-12)


def test_normalized_and_physical_envs_agree():
    phys = formation_env.parallel_env("random")
    norm = formation_env.parallel_env("random", normalize_actions=True)
    phys.reset(seed=8)
    norm.reset(seed=8)
    rng = np.random.default_rng(8)
    for _ in range(100):
        u = rng.uniform(-1, 1, size=(len(phys.agents), 2))
        phys_actions = {
            a: np.array([0.05 + 0.55 * u[i, 0], 0.5 * u[i, 1]])
            for i, a in enumerate(phys.agents)
        }
        norm_actions = {a: u[i] for i, a in enumerate(norm.agents)}
        p = phys.step(phys_actions)
        q = norm.step(norm_actions)
        np.testing.assert_allclose(phys.sim.poses, norm.sim.poses, atol=1e-12)
        for a in p[1]:
            assert p[1][a] == pytest.approx(q[1][a], rel=1e-9, abs=1e-15)


# ---------------------------------------------------- RH-LF on the paper task


@pytest.fixture(scope="module")
def rhlf_paper_episode():
    env = formation_env.parallel_env("paper", leader="rhlf")
    obs, infos = env.reset(seed=0)
    log = []
    while env.agents:
        actions = {a: formation_env.rhlf_feedback(o).action for a, o in obs.items()}
        obs, rewards, _, _, infos = env.step(actions)
        log.append(
            {
                "time": float(env.sim.time[0]),
                "poses": env.sim.poses[0].copy(),
                "rewards": rewards,
                "desired": {a: i["desired_pose"].copy() for a, i in infos.items()},
            }
        )
    return log


def test_rhlf_tracks_the_paper_formation(rhlf_paper_episode):
    late = [row for row in rhlf_paper_episode if row["time"] >= 25.0]
    assert late and len(rhlf_paper_episode) == 705
    worst = {}
    for agent in ("robot_2", "robot_3"):
        j = robot(agent)
        errors = [
            math.hypot(*my_error(row["poses"][j], row["desired"][agent])[:2])
            for row in late
        ]
        worst[agent] = max(errors)
    assert worst["robot_2"] < 0.1, worst
    assert worst["robot_3"] < 0.5, worst


def test_episode_return_is_minus_the_paper_cost(rhlf_paper_episode):
    for agent, measured in (("robot_2", 1.00), ("robot_3", 1.41)):
        j = robot(agent)
        ret = sum(row["rewards"][agent] for row in rhlf_paper_episode)
        cost = sum(
            my_cost(my_error(row["poses"][j], row["desired"][agent])) * DT
            for row in rhlf_paper_episode
        )
        assert ret == pytest.approx(-cost, rel=1e-9)
        # J of (9) with R = 0 over the episode, as measured for this controller.
        assert cost == pytest.approx(measured, rel=0.1)
