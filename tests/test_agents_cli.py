"""The PPO workflow through the CLI: train, evaluate, compare (tiny budgets)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.policy import MODELS_DIR  # noqa: E402
from formation_env.cli import main  # noqa: E402
from formation_env.evaluation import run_episode  # noqa: E402
from formation_env.evaluation.comparison import README_END, README_START, update_readme  # noqa: E402


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("ppo")
    config = root / "tiny.yaml"
    config.write_text("num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\n")
    out = root / "agent"
    code = main(
        [
            "train",
            "--algo",
            "ppo",
            "--scenario",
            "random",
            "--timesteps",
            "512",
            "--out",
            str(out),
            "--seed",
            "5",
            "--config",
            str(config),
            "--no-progress",
        ]
    )
    assert code == 0
    return out


def test_train_writes_an_agent(trained):
    assert (trained / "model.zip").is_file() and (trained / "policy.json").is_file()
    record = json.loads((trained / "train.json").read_text())
    assert record["command"].startswith("formation train")
    assert record["seed"] == 5 and record["timesteps"] >= 512


def test_evaluate_a_trained_agent(trained, tmp_path, capsys):
    code = main(
        [
            "evaluate",
            "--policy",
            str(trained),
            "--scenarios",
            "paper",
            "--seeds",
            "1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert code == 0
    rows = json.loads((tmp_path / "metrics.json").read_text())
    totals = [r for r in rows if r["robot"] == "total"]
    assert len(totals) == 1 and np.isfinite(totals[0]["J"])


def test_compare_writes_table_plots_and_readme(trained, tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\nold table\n{README_END}\noutro\n")
    code = main(
        [
            "compare",
            "--policy",
            "rhlf",
            "kanayama",
            str(trained),
            "--seeds",
            "2",
            "--out",
            str(tmp_path / "cmp"),
            "--readme",
            str(readme),
            "--no-progress",
        ]
    )
    assert code == 0
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "kanayama" in table and "median J / rhlf" in table
    assert (tmp_path / "cmp" / "j_distribution.png").is_file()
    assert (tmp_path / "cmp" / "paper" / "rhlf" / "fig6_paths.png").is_file()
    text = readme.read_text()
    assert "old table" not in text and table in text
    assert text.startswith("intro\n") and text.endswith("outro\n")
    rows = json.loads((tmp_path / "cmp" / "random_metrics.json").read_text())
    assert {r["seed"] for r in rows} == {1_000_000_000, 1_000_000_001}


def test_compare_ratio_of_reference_is_one(trained, tmp_path):
    main(
        [
            "compare",
            "--policy",
            "rhlf",
            "kanayama",
            "--seeds",
            "2",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    table = (tmp_path / "comparison.md").read_text()
    ratios = table.split("### Total J")[1]
    rhlf_row = next(line for line in ratios.splitlines() if line.startswith("| rhlf |"))
    cells = [c.strip() for c in rhlf_row.strip("|").split("|")]
    assert cells[2] == "1.000" and cells[3] == "1.000"


def test_update_readme_without_markers_is_refused(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="comparison"):
        update_readme(readme, "| table |\n")
    assert readme.read_text() == "no markers\n"


def test_train_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train", "--timesteps", "0", "--out", str(tmp_path)])
    assert "--timesteps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(
            [
                "train",
                "--timesteps",
                "10",
                "--out",
                str(tmp_path),
                "--config",
                str(tmp_path / "missing.yaml"),
            ]
        )
    assert "missing.yaml" in capsys.readouterr().err


def zero_action_j() -> float:
    class Zero:
        def act(self, obs):
            return np.zeros(np.shape(obs)[:-1] + (2,))

        def __call__(self, observations):
            return {a: np.zeros(2) for a in observations}

    log = run_episode(Zero(), "paper", 0)
    return float(np.sum(log.cost[1:, log.robots]) * log.dt)


@pytest.mark.parametrize("name", ["ppo", "ppo-residual"])
def test_shipped_model_beats_zero_action(name):
    if not (MODELS_DIR / name / "model.zip").is_file():
        pytest.fail(f"the shipped model {name} is missing from {MODELS_DIR}")
    policy = load_policy(name)
    log = run_episode(policy, "paper", 0)
    j = float(np.sum(log.cost[1:, log.robots]) * log.dt)
    assert j < 0.2 * zero_action_j()
    limits = formation_env.PAPER_LIMITS
    assert np.all(log.action_applied >= limits.low - 1e-12)
    assert np.all(log.action_applied <= limits.high + 1e-12)
