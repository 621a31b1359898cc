"""FormationVecEnv: the stable-baselines3 VecEnv, one slot per follower."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    VecCheckNan,
    VecEnv,
    VecMonitor,
    VecNormalize,
)

import formation_env  # noqa: E402
from formation_env.agents import FormationVecEnv  # noqa: E402


def random_actions(venv, rng):
    return rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)


def test_spaces_and_reset():
    venv = FormationVecEnv(3, "paper")
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == 6
    assert venv.action_space.shape == (2,)
    np.testing.assert_array_equal(venv.action_space.low, [-1, -1])
    np.testing.assert_array_equal(venv.action_space.high, [1, 1])
    assert venv.action_space.dtype == np.float32
    obs = venv.reset()
    assert isinstance(obs, np.ndarray)
    assert obs.shape == (6, 5) and obs.dtype == np.float32
    assert all(venv.observation_space.contains(o) for o in obs)


def test_step_returns_sb3_types():
    venv = FormationVecEnv(2, "random", seed=0)
    venv.reset()
    obs, rewards, dones, infos = venv.step(
        random_actions(venv, np.random.default_rng(0))
    )
    assert obs.shape == (4, 5) and obs.dtype == np.float32
    assert rewards.shape == (4,) and rewards.dtype == np.float32
    assert dones.shape == (4,) and dones.dtype == np.bool_
    assert isinstance(infos, list) and len(infos) == 4
    assert all(isinstance(i, dict) for i in infos)
    assert np.all(rewards <= 0)


def test_slots_follow_the_formation_env():
    """Slot b*m + j is agent j of formation b, as in FormationEnv."""
    venv = FormationVecEnv(2, "straight", seed=3)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    envs = [
        formation_env.parallel_env("straight", normalize_actions=True) for _ in range(2)
    ]
    singles = [env.reset(seed=3 + b)[0] for b, env in enumerate(envs)]
    np.testing.assert_array_equal(
        obs, np.stack([s[a] for s in singles for a in envs[0].possible_agents])
    )
    for _ in range(20):
        actions = random_actions(venv, rng)
        obs, rewards, _, _ = venv.step(actions)
        expect_obs, expect_rew = [], []
        for b, env in enumerate(envs):
            o, r, *_ = env.step(
                {a: actions[2 * b + j] for j, a in enumerate(env.possible_agents)}
            )
            expect_obs += [o[a] for a in env.possible_agents]
            expect_rew += [r[a] for a in env.possible_agents]
        np.testing.assert_allclose(obs, np.stack(expect_obs), atol=1e-6)
        np.testing.assert_allclose(rewards, expect_rew, rtol=1e-6, atol=1e-9)


def test_time_limit_is_a_truncation_with_terminal_observation():
    venv = FormationVecEnv(2, "paper", max_cycles=4)
    first = venv.reset()
    for k in range(4):
        obs, _, dones, infos = venv.step(np.zeros((4, 2), dtype=np.float32))
        if k < 3:
            assert not dones.any()
            assert all("terminal_observation" not in i for i in infos)
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        terminal = info["terminal_observation"]
        assert terminal.shape == (5,) and terminal.dtype == np.float32
        assert venv.observation_space.contains(terminal)
    assert not np.array_equal(np.stack([i["terminal_observation"] for i in infos]), obs)
    np.testing.assert_array_equal(obs, first)  # auto-reset: the paper's start again


def test_seed_makes_reset_reproducible():
    venv = FormationVecEnv(3, "random")
    seeds = venv.seed(10)
    assert list(seeds) == [10, 10, 11, 11, 12, 12]
    a = venv.reset()
    rng = np.random.default_rng(0)
    steps_a = [venv.step(random_actions(venv, rng))[0] for _ in range(5)]
    venv.seed(10)
    b = venv.reset()
    rng = np.random.default_rng(0)
    steps_b = [venv.step(random_actions(venv, rng))[0] for _ in range(5)]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.stack(steps_a), np.stack(steps_b))
    venv.seed(11)
    assert not np.array_equal(venv.reset(), a)


def test_every_slot_gets_distinct_episodes():
    venv = FormationVecEnv(8, "random", seed=0)
    obs = venv.reset()
    assert len({o.tobytes() for o in obs}) == venv.num_envs
    # after an episode end, still distinct (each formation has its own generator)
    venv = FormationVecEnv(4, "random", {"duration": 2.0}, seed=0)
    venv.reset()
    for _ in range(20):
        obs, _, dones, _ = venv.step(np.zeros((8, 2), dtype=np.float32))
    assert dones.all()
    assert len({o.tobytes() for o in obs}) == venv.num_envs


def test_attribute_methods():
    venv = FormationVecEnv(2, "paper")
    venv.reset()
    assert venv.get_attr("dt") == [0.1] * 4
    assert venv.get_attr("num_formations", indices=[0, 3]) == [2, 2]
    venv.set_attr("auto_reset", True)
    assert venv.get_attr("auto_reset") == [True] * 4
    assert venv.env_is_wrapped(VecMonitor) == [False] * 4
    assert venv.has_attr("max_cycles")
    assert not venv.has_attr("no_such_attribute")
    assert venv.env_method("observation", indices=[1])[0].shape == (2, 2, 5)
    assert venv.render_mode is None


def test_sb3_wrappers_run_over_it():
    venv = FormationVecEnv(2, "random", {"duration": 3.0}, seed=1)
    wrapped = VecNormalize(VecMonitor(VecCheckNan(venv, raise_exception=True)))
    wrapped.reset()
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(70):
        _, _, dones, infos = wrapped.step(random_actions(venv, rng))
        episodes += [i["episode"] for i in infos if "episode" in i]
        for info, done in zip(infos, dones, strict=True):
            if done:
                assert "terminal_observation" in info
    assert len(episodes) == 2 * venv.num_envs
    assert all(e["l"] == 30 for e in episodes)


def evaluate(model, venv, steps):
    obs = venv.reset()
    total = np.zeros(venv.num_envs)
    for _ in range(steps):
        if model is None:
            actions = np.zeros((venv.num_envs, 2), dtype=np.float32)
        else:
            actions, _ = model.predict(obs, deterministic=True)
        obs, rewards, _, _ = venv.step(actions)
        total += rewards
    return total.mean()


def test_ppo_learns_on_it():
    """A few thousand PPO steps beat the zero-action policy."""
    torch.set_num_threads(1)
    options = {"duration": 6.0, "initial_noise": (0.3, 0.3)}
    venv = FormationVecEnv(4, "straight", options, seed=0)
    model = PPO(
        "MlpPolicy",
        VecMonitor(venv),
        n_steps=32,
        batch_size=128,
        n_epochs=5,
        learning_rate=1e-3,
        gamma=0.95,
        seed=0,
        verbose=0,
    )
    model.learn(6144)
    test_env = FormationVecEnv(4, "straight", options, seed=1000)
    zero = evaluate(None, test_env, 60)
    trained = evaluate(model, test_env, 60)
    assert trained > zero
    # SB3's own evaluation loop runs on it too (episodes end by truncation).
    mean, _ = evaluate_policy(model, VecMonitor(test_env), n_eval_episodes=8)
    assert np.isfinite(mean)
