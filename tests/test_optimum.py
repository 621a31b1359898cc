"""The episode optimum J* (formation_env.evaluation.optimum, formation optimum)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import formation_env
from formation_env.cli import main
from formation_env.evaluation import resolve_policy
from formation_env.evaluation.comparison import HELD_OUT_SEED_START, optimum_lines
from formation_env.evaluation.optimum import (
    _smoothed_ssoc,
    desired_poses,
    episode_cost,
    episode_optimum,
    record_motion,
    rollout,
)
from formation_env.model.geometry import ssoc_desired_position
from formation_env.sim.layout import STATE_DESIRED

ca = pytest.importorskip("casadi")

SHORT = {"max_cycles": 40}


def replay_j(scenario, seed, actions, **options):
    """J per agent by replaying through the public env, independently."""
    env = formation_env.parallel_env(scenario=scenario, **options)
    env.reset(seed=seed)
    j = dict.fromkeys(env.possible_agents, 0.0)
    for t in range(actions.shape[0]):
        _, rewards, *_ = env.step(
            {a: actions[t, i] for i, a in enumerate(env.possible_agents)}
        )
        for agent, reward in rewards.items():
            j[agent] -= reward
    assert not env.agents
    return j


def policy_j(spec, scenario, seed, **options):
    env = formation_env.parallel_env(scenario=scenario, **options)
    policy = resolve_policy(spec)
    observations, _ = env.reset(seed=seed)
    policy.reset()
    j = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        observations, rewards, *_ = env.step(policy(observations))
        for agent, reward in rewards.items():
            j[agent] -= reward
    return j


def test_the_recorded_motion_gives_the_envs_desired_poses():
    # Replaying some follower inputs, the desired poses rebuilt from the
    # recorded leader and reference rows are the env's (SBOC and SSOC).
    motion = record_motion("paper", 0, SHORT)
    rng = np.random.default_rng(0)
    actions = rng.uniform([-0.5, -0.5], [0.6, 0.5], (motion.steps, 2, 2))
    env = formation_env.parallel_env(scenario="paper", **SHORT)
    env.reset(seed=0)
    desired = []
    for t in range(motion.steps):
        env.step({a: actions[t, i] for i, a in enumerate(env.possible_agents)})
        desired.append(env.unwrapped.sim.state[STATE_DESIRED, 0].T.copy())
    poses = np.zeros((motion.steps + 1, 3, 3))
    poses[:, 0] = motion.leader
    for a, j in enumerate(motion.robots):
        poses[:, j] = rollout(motion.start[j], actions[:, a], motion.dt)
    for j in motion.robots:
        mine = desired_poses(motion, poses, j)
        np.testing.assert_allclose(mine, np.array(desired)[:, j], atol=1e-10)


def test_the_smoothed_intersection_tends_to_the_exact_one():
    rng = np.random.default_rng(1)
    for kind in ("crossing", "near the line", "near coincident"):
        for _ in range(8):
            ci, ck, guess = rng.uniform(-2, 2, (3, 2))
            d = np.hypot(*(ck - ci))
            r_i = rng.uniform(0.2, 2)
            r_k = rng.uniform(abs(d - r_i) + 0.1, d + r_i - 0.1)  # circles cross
            if kind == "near the line":  # the side blend
                guess = ci + rng.uniform(-2, 2) * (ck - ci) + rng.uniform(-0.1, 0.1)
            elif kind == "near coincident":  # the blend into the prediction,
                ck = ci + rng.uniform(-1, 1, 2) * 0.1 * r_i  # the SBOC point
                r_k = rng.uniform(0.0, 3.0)
                guess = ci + r_i * (guess - ci) / np.hypot(*(guess - ci))
            exact = ssoc_desired_position(ci, ck, r_i, r_k, guess)
            point = _smoothed_ssoc(ci, ck, r_i, r_k, guess, 1e-7)
            np.testing.assert_allclose(np.array(ca.DM(point)).ravel(), exact, atol=1e-5)


def test_optimum_replays_exactly_and_beats_every_policy_on_a_short_paper():
    optimum = episode_optimum("paper", 0, SHORT)
    assert optimum.steps == 40 and optimum.actions.shape == (40, 2, 2)
    replayed = replay_j("paper", 0, optimum.actions, **SHORT)
    for agent, value in optimum.J.items():
        assert replayed[agent] == pytest.approx(value, abs=1e-9)
    assert optimum.total == pytest.approx(sum(replayed.values()), abs=1e-9)
    assert np.all(optimum.actions >= [-0.5, -0.5])
    assert np.all(optimum.actions <= [0.6, 0.5])
    graph = [r for r in optimum.records if r.stage == "graph order"]
    # every start of robot_2 (led by R1 only) reached the KKT tolerance; the
    # policy starts agree on its minimum, which no policy beats
    r2 = [r for r in graph if r.robot == "robot_2"]
    assert all(r.status == "Solve_Succeeded" for r in r2)
    policy_starts = [r.objective for r in r2 if r.start != "hold"]
    assert max(policy_starts) - min(policy_starts) < 1e-8
    for spec in ("rhlf", "rhlf-rh", "kanayama", "nmpc"):
        j = policy_j(spec, "paper", 0, **SHORT)
        assert sum(j.values()) >= optimum.total - 1e-9, spec
        assert j["robot_2"] >= min(policy_starts) - 1e-9, spec


@pytest.mark.parametrize("k", range(5))
def test_no_policy_is_below_the_optimum_on_random_seeds(k):
    seed = HELD_OUT_SEED_START + k
    options = {"max_cycles": 25}
    optimum = episode_optimum("random", seed, options, smoothing=(1e-2, 1e-3))
    assert sum(replay_j("random", seed, optimum.actions, **options).values()) == (
        pytest.approx(optimum.total, abs=1e-9)
    )
    for spec in ("rhlf", "rhlf-rh", "kanayama"):
        assert sum(policy_j(spec, "random", seed, **options).values()) >= (
            optimum.total - 1e-9
        ), spec


def test_episode_cost_refuses_wrong_actions():
    with pytest.raises(ValueError, match=r"shape \(T, 2, 2\)"):
        episode_cost("paper", 0, np.zeros((40, 3, 2)), SHORT)
    with pytest.raises(ValueError, match="the episode only 40"):
        episode_cost("paper", 0, np.zeros((41, 2, 2)), SHORT)
    with pytest.raises(ValueError, match="the episode more"):
        episode_cost("paper", 0, np.zeros((39, 2, 2)), SHORT)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"leader": "agent"}, "leader='agent'"),
        ({"pose_noise": 0.01}, "ideal env"),
    ],
)
def test_a_non_ideal_env_is_refused(options, message):
    with pytest.raises(ValueError, match=message):
        episode_optimum("paper", 0, {**SHORT, **options})


def test_the_command_writes_what_replays(tmp_path, capsys):
    out = tmp_path / "opt"
    argv = ["optimum", "--scenario", "paper", "--seed", "0", "--out", str(out)]
    assert main([*argv, "--option", "max_cycles=30", "--starts", "rhlf"]) == 0
    summary = json.loads((out / "optimum.json").read_text())
    assert set(summary) == {"J", "total", "steps", "dt", "seconds"}
    assert summary["steps"] == 30 and summary["dt"] == 0.1
    actions = np.load(out / "actions.npy")
    assert actions.shape == (30, 2, 2)
    replayed = replay_j("paper", 0, actions, max_cycles=30)
    assert replayed == pytest.approx(summary["J"], abs=1e-6)
    assert summary["total"] == pytest.approx(sum(replayed.values()), abs=1e-6)
    solves = json.loads((out / "solver.json").read_text())["solves"]
    assert {s["status"] for s in solves} <= {
        "Solve_Succeeded",
        "Solved_To_Acceptable_Level",
    }
    assert "J* on paper seed 0" in capsys.readouterr().out


def test_the_command_refuses_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["optimum", "--scenario", "nowhere", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["optimum", "--option", "leader='agent'", "--out", str(tmp_path)])
    assert "leader='agent'" in capsys.readouterr().err


def test_the_ratio_table_divides_by_the_optimum():
    rows = [
        {"policy": "p", "robot": "robot_2", "J": 2.0},
        {"policy": "p", "robot": "robot_3", "J": 3.0},
        {"policy": "p", "robot": "total", "J": 5.0},
    ]
    lines = optimum_lines(rows, ["p"], {"robot_2": 1.0, "robot_3": 1.5})
    assert lines[-1] == "| p | 2.000 | 2.000 | 2.000 |"


def _grid_minimum(scenario, seed, options, rounds=10, points=9):
    """The least total J of one step over a shrinking grid of every follower's
    inputs, each point played in the batched env: no CasADi, no IPOPT."""
    from formation_env.batch import BatchedFormationEnv

    probe = formation_env.parallel_env(scenario=scenario, **options)
    probe.reset(seed=seed)
    m = len(probe.possible_agents)
    low, high = np.array([-0.5, -0.5] * m), np.array([0.6, 0.5] * m)
    centre, width = (low + high) / 2, high - low
    axes = np.linspace(-0.5, 0.5, points)
    grid = np.stack(np.meshgrid(*[axes] * (2 * m), indexing="ij"), -1).reshape(
        -1, 2 * m
    )
    env = BatchedFormationEnv(len(grid), scenario, auto_reset=False, **options)
    best = (np.inf, centre)
    for _ in range(rounds):
        actions = np.clip(centre + grid * width, low, high)
        env.reset(seed=[seed] * len(grid))
        total = -env.step(actions.reshape(-1, m, 2)).reward.sum(axis=1)
        k = int(np.argmin(total))
        if total[k] < best[0]:
            best = (float(total[k]), actions[k])
        centre, width = best[1], width * 0.4
    return best


def test_the_optimum_of_one_step_is_the_grid_minimum():
    # paper, one step: robot_3's SSOC point depends on robot_2's pose, so the
    # four inputs are coupled; the joint solve must find the grid's minimum.
    options = {"max_cycles": 1}
    grid_total, _ = _grid_minimum("paper", 0, options)
    optimum = episode_optimum("paper", 0, options, starts=("rhlf-rh", "hold"))
    assert optimum.total <= grid_total + 1e-9
    assert optimum.total == pytest.approx(grid_total, rel=1e-5)


def test_the_table_of_seeds_resumes_and_is_below_every_policy(tmp_path):
    from formation_env.evaluation.optimum import load_optimum_table, optimum_table

    options = {"max_cycles": 20}
    seeds = [HELD_OUT_SEED_START + k for k in range(3)]
    path = tmp_path / "table.json"
    lines = []
    optimum_table("random", seeds[:2], path, options, jobs=2, progress=lines.append)
    assert sum("left" in line for line in lines) == 2
    lines.clear()
    table = optimum_table("random", seeds, path, options, progress=lines.append)
    assert "1 seeds (2 already in" in lines[0] and len(lines) == 2
    assert load_optimum_table(path) == table
    for seed in seeds:
        entry = table["seeds"][str(seed)]
        assert entry["total"] == pytest.approx(sum(entry["J"].values()), abs=1e-12)
        for spec in ("rhlf", "rhlf-rh", "kanayama"):
            j = policy_j(spec, "random", seed, **options)
            assert sum(j.values()) >= entry["total"] - 1e-9, (seed, spec)


def test_the_held_out_ratio_table_gives_median_and_quartiles():
    from formation_env.evaluation.comparison import held_out_optimum_lines

    optimum = {10: 1.0, 11: 2.0, 12: 4.0, 13: 0.5, 14: 1.0}
    mine = [1.5, 2.0, 4.4, 1.0, 1.1]  # ratios 1.5, 1, 1.1, 2, 1.1
    rows = [
        {"policy": "p", "robot": "total", "seed": s, "J": j}
        for s, j in zip(optimum, mine, strict=True)
    ]
    lines = held_out_optimum_lines(rows, ["p"], optimum)
    assert lines[-1] == "| p | 1.100 | 1.100 - 1.500 | 1.000 | 2.000 |"


def test_the_table_command_writes_and_compare_refuses_a_short_table(tmp_path, capsys):
    table = tmp_path / "table.json"
    argv = ["optimum", "--scenario", "random", "--table", str(table)]
    seed = ["--seed", str(HELD_OUT_SEED_START), "--seeds", "2"]
    assert main([*argv, *seed, "--option", "max_cycles=10"]) == 0
    assert "J* on random, 2 seeds from" in capsys.readouterr().out
    assert len(json.loads(table.read_text())["seeds"]) == 2
    with pytest.raises(SystemExit):  # options other than the defaults
        main(["compare", "--optimum-table", str(table), "--out", str(tmp_path / "c")])
    assert "not of random with the default options" in capsys.readouterr().err
    data = json.loads(table.read_text())
    data["options"] = {}
    table.write_text(json.dumps(data))
    with pytest.raises(SystemExit):
        main(["compare", "--optimum-table", str(table), "--out", str(tmp_path / "c")])
    assert "lacks 98 of the held-out seeds" in capsys.readouterr().err
    # another set-up's table, or a file that is no table, is never overwritten
    for text in (table.read_text(), "not json"):
        table.write_text(text)
        with pytest.raises(SystemExit):
            main([*argv, *seed, "--option", "max_cycles=11"])
        assert table.read_text() == text


def test_the_two_kinds_of_joint_problem_agree():
    from formation_env.evaluation.optimum import graph_order, joint_refinement

    motion = record_motion("paper", 0, SHORT)
    start = {"hold": np.zeros((motion.steps, 2, 2))}
    actions, _ = graph_order(motion, start)
    found = {
        kind: joint_refinement(motion, actions, (1e-2,), symbols=kind)
        for kind in ("MX", "SX")
    }
    (_, mx), (_, sx) = found["MX"][0][0], found["SX"][0][0]
    assert found["MX"][1][0].objective == pytest.approx(
        found["SX"][1][0].objective, abs=1e-10
    )
    np.testing.assert_allclose(mx, sx, atol=1e-6)


def test_seeds_and_jobs_need_a_table(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["optimum", "--seeds", "3", "--out", str(tmp_path / "o")])
    assert "--seeds and --jobs go with --table" in capsys.readouterr().err
