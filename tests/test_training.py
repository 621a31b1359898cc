"""PPO training: config files, checkpoints, resume, loading (tiny budgets)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.policy import PolicyHead  # noqa: E402
from formation_env.agents.training import TrainConfig, latest_checkpoint, train  # noqa: E402

RESUME = {"resume": True, "trust_pickles": True}
"""Resume a run made here (its checkpoints are pickles: --trust-pickles)."""

TINY = {"num_formations": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 1}


def tiny_config(tmp_path, **extra):
    path = tmp_path / "tiny.yaml"
    lines = [f"{k}: {v}" for k, v in {**TINY, **extra}.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_config_refuses_unknown_keys(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("n_steps: 16\nlearning_rat: 0.1\n")
    with pytest.raises(ValueError, match="learning_rat"):
        TrainConfig.from_yaml(path)


def test_config_refuses_bad_values(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("n_steps: -3\n")
    with pytest.raises(ValueError, match="n_steps"):
        TrainConfig.from_yaml(path)


def test_train_save_load_act(tmp_path):
    out = tmp_path / "run"
    cfg = tiny_config(tmp_path, checkpoint_every=256)
    result = train("random", 1024, out, seed=3, config=cfg, progress=False)
    assert result.timesteps >= 1024
    policy = load_policy(out)
    obs = np.array([[0.1, -0.2, 0.3, 0.3, 0.0], [5.0, 5.0, -3.0, 0.5, 0.4]])
    action = policy.act(obs)
    assert action.shape == (2, 2)
    limits = formation_env.PAPER_LIMITS
    assert np.all(action >= limits.low) and np.all(action <= limits.high)
    record = json.loads((out / "train.json").read_text())
    assert record["seed"] == 3 and record["timesteps"] == result.timesteps
    # the dict interface gives the same as act
    actions = policy({"robot_2": obs[0], "robot_3": obs[1]})
    np.testing.assert_array_equal(actions["robot_3"], action[1])


def test_refuses_to_overwrite_a_trained_agent(tmp_path):
    out = tmp_path / "run"
    cfg = tiny_config(tmp_path)
    train("random", 256, out, seed=0, config=cfg, progress=False)
    before = (out / "model.zip").read_bytes()
    with pytest.raises(FileExistsError):
        train("random", 256, out, seed=0, config=cfg, progress=False)
    assert (out / "model.zip").read_bytes() == before


def test_resume_reaches_the_same_total(tmp_path):
    cfg = tiny_config(tmp_path, checkpoint_every=128)
    steps_per_rollout = TINY["num_formations"] * 2 * TINY["n_steps"]  # 256
    out = tmp_path / "killed"
    # a run "killed" after 3 rollouts: train 768 steps, then delete the final model
    train("random", 3 * steps_per_rollout, out, seed=1, config=cfg, progress=False)
    (out / "model.zip").unlink()
    found = latest_checkpoint(out / "checkpoints")
    assert found is not None and found[0] == 3 * steps_per_rollout
    resumed = train(
        "random",
        6 * steps_per_rollout,
        out,
        seed=1,
        config=cfg,
        **RESUME,
        progress=False,
    )
    assert resumed.timesteps == 6 * steps_per_rollout
    straight = train(
        "random",
        6 * steps_per_rollout,
        tmp_path / "whole",
        seed=1,
        config=cfg,
        progress=False,
    )
    assert straight.timesteps == resumed.timesteps


def test_resume_restores_normalization_and_optimizer(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    cfg = tiny_config(tmp_path, checkpoint_every=128)
    out = tmp_path / "run"
    train("random", 512, out, seed=2, config=cfg, progress=False)
    _, stem = latest_checkpoint(out / "checkpoints")
    model = PPO.load(str(stem) + ".zip", device="cpu")
    state = model.policy.optimizer.state_dict()["state"]
    assert state, "the optimizer's moment estimates are saved"
    stats = VecNormalize.load(str(stem) + ".pkl", venv=_dummy_venv())
    assert stats.obs_rms.count > 100


def _dummy_venv():
    from formation_env.agents.vec_env import FormationVecEnv

    return FormationVecEnv(1, "random")


def test_resume_without_checkpoint_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        train(
            "random",
            256,
            tmp_path / "none",
            config=tiny_config(tmp_path),
            **RESUME,
            progress=False,
        )


def test_residual_head_is_rhlf_at_zero_output():
    head = PolicyHead(kind="ppo-residual", residual_scale=0.3)
    obs = np.array([[0.2, 0.1, -0.1, 0.3, 0.05]])
    action = head.to_action(np.zeros((1, 2)), obs)
    np.testing.assert_allclose(action, formation_env.rhlf_feedback(obs).action)


def test_ppo_head_maps_outputs_as_the_env_does():
    """Bit for bit the env's normalized action, after the clip to (22)."""
    head = PolicyHead(kind="ppo")
    env = formation_env.parallel_env("paper", normalize_actions=True)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for output in rng.normal(scale=1.5, size=(8, 2, 2)):  # also outside [-1, 1]
        _, _, _, _, infos = env.step(dict(zip(env.agents, output, strict=True)))
        applied = np.stack([infos[a]["action_applied"] for a in env.agents])
        np.testing.assert_array_equal(head.to_action(output, np.zeros((2, 5))), applied)
    single = head.to_action(np.array([0.5, -2.0]), np.zeros(5))
    assert single.shape == (2,)


def test_residual_actions_hand_the_wrapped_env_normalized_actions():
    """``ResidualActions`` inverts the env's map of normalized actions."""
    from formation_env.agents.residual import ResidualActions
    from formation_env.agents.vec_env import FormationVecEnv

    head = PolicyHead(kind="ppo-residual", residual_scale=0.3)
    inner = FormationVecEnv(2, "paper", seed=0)
    venv = ResidualActions(inner, head)
    obs = venv.reset()
    handed: list[np.ndarray] = []
    inner.step_async = handed.append  # what the wrapped env is given
    residual = np.random.default_rng(2).uniform(-1, 1, size=(venv.num_envs, 2))
    venv.step_async(residual)
    physical = head.to_action(residual, obs.astype(np.float64))
    low, high = formation_env.PAPER_LIMITS.low, formation_env.PAPER_LIMITS.high
    centre, half = 0.5 * (high + low), 0.5 * (high - low)
    assert handed[0].dtype == np.float32
    np.testing.assert_array_equal(
        handed[0], ((physical - centre) / half).astype(np.float32)
    )
    venv.close()


def test_import_agents_loads_neither_ray_nor_the_cli():
    """``agents`` (its kinds, its RLlib backend) loads no Ray and no tool."""
    code = (
        "import sys, formation_env.agents, formation_env.agents.kinds\n"
        "import formation_env.agents.rllib, formation_env.agents.training\n"
        "heavy = ('ray', 'formation_env.cli', 'formation_env.evaluation',\n"
        "         'torch', 'stable_baselines3')\n"
        "print(sorted(m for m in sys.modules if m.startswith(heavy)))\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert run.stdout.split("\n")[0] == "[]", run.stdout + run.stderr


def test_load_policy_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no trained agent"):
        load_policy(tmp_path / "missing")
    (tmp_path / "policy.json").write_text("{not json")
    (tmp_path / "model.zip").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a valid policy file"):
        load_policy(tmp_path)


def test_the_budget_is_whole_rollouts_and_the_progress_bar_ends_at_it(tmp_path):
    # 1,000 steps of 64 slots x 16 steps: PPO trains 1,024 (whole rollouts);
    # the bar's total is that, not the 1,000 asked (it ended at 1,024/1,000).
    from stable_baselines3.common.callbacks import ProgressBarCallback

    totals = []
    original = ProgressBarCallback._on_training_start

    def spy(self):
        original(self)
        totals.append(self.pbar.total)

    import unittest.mock

    config = tmp_path / "c.yaml"
    config.write_text(
        "num_formations: 32\nn_steps: 16\nbatch_size: 256\nn_epochs: 1\n"
        "checkpoint_every: 100000\nprefetch: false\n"
    )
    with unittest.mock.patch.object(ProgressBarCallback, "_on_training_start", spy):
        result = train("paper", 1000, tmp_path / "run", seed=0, config=config)
    assert totals == [1024]
    assert result.timesteps == 1024


def test_the_root_error_reward_adds_a_slope_at_zero_error():
    from formation_env.agents.reward_shaping import ROOT_EPSILON, root_error_reward

    dt, weight = 0.1, 0.2
    cost = np.array([0.0, 1e-6, 0.01, 1.0])  # L of (13)
    shaped = root_error_reward(-cost * dt, dt, weight)
    expected = -(cost + weight * (np.sqrt(cost + ROOT_EPSILON**2) - ROOT_EPSILON)) * dt
    np.testing.assert_allclose(shaped, expected, rtol=1e-12, atol=0)
    assert shaped[0] == 0.0  # no cost on the reference, still
    # near zero error the extra cost dwarfs L; at a large one it is small beside it
    extra = -(shaped + cost * dt)
    assert extra[1] > 100 * cost[1] * dt and extra[3] < 0.25 * cost[3] * dt


def test_annealed_log_std_and_shaped_reward_in_a_tiny_run(tmp_path):
    from formation_env.agents.training import log_std_at

    cfg = tiny_config(tmp_path, log_std_final=-3.0, error_root_weight=0.1)
    config = TrainConfig.from_yaml(cfg)
    assert log_std_at(config, 0, 1000) == -1.0
    assert log_std_at(config, 500, 1000) == pytest.approx(-2.0)
    assert log_std_at(config, 2000, 1000) == -3.0
    assert log_std_at(TrainConfig(), 500, 1000) is None  # learned, by default
    out = tmp_path / "run"
    result = train("random", 512, out, seed=1, config=cfg, progress=False)
    from stable_baselines3 import PPO

    model = PPO.load(out / "model.zip", device="cpu")
    # the last rollout (4 formations x 2 followers x 32 steps) started at 256
    # of 512 steps: the schedule's value there, not learned since
    log_std = model.policy.log_std.detach().numpy()
    assert result.timesteps == 512
    np.testing.assert_allclose(log_std, log_std_at(config, 256, 512))
    record = json.loads((out / "train.json").read_text())
    assert record["config"]["error_root_weight"] == 0.1


@pytest.mark.parametrize(
    ("line", "key"),
    [("log_std_final: .nan", "log_std_final"), ("error_root_weight: -1", "error_root")],
)
def test_the_new_levers_refuse_bad_values(tmp_path, line, key):
    path = tmp_path / "bad.yaml"
    path.write_text(line + "\n")
    with pytest.raises(ValueError, match=key):
        TrainConfig.from_yaml(path)
