"""Logs across processes, logs read back, and the harness's safety metrics."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from formation_env.baselines import RHLFPolicy
from formation_env.evaluation import (
    METRICS,
    SAFETY_METRICS,
    EpisodeLog,
    episode_metrics,
    evaluate,
    load_log,
    run_episode,
    save_log,
)
from formation_env.model.unicycle import PAPER_LIMITS

NOISY = {
    "pose_noise": (0.03, 0.03, 0.02),
    "actuator_noise": 0.02,
    "delay": 2,
    "safety_radius": 0.2,
    "avoidance": True,
    "noise_range": None,
}


def assert_logs_equal(a: EpisodeLog, b: EpisodeLog) -> None:
    for f in dataclasses.fields(EpisodeLog):
        if f.name == "step_seconds":  # a timing, not saved
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            assert x.keys() == y.keys(), f.name
            for key in x:
                np.testing.assert_array_equal(x[key], y[key], err_msg=f.name)
        elif isinstance(x, list) and x and isinstance(x[0], np.ndarray):
            assert len(x) == len(y)
            for p, q in zip(x, y, strict=True):
                np.testing.assert_array_equal(p, q, err_msg=f.name)
        elif isinstance(x, np.ndarray) or x is None:
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


SCRIPT = textwrap.dedent(
    """
    import sys
    from formation_env.baselines import RHLFPolicy
    from formation_env.evaluation import run_episode, save_log
    options = {options!r}
    options.pop("noise_range")
    log = run_episode(RHLFPolicy(), "random", 17, options)
    save_log(log, sys.argv[1])
    """
)


def test_the_same_seed_gives_bit_identical_logs_in_two_processes(tmp_path):
    script = SCRIPT.format(options=dict(NOISY))
    for name in ("a", "b"):
        subprocess.run(
            [sys.executable, "-c", script, str(tmp_path / name)],
            check=True,
            capture_output=True,
            timeout=120,
        )
    for suffix in (".json", ".csv"):
        first = (tmp_path / f"a{suffix}").read_bytes()
        assert first == (tmp_path / f"b{suffix}").read_bytes()
    # And this process writes the same bytes.
    options = {k: v for k, v in NOISY.items() if k != "noise_range"}
    log = run_episode(RHLFPolicy(), "random", 17, options)
    save_log(log, tmp_path / "c")
    assert (tmp_path / "c.json").read_bytes() == (tmp_path / "a.json").read_bytes()
    other = run_episode(RHLFPolicy(), "random", 18, options)
    assert not np.array_equal(other.poses[:50], log.poses[:50])


def test_a_saved_log_reads_back_equal(tmp_path):
    options = {k: v for k, v in NOISY.items() if k != "noise_range"}
    log = run_episode(RHLFPolicy(), "paper", 3, {**options, "max_cycles": 120})
    assert log.realism["delay"] == 2 and log.safety_radius == 0.2
    assert log.avoiding is not None and log.avoiding.shape == (120, 2)
    assert len(log.obstacles) == 1  # the garden
    _, json_path = save_log(log, tmp_path / "log")
    back = load_log(json_path)
    assert_logs_equal(log, back)
    assert json.dumps(episode_metrics(back)) == json.dumps(episode_metrics(log))
    plain = run_episode(RHLFPolicy(), "straight", 0, {"max_cycles": 30})
    _, json_path = save_log(plain, tmp_path / "plain")
    assert_logs_equal(plain, load_log(json_path))


def tiny_log(radius: float | None, obstacles: list[np.ndarray]) -> EpisodeLog:
    """Three robots on a line, three states; R3 passes 0.1 m from a square."""
    poses = np.zeros((3, 3, 3))
    poses[:, 0, 0] = [0.0, 0.5, 1.0]  # R1
    poses[:, 1, 0] = [1.0, 0.8, 1.3]  # R2: 0.3 m from R1 at t = 1 and t = 2
    poses[:, 2, :2] = [[5.0, 0.0], [5.0, 0.9], [5.0, 1.2]]  # R3 towards the square
    k, a = 2, 2
    zeros = np.zeros((3, 3, 3))
    return EpisodeLog(
        policy="tiny",
        scenario="none",
        seed=0,
        dt=1.0,
        agents=["robot_2", "robot_3"],
        robots=[1, 2],
        leaders=[[], [0], [0, 1]],
        limits=PAPER_LIMITS,
        time=np.arange(3.0),
        poses=poses,
        desired=zeros,
        reference=zeros,
        error=zeros,
        reference_velocity=np.zeros((3, 3, 2)),
        cost=np.zeros((3, 3)),
        action=np.zeros((k, a, 2)),
        action_applied=np.zeros((k, a, 2)),
        clipped=np.zeros((k, a), dtype=bool),
        formation=np.zeros((3, a, 4)),
        formation_desired=np.zeros((3, a, 4)),
        obstacles=obstacles,
        safety_radius=radius,
    )


SQUARE = np.array([[4.0, 1.0], [6.0, 1.0], [6.0, 3.0], [4.0, 3.0]])


def test_contacts_and_obstacle_distance_metrics_by_hand():
    r2, r3, total = episode_metrics(tiny_log(0.2, [SQUARE]))
    # Discs of 0.2 m touch below 0.4 m: R1-R2 at t = 1 (0.3 m) and t = 2 (0.3 m).
    assert r2["contacts"] == 2.0
    # R3 is 1.0, 0.1, -0.2 (inside) from the square: 0.1 < 0.2 and -0.2 < 0.2.
    assert r3["contacts"] == 2.0
    assert r3["min_obstacle_distance"] == pytest.approx(-0.2)
    # R2's nearest approach: (1.3, 0) to the corner (4, 1).
    assert r2["min_obstacle_distance"] == pytest.approx(math.hypot(2.7, 1.0))
    assert total["contacts"] == 2.0  # states t = 1 and t = 2
    assert total["min_obstacle_distance"] == pytest.approx(-0.2)
    assert set(METRICS) <= set(total) and set(SAFETY_METRICS) <= set(total)
    # Without a radius no contact count; without obstacles no obstacle distance.
    rows = episode_metrics(tiny_log(None, [SQUARE]))
    assert "contacts" not in rows[0] and "min_obstacle_distance" in rows[0]
    rows = episode_metrics(tiny_log(0.2, []))
    assert rows[0]["contacts"] == 2.0 and "min_obstacle_distance" not in rows[0]
    rows = episode_metrics(tiny_log(None, []))
    assert set(rows[-1]) == {"policy", "scenario", "seed", "robot", *METRICS}


def test_the_harness_reports_contacts_and_the_garden():
    result = evaluate(
        {"rhlf": RHLFPolicy()},
        ["paper", "straight"],
        [0],
        {"safety_radius": 0.1},
    )
    paper = [r for r in result.rows if r["scenario"] == "paper"]
    straight = [r for r in result.rows if r["scenario"] == "straight"]
    # RH-LF brings R3 (which starts at (1, 0) heading at R1) within 0.29 m of
    # R1: no contact of discs of 0.1 m, but some of discs of 0.2 m.
    assert all(r["contacts"] == 0.0 for r in paper)
    r3 = paper[1]
    assert 0.2 < r3["min_distance"] < 0.4
    assert min(r["min_obstacle_distance"] for r in paper) > 0.3
    assert all("min_obstacle_distance" not in r for r in straight)
    summary = {(s["scenario"], s["robot"]): s for s in result.summary()}
    assert summary["paper", "total"]["contacts"] == 0.0
    assert "min_obstacle_distance" not in summary["straight", "total"]
    wider = evaluate({"rhlf": RHLFPolicy()}, ["paper"], [0], {"safety_radius": 0.2})
    assert wider.rows[1]["contacts"] > 0 and wider.rows[0]["contacts"] == 0.0
