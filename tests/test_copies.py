"""Copies of an env draw their own episodes (generators are made on first use)."""

from __future__ import annotations

import copy
import pickle

import numpy as np

import formation_env
from formation_env.batch import BatchedFormationEnv


def _first_poses(env):
    env.reset()
    return env.sim.poses[0].copy()


def test_copies_made_before_a_reset_draw_different_episodes():
    # SuperSuit's concat_vec_envs_v1 cloudpickles one env into N copies:
    # a generator made in __init__ would give every copy the same episodes.
    env = formation_env.parallel_env("random")
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env)), env]
    starts = [_first_poses(c) for c in copies]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not np.array_equal(starts[i], starts[j])


def test_a_seeded_copy_runs_the_seeded_episode():
    env = formation_env.parallel_env("random")
    twin = pickle.loads(pickle.dumps(env))
    env.reset(seed=5)
    twin.reset(seed=5)
    np.testing.assert_array_equal(env.sim.poses, twin.sim.poses)


def test_np_random_is_the_envs_generator():
    env = formation_env.parallel_env("random")
    assert isinstance(env.np_random, np.random.Generator)
    env.reset(seed=3)
    state = env.np_random.bit_generator.state
    again = formation_env.parallel_env("random")
    again.reset(seed=3)
    assert again.np_random.bit_generator.state == state


def test_batched_formations_made_unseeded_differ():
    batch = BatchedFormationEnv(3, "random")
    batch.reset()
    poses = batch.poses
    assert not np.array_equal(poses[0], poses[1])


def test_a_copy_made_mid_episode_steps_as_the_original():
    # The env keeps its own blocks (the actions it hands the kernel, the
    # outputs it hands on as lists): a copy must step with its own, as the
    # original does (a view kept of one would be a separate array in a copy).
    env = formation_env.parallel_env("random", max_cycles=40)
    env.reset(seed=1)
    rng = np.random.default_rng(0)

    def actions(agents):
        return {a: rng.uniform(-0.6, 0.6, 2).astype(np.float32) for a in agents}

    for _ in range(5):
        env.step(actions(env.agents))
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    while env.agents:
        given = actions(env.agents)
        expected = env.step(given)
        for twin in copies:
            got = twin.step({a: v.copy() for a, v in given.items()})
            for x, y in zip(expected, got, strict=True):
                assert x.keys() == y.keys()
                for agent in x:
                    if isinstance(x[agent], dict):
                        for key in x[agent]:
                            np.testing.assert_array_equal(x[agent][key], y[agent][key])
                    else:
                        np.testing.assert_array_equal(x[agent], y[agent])
    assert all(not twin.agents for twin in copies)
