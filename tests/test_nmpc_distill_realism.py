"""``nmpc-distill`` trained with realism (``agents/config/nmpc-distill-realism.yaml``).

The recipe end to end on a tiny budget (a privileged teacher, past inputs
among the features, validation against ``rhlf-rh`` and ``kanayama``): its
agent loads with ``formation_env.agents.load_policy`` and drives a realism
episode. The layouts keep the zero-error property; the privileged teacher
labels from the true error, not the measured one; a ``policy.json`` or a
recipe with a bad layout is refused, naming the field.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("casadi")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.nmpc_distill import (  # noqa: E402
    HEAD_FILE,
    KIND,
    NMPCDistillPolicy,
    TwistHistory,
    feature_count,
    load_nmpc_distill,
    save_nmpc_distill,
)
from formation_env.agents.nmpc_distill_training import (  # noqa: E402
    CONFIG_FILE,
    NMPCDistillConfig,
    initial_vector,
    rollout,
    teacher_observation,
)
from formation_env.baselines import NMPCPolicy  # noqa: E402
from formation_env.batch import BatchedFormationEnv  # noqa: E402
from formation_env.sim.batch_rollout import batch_rollout  # noqa: E402

RECIPE = CONFIG_FILE.parent / "nmpc-distill-realism.yaml"

REALISM = {
    "noise_range": [0.0, 0.03],
    "delay_range": [0, 5],
    "limit_scale_range": [0.8, 1.2],
    "actuator_noise_range": [0.0, 0.03],
}

TINY_BUDGET = {
    "hidden": [8],
    "bc_episodes": 4,
    "dagger_rounds": 1,
    "dagger_episodes": 4,
    "bc_epochs": 1,
    "bc_batch": 256,
    "es_population": 2,
    "es_episodes": 4,
    "generations": 2,
    "eval_every": 1,
    "validation_seeds": 1,
}


def test_the_realism_recipe_is_what_it_says() -> None:
    cfg = NMPCDistillConfig.from_yaml(RECIPE)
    assert cfg.teacher == "privileged"
    assert cfg.past_inputs == 5 and cfg.twist_features is False
    assert cfg.features == feature_count(5, False) == 17
    assert set(cfg.validation_baselines) == {"rhlf-rh", "kanayama"}
    for group in cfg.scenario_options:
        for key, value in REALISM.items():
            assert list(group[key]) == value


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("nmpc_distill_realism")
    recipe = yaml.safe_load(RECIPE.read_text())
    recipe.update(TINY_BUDGET)
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(recipe))
    done = subprocess.run(
        [sys.executable, "-m", "formation_env.cli", "train", "--kind", KIND]
        + ["--timesteps", "1000000", "--seed", "2", "--config", str(config)]
        + ["--out", str(tmp_path / "run"), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    return tmp_path / "run"


def test_the_recipe_trains_an_agent_that_drives_a_realism_episode(run: Path) -> None:
    record = json.loads((run / "train.json").read_text())
    assert record["config"]["teacher"] == "privileged"
    assert record["features"] == 17
    curve = record["validation"]["curve"]
    assert [e["stage"] for e in curve] == ["bc", "dagger", "es", "es"]
    for e in curve:
        per = e["validation_baseline_ratios"]
        assert set(per) == {"rhlf-rh", "kanayama"}
        worst = [max(r) for r in zip(*per.values(), strict=True)]
        assert e["validation_group_ratios"] == worst
        assert e["validation_ratio"] == max(worst)
    for key in ("rhlf_rh_mean_J", "kanayama_mean_J"):
        assert record["validation"][key] > 0
    head = json.loads((run / HEAD_FILE).read_text())
    assert head["past_inputs"] == 5 and head["twist_features"] is False
    policy = load_policy(run)
    assert isinstance(policy, NMPCDistillPolicy)
    assert (policy.past_inputs, policy.twist_features) == (5, False)
    # a realism episode: noise, delay, actuator noise, per-robot limits
    env = BatchedFormationEnv(
        2, "random", [{**REALISM, "duration": 5.0}] * 2, auto_reset=False
    )
    policy.reset()
    done = batch_rollout(policy.act, env, [11, 12])
    assert done.cost.shape == (2,) and np.all(np.isfinite(done.cost))
    assert np.all(done.cost > 0)


@pytest.mark.parametrize("twist", [True, False])
def test_every_layout_gives_the_reference_velocities_at_zero_error(twist: bool) -> None:
    count = feature_count(3, twist)
    vector = initial_vector([8, 4], 1, count) + 0.05
    policy = NMPCDistillPolicy(vector, [8, 4], past_inputs=3, twist_features=twist)
    reference = np.array([[0.0, 0.0, 0.0, 0.3, 0.1], [0.0, 0.0, 0.0, -0.2, -0.3]])
    np.testing.assert_array_equal(policy.act(reference), reference[:, 3:])
    for _ in range(5):
        np.testing.assert_allclose(policy.act(reference), reference[:, 3:], atol=1e-12)
    # an error moves it, and the inputs it gave stay among its features ...
    moved = reference + [0.2, -0.1, 0.3, 0.0, 0.0]
    assert not np.allclose(policy.act(moved), reference[:, 3:])
    policy.act(reference)
    assert not np.allclose(policy.act(reference), reference[:, 3:], atol=1e-6)
    # ... until reset forgets them
    policy.reset()
    np.testing.assert_array_equal(policy.act(reference), reference[:, 3:])


def test_the_past_inputs_are_the_inputs_before_the_last() -> None:
    history = TwistHistory(past_inputs=2, twist_features=False)
    obs = np.array([[0.1, 0.0, 0.0, 0.3, 0.1]])
    reference = obs[:, 3:5]
    inputs = [np.array([[0.4, 0.2]]), np.array([[0.5, -0.1]]), np.array([[0.2, 0.0]])]
    x = history.features(obs)
    assert x.shape == (1, 5 + 2 + 4)
    np.testing.assert_allclose(x[:, 5:], 0.0)  # before any input: the reference's
    for u in inputs:
        history.update(obs, u)
        x = history.features(obs)
    # the last input, then the two before it, each less (v_r, omega_r), / 0.5
    np.testing.assert_allclose(x[:, 5:7], (inputs[2] - reference) / 0.5)
    np.testing.assert_allclose(x[:, 7:9], (inputs[1] - reference) / 0.5)
    np.testing.assert_allclose(x[:, 9:11], (inputs[0] - reference) / 0.5)


def test_the_privileged_teacher_labels_from_the_true_error() -> None:
    # delay 3, no noise: the observation lags the true error
    options = [{"delay_range": [3, 3], "duration": 4.0}]
    env = BatchedFormationEnv(1, "random", options, auto_reset=False)
    got = rollout(env, [5], None, [8], label=True, teacher_kind="privileged")
    assert got.observations is not None and got.labels is not None
    # replay the episode (nmpc drove: its labels were applied) and keep the
    # true observations, the teacher's
    labels = got.labels.reshape(-1, env.n_agents, 2)
    steps = len(labels)
    obs = env.reset(seed=[5])
    true, lag = [], 0.0
    for action in labels:
        flat = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        seen = teacher_observation(env, flat)
        np.testing.assert_allclose(seen[:, 3:], flat[:, 3:])
        lag = max(lag, float(np.abs(seen[:, :3] - flat[:, :3]).max()))
        true.append(seen)
        obs = env.step(action[None]).observation
    assert lag > 1e-3  # the measured error is not the true one
    on_true, on_measured = NMPCPolicy(), NMPCPolicy()
    measured = got.observations.reshape(steps, -1, 5)
    differs = 0.0
    for k in range(steps):
        mine = on_true.act(true[k])
        on_true.record_applied(true[k], labels[k])
        np.testing.assert_allclose(labels[k], mine, atol=1e-9)
        theirs = on_measured.act(measured[k])
        on_measured.record_applied(measured[k], labels[k])
        differs = max(differs, float(np.abs(theirs - labels[k]).max()))
    assert differs > 1e-3  # nmpc on the measured observation labels otherwise


def test_the_default_layout_writes_the_same_policy_json(tmp_path: Path) -> None:
    save_nmpc_distill(tmp_path / "a", initial_vector([8], 0), [8])
    assert json.loads((tmp_path / "a" / HEAD_FILE).read_text()) == {
        "hidden": [8],
        "kind": KIND,
    }


def test_a_bad_layout_in_policy_json_is_refused(tmp_path: Path) -> None:
    save_nmpc_distill(tmp_path / "ok", initial_vector([8], 0), [8])
    head = tmp_path / "ok" / HEAD_FILE
    for bad, match in [
        (-1, "past_inputs must be an integer 0 .. 20, got -1"),
        (21, "past_inputs must be an integer 0 .. 20, got 21"),
        (True, "past_inputs must be an integer"),
        ("3", "past_inputs must be an integer"),
    ]:
        head.write_text(json.dumps({"kind": KIND, "hidden": [8], "past_inputs": bad}))
        with pytest.raises(ValueError, match=match):
            load_nmpc_distill(tmp_path / "ok")
    head.write_text(json.dumps({"kind": KIND, "hidden": [8], "twist_features": 1}))
    with pytest.raises(ValueError, match="twist_features must be true or false"):
        load_nmpc_distill(tmp_path / "ok")
    # a valid layout the weights do not fit
    head.write_text(json.dumps({"kind": KIND, "hidden": [8], "past_inputs": 2}))
    with pytest.raises(ValueError, match="on 14 features need"):
        load_nmpc_distill(tmp_path / "ok")
    with pytest.raises(ValueError, match="past_inputs"):
        NMPCDistillPolicy(initial_vector([8], 0), [8], past_inputs=-2)


@pytest.mark.parametrize(
    "line, match",
    [
        ("past_inputs: 99\n", "config past_inputs must be an integer 0 .. 20"),
        ("twist_features: maybe\n", "config twist_features must be true or false"),
        ("teacher: oracle\n", "config teacher must be one of"),
        ("validation_baselines: [ppo]\n", "config validation_baselines must be"),
        ("validation_baselines: []\n", "config validation_baselines must be"),
        ("validation_baselines: [rhlf, rhlf]\n", "config validation_baselines must"),
    ],
)
def test_a_bad_realism_key_is_refused(tmp_path: Path, line: str, match: str) -> None:
    config = tmp_path / "c.yaml"
    config.write_text(line)
    with pytest.raises(ValueError, match=match):
        NMPCDistillConfig.from_yaml(config)
