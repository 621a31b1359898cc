"""The Gymnasium face: ``formation_env/Follower-v0`` and its vector form."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import formation_env
from formation_env.baselines import KanayamaPolicy
from formation_env.follower import ENV_ID, FollowerEnv, FollowerVectorEnv


@pytest.mark.parametrize(
    "options",
    [{}, {"normalize_actions": True}, {"scenario": "random"}, {"learner": "robot_3"}],
)
def test_gymnasium_checker(options):
    env = FollowerEnv(**options)
    check_env(env, skip_render_check=True)


def test_gymnasium_checker_renders_every_advertised_mode():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", max_cycles=20)
    check_env(env.unwrapped)  # with its render check: every mode of the metadata
    assert env.unwrapped.metadata["render_modes"] == ["human", "rgb_array"]


def test_sb3_checker():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(FollowerEnv("random", normalize_actions=True))


def test_make_by_id_and_by_module_qualified_id():
    env = gymnasium.make(ENV_ID, scenario="random")
    assert env.reset(seed=0)[0].shape == (5,)
    again = gymnasium.make("formation_env:formation_env/Follower-v0")
    assert again.unwrapped.learner == "robot_2"


def test_the_learner_is_a_formation_env_agent():
    # The learner driven by the RH-LF law too: FormationEnv's episode, bit for bit.
    from formation_env.model.control import rhlf_action

    follower = FollowerEnv("random")
    formation = formation_env.parallel_env("random")
    obs, _ = follower.reset(seed=2)
    observations, _ = formation.reset(seed=2)
    cost = 0.0
    while formation.agents:
        action = rhlf_action(obs.astype(np.float64))
        obs, reward, _, truncated, info = follower.step(action)
        stacked = np.stack([observations[a] for a in formation.agents])
        actions = dict(
            zip(formation.agents, rhlf_action(stacked.astype(float)), strict=True)
        )
        observations, rewards, _, _, infos = formation.step(actions)
        np.testing.assert_array_equal(obs, observations["robot_2"])
        assert reward == rewards["robot_2"] and info.keys() == infos["robot_2"].keys()
        cost -= reward
    assert truncated and cost > 0


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="learner must be one of"):
        FollowerEnv(learner="robot_9")
    with pytest.raises(ValueError, match="others must be 'rhlf' .* or a policy object"):
        FollowerEnv(others=3)
    # the env resolves no --policy spec: the tools do (resolve_policy)
    with pytest.raises(ValueError, match=r"resolve_policy\('kanayama'\)"):
        FollowerEnv(others="kanayama")
    with pytest.raises(ValueError, match="unknown option"):
        FollowerEnv(bogus=1)


def _rollout_pair(num_envs, steps, **kwargs):
    """The vector env and SyncVectorEnv of the single env, step by step."""
    vector = FollowerVectorEnv(num_envs, **kwargs)
    sync = SyncVectorEnv(
        [lambda: FollowerEnv(**kwargs) for _ in range(num_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    assert vector.single_action_space == sync.single_action_space
    assert vector.observation_space == sync.observation_space
    rng = np.random.default_rng(0)
    a, b = vector.reset(seed=7), sync.reset(seed=7)
    assert data_equivalence(a, b, exact=True)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-0.7, 0.7, size=(num_envs, 2)).astype(np.float32)
        a, b = vector.step(actions), sync.step(actions)
        for mine, theirs in zip(a, b, strict=True):
            assert data_equivalence(mine, theirs, exact=True), (mine, theirs)
        ends += int(np.sum(a[2] | a[3]))
    return ends


def test_vector_env_equals_sync_vector_env():
    assert _rollout_pair(3, 70, scenario="random", max_cycles=30) >= 6


def test_vector_env_equals_sync_vector_env_with_realism_and_other_policy():
    ends = _rollout_pair(
        2,
        60,
        scenario="paper",
        others=KanayamaPolicy(),
        learner="robot_3",
        safety_radius=0.2,
        terminate_on_contact=True,
        avoidance=True,
        max_cycles=25,
    )
    assert ends >= 4


def test_make_vec_uses_the_batched_simulator():
    envs = gymnasium.make_vec(
        ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", scenario="random"
    )
    assert isinstance(envs.unwrapped, FollowerVectorEnv)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (8, 5) and obs.dtype == np.float32
    with pytest.raises(ValueError, match="must be finite"):
        envs.step(np.full((8, 2), np.nan))
    with pytest.raises(ValueError, match=r"shape \(num_envs, 2\)"):
        envs.step(np.zeros((7, 2)))


@pytest.mark.parametrize("algorithm", ["PPO", "SAC"])
def test_sb3_trains_through_make_vec_env(algorithm):
    import stable_baselines3
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(
        FollowerEnv,
        n_envs=2,
        seed=0,
        env_kwargs={"scenario": "random", "normalize_actions": True},
    )
    cls = getattr(stable_baselines3, algorithm)
    extra = {"n_steps": 16, "batch_size": 32} if algorithm == "PPO" else {}
    if algorithm == "SAC":
        extra = {"learning_starts": 10, "batch_size": 16, "buffer_size": 500}
    model = cls("MlpPolicy", venv, seed=0, device="cpu", **extra).learn(64)
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (2, 2)
