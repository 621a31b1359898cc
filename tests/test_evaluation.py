"""The evaluation harness, its files and the figures."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

import formation_env as fe
from formation_env.baselines import KanayamaPolicy, RHLFPolicy
from formation_env.evaluation import (
    METRICS,
    EpisodeLog,
    episode_metrics,
    evaluate,
    load_log,
    run_episode,
    save_log,
    summarize,
    write_rows,
)
from formation_env.model.unicycle import PAPER_LIMITS


def hand_log() -> EpisodeLog:
    """Three robots, followers R2 (SBOC on R1) and R3 (SSOC on R1, R2), dt = 0.5."""
    time = np.arange(5) * 0.5
    error = np.zeros((5, 3, 3))
    # R2: position errors 0.5, 0.2, 0.1, 0.05, 0.05; headings 0.1, -0.2, 0, .05, -.1
    error[:, 1] = [
        [0.3, 0.4, 0.1],
        [0.0, 0.2, -0.2],
        [0.06, 0.08, 0.0],
        [0.0, 0.05, 0.05],
        [0.03, 0.04, -0.1],
    ]
    error[:, 2] = [0.2, 0.0, 0.0]  # R3: 0.2 m throughout, never settles at 0.1
    cost = np.zeros((5, 3))
    cost[:, 1] = [9.0, 1.0, 2.0, 3.0, 4.0]  # row 0 (t = 0) is not paid
    cost[:, 2] = [5.0, 1.0, 1.0, 1.0, 1.0]
    poses = np.zeros((5, 3, 3))
    poses[:, 0, 0] = poses[:, 1, 0] = poses[:, 2, 0] = np.arange(5.0)
    poses[:, 1, 1] = [3.0, 2.0, 1.5, 0.8, 2.0]  # closest to R1: 0.8 m at t = 1.5
    poses[:, 2, 1] = -1.0  # 1 m from R1 throughout
    applied = np.zeros((4, 2, 2))
    applied[:, 0] = [[0.6, 0.0], [0.3, 0.1], [0.2, -0.5], [0.3, 0.2]]  # 2 on limits
    applied[:, 1] = [0.3, 0.0]
    reference_velocity = np.zeros((5, 3, 2))
    reference_velocity[..., 0] = 0.3
    zeros = np.zeros((5, 3, 3))
    return EpisodeLog(
        policy="hand",
        scenario="none",
        seed=None,
        dt=0.5,
        agents=["robot_2", "robot_3"],
        robots=[1, 2],
        leaders=[[], [0], [0, 1]],
        limits=PAPER_LIMITS,
        time=time,
        poses=poses,
        desired=zeros,
        reference=zeros,
        error=error,
        reference_velocity=reference_velocity,
        cost=cost,
        action=applied.copy(),
        action_applied=applied,
        clipped=np.zeros((4, 2), dtype=bool),
        formation=np.zeros((5, 2, 4)),
        formation_desired=np.zeros((5, 2, 4)),
    )


def test_metrics_by_hand():
    r2, r3, total = episode_metrics(hand_log(), settle_time=1.0, tolerance=0.1)
    assert (r2["robot"], r3["robot"], total["robot"]) == ("robot_2", "robot_3", "total")
    expected_r2 = {
        "J": (1 + 2 + 3 + 4) * 0.5,
        "rms_position_error": math.sqrt((0.1**2 + 2 * 0.05**2) / 3),
        "max_position_error": 0.1,
        "rms_heading_error": math.sqrt((0.05**2 + 0.1**2) / 3),
        "max_heading_error": 0.1,
        "settling_time": 1.0,  # 0.1 at t = 1 is not above the tolerance
        "effort": (0.36 + 0.10 + 0.29 + 0.13) * 0.5,
        "feedback_effort": (0.09 + 0.01 + 0.26 + 0.04) * 0.5,
        "saturated_fraction": 0.5,
        "min_distance": 0.8,
    }
    expected_r3 = {
        "J": 2.0,
        "rms_position_error": 0.2,
        "max_position_error": 0.2,
        "rms_heading_error": 0.0,
        "max_heading_error": 0.0,
        "settling_time": math.nan,
        "effort": 4 * 0.09 * 0.5,
        "feedback_effort": 0.0,
        "saturated_fraction": 0.0,
        "min_distance": 1.0,
    }
    expected_total = {
        "J": 7.0,
        "rms_position_error": math.sqrt((0.015 + 3 * 0.04) / 6),
        "max_position_error": 0.2,
        "rms_heading_error": math.sqrt((0.05**2 + 0.1**2) / 6),
        "max_heading_error": 0.1,
        "settling_time": math.nan,
        "effort": 0.44 + 0.18,
        "feedback_effort": 0.2,
        "saturated_fraction": 0.25,
        "min_distance": 0.8,
    }
    for row, expected in (
        (r2, expected_r2),
        (r3, expected_r3),
        (total, expected_total),
    ):
        assert set(expected) == set(METRICS)
        for name, value in expected.items():
            np.testing.assert_allclose(row[name], value, rtol=1e-12, err_msg=name)


def test_j_is_minus_the_episode_return():
    policy = KanayamaPolicy()
    env = fe.parallel_env("s_curve")
    observations, _ = env.reset(seed=3)
    returns = dict.fromkeys(env.agents, 0.0)
    while env.agents:
        actions = {a: policy.act(o) for a, o in observations.items()}
        observations, rewards, _, _, _ = env.step(actions)
        for agent, reward in rewards.items():
            returns[agent] += reward
    rows = episode_metrics(run_episode(policy, "s_curve", seed=3))
    for row in rows[:-1]:
        assert row["J"] == pytest.approx(-returns[row["robot"]], rel=1e-12)
    assert rows[-1]["J"] == pytest.approx(-sum(returns.values()), rel=1e-12)


def test_log_records_the_episode():
    log = run_episode(RHLFPolicy(), "paper", seed=0, env_options={"max_cycles": 40})
    steps = 40
    assert log.time.shape == (steps + 1,)
    np.testing.assert_allclose(np.diff(log.time), 0.1)
    np.testing.assert_allclose(
        log.poses[0], [[1, 1, 0], [0, 3, -0.5 * np.pi], [1, 0, 0.5 * np.pi]]
    )
    # the logged error is the Kanayama error (5) of the logged poses
    np.testing.assert_allclose(
        log.error, fe.kanayama_error(log.poses, log.desired), atol=1e-12
    )
    # R2 follows R1 by SBOC (4): its desired pose from R1's actual pose
    np.testing.assert_allclose(
        log.desired[:, 1],
        fe.sboc_desired_pose(
            log.poses[:, 0],
            log.formation_desired[:, 0, 0],
            log.formation_desired[:, 0, 1],
            log.formation_desired[:, 0, 2],
        ),
        atol=1e-12,
    )
    # every applied action is inside (22); the first R2 action is the law's
    assert np.all(log.action_applied >= PAPER_LIMITS.low - 1e-12)
    assert np.all(log.action_applied <= PAPER_LIMITS.high + 1e-12)
    np.testing.assert_allclose(log.action, log.action_applied)
    assert log.action.shape == (steps, 2, 2)
    assert set(log.diagnostics) == {"branch", "terminal_region", "saturated"}
    assert log.diagnostics["branch"].shape == (steps, 2)


def test_the_same_seeds_give_the_same_numbers():
    policies = {"rhlf": RHLFPolicy(), "kanayama": KanayamaPolicy()}
    options = {"max_cycles": 120}
    first = evaluate(policies, ["random"], [0, 1], options)
    again = evaluate(policies, ["random"], [0, 1], options)
    assert json.dumps(first.rows) == json.dumps(again.rows)  # NaN-aware
    by_seed = {r["seed"]: r["J"] for r in first.rows if r["robot"] == "total"}
    assert by_seed[0] != by_seed[1]
    assert set(first.step_ms) == {"rhlf", "kanayama"}


def test_summary_is_the_mean_over_seeds():
    rows = [
        {"policy": "p", "scenario": "s", "robot": "total", "seed": k, **row}
        for k, row in enumerate(
            [
                dict.fromkeys(METRICS, 1.0) | {"settling_time": 4.0},
                dict.fromkeys(METRICS, 3.0) | {"settling_time": math.nan},
            ]
        )
    ]
    (summary,) = summarize(rows)
    assert summary["J"] == 2.0 and summary["min_distance"] == 2.0
    assert summary["settling_time"] == 4.0  # over the episodes that settled
    assert summary["settled"] == 1 and summary["episodes"] == 2


def test_metrics_files_round_trip(tmp_path):
    rows = episode_metrics(hand_log(), settle_time=1.0)
    csv_path, json_path = write_rows(rows, tmp_path / "metrics")
    with csv_path.open() as file:
        read = list(csv.DictReader(file))
    assert [r["robot"] for r in read] == ["robot_2", "robot_3", "total"]
    for row, back in zip(rows, read, strict=True):
        for name in METRICS:
            if math.isnan(row[name]):
                assert back[name] == ""
            else:
                assert float(back[name]) == row[name]
    loaded = json.loads(json_path.read_text())
    assert loaded[1]["settling_time"] is None
    assert loaded[0]["J"] == rows[0]["J"]


def test_episode_log_files_round_trip(tmp_path):
    log = run_episode(KanayamaPolicy(), "paper", env_options={"max_cycles": 30})
    csv_path, json_path = save_log(log, tmp_path / "log")
    back = load_log(json_path)
    for name in ("time", "poses", "desired", "error", "action_applied", "formation"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    assert json.dumps(episode_metrics(back)) == json.dumps(episode_metrics(log))
    with csv_path.open() as file:
        header, *body = list(csv.reader(file))
    assert len(body) == 31
    for column in ("t", "x_1", "x_e_2", "v_applied_3", "l12", "psi12", "beta12"):
        assert column in header
    for column in ("l13", "l23", "beta13", "l13_desired", "saturated_2"):
        assert column in header
    assert body[-1][header.index("v_2")] == ""  # no action after the last state
    assert float(body[0][header.index("x_2")]) == 0.0


def test_formation_series_keeps_bearings_near_pi_continuous():
    pytest.importorskip("matplotlib")
    from formation_env.evaluation.plotting import formation_series

    log = hand_log()
    log.formation[:, 0, 1] = [np.pi - 0.01, -np.pi + 0.01, np.pi - 0.02, 0, 0]
    log.formation_desired[:, 0, 1] = [np.pi, -np.pi, np.pi, 0, 0]
    actual, desired, error = formation_series(log, 0, 1)
    np.testing.assert_allclose(desired[:3], np.pi)
    np.testing.assert_allclose(actual[:3], [np.pi - 0.01, np.pi + 0.01, np.pi - 0.02])
    np.testing.assert_allclose(error[:3], [-0.01, 0.01, -0.02], atol=1e-12)


def test_figures_and_animation(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from formation_env.evaluation.plotting import animate, save_figures

    log = run_episode(RHLFPolicy(), "paper", env_options={"max_cycles": 40})
    paths = save_figures(log, tmp_path)
    assert sorted(p.name for p in paths.values()) == [
        "fig6_paths.png",
        "fig7_formation.png",
        "fig8_formation_errors.png",
    ]
    for path in paths.values():
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gif = animate(log, tmp_path / "episode.gif", max_frames=10)
    with Image.open(gif) as image:
        assert image.n_frames == 9  # every 5th of the 41 states: 0, 5, .., 40
    with pytest.raises(ValueError, match="gif or .mp4"):
        animate(log, tmp_path / "episode.avi")


def test_the_package_imports_without_matplotlib_and_torch():
    code = (
        "import sys\n"
        "sys.modules['matplotlib'] = None\n"
        "sys.modules['torch'] = None\n"
        "import formation_env\n"
        "from formation_env import baselines\n"
        "import formation_env.evaluation, formation_env.cli\n"
        "import formation_env.evaluation.plotting\n"
        "log = formation_env.evaluation.run_episode(\n"
        "    baselines.RHLFPolicy(), 'paper', env_options={'max_cycles': 3})\n"
        "try:\n"
        "    formation_env.evaluation.plotting.plot_paths(log)\n"
        "except ImportError as error:\n"
        "    assert 'pip install -e \".[plots]\"' in str(error), error\n"
        "else:\n"
        "    raise AssertionError('plot_paths drew without matplotlib')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
