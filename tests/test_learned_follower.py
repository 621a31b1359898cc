"""The residual over rhlf-rh (``ppo-rh-residual``): its recipe end to end, tiny.

``formation train --kind ppo-rh-residual`` on a tiny budget: the agent it
writes loads, starts exactly at ``rhlf-rh`` (the actor's output layer at
zero), is scored on validation seeds only, and its run is reproducible
from its seed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.network import ACTOR_FILE  # noqa: E402
from agents.rh_residual import (  # noqa: E402
    KIND,
    VALIDATION_SEED_START,
    RHResidualHead,
    load_rh_residual,
)
from agents.rh_residual_training import RHResidualConfig, episode_costs  # noqa: E402
from baselines import RHLFPolicy  # noqa: E402
from formation_env.comparison import HELD_OUT_SEED_START  # noqa: E402
from formation_env.evaluation import evaluate  # noqa: E402
from formation_env.policy import resolve_policy  # noqa: E402
from formation_env.unicycle import PAPER_LIMITS  # noqa: E402

TINY = """\
residual_scale: 0.2
num_formations: 2
scenario_options: {n_robots: 3, initial_noise: [1.0, 1.2]}
n_steps: 64
batch_size: 128
n_epochs: 2
learning_rate: 3.0e-3
log_std_init: -1.0
net_arch: [16, 16]
prefetch: false
eval_every: 512
validation_seeds: 2
"""


def _train(tmp_path: Path, name: str, *extra: str) -> subprocess.CompletedProcess[str]:
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "formation_env.cli",
            "train",
            "--kind",
            KIND,
            "--timesteps",
            "1024",
            "--seed",
            "3",
            "--config",
            str(config),
            "--out",
            str(tmp_path / name),
            "--no-progress",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("rh_residual")
    done = _train(tmp_path, "a")
    assert done.returncode == 0, done.stderr
    return tmp_path


def test_the_recipe_writes_an_agent_and_its_record(run: Path) -> None:
    out = run / "a"
    record = json.loads((out / "train.json").read_text())
    assert "formation train --kind ppo-rh-residual" in record["command"]
    assert record["seed"] == 3 and record["timesteps"] >= 1024
    assert record["train_seconds_this_run"] > 0
    assert record["config"]["kind"] == KIND
    curve = record["validation"]["curve"]
    # Step 0 is rhlf-rh itself: the ratio to rhlf-rh is exactly 1.
    assert curve[0]["step"] == 0 and curve[0]["median_ratio"] == 1.0
    assert [e["step"] for e in curve] == sorted(e["step"] for e in curve)
    assert curve[-1]["step"] == record["timesteps"]
    best = min(e["median_ratio"] for e in curve)
    assert record["validation"]["chosen_median_ratio"] == best
    chosen = next(e for e in curve if e["median_ratio"] == best)
    assert record["validation"]["chosen_step"] == chosen["step"]
    # The agent written is the chosen snapshot, file for file.
    for name in (ACTOR_FILE, "policy.json"):
        assert (out / name).read_bytes() == (
            out / chosen["snapshot"] / name
        ).read_bytes()
    seeds = record["validation"]["seeds"]
    assert seeds == f"random {VALIDATION_SEED_START} ... {VALIDATION_SEED_START + 1}"
    assert VALIDATION_SEED_START + 2 <= HELD_OUT_SEED_START


def test_step_zero_is_rhlf_rh_bit_for_bit(run: Path) -> None:
    start = load_rh_residual(
        run / "a" / "checkpoints" / "snapshots" / "step_0000000000"
    )
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, size=(200, 5))
    obs[:, 3] = np.abs(obs[:, 3]) * 0.5
    expected = RHLFPolicy(mode="receding-horizon").act(obs)
    assert np.array_equal(start.act(obs), expected)


def test_a_trained_agent_acts_inside_the_limits_and_scores_like_evaluate(
    run: Path,
) -> None:
    agent = load_rh_residual(run / "a")
    obs = np.random.default_rng(1).normal(scale=2.0, size=(500, 5))
    action = agent.act(obs)
    assert action.shape == (500, 2) and np.all(np.isfinite(action))
    assert np.all(action >= PAPER_LIMITS.low) and np.all(action <= PAPER_LIMITS.high)
    # The batched validation cost is the one evaluate reports, on a seed of its own.
    rows = evaluate({"a": agent}, ["random"], [VALIDATION_SEED_START]).rows
    total = next(r["J"] for r in rows if r["robot"] == "total")
    batched = episode_costs(agent.act, [VALIDATION_SEED_START])[0]
    assert batched == pytest.approx(total, rel=1e-12)


def test_the_same_seed_trains_the_same_run(run: Path) -> None:
    again = _train(run, "b")
    assert again.returncode == 0, again.stderr
    first = json.loads((run / "a" / "train.json").read_text())["validation"]["curve"]
    second = json.loads((run / "b" / "train.json").read_text())["validation"]["curve"]
    assert [(e["step"], e["median_ratio"], e["mean_J"]) for e in first] == [
        (e["step"], e["median_ratio"], e["mean_J"]) for e in second
    ]
    assert (run / "a" / ACTOR_FILE).read_bytes() == (
        run / "b" / ACTOR_FILE
    ).read_bytes()


def test_a_run_is_not_started_over_nor_resumed(run: Path) -> None:
    refused = _train(run, "a")
    assert refused.returncode != 0 and "--overwrite" in refused.stderr
    resumed = _train(run, "a", "--resume")
    assert resumed.returncode != 0 and "do not resume" in resumed.stderr


def test_bad_recipes_and_heads_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("eval_evry: 10\n")
    with pytest.raises(ValueError, match="unknown key.*eval_evry"):
        RHResidualConfig.from_yaml(bad)
    bad.write_text("validation_seeds: 0\n")
    with pytest.raises(ValueError, match="validation_seeds must be a positive"):
        RHResidualConfig.from_yaml(bad)
    with pytest.raises(ValueError, match="residual_scale"):
        RHResidualHead(residual_scale=0.0)
    with pytest.raises(ValueError, match="kind must be"):
        RHResidualHead(kind="ppo")


def test_the_shipped_agent_resolves_by_name() -> None:
    policy = resolve_policy(KIND)
    assert np.all(np.isfinite(policy.act(np.zeros((2, 5)))))
