"""Fuzzing: every scenario under random and adversarial actions, realism on and off.

Whatever the actions (extremes, alternating saturation, far outside the
box), the options and the start (robots on top of each other, the SSOC
leaders collinear or coincident), every observation, reward, info and the
state stay finite, the observations stay in their space, and every robot
stays within ``|v|max t`` of where it started.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

import formation_env as fe
from formation_env.batch import BatchedFormationEnv
from formation_env.scenarios.reference import LimitViolation

SCENARIO_NAMES = ["paper", "straight", "circle", "s_curve", "random"]

REALISM = st.fixed_dictionaries(
    {},
    optional={
        "pose_noise": st.sampled_from([0.01, 0.3, (0.5, 0.0, 2.0)]),
        "actuator_noise": st.sampled_from([0.05, (1.0, 1.0)]),
        "delay": st.integers(0, 6),
        "safety_radius": st.sampled_from([0.05, 0.4, 2.0]),
        "avoidance": st.booleans(),
        "robot_limits": st.just("mixed"),
        "terminate_on_contact": st.just(True),
        "normalize_actions": st.booleans(),
        "leader": st.sampled_from(["rhlf", "ideal", "agent"]),
    },
)

ACTION_KINDS = ["uniform", "extremes", "alternate", "far", "zero", "spin"]


def scenario_options(draw: Any, name: str) -> dict[str, Any]:
    options: dict[str, Any] = {}
    if name == "paper":
        start = draw(st.sampled_from(["paper", "stacked", "collinear"]))
        if start == "stacked":  # every robot within 2 cm (the closest accepted)
            options["initial_poses"] = [[1, 1, 0], [1.01, 1, 0], [1, 1.01, 0]]
        elif start == "collinear":  # R1, R2, R3 on a line, R3's leaders aligned
            options["initial_poses"] = [[1, 1, 0], [2, 1, 0], [3, 1, np.pi]]
        return options
    options["n_robots"] = draw(st.integers(2, 5))
    options["initial_noise"] = draw(st.sampled_from([(0.0, 0.0), (0.3, 0.3), (3, 3)]))
    if name == "random":
        if draw(st.booleans()):
            options["noise_range"] = (0.0, 0.1)
            options["delay_range"] = (0, 3)
            options["limit_scale_range"] = (0.5, 1.5)
    elif draw(st.booleans()):
        options["obstacles"] = [[[1.0, -0.5], [2.0, -0.5], [2.0, 0.5], [1.0, 0.5]]]
    return options


def make_actions(kind: str, rng: np.random.Generator, steps: int, m: int) -> Any:
    if kind == "uniform":
        return rng.uniform(-1.5, 1.5, (steps, m, 2))
    if kind == "extremes":  # corners of a box bigger than the limits
        return rng.choice([-1.0, 1.0], (steps, m, 2)) * [0.8, 0.8]
    if kind == "alternate":  # full forward-left, then full back-right, ...
        sign = np.where(np.arange(steps) % 2 == 0, 1.0, -1.0)[:, None, None]
        return np.broadcast_to(sign * [0.6, 0.5], (steps, m, 2)).copy()
    if kind == "far":
        return rng.choice([-1.0, 1.0], (steps, m, 2)) * 1e12
    if kind == "spin":
        return np.broadcast_to([0.0, 0.5], (steps, m, 2)).copy()
    return np.zeros((steps, m, 2))


def all_finite(value: Any) -> bool:
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, (bool, np.bool_)):
        return True
    return bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))


@given(
    name=st.sampled_from(SCENARIO_NAMES),
    realism=REALISM,
    kind=st.sampled_from(ACTION_KINDS),
    seed=st.integers(0, 2**31 - 1),
    steps=st.integers(1, 120),
    data=st.data(),
)
def test_no_action_sequence_breaks_the_env(name, realism, kind, seed, steps, data):
    options = scenario_options(data.draw, name)
    realism = dict(realism)
    n = 3 if name == "paper" else options["n_robots"]
    if realism.pop("robot_limits", None):
        slow = fe.InputLimits(-0.1, 0.3, -0.2, 0.2)
        realism["robot_limits"] = [fe.PAPER_LIMITS, slow] * n
        realism["robot_limits"] = realism["robot_limits"][:n]
    if realism.get("terminate_on_contact") and "safety_radius" not in realism:
        realism["safety_radius"] = 0.3
    if "noise_range" in options:  # drawn by the scenario: not an env option too
        for key in ("pose_noise", "delay"):
            realism.pop(key, None)
    try:
        env = fe.parallel_env(name, max_cycles=steps, **options, **realism)
    except LimitViolation:  # a formation too wide for its path: refused, rightly
        assume(False)
    observations, infos = env.reset(seed=seed)
    start = env.sim.poses[0].copy()
    rng = np.random.default_rng(seed)
    actions = make_actions(kind, rng, steps, len(env.agents))
    speed = 0.6 * 1.5 if "limit_scale_range" in options else 0.6
    if env.normalize_actions:
        actions = np.clip(actions, -1e6, 1e6)
    assert all_finite(observations) and all_finite(infos)
    for k in range(steps):
        if not env.agents:
            break
        agents = list(env.agents)
        observations, rewards, terminations, truncations, infos = env.step(
            {a: actions[k, i] for i, a in enumerate(agents)}
        )
        assert all_finite(observations), observations
        assert all_finite(rewards) and all(r <= 0.0 for r in rewards.values())
        assert all_finite(infos), infos
        assert np.all(np.isfinite(env.state()))
        for agent, obs in observations.items():
            assert obs.dtype == np.float32 and env.observation_space(agent).contains(
                obs
            ), (agent, obs)
        assert all(type(t) is bool for t in terminations.values())
        assert all(type(t) is bool for t in truncations.values())
        assert set(infos) == set(agents)
        poses = env.sim.poses[0]
        assert np.all(np.isfinite(poses))
        moved = np.hypot(*(poses[:, :2] - start[:, :2]).T)
        time = (k + 1) * env.dt
        # The ideal leader rides its reference, which is slower than 0.6 m/s too.
        assert np.all(moved <= speed * time + 1e-9), (moved, time)
        assert np.all((-np.pi <= poses[:, 2]) & (poses[:, 2] < np.pi))
    assert env.agents == [] or steps < env._episode_steps


@given(
    names=st.lists(st.sampled_from(SCENARIO_NAMES), min_size=1, max_size=4),
    realism=REALISM,
    kind=st.sampled_from(ACTION_KINDS),
    seed=st.integers(0, 2**31 - 1),
)
def test_no_action_sequence_breaks_the_batched_env(names, realism, kind, seed):
    realism = dict(realism)
    realism.pop("robot_limits", None)
    leader = realism.pop("leader", "rhlf")
    normalize = realism.pop("normalize_actions", False)
    if realism.get("terminate_on_contact") and "safety_radius" not in realism:
        realism["safety_radius"] = 0.3
    env = BatchedFormationEnv(
        len(names),
        names,
        max_cycles=30,  # every formation restarts at least once
        leader=leader,
        normalize_actions=normalize,
        **realism,
    )
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = make_actions(kind, rng, 70, env.num_formations * env.n_agents)
    actions = actions.reshape(70, env.num_formations, env.n_agents, 2)
    for k in range(70):
        out = env.step(np.clip(actions[k], -1e6, 1e6) if normalize else actions[k])
        for field, value in out._asdict().items():
            if value is not None:
                assert np.all(np.isfinite(value.astype(np.float64))), field
        assert np.all(out.reward <= 0.0)
        assert np.all(np.abs(env.poses[..., :2]) < 1e4)
    assert env.episode_count.min() >= 2


def test_very_long_episodes_stay_finite_and_bounded():
    """About 6000 steps of saturated, alternating commands with realism on."""
    options = [
        {"duration": 700.0},
        {"laps": 10.0},
        {},
        {"duration": 700.0, "noise_range": (0.0, 0.1), "delay_range": (0, 3)},
    ]
    env = BatchedFormationEnv(
        4,
        ["straight", "circle", "s_curve", "random"],
        options,
        actuator_noise=0.05,
        safety_radius=0.2,
        avoidance=True,
    )
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    saturate = np.array([0.6, 0.5])
    for k in range(6000):
        sign = 1.0 if (k // 7) % 2 == 0 else -1.0
        action = sign * saturate * rng.choice([1.0, 3.0], (4, env.n_agents, 1))
        out = env.step(action)
        assert np.all(np.isfinite(out.observation)) and np.all(np.isfinite(out.reward))
    poses = env.poses
    assert np.all(np.isfinite(poses)) and np.all(np.abs(poses[..., :2]) < 0.6 * 600)
    assert env.step_count[0] == 6000 and env.episode_count[0] == 1  # one episode
    assert env.episode_count[2] > 1  # s_curve restarted along the way
