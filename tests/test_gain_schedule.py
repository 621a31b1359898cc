"""The learned gain schedule (``gain-schedule``): its recipe end to end, tiny.

``formation train --kind gain-schedule`` on a tiny budget: distillation of
``rhlf-rh``, DAgger and ES on ``J``; the agent it writes is the validated
snapshot with the least ratio, loads without torch's help, acts by the law
(14) with its margins, and its run is reproducible from its seed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("safetensors")

from formation_env.agents.gain_schedule import (  # noqa: E402
    HEAD_FILE,
    KIND,
    M_HIGH,
    M_LOW,
    WEIGHTS_FILE,
    GainNetwork,
    law_with_margins,
    load_gain_schedule,
)
from formation_env.agents.gain_schedule_training import (  # noqa: E402
    VALIDATION_SEED_START,
    GainScheduleConfig,
)
from formation_env.evaluation import resolve_policy  # noqa: E402
from formation_env.evaluation.comparison import HELD_OUT_SEED_START  # noqa: E402
from formation_env.model.control import margin_law_row, rhlf_action  # noqa: E402

TINY = """\
hidden: [8]
scenario_options: [{}, {initial_noise: [1.0, 1.2]}]
bc_episodes: 2
dagger_rounds: 1
dagger_episodes: 2
bc_epochs: 2
bc_batch: 256
es_population: 4
es_episodes: 2
generations: 2
eval_every: 1
validation_seeds: 2
"""


def _train(
    tmp_path: Path, name: str, *extra: str, timesteps: int = 100000
) -> subprocess.CompletedProcess[str]:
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
            str(timesteps),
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
        timeout=300,
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("gain_schedule")
    for name in ("a", "b"):
        done = _train(tmp_path, name)
        assert done.returncode == 0, done.stderr
    return tmp_path


def test_the_recipe_writes_the_best_validated_agent(run: Path) -> None:
    out = run / "a"
    record = json.loads((out / "train.json").read_text())
    assert "formation train --kind gain-schedule" in record["command"]
    assert record["seed"] == 3 and record["train_seconds"] > 0
    curve = record["validation"]["curve"]
    stages = [(e["stage"], e["generation"]) for e in curve]
    assert stages == [("bc", 0), ("dagger", 1), ("es", 1), ("es", 2)]
    assert record["env_steps"] == curve[-1]["env_steps"] > 0
    # The least J ratio among the snapshots no worse than rhlf-rh at steady state.
    steady = [e for e in curve if e["validation_late_ratio"] <= 1.0] or curve
    # ... and of those the least worst group's median J / J_rhlf-rh.
    for e in curve:
        assert len(e["validation_group_ratios"]) == 2
        assert e["validation_ratio"] == max(e["validation_group_ratios"])
    best = min(e["validation_ratio"] for e in steady)
    assert record["validation"]["chosen_ratio"] == best
    chosen = next(e for e in steady if e["validation_ratio"] == best)
    assert record["validation"]["chosen"] == chosen["snapshot"]
    for name in (WEIGHTS_FILE, HEAD_FILE):
        assert (out / name).read_bytes() == (
            out / chosen["snapshot"] / name
        ).read_bytes()
    assert record["validation"]["seeds"].startswith(f"random {VALIDATION_SEED_START} ")
    assert VALIDATION_SEED_START + 2 <= HELD_OUT_SEED_START


def test_timesteps_caps_the_es_steps_from_the_first_generation(
    tmp_path: Path,
) -> None:
    done = _train(tmp_path, "capped", timesteps=1000)
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "capped" / "train.json").read_text())
    assert record["env_steps"] == 0  # one generation is more than 1,000 steps
    stages = [e["stage"] for e in record["validation"]["curve"]]
    assert stages == ["bc", "dagger"]
    assert "--timesteps 1,000 is less than one ES generation" in done.stderr


def test_a_run_is_reproducible_from_its_seed(run: Path) -> None:
    for name in (WEIGHTS_FILE, HEAD_FILE):
        assert (run / "a" / name).read_bytes() == (run / "b" / name).read_bytes()


def test_the_agent_is_the_law_with_its_margins(run: Path) -> None:
    policy = load_gain_schedule(run / "a")
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, size=(50, 5))
    margins = policy.margins(obs)
    assert margins.shape == (50, 3)
    assert np.all((margins >= M_LOW * (1 - 1e-12)) & (margins <= M_HIGH * (1 + 1e-12)))
    action = policy.act(obs)
    params = policy.gains.parameters
    for o, m, a in zip(obs, margins, action, strict=True):
        v, omega = margin_law_row(*o, *m, params)[:2]
        np.testing.assert_allclose(a, [v, omega], rtol=1e-12, atol=1e-15)
    assert policy.act(obs[0]).shape == (2,)
    out = policy({"robot_2": obs[0], "robot_3": obs[1]})
    assert set(out) == {"robot_2", "robot_3"}


def test_law_with_margins_of_the_paper_is_rhlf() -> None:
    obs = np.random.default_rng(1).uniform(-2.0, 2.0, size=(100, 5))
    assert np.array_equal(
        law_with_margins(obs, np.full((100, 3), 0.1)), rhlf_action(obs)
    )
    with pytest.raises(ValueError, match=r"margins \(N, 3\)"):
        law_with_margins(obs, np.ones((99, 3)))


def test_the_shipped_agent_resolves_by_name() -> None:
    policy = resolve_policy(KIND)
    assert policy.act(np.zeros(5)).shape == (2,)


def test_bad_agents_and_configs_are_refused(tmp_path: Path, run: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / HEAD_FILE).write_text(json.dumps({"kind": KIND, "hidden": [8], "x": 1}))
    (bad / WEIGHTS_FILE).write_bytes((run / "a" / WEIGHTS_FILE).read_bytes())
    with pytest.raises(ValueError, match="unknown key"):
        load_gain_schedule(bad)
    (bad / HEAD_FILE).write_text(json.dumps({"kind": KIND, "hidden": [9]}))
    with pytest.raises(ValueError, match="not a valid gain-schedule network"):
        load_gain_schedule(bad)
    (bad / WEIGHTS_FILE).write_bytes(b"not safetensors")
    with pytest.raises(ValueError, match="not a valid gain-schedule network"):
        load_gain_schedule(bad)
    with pytest.raises(ValueError, match="parameters"):
        GainNetwork.from_vector(np.zeros(10), [8])
    config = tmp_path / "c.yaml"
    config.write_text("es_population: 3\n")
    with pytest.raises(ValueError, match="even"):
        GainScheduleConfig.from_yaml(config)
    config.write_text("learning_rate: 1\n")
    with pytest.raises(ValueError, match="unknown key"):
        GainScheduleConfig.from_yaml(config)
    done = _train(tmp_path, "c", "--scenario", "paper")
    assert done.returncode != 0 and "random" in done.stderr
