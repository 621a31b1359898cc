"""The step pipeline: the fused kernel against the named stages, and the config.

``FormationSimulator.step`` runs the whole pipeline as one compiled kernel
when every realism stage is off; ``step_pipeline`` runs the stages one by
one. The two must agree bit for bit, on every scenario and leader mode,
through resets of some formations. Also the two bugs that the one config
and the builders' context fixed, each with a test that failed before.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_env as fe
from formation_env.batch import BatchedFormationEnv
from formation_env.config import ENV_OPTION_NAMES, EnvConfig, options_table
from formation_env.sim.layout import STATE_SIZE_NO_FORMATION
from formation_env.sim.simulator import FormationSimulator


def _twins(scenario: str, leader: str, batch: int) -> tuple[FormationSimulator, ...]:
    sims = []
    for _ in range(2):
        env = BatchedFormationEnv(batch, scenario, leader=leader, auto_reset=False)
        env.reset(seed=11)
        sims.append(env.sim)
    return tuple(sims)


@pytest.mark.parametrize("leader", ["rhlf", "ideal", "agent"])
@pytest.mark.parametrize("scenario", ["paper", "random", "circle"])
def test_fused_kernel_equals_the_stages(scenario, leader):
    fused, staged = _twins(scenario, leader, 3)
    rng = np.random.default_rng(5)
    n = fused.n_robots
    for k in range(120):
        actions = rng.uniform(-0.8, 0.8, size=(3, n, 2))
        (tracking_a, *rest_a) = fused.step(actions)
        (tracking_b, *rest_b) = staged.step_pipeline(actions)
        for x, y in zip([*tracking_a, *rest_a], [*tracking_b, *rest_b], strict=True):
            np.testing.assert_array_equal(x, y)
        rows = STATE_SIZE_NO_FORMATION
        np.testing.assert_array_equal(fused.state[:rows], staged.state[:rows])
        np.testing.assert_array_equal(fused.step_index, staged.step_index)
        if k == 60:  # restart one formation mid-episode, in both
            poses = fused.poses[1:2] + 0.1
            fused.reset_slots([1], poses)
            staged.reset_slots([1], poses)
    np.testing.assert_array_equal(fused.formation()[0], staged.formation()[0])


def test_fused_kernel_computes_the_formation_when_asked():
    plain = BatchedFormationEnv(2, "random", with_formation=False)
    infos = BatchedFormationEnv(2, "random", with_formation=True)
    plain.reset(seed=3)
    infos.reset(seed=3)
    for _ in range(50):
        actions = np.full((2, 2, 2), 0.1)
        plain.step(actions)
        infos.step(actions)
    np.testing.assert_array_equal(plain.sim.formation()[0], infos.sim.formation()[0])


def test_random_draws_again_under_the_envs_own_limits():
    # Before: the draws were checked with dt = 0.1 and the paper's limits,
    # whatever the env's, so about 1 seed in 4 raised LimitViolation here.
    limits = fe.InputLimits(-0.5, 0.45, -0.3, 0.3)
    env = fe.parallel_env("random", leader_gains=fe.RHLFGains(limits=limits))
    for seed in range(16):
        env.reset(seed=seed)
        table = env.scenario.reference(env.dt, limits)
        assert table.v_r.max() <= limits.v_max and np.abs(table.omega_r).max() <= 0.3


def test_random_draws_on_the_envs_own_time_grid():
    env = fe.parallel_env("random", dt=0.05)
    observations, _ = env.reset(seed=1)
    assert env.batch.episode_steps[0] == 800  # 40 s at 0.05 s


def test_zero_weights_are_allowed_by_the_one_validator():
    # Before: the env said weights >= 0, CostWeights refused 0.
    env = fe.parallel_env("paper", weights=(0, 0.1, 0.1))
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    for agent, reward in rewards.items():
        pose = env.sim.tracking.error[0, int(agent.split("_")[1]) - 1]
        expected = -(0.1 * pose[1] ** 2 + 0.1 * pose[2] ** 2) * env.dt
        assert reward == pytest.approx(expected, rel=1e-12, abs=1e-15)
    with pytest.raises(ValueError, match=r"weights must be three finite numbers"):
        fe.parallel_env("paper", weights=(-1, 0.1, 0.1))


def test_one_table_of_options():
    names = [line.split("`")[1] for line in options_table().splitlines()[2:]]
    assert names == list(ENV_OPTION_NAMES)
    config = EnvConfig.from_options()
    assert config.limits == fe.PAPER_LIMITS and config.dt == 0.1
    with pytest.raises(ValueError, match="unknown env option"):
        EnvConfig.from_options(bogus=1)
    with pytest.raises(ValueError, match="robot_limits must list 3 entries"):
        EnvConfig.from_options(robot_limits="slow").for_robots(3)


def test_the_env_is_the_batched_env_at_one():
    env = fe.parallel_env("random")
    batch = BatchedFormationEnv(1, "random")
    observations, _ = env.reset(seed=4)
    obs = batch.reset(seed=4)
    np.testing.assert_array_equal(np.stack(list(observations.values())), obs[0])
    assert env.batch.action_map.centre.shape == (2, 2)


def test_observation_bound_gives_a_finite_box_and_clips_only_what_is_observed():
    env = fe.parallel_env("random", observation_bound=0.5)
    free = fe.parallel_env("random")
    space = env.observation_space("robot_2")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert space.high[0] == np.float32(0.5) and space.low[1] == np.float32(-0.5)
    observations, _ = env.reset(seed=3)
    reference, _ = free.reset(seed=3)
    for _ in range(30):
        for agent, obs in observations.items():
            assert space.contains(obs)
            np.testing.assert_array_equal(
                obs[:2], np.clip(reference[agent][:2], -0.5, 0.5)
            )
            np.testing.assert_array_equal(obs[2:], reference[agent][2:])
        actions = {a: np.array([0.6, 0.5], dtype=np.float32) for a in env.agents}
        observations, rewards, _, _, _ = env.step(actions)
        reference, expected, _, _, _ = free.step(actions)
        assert rewards == expected  # the reward is the true error's
    batch = BatchedFormationEnv(2, "random", observation_bound=0.5)
    assert np.abs(batch.reset(seed=0)[..., :2]).max() <= 0.5
    with pytest.raises(ValueError, match="observation_bound must be None"):
        fe.parallel_env("paper", observation_bound=-1)
