"""BatchedFormationEnv: B formations stepped together, seeds, auto-reset."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env.batch import BatchedFormationEnv
from formation_env.sim import layout

CASES = [
    pytest.param("paper", {}, {}, id="paper"),
    # several episodes of the fixed paper start: the leader's actions replayed
    pytest.param("paper", {}, {"max_cycles": 25}, id="paper-episodes"),
    pytest.param("random", {}, {"max_cycles": 60}, id="random"),
    pytest.param("random", {"n_robots": 5}, {"max_cycles": 45}, id="random-n5"),
    pytest.param("straight", {"n_robots": 4}, {"max_cycles": 50}, id="straight-n4"),
    pytest.param("circle", {}, {"leader": "ideal", "max_cycles": 40}, id="ideal"),
    pytest.param(
        "s_curve",
        {},
        {"leader": "agent", "normalize_actions": True, "max_cycles": 35},
        id="agent-normalized",
    ),
]


def random_actions(rng, shape, normalized):
    """Actions partly outside their box, to exercise the clipping."""
    if normalized:
        return rng.uniform(-1.3, 1.3, shape)
    return rng.uniform(-0.8, 0.8, shape)


@pytest.mark.parametrize(("scenario", "scenario_options", "env_options"), CASES)
def test_batch_matches_separate_envs(scenario, scenario_options, env_options):
    """B formations stepped together = B FormationEnvs with the same seeds."""
    seeds = [11, 12, 13]
    batch = BatchedFormationEnv(len(seeds), scenario, scenario_options, **env_options)
    envs = [
        formation_env.parallel_env(scenario, **scenario_options, **env_options)
        for _ in seeds
    ]
    obs = batch.reset(seed=seeds)
    singles = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    agents = envs[0].possible_agents
    assert batch.possible_agents == agents
    for b, single in enumerate(singles):
        np.testing.assert_array_equal(obs[b], np.stack([single[a] for a in agents]))
    rng = np.random.default_rng(0)
    normalized = env_options.get("normalize_actions", False)
    ends = 0
    for _ in range(130):
        actions = random_actions(rng, (len(seeds), len(agents), 2), normalized)
        out = batch.step(actions)
        for b, env in enumerate(envs):
            o, r, term, trunc, infos = env.step(
                {a: actions[b, j] for j, a in enumerate(agents)}
            )
            np.testing.assert_allclose(
                out.reward[b], [r[a] for a in agents], rtol=0, atol=1e-12
            )
            np.testing.assert_allclose(
                out.final_observation[b],
                np.stack([o[a] for a in agents]),
                rtol=0,
                atol=1e-6,
            )
            assert out.truncated[b] == trunc[agents[0]]
            assert not out.terminated[b]
            np.testing.assert_array_equal(
                out.clipped[b], [infos[a]["clipped"] for a in agents]
            )
            assert env.sim is not None
            if not env.agents:
                ends += 1
                o, _ = env.reset()
            np.testing.assert_allclose(
                out.observation[b], np.stack([o[a] for a in agents]), atol=1e-6
            )
            np.testing.assert_allclose(
                batch.poses[b], env.sim.poses[0], rtol=0, atol=1e-12
            )
    if env_options.get("max_cycles"):
        assert ends >= len(seeds)


def test_per_formation_scenarios():
    names = ["paper", "random", "straight", "circle"]
    batch = BatchedFormationEnv(4, names)
    batch.reset(seed=5)
    for b, name in enumerate(names):
        env = formation_env.parallel_env(name)
        env.reset(seed=5 + b)
        assert env.sim is not None
        np.testing.assert_array_equal(batch.poses[b], env.sim.poses[0])
        assert batch.scenarios[b].name == name
    out = batch.step(np.zeros((4, 2, 2)))
    assert out.observation.shape == (4, 2, 5)
    assert out.observation.dtype == np.float32


def test_mixed_robot_counts_are_refused():
    with pytest.raises(ValueError, match="same number of robots"):
        BatchedFormationEnv(2, "straight", [{"n_robots": 3}, {"n_robots": 4}])


def test_every_formation_draws_its_own_episodes():
    batch = BatchedFormationEnv(6, "random")
    obs = batch.reset(seed=0)
    starts = batch.poses.copy()
    assert len({starts[b].tobytes() for b in range(6)}) == 6
    assert len({obs[b].tobytes() for b in range(6)}) == 6
    speeds = {float(batch.sim.table.v_r[int(t), 0, 0]) for t in batch.sim.table_index}
    assert len(speeds) == 6


def test_reset_seed_is_reproducible():
    def run(seed):
        batch = BatchedFormationEnv(3, "random", max_cycles=20)
        rng = np.random.default_rng(1)
        rows = [batch.reset(seed=seed)]
        for _ in range(50):
            rows.append(batch.step(rng.uniform(-0.5, 0.5, (3, 2, 2))).observation)
        return np.stack(rows)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_seed_method_and_int_seed_agree():
    a = BatchedFormationEnv(3, "random")
    b = BatchedFormationEnv(3, "random")
    assert a.seed(4) == [4, 5, 6]
    np.testing.assert_array_equal(a.reset(), b.reset(seed=4))


def test_auto_reset_final_observation():
    batch = BatchedFormationEnv(2, "paper", max_cycles=3)
    first = batch.reset(seed=0)
    outs = [batch.step(np.zeros((2, 2, 2))) for _ in range(3)]
    assert not outs[1].truncated.any()
    out = outs[2]
    assert out.truncated.all()
    assert not np.array_equal(out.final_observation, out.observation)
    np.testing.assert_array_equal(out.observation, first)  # the paper is fixed
    np.testing.assert_array_equal(batch.step_count, [0, 0])
    np.testing.assert_array_equal(batch.episode_count, [2, 2])


def test_without_auto_reset_ended_formations_wait():
    batch = BatchedFormationEnv(2, "paper", max_cycles=2, auto_reset=False)
    batch.reset(seed=0)
    batch.step(np.zeros((2, 2, 2)))
    out = batch.step(np.zeros((2, 2, 2)))
    assert out.truncated.all()
    assert out.final_observation is out.observation
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(np.zeros((2, 2, 2)))
    batch.reset(slots=[0, 1])
    batch.step(np.zeros((2, 2, 2)))


@pytest.mark.parametrize(("scenario", "scenario_options", "env_options"), CASES)
def test_the_single_step_is_step_finite(scenario, scenario_options, env_options):
    # step_single (FormationEnv's step: one kernel, reused output buffers)
    # gives step_finite's outputs, to the episode's end and into the next.
    def make():
        return BatchedFormationEnv(
            1,
            scenario,
            scenario_options,
            auto_reset=False,
            with_formation=True,
            **env_options,
        )

    fast, slow = make(), make()
    normalized = bool(env_options.get("normalize_actions"))
    rng = np.random.default_rng(3)
    m = fast.n_agents
    kept = []
    for episode in range(2):
        fast.reset(seed=episode)
        slow.reset(seed=episode)
        for _ in range(fast.episode_steps[0]):
            actions = random_actions(rng, (1, m, 2), normalized)
            info_fast = np.empty((1, m, layout.INFO_SIZE))
            info_slow = np.empty((1, m, layout.INFO_SIZE))
            observation, reward, clipped, terminated, truncated = fast.step_single(
                actions.copy(), info_fast
            )
            out = slow.step_finite(actions.copy(), info_slow)
            np.testing.assert_array_equal(observation, out.observation[0])
            assert observation.dtype == np.float32
            assert reward == out.reward[0].tolist()
            assert clipped == out.clipped[0].tolist()
            assert (terminated, truncated) == (
                bool(out.terminated[0]),
                bool(out.truncated[0]),
            )
            np.testing.assert_array_equal(info_fast, info_slow)
            np.testing.assert_array_equal(fast.sim.state, slow.sim.state)
            kept.append((observation, observation.copy()))
        assert truncated
        with pytest.raises(RuntimeError, match="reset"):
            fast.step_single(actions, info_fast)
    # Every step's observations are a new array: no later step wrote into them.
    for observation, copied in kept:
        np.testing.assert_array_equal(observation, copied)


def test_the_single_step_names_a_non_finite_action_and_keeps_the_state():
    env = BatchedFormationEnv(1, "paper", auto_reset=False, with_formation=True)
    env.reset(seed=0)
    before = env.sim.state.copy(), env.step_count.copy()
    actions = np.zeros((1, 2, 2))
    actions[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="agent robot_3 must be finite"):
        env.step_single(actions, np.empty((1, 2, layout.INFO_SIZE)))
    np.testing.assert_array_equal(env.sim.state, before[0])
    np.testing.assert_array_equal(env.step_count, before[1])
    two = BatchedFormationEnv(2, "paper", auto_reset=False)
    two.reset(seed=0)
    with pytest.raises(ValueError, match="one formation; this one has 2"):
        two.step_single(np.zeros((2, 2, 2)), np.empty((2, 2, layout.INFO_SIZE)))


def test_restart_starts_the_next_episode_instead_of_stepping():
    # Next-step autoreset: the formation that ended waits; the next step
    # restarts it (its action ignored, even NaN) as same-step autoreset
    # would have one step earlier, while the other formation steps on.
    kwargs = {"max_cycles": 3, "pose_noise": 0.01}
    held = BatchedFormationEnv(2, "random", auto_reset=False, **kwargs)
    same = BatchedFormationEnv(2, "random", **kwargs)
    held.reset(seed=[5, 9])
    same.reset(seed=[5, 9])
    actions = np.full((2, 2, 2), 0.2)
    for _ in range(3):
        out = held.step(actions)
        expected = same.step(actions)
    assert out.truncated.all() and expected.truncated.all()
    np.testing.assert_array_equal(out.observation, expected.final_observation)
    held.reset(slots=[1], seed=[None, 9])  # formation 1 restarted by the caller
    actions[0] = np.nan
    out = held.step_finite(actions.copy(), None, restart=np.array([True, False]))
    np.testing.assert_array_equal(out.observation[0], expected.observation[0])
    assert out.reward[0].tolist() == [0.0, 0.0] and not out.clipped[0].any()
    assert not (out.truncated | out.terminated).any()
    np.testing.assert_array_equal(held.step_count, [0, 1])
    np.testing.assert_array_equal(held.episode_count, [2, 2])
    actions[0] = 0.2
    np.testing.assert_array_equal(
        held.step(actions).observation[0], same.step(actions).observation[0]
    )


def test_partial_reset_keeps_other_formations():
    batch = BatchedFormationEnv(3, "straight")
    batch.reset(seed=0)
    for _ in range(5):
        batch.step(np.full((3, 2, 2), 0.2))
    before = batch.poses.copy()
    batch.reset(slots=[1])
    np.testing.assert_array_equal(batch.poses[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(batch.step_count, [5, 0, 5])


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.full((2, 2, 2), np.nan), "formation 0, agent robot_2 must be finite"),
        (np.zeros((2, 2, 3)), "shape"),
        (np.zeros((2, 2)), "shape"),
        ([["a", "b"]], "not numeric"),
    ],
)
def test_bad_actions_raise_and_leave_state(bad, match):
    batch = BatchedFormationEnv(2, "paper")
    batch.reset(seed=0)
    batch.step(np.zeros((2, 2, 2)))
    poses, steps = batch.poses.copy(), batch.step_count.copy()
    obs = batch.observation()
    with pytest.raises(ValueError, match=match):
        batch.step(bad)
    np.testing.assert_array_equal(batch.poses, poses)
    np.testing.assert_array_equal(batch.step_count, steps)
    np.testing.assert_array_equal(batch.observation(), obs)


def test_inf_names_the_formation_and_agent():
    batch = BatchedFormationEnv(3, "paper")
    batch.reset(seed=0)
    actions = np.zeros((3, 2, 2))
    actions[2, 1, 0] = np.inf
    with pytest.raises(ValueError, match="formation 2, agent robot_3"):
        batch.step(actions)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"num_formations": 0},
        {"num_formations": 2, "leader": "boss"},
        {"num_formations": 2, "dt": 0.0},
        {"num_formations": 2, "max_cycles": -1},
        {"num_formations": 2, "scenario": ["paper"]},
        {"num_formations": 2, "scenario": "nowhere"},
        {"num_formations": 2, "scenario_options": {"laps": 2}},
    ],
)
def test_bad_arguments_are_refused(kwargs):
    with pytest.raises(ValueError):
        BatchedFormationEnv(**kwargs)


def rollout(env, episodes, rng):
    rows = []
    for _ in range(episodes):
        env.reset(seed=3)
        while env.agents:
            acts = {a: rng.uniform(-0.6, 0.6, 2) for a in env.agents}
            _, rewards, _, _, infos = env.step(acts)
            rows.append(
                np.concatenate(
                    [env.sim.poses.ravel(), list(rewards.values())]
                    + [infos[a]["action_applied"] for a in env.possible_agents]
                )
            )
    return np.stack(rows)


def test_the_leader_does_not_depend_on_the_followers():
    """Every episode from the same start moves the leader alike, bit for bit."""
    env = formation_env.parallel_env("paper", max_cycles=40)
    again = rollout(env, 3, np.random.default_rng(0))
    fresh = [
        rollout(formation_env.parallel_env("paper", max_cycles=40), 1, rng)
        for rng in [np.random.default_rng(0)]
    ][0]
    np.testing.assert_array_equal(again[:40], fresh)
    # same actions in every episode: the episodes of `again` differ only
    # through the followers' random actions, never through the leader
    leader = again.reshape(3, 40, -1)[:, :, 0:3]
    np.testing.assert_array_equal(leader[0], leader[1])
    np.testing.assert_array_equal(leader[0], leader[2])


def test_partial_reset_reseeds_only_its_slots():
    a = BatchedFormationEnv(2, "random")
    a.reset(seed=0)
    start = a.poses.copy()
    a.reset(seed=0, slots=[1])
    np.testing.assert_array_equal(a.poses, start)  # slot 1 reseeded: same draw
    a.reset(slots=[0])  # slot 0 keeps its generator: its next episode
    assert not np.array_equal(a.poses[0], start[0])
    np.testing.assert_array_equal(a.poses[1], start[1])


def test_simulator_reset_to_another_batch_size():
    env = BatchedFormationEnv(4, "paper")
    env.reset(seed=0)
    sim = env.sim
    poses = sim.poses.copy()
    for _ in range(3):
        sim.step(np.zeros((4, 3, 2)))
    sim.reset(poses[2:], np.zeros(2, dtype=np.intp))
    for _ in range(3):
        sim.step(np.zeros((2, 3, 2)))
    assert sim.poses.shape == (2, 3, 3)


def test_reset_slots_takes_indices_or_a_mask_and_nothing_else():
    env = BatchedFormationEnv(4, "random", auto_reset=False)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros((4, env.n_agents, 2)))
    before = env.step_count.copy()
    env.reset(slots=np.array([True, False, True, False]))
    assert env.step_count.tolist() == [0, before[1], 0, before[3]]
    env.reset(slots=[3])
    assert env.step_count.tolist() == [0, before[1], 0, 0]
    for bad in ([2.7], ["0"], [7], [-1], np.array([True, False]), [[0, 1]]):
        with pytest.raises(ValueError, match="slots must be"):
            env.reset(slots=bad)
    assert env.step_count.tolist() == [0, before[1], 0, 0]  # nothing was reset


def test_a_bool_seed_is_refused():
    env = BatchedFormationEnv(2, "paper")
    with pytest.raises(ValueError, match="seed must be an integer"):
        env.reset(seed=True)
    with pytest.raises(ValueError, match="seed must be an integer"):
        formation_env.parallel_env("paper").reset(seed=True)
