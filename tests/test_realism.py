"""Noise, delay, per-robot limits, contacts and domain randomization."""

from __future__ import annotations

import math

import numpy as np
import pytest

import formation_env as fe
from formation_env.batch import BatchedFormationEnv
from formation_env.model.unicycle import InputLimits
from formation_env.sim.realism import NOISE_CHUNK, NOISE_WIDTH, REALISM_DEFAULTS

Q = (0.1, 0.1, 0.05)
DT = 0.1


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def my_error(pose, desired):
    """Eq. (5), written out."""
    dx, dy = desired[0] - pose[0], desired[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [c * dx + s * dy, -s * dx + c * dy, float(wrap(desired[2] - pose[2]))]
    )


def my_sboc(leader, separation, bearing, deviation):
    """Eq. (4): the desired pose from the leader's pose."""
    x, y, th = leader
    return np.array(
        [
            x + separation * math.cos(th + bearing),
            y + separation * math.sin(th + bearing),
            th - deviation,
        ]
    )


def my_cost(e):
    return Q[0] * e[0] ** 2 + Q[1] * e[1] ** 2 + Q[2] * e[2] ** 2


def run(env, actions, seed=0):
    """Observations, rewards, infos and true poses of an open-loop episode."""
    obs, infos = env.reset(seed=seed)
    out = {"obs": [obs], "rewards": [], "infos": [infos], "poses": [env.sim.poses[0]]}
    for action in actions:
        if not env.agents:
            break
        obs, rewards, _, _, infos = env.step(
            {a: action[i] for i, a in enumerate(env.agents)}
        )
        out["obs"].append(obs)
        out["rewards"].append(rewards)
        out["infos"].append(infos)
        out["poses"].append(env.sim.poses[0])
    return out


def open_loop(steps=40, agents=2, seed=5):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.3, -0.4], [0.6, 0.4], (steps, agents, 2))


# ------------------------------------------------------------ off by default


def test_defaults_given_explicitly_are_the_ideal_env_bit_for_bit():
    actions = open_loop(60)
    plain = run(fe.parallel_env("paper"), actions)
    explicit = fe.parallel_env("paper", **REALISM_DEFAULTS)
    assert explicit.sim is None
    same = run(explicit, actions)
    assert explicit.sim is not None and explicit.sim._real is None
    for key in ("obs", "rewards"):
        for a, b in zip(plain[key], same[key], strict=True):
            for agent in a:
                np.testing.assert_array_equal(a[agent], b[agent], strict=True)
    assert set(plain["infos"][-1]["robot_2"]) == set(same["infos"][-1]["robot_2"])


# ---------------------------------------------------------------- the noise


def test_observation_is_the_error_of_the_measured_poses():
    """Observation at reset, recomputed from the generator's first draws."""
    std = (0.05, 0.04, 0.03)
    env = fe.parallel_env("paper", pose_noise=std, leader="ideal")
    obs, _ = env.reset(seed=7)
    # paper draws nothing at reset: the first chunk is the generator's first draw.
    z = np.random.default_rng(7).standard_normal((NOISE_CHUNK, NOISE_WIDTH, 3))
    true = env.sim.poses[0]
    measured = true + np.array(std) * z[0, :3].T
    measured[:, 2] = wrap(measured[:, 2])
    row = env.sim.current_rows[0]  # (n, F): separation 5, bearing 6, deviation 7
    desired_2 = my_sboc(measured[0], row[1, 5], row[1, 6], row[1, 7])
    np.testing.assert_allclose(
        obs["robot_2"][:3], my_error(measured[1], desired_2), atol=1e-6
    )
    assert obs["robot_2"][3] == pytest.approx(row[1, 3])  # v_r is not noisy
    # The true error (the tracking state and env.state()) is noise-free.
    true_desired = my_sboc(true[0], row[1, 5], row[1, 6], row[1, 7])
    np.testing.assert_allclose(
        env.sim.tracking.error[0, 1], my_error(true[1], true_desired), atol=1e-12
    )
    np.testing.assert_allclose(
        env.state()[9:18].reshape(3, 3)[1], my_error(true[1], true_desired), atol=1e-6
    )


def test_noise_never_touches_the_true_state_or_the_reward():
    actions = open_loop(50)
    clean = run(fe.parallel_env("paper", leader="ideal"), actions)
    noisy = run(fe.parallel_env("paper", leader="ideal", pose_noise=0.1), actions)
    for a, b in zip(clean["poses"], noisy["poses"], strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(clean["rewards"], noisy["rewards"], strict=True):
        assert a == b
    differs = [
        np.abs(a["robot_3"] - b["robot_3"]).max()
        for a, b in zip(clean["obs"], noisy["obs"], strict=True)
    ]
    assert min(differs) > 0  # every observation is noisy
    # The reward is the paper's on the true error: -L(e) dt.
    env = fe.parallel_env("paper", pose_noise=0.1)
    env.reset(seed=1)
    _, rewards, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    pose = env.sim.poses[0]
    for agent, j in (("robot_2", 1), ("robot_3", 2)):
        e = my_error(pose[j], infos[agent]["desired_pose"])
        assert rewards[agent] == pytest.approx(-my_cost(e) * DT, rel=1e-12)


def test_actuator_noise_perturbs_the_command_then_clips():
    std = (0.2, 0.3)
    env = fe.parallel_env("paper", actuator_noise=std, leader="ideal")
    env.reset(seed=3)
    start = env.sim.poses[0].copy()
    command = {"robot_2": np.array([0.5, 0.45]), "robot_3": np.array([0.1, -0.2])}
    _, _, _, _, infos = env.step(command)
    z = np.random.default_rng(3).standard_normal((NOISE_CHUNK, NOISE_WIDTH, 3))
    for agent, j in (("robot_2", 1), ("robot_3", 2)):
        expected = np.clip(
            command[agent] + np.array(std) * z[0, 3:, j], [-0.5, -0.5], [0.6, 0.5]
        )
        np.testing.assert_allclose(infos[agent]["action_applied"], expected)
        v, w = expected
        np.testing.assert_allclose(
            env.sim.poses[0, j], fe.unicycle_step(start[j], expected, DT), atol=1e-12
        )
        assert infos[agent]["clipped"] is False  # the command was inside (22)


def test_the_same_seed_gives_the_same_noisy_episode():
    options = {"pose_noise": 0.05, "actuator_noise": 0.02, "delay": 2}
    actions = open_loop(80)
    a = run(fe.parallel_env("random", **options), actions, seed=11)
    b = run(fe.parallel_env("random", **options), actions, seed=11)
    c = run(fe.parallel_env("random", **options), actions, seed=12)
    for x, y in zip(a["obs"], b["obs"], strict=True):
        for agent in x:
            np.testing.assert_array_equal(x[agent], y[agent])
    assert not np.array_equal(a["poses"][-1], c["poses"][-1])


# ---------------------------------------------------------------- the delay


@pytest.mark.parametrize("delay", [1, 3])
def test_delayed_observations_are_the_old_ones(delay):
    actions = open_loop(30)
    clean = run(fe.parallel_env("paper", leader="ideal"), actions)
    late = run(fe.parallel_env("paper", leader="ideal", delay=delay), actions)
    for t, observation in enumerate(late["obs"]):
        source = clean["obs"][max(t - delay, 0)]
        for agent in observation:
            np.testing.assert_array_equal(observation[agent], source[agent])
    for a, b in zip(clean["rewards"], late["rewards"], strict=True):
        assert a == b  # the true state is the same (open loop)


def test_the_leader_acts_on_delayed_measurements_too():
    from formation_env.baselines import RHLFPolicy
    from formation_env.evaluation import run_episode as log

    clean = log(RHLFPolicy(), "straight", 0, {"initial_noise": (0.3, 0.3)})
    late = log(RHLFPolicy(), "straight", 0, {"initial_noise": (0.3, 0.3), "delay": 5})
    assert clean.poses[0].tolist() == late.poses[0].tolist()
    assert not np.allclose(clean.poses[-1, 0], late.poses[-1, 0])  # R1 moved otherwise


# ------------------------------------------------------------ robot limits


def test_per_robot_limits_shape_the_spaces_and_the_clipping():
    slow = InputLimits(-0.1, 0.2, -0.3, 0.3)
    limits = [fe.PAPER_LIMITS, slow, ((-0.2, 0.4), (-0.1, 0.1))]
    env = fe.parallel_env("paper", robot_limits=limits)
    np.testing.assert_allclose(env.action_space("robot_2").low, [-0.1, -0.3])
    np.testing.assert_allclose(env.action_space("robot_3").high, [0.4, 0.1])
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.array([0.6, 0.5]) for a in env.agents})
    np.testing.assert_allclose(infos["robot_2"]["action_applied"], [0.2, 0.3])
    np.testing.assert_allclose(infos["robot_3"]["action_applied"], [0.4, 0.1])
    assert infos["robot_2"]["clipped"] and infos["robot_3"]["clipped"]
    # Normalized: +-1 map onto each robot's own limits.
    env = fe.parallel_env("paper", robot_limits=limits, normalize_actions=True)
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.array([1.0, -1.0]) for a in env.agents})
    np.testing.assert_allclose(infos["robot_2"]["action_applied"], [0.2, -0.3])
    np.testing.assert_allclose(infos["robot_3"]["action_applied"], [0.4, -0.1])
    assert not infos["robot_2"]["clipped"]


def test_the_leader_keeps_to_its_own_limits():
    crawl = InputLimits(-0.05, 0.1, -0.05, 0.05)
    env = fe.parallel_env("paper", robot_limits=[crawl, fe.PAPER_LIMITS, crawl])
    env.reset(seed=0)
    start = env.sim.poses[0, 0].copy()
    for _ in range(20):
        env.step({a: np.zeros(2) for a in env.agents})
    travelled = np.hypot(*(env.sim.poses[0, 0, :2] - start[:2]))
    assert travelled <= 20 * 0.1 * DT + 1e-12  # RH-LF wants 0.3 m/s; R1 can do 0.1


# --------------------------------------------------------------- contacts


def test_distances_and_contacts_in_the_infos():
    env = fe.parallel_env("paper", safety_radius=0.4)
    _, infos = env.reset(seed=0)
    pose = env.sim.poses[0]
    d12 = math.dist(pose[0, :2], pose[1, :2])
    d13 = math.dist(pose[0, :2], pose[2, :2])
    d23 = math.dist(pose[1, :2], pose[2, :2])
    assert infos["robot_2"]["robot_distance"] == pytest.approx(min(d12, d23))
    assert infos["robot_3"]["robot_distance"] == pytest.approx(min(d13, d23))
    # R1 (1, 1) and R3 (1, 0) are 1 m apart: discs of 0.4 m do not touch.
    assert d13 == pytest.approx(1.0)
    assert infos["robot_3"]["contact"] is False
    # R2 starts at (0, 3): 2.5 m left of the garden's edge x = 2.5.
    assert infos["robot_2"]["obstacle_distance"] == pytest.approx(2.5)
    for _ in range(5):
        _, _, _, _, step_infos = env.step({a: np.zeros(2) for a in env.agents})
        assert set(step_infos["robot_2"]) == set(infos["robot_2"])
    touching = fe.parallel_env("paper", safety_radius=0.55)
    _, infos = touching.reset(seed=0)
    assert infos["robot_3"]["contact"] is True  # 1 m < 2 x 0.55


def test_a_contact_ends_the_episode_with_the_cost_to_go_as_penalty():
    env = fe.parallel_env(
        "paper", safety_radius=0.55, terminate_on_contact=True, contact_penalty=2.0
    )
    env.reset(seed=0)
    steps = env.scenario.num_steps(DT)
    _, rewards, terminations, truncations, infos = env.step(
        {a: np.zeros(2) for a in env.agents}
    )
    assert env.agents == []
    assert all(t is True for t in terminations.values())
    assert all(t is False for t in truncations.values())
    for agent in rewards:
        cost = infos[agent]["cost"]
        # -L dt for the step, then L dt for each of the steps left, then 2.
        expected = -cost * DT - (cost * DT * (steps - 1) + 2.0)
        assert rewards[agent] == pytest.approx(expected, rel=1e-12)
        # Ending never pays: at least what holding the error to the end costs.
        assert rewards[agent] <= -cost * DT * steps
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_contact_termination_in_the_batched_env_matches_the_env():
    options = {"safety_radius": 0.45, "terminate_on_contact": True}
    batch = BatchedFormationEnv(2, "random", {"initial_noise": (0.8, 1.0)}, **options)
    batch.reset(seed=40)
    envs = [fe.parallel_env("random", initial_noise=(0.8, 1.0), **options)]
    envs.append(fe.parallel_env("random", initial_noise=(0.8, 1.0), **options))
    for b, env in enumerate(envs):
        env.reset(seed=40 + b)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(300):
        action = rng.uniform([-0.5, -0.5], [0.6, 0.5], (2, 2, 2))
        out = batch.step(action)
        for b, env in enumerate(envs):
            _, rewards, terminations, _, _ = env.step(
                {a: action[b, i] for i, a in enumerate(env.agents)}
            )
            np.testing.assert_array_equal(list(rewards.values()), out.reward[b])
            assert any(terminations.values()) == bool(out.terminated[b])
            assert not (out.terminated[b] and out.truncated[b])
            if not env.agents:
                ended += 1
                env.reset()
    assert out.contact is not None and out.robot_distance is not None
    assert ended > 0 and out.terminated.dtype == bool


# ------------------------------------------------------ domain randomization


def test_random_draws_noise_delay_and_limits_per_episode():
    options = {
        "noise_range": (0.01, 0.05),
        "actuator_noise_range": (0.0, 0.02),
        "delay_range": (1, 3),
        "limit_scale_range": (0.7, 0.9),
    }
    env = fe.parallel_env("random", **options)
    plain = fe.parallel_env("random")
    seen = set()
    for seed in range(6):
        env.reset(seed=seed)
        plain.reset(seed=seed)
        s = env.batch.realism_draws[0]
        assert s is not None and plain.batch.realism_draws[0] is None
        assert 0.01 <= s.pose_noise[0] <= 0.05 and len(set(s.pose_noise)) == 1
        assert 0.0 <= s.actuator_noise[0] <= 0.02
        assert s.delay in (1, 2, 3)
        assert all(0.7 <= f <= 0.9 for f in s.limit_scale)
        seen.add(s.delay)
        # The same path and start as without randomization (drawn after them).
        np.testing.assert_array_equal(env.sim.poses, plain.sim.poses)
        np.testing.assert_array_equal(env.sim.row("pose"), plain.sim.row("pose"))
        np.testing.assert_allclose(
            env.sim.input_limits[1][0],
            np.array(s.limit_scale)[:, None] * fe.PAPER_LIMITS.high,
        )
    assert len(seen) > 1
    with pytest.raises(ValueError, match="noise_range"):
        fe.parallel_env("random", noise_range=(0.0, 0.1), pose_noise=0.1)
    with pytest.raises(ValueError, match="delay_range"):
        fe.parallel_env("random", delay_range=(0, 2), delay=1)


def test_batched_equals_single_env_with_everything_on():
    scenario_options = {"noise_range": (0.0, 0.05), "delay_range": (0, 4)}
    options = {"actuator_noise": 0.02, "safety_radius": 0.2, "avoidance": True}
    batch = BatchedFormationEnv(2, "random", scenario_options, **options)
    first = batch.reset(seed=3)
    envs = [fe.parallel_env("random", **scenario_options, **options) for _ in "ab"]
    for b, env in enumerate(envs):
        obs, _ = env.reset(seed=3 + b)
        np.testing.assert_array_equal(np.stack(list(obs.values())), first[b])
    rng = np.random.default_rng(1)
    for _ in range(450):  # past the 40 s episode end: auto-reset included
        action = rng.uniform([-0.5, -0.5], [0.6, 0.5], (2, 2, 2))
        out = batch.step(action)
        for b, env in enumerate(envs):
            obs, rewards, _, _, infos = env.step(
                {a: action[b, i] for i, a in enumerate(env.agents)}
            )
            np.testing.assert_array_equal(
                np.stack(list(obs.values())), out.final_observation[b]
            )
            np.testing.assert_array_equal(list(rewards.values()), out.reward[b])
            assert [infos[a]["avoiding"] for a in infos] == out.avoiding[b, 1:].tolist()
            if not env.agents:
                obs, _ = env.reset()
                np.testing.assert_array_equal(
                    np.stack(list(obs.values())), out.observation[b]
                )
    assert batch.episode_count.min() >= 2


# ------------------------------------------------------- the PettingZoo API

REALISM_CONFIGS = {
    "everything": (
        "paper",
        {
            "pose_noise": 0.05,
            "actuator_noise": 0.05,
            "delay": 2,
            "safety_radius": 0.2,
            "avoidance": True,
        },
    ),
    "contacts end": (
        "random",
        {"safety_radius": 0.5, "terminate_on_contact": True, "initial_noise": (1, 1)},
    ),
    "randomized": (
        "random",
        {"noise_range": (0, 0.1), "delay_range": (0, 3), "limit_scale_range": (0.5, 1)},
    ),
    "per-robot, normalized": (
        "paper",
        {
            "robot_limits": [fe.PAPER_LIMITS, InputLimits(-0.2, 0.3, -0.4, 0.4)] * 2,
            "normalize_actions": True,
            "leader": "agent",
        },
    ),
}


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("config", list(REALISM_CONFIGS))
def test_pettingzoo_api_with_realism(config):
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
    from pettingzoo.utils.conversions import parallel_to_aec

    scenario, options = REALISM_CONFIGS[config]
    if "robot_limits" in options:
        options = {**options, "robot_limits": options["robot_limits"][:3]}

    def make():
        return fe.parallel_env(scenario, max_cycles=60, **options)

    parallel_api_test(make(), num_cycles=80)
    parallel_seed_test(make)
    api_test(parallel_to_aec(make()), num_cycles=80)


def test_the_sb3_vec_env_passes_the_options_and_marks_contact_ends():
    pytest.importorskip("stable_baselines3")
    from formation_env.agents.vec_env import FormationVecEnv

    venv = FormationVecEnv(
        3,
        "random",
        {"initial_noise": (1.0, 1.0), "noise_range": (0.0, 0.05)},
        seed=0,
        safety_radius=0.5,
        terminate_on_contact=True,
    )
    venv.reset()
    assert venv.batch.realism.terminate_on_contact
    ended = 0
    for _ in range(40):
        venv.step_async(np.zeros((venv.num_envs, 2)))
        _, rewards, dones, infos = venv.step_wait()
        assert np.all(np.isfinite(rewards))
        for done, info in zip(dones, infos, strict=True):
            if done:
                ended += 1
                # A contact is a termination: PPO must not bootstrap it.
                assert info["TimeLimit.truncated"] is False
                assert "terminal_observation" in info
    assert ended > 0
