"""Every follower's desired pose moves continuously when its leaders do.

Along RH-LF (feedback) episodes of every scenario and size, from the usual,
stacked (all robots in a row ``MIN_START_DISTANCE`` apart, the closest start
a scenario accepts) and collinear starts, with the default
(``star``) and the ``chain`` graphs: the desired position of every follower
moves in one step by at most ``BOUND`` times the motion of what it is
computed from (its leaders' displacements, the first leader's turn times
``l_ij``, and its own reference's displacement, with which the formation
parameters move), times, for SSOC, the triangle's conditioning ``1 + (l_ij
+ l_kj) / (2 max(d_ik, COINCIDENT_BAND l_ij))``: how much the chord's foot
moves with the leaders' distance ``d_ik`` (``random``'s deep graphs make
triangles with separations 3.5 times their leaders' distance, whose exact
intersection moves 16 times as far as its leaders).

Measured: at most 4.0 (``random``, 12 robots) with the rule of
``geometry.ssoc_desired_position``; the old rule (the intersection nearer
the prediction on collinear references, the bare square root at tangency)
reached 26.9, and jumped up to 10.8 m in one step (``random``, 10 robots).
"""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.evaluation import resolve_policy
from formation_env.evaluation.rollout import run_episode
from formation_env.model.geometry import COINCIDENT_BAND
from formation_env.scenarios.scenario import MIN_START_DISTANCE
from formation_env.scenarios.shapes import SHAPES

BOUND = 6.0
"""Largest allowed ratio of a desired position's step to the motion it follows."""

SIZES = range(2, 13)


def worst_ratio(scenario: str, seed: int = 0, **options) -> tuple[float, str]:
    """The largest jump / motion ratio of any follower, and where it was."""
    log = run_episode(resolve_policy("rhlf"), scenario, seed, options)
    poses, desired, reference = log.poses, log.desired, log.reference
    worst, where = 0.0, ""
    for a, j in enumerate(log.robots):
        leaders = log.leaders[j]
        jump = np.linalg.norm(np.diff(desired[:, j, :2], axis=0), axis=1)
        motion = sum(
            np.linalg.norm(np.diff(poses[:, i, :2], axis=0), axis=1) for i in leaders
        )
        turn = np.abs(np.diff(np.unwrap(poses[:, leaders[0], 2])))
        motion = motion + log.formation_desired[:-1, a, 0] * turn
        motion = motion + np.linalg.norm(np.diff(reference[:, j, :2], axis=0), axis=1)
        if len(leaders) == 2:
            separations = (
                log.formation_desired[:-1, a, 0] + log.formation_desired[:-1, a, 3]
            )
            gap = np.linalg.norm(
                poses[:-1, leaders[0], :2] - poses[:-1, leaders[1], :2], axis=1
            )
            floor = COINCIDENT_BAND * log.formation_desired[:-1, a, 0]
            motion = motion * (1.0 + separations / (2.0 * np.maximum(gap, floor)))
        ratio = jump / np.maximum(motion, 1e-12)
        k = int(np.argmax(ratio))
        if ratio[k] > worst:
            worst = float(ratio[k])
            where = f"R{j + 1} at step {k}: {jump[k]:.3f} m for {motion[k]:.4f} m"
    return worst, where


def _starts(n: int) -> dict[str, list[list[float]] | None]:
    return {
        "usual": None,
        "stacked": [[MIN_START_DISTANCE * k, 0.0, 0.0] for k in range(n)],
        "collinear": [[-0.5 * k, 0.0, 0.0] for k in range(n)],
    }


@pytest.mark.parametrize("name", ["straight", "circle", "s_curve"])
@pytest.mark.parametrize("graph", ["star", "chain"])
def test_every_size_shape_and_start(name, graph):
    shapes = sorted(SHAPES)
    for n in SIZES:
        for start, poses in _starts(n).items():
            options = {"n_robots": n, "graph": graph, "shape": shapes[n % len(shapes)]}
            if poses is not None:
                options["initial_poses"] = poses
            ratio, where = worst_ratio(name, **options)
            assert ratio <= BOUND, f"{name} {options['shape']} n={n} {start}: {where}"


@pytest.mark.parametrize("n", SIZES)
def test_random_every_size(n):
    for seed in range(3):
        ratio, where = worst_ratio("random", seed, n_robots=n)
        assert ratio <= BOUND, f"random n={n} seed {seed}: {where}"


@pytest.mark.parametrize("name, n", [("paper", 3), ("fig1", 6)])
def test_paper_and_fig1(name, n):
    for start, poses in _starts(n).items():
        options = {} if poses is None else {"initial_poses": poses}
        ratio, where = worst_ratio(name, **options)
        assert ratio <= BOUND, f"{name} {start}: {where}"


def test_paper_no_longer_jumps_at_the_collinear_shapes():
    # The old rule: 0.35 m in one step at step 666, 2.4 times the bound's
    # motion; now 0.14 m at most (step 61, in the transient).
    ratio, _ = worst_ratio("paper")
    assert ratio <= 1.0
