"""Episodes drawn ahead in a worker process are the episodes drawn in place."""

from __future__ import annotations

import time

import numpy as np
import pytest

from formation_env.batch import BatchedFormationEnv
from formation_env.model.unicycle import PAPER_LIMITS
from formation_env.sim.episodes import EpisodeSource
from formation_env.sim.prefetch import EpisodePrefetcher

# Short episodes: many auto-resets in few steps.
OPTIONS = {"n_robots": 3, "duration": 3.0}


def settle(prefetcher, formations, seconds=30.0):
    """Wait until the worker has sent the next episode of every stream."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        prefetcher.collect()
        if all(
            prefetcher.pending(b) or not prefetcher.streaming(b) for b in formations
        ):
            return
        time.sleep(0.01)


def rollout(prefetch: bool, steps: int = 150, kill_worker_at: int | None = None):
    env = BatchedFormationEnv(4, "random", OPTIONS, prefetch=prefetch)
    rng = np.random.default_rng(0)
    observations = [env.reset(seed=5)]
    for i in range(steps):
        if i == 70:  # a new seed for two formations; the others keep theirs
            env.reset(seed=[None, 3, None, 11])
        if i == 100:
            env.seed(21)  # new generators, used at the next auto-reset
        if i == kill_worker_at:
            assert env._prefetch is not None
            env._prefetch._process.terminate()
        if env._prefetch is not None and kill_worker_at is None:
            settle(env._prefetch, range(4))
        out = env.step(rng.uniform(-0.6, 0.6, size=(4, 2, 2)))
        observations.append(out.observation)
    states = [r.bit_generator.state for r in env._rngs]
    prefetched = env._prefetch.prefetched if env._prefetch is not None else 0
    episodes = env.episode_count.copy()
    env.close()
    return np.array(observations), states, prefetched, episodes


def test_prefetched_episodes_are_the_episodes_drawn_in_place():
    plain, plain_states, none, episodes = rollout(False)
    ahead, ahead_states, prefetched, same_episodes = rollout(True)
    assert none == 0
    np.testing.assert_array_equal(episodes, same_episodes)
    assert episodes.sum() > 20
    np.testing.assert_array_equal(ahead, plain)
    assert ahead_states == plain_states
    # The worker drew most of them: every episode but the first of a stream
    # (after reset(seed), seed() and the start).
    assert prefetched >= episodes.sum() - 3 * 4


def test_a_dead_worker_leaves_the_episodes_unchanged():
    plain, plain_states, _, _ = rollout(False)
    ahead, ahead_states, _, _ = rollout(True, kill_worker_at=40)
    np.testing.assert_array_equal(ahead, plain)
    assert ahead_states == plain_states


def test_take_follows_the_callers_generator():
    source = EpisodeSource("random", OPTIONS, 0.1, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source, source])
    try:
        mine = [np.random.default_rng(1), np.random.default_rng(2)]
        theirs = [np.random.default_rng(1), np.random.default_rng(2)]
        for k in range(6):
            for b in (0, 1):
                if k == 3 and b == 1:  # someone else draws from the generator
                    mine[b].random()
                    theirs[b].random()
                settle(prefetcher, [b])
                _, table, poses, _ = prefetcher.take(b, mine[b])
                _, want_table, want_poses, _ = source.draw(theirs[b])
                np.testing.assert_array_equal(poses, want_poses)
                np.testing.assert_array_equal(table.pose, want_table.pose)
                assert mine[b].bit_generator.state == theirs[b].bit_generator.state
        assert prefetcher.prefetched >= 12 - 3
    finally:
        prefetcher.close()
    assert not prefetcher._process.is_alive()


def test_prefetch_is_refused_with_noise_and_for_non_booleans():
    with pytest.raises(ValueError, match="prefetch=True needs"):
        BatchedFormationEnv(2, "random", OPTIONS, prefetch=True, pose_noise=0.01)
    with pytest.raises(ValueError, match="prefetch must be True or False"):
        BatchedFormationEnv(2, "random", OPTIONS, prefetch="yes")
    with pytest.raises(ValueError, match="depth"):
        EpisodePrefetcher([], depth=0)


def test_fixed_scenarios_start_no_worker():
    env = BatchedFormationEnv(2, "paper", prefetch=True)
    assert env._prefetch is None
    env.reset(seed=0)
    env.close()


def test_tables_too_long_for_a_slot_travel_in_a_file(monkeypatch):
    from formation_env.sim import prefetch

    create = prefetch.SlotStore.create

    def tiny(sources, depth):
        store = create(sources, depth)
        store.remove()
        path, _, n = store.address
        return prefetch.SlotStore(path, (len(sources), depth, 8), n, "w+")

    monkeypatch.setattr(prefetch.SlotStore, "create", tiny)
    source = EpisodeSource("random", OPTIONS, 0.1, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source])
    try:
        mine, theirs = np.random.default_rng(4), np.random.default_rng(4)
        for _ in range(4):
            settle(prefetcher, [0])
            scenario, table, poses, _ = prefetcher.take(0, mine)
            _, want, want_poses, _ = source.draw(theirs)
            for got, expected in zip(table, want, strict=True):
                np.testing.assert_array_equal(got, expected)
                assert not got.flags.writeable
            np.testing.assert_array_equal(poses, want_poses)
            assert scenario.reference(0.1) is table
        assert prefetcher.prefetched >= 3
    finally:
        prefetcher.close()


def test_close_is_clean_with_a_full_pipe_and_leaves_no_file():
    import os

    source = EpisodeSource("random", OPTIONS, 0.1, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source] * 32)
    path = prefetcher._slots.path
    rngs = [np.random.default_rng(b) for b in range(32)]
    for b in range(32):
        prefetcher.take(b, rngs[b])  # in place; the worker then draws ahead
    deadline = time.monotonic() + 30
    while prefetcher._process.is_alive() and time.monotonic() < deadline:
        if not prefetcher._episodes.empty():
            break  # the worker is sending: let the episodes pile up unread
        time.sleep(0.01)
    time.sleep(0.5)
    prefetcher.close()
    assert prefetcher._process.exitcode == 0  # it ended, not terminated
    assert not os.path.exists(path)


def test_other_bit_generators_are_drawn_in_place_and_others_still_prefetch():
    source = EpisodeSource("random", OPTIONS, 0.1, PAPER_LIMITS)
    prefetcher = EpisodePrefetcher([source, source])
    try:
        philox = np.random.Generator(np.random.Philox(1))
        twin = np.random.Generator(np.random.Philox(1))
        pcg = np.random.default_rng(2)
        for _ in range(3):
            settle(prefetcher, [0, 1])
            _, _, poses, _ = prefetcher.take(0, philox)
            np.testing.assert_array_equal(poses, source.draw(twin)[2])
            prefetcher.take(1, pcg)
        assert prefetcher._process.is_alive()
        assert prefetcher.prefetched >= 2
    finally:
        prefetcher.close()


def test_training_with_noise_draws_in_place():
    pytest.importorskip("stable_baselines3")
    from formation_env.agents.training import TrainConfig, make_vec_env

    venv = make_vec_env("random", TrainConfig(), 0, {"noise_range": (0.0, 0.02)})
    assert venv.batch._prefetch is None
    venv.close()
    venv = make_vec_env("random", TrainConfig(), 0)
    assert venv.batch._prefetch is not None
    venv.close()
