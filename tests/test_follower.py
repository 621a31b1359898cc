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


def _rollout_pair(num_envs, steps, mode=AutoresetMode.SAME_STEP, **kwargs):
    """The vector env and SyncVectorEnv of the single env, step by step.

    With ``DISABLED`` the ended copies are reset by ``reset_mask`` (seeded
    every other time); with ``NEXT_STEP`` the restarting copies get NaN
    actions, which both ignore. Returns the numbers of terminations and
    truncations.
    """
    vector = FollowerVectorEnv(num_envs, autoreset_mode=mode, **kwargs)
    sync = SyncVectorEnv(
        [lambda: FollowerEnv(**kwargs) for _ in range(num_envs)],
        autoreset_mode=mode,
    )
    assert vector.metadata["autoreset_mode"] is sync.metadata["autoreset_mode"]
    assert vector.single_action_space == sync.single_action_space
    assert vector.observation_space == sync.observation_space
    rng = np.random.default_rng(0)
    a, b = vector.reset(seed=7), sync.reset(seed=7)
    assert data_equivalence(a, b, exact=True)
    ended = np.zeros(num_envs, dtype=bool)
    ends = np.zeros(2, dtype=int)
    for step in range(steps):
        actions = rng.uniform(-0.7, 0.7, size=(num_envs, 2)).astype(np.float32)
        if mode == AutoresetMode.NEXT_STEP:
            actions[ended] = np.nan
        a, b = vector.step(actions), sync.step(actions)
        for mine, theirs in zip(a, b, strict=True):
            assert data_equivalence(mine, theirs, exact=True), (step, mine, theirs)
        ended = a[2] | a[3]
        ends += [a[2].sum(), a[3].sum()]
        if mode == AutoresetMode.DISABLED and ended.any():
            seed = 100 + step if step % 2 else None
            options = {"reset_mask": ended.copy()}
            a = vector.reset(seed=seed, options=options)
            b = sync.reset(seed=seed, options=dict(options))
            assert data_equivalence(a, b, exact=True), (step, a, b)
    return ends


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_vector_env_equals_sync_vector_env(mode):
    terminated, truncated = _rollout_pair(3, 70, mode, scenario="random", max_cycles=30)
    assert terminated == 0 and truncated >= 6


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_vector_env_equals_sync_vector_env_with_realism_and_other_policy(mode):
    # Noise draws from the copies' generators during the episode: an episode
    # cut at step 31 (max_cycles) or by a contact must not draw the next
    # chunk of it (32 rows) in the step that next-step autoreset discards.
    terminated, truncated = _rollout_pair(
        3,
        70,
        mode,
        scenario="random",
        others=KanayamaPolicy(),
        learner="robot_3",
        safety_radius=0.5,
        terminate_on_contact=True,
        avoidance=True,
        pose_noise=0.01,
        actuator_noise=0.02,
        max_cycles=31,
    )
    assert terminated >= 2 and truncated >= 2


def _wrapped(envs, mode):
    """Gymnasium's vector wrappers over ``envs``: those that take ``mode``."""
    from gymnasium.wrappers import vector as wrappers

    if mode == AutoresetMode.NEXT_STEP:  # the observation wrappers take it only
        envs = wrappers.DtypeObservation(envs, np.float64)
        envs = wrappers.TransformObservation(envs, lambda obs: obs * 2.0)
        envs = wrappers.FlattenObservation(envs)
        envs = wrappers.NormalizeObservation(envs)
    envs = wrappers.RescaleAction(envs, -1.0, 1.0)
    envs = wrappers.ClipAction(envs)
    envs = wrappers.NormalizeReward(envs, gamma=0.99)
    envs = wrappers.ClipReward(envs, -10.0, 10.0)
    return wrappers.RecordEpisodeStatistics(envs)


def _without_wall_time(infos):
    """``infos`` without ``episode["t"]`` (RecordEpisodeStatistics' wall time)."""
    if "episode" in infos:
        infos = dict(infos, episode=dict(infos["episode"]))
        del infos["episode"]["t"]
    return infos


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_gymnasium_vector_wrappers_over_make_vec_equal_sync(mode):
    options = {"scenario": "random", "max_cycles": 12}
    vector = gymnasium.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode.value,  # the string value, as Gymnasium takes it
        **options,
    )
    assert isinstance(vector.unwrapped, FollowerVectorEnv)
    sync = gymnasium.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **options,
    )
    vector, sync = _wrapped(vector, mode), _wrapped(sync, mode)
    rng = np.random.default_rng(1)
    a, b = vector.reset(seed=3), sync.reset(seed=3)
    assert data_equivalence(a, b, exact=True)
    episodes = 0
    for _ in range(40):
        actions = rng.uniform(-1.2, 1.2, size=(3, 2))
        a, b = vector.step(actions), sync.step(actions)
        *mine, mine_infos = a
        *theirs, their_infos = b
        assert data_equivalence(mine, theirs, exact=True)
        assert data_equivalence(
            _without_wall_time(mine_infos), _without_wall_time(their_infos), exact=True
        )
        episodes += int(np.sum(mine_infos.get("_episode", 0)))
    assert episodes >= 6


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_gymnasium_observation_wrappers_take_the_modes_they_take_of_sync(mode):
    # NormalizeObservation and (Gymnasium >= 1.3) the vectorized observation
    # wrappers refuse SAME_STEP: on our vector env exactly where on theirs.
    from gymnasium.wrappers import vector as wrappers

    def refusal(envs, wrapper):
        try:
            wrapper(envs)
        except (AssertionError, ValueError) as error:
            return type(error)
        return None

    vector = FollowerVectorEnv(2, autoreset_mode=mode)
    sync = SyncVectorEnv([FollowerEnv, FollowerEnv], autoreset_mode=mode)
    for wrapper in (
        wrappers.NormalizeObservation,
        wrappers.FlattenObservation,
        lambda envs: wrappers.DtypeObservation(envs, np.float64),
        lambda envs: wrappers.TransformObservation(envs, lambda obs: obs),
    ):
        assert refusal(vector, wrapper) == refusal(sync, wrapper)
    if mode == AutoresetMode.NEXT_STEP:
        assert refusal(vector, wrappers.NormalizeObservation) is None


def test_autoreset_mode_as_gymnasium_spells_it():
    assert FollowerVectorEnv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    for mode in AutoresetMode:
        for spelled in (mode, mode.value):
            envs = FollowerVectorEnv(1, autoreset_mode=spelled)
            assert envs.autoreset_mode is envs.metadata["autoreset_mode"] is mode
    assert FollowerVectorEnv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match="'NextStep', 'SameStep', 'Disabled', got"):
        FollowerVectorEnv(1, autoreset_mode="next_step")


def test_disabled_autoreset_needs_a_reset_mask_and_checks_it():
    envs = FollowerVectorEnv(2, autoreset_mode="Disabled", max_cycles=2)
    with pytest.raises(RuntimeError, match="without a reset_mask first"):
        envs.reset(options={"reset_mask": np.array([True, False])})
    envs.reset(seed=0)
    actions = np.zeros((2, 2), dtype=np.float32)
    envs.step(actions)
    last = envs.step(actions)
    assert last[3].all()
    with pytest.raises(RuntimeError, match=r"copies \[0, 1\] have ended .*reset_mask"):
        envs.step(actions)
    for bad, said in [
        ([True, False], "got a list"),
        (np.array([1, 0]), "dtype int64"),
        (np.array([True]), r"shape \(1,\)"),
        (np.zeros(2, dtype=bool), "got no True"),
    ]:
        with pytest.raises(ValueError, match=rf"reset_mask'\] must be .*{said}"):
            envs.reset(options={"reset_mask": bad})
    observations, infos = envs.reset(options={"reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(observations[0], last[0][0])  # copy 0 kept
    assert infos["_cost"].tolist() == [False, True] and infos["cost"][0] == 0
    with pytest.raises(RuntimeError, match=r"copies \[0\] have ended"):
        envs.step(actions)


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
