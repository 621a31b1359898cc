"""PPO with the reference fed forward and a feedback exactly zero at zero error.

The recipe options ``feedforward`` and ``zero_error_feedback``
(``formation_env.agents.feedback``): trained on a tiny budget end to end,
loaded from ``policy.safetensors``, evaluated and exported; the training-time
action is the loaded agent's; at zero error the action is the reference's
velocities exactly; misuse is refused.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.policy import PolicyHead  # noqa: E402
from formation_env.agents.training import TrainConfig, train  # noqa: E402
from formation_env.cli import main  # noqa: E402

TINY = (
    "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\n"
    "checkpoint_every: 256\nprefetch: false\n"
)


def _observations(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = np.empty((count, 5))
    obs[:, :2] = rng.normal(0.0, 1.5, (count, 2))
    obs[:, 2] = rng.uniform(-np.pi, np.pi, count)
    obs[:, 3] = rng.uniform(0.0, 0.6, count)
    obs[:, 4] = rng.uniform(-0.5, 0.5, count)
    return obs.astype(np.float32).astype(np.float64)  # what the env observes


def _zero_error(count: int, seed: int = 1) -> np.ndarray:
    obs = _observations(count, seed)
    obs[:, :3] = 0.0
    return obs


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run with both options, its weights moved off their start."""
    folder = tmp_path_factory.mktemp("feedback")
    config = folder / "tiny.yaml"
    config.write_text(TINY + "feedforward: true\nzero_error_feedback: true\n")
    out = folder / "run"
    train("random", 1024, out, seed=2, config=config, progress=False)
    return out


def test_the_options_reach_the_agent_and_its_record(trained):
    head = json.loads((trained / "policy.json").read_text())
    assert head["feedforward"] is True and head["zero_error"] is True
    assert head["obs_mean"][:3] == [0.0, 0.0, 0.0]  # the errors are not centred
    assert head["obs_mean"][3] != 0.0  # v_r is
    record = json.loads((trained / "train.json").read_text())
    assert record["config"]["feedforward"] is True
    assert record["config"]["zero_error_feedback"] is True


def test_the_loaded_agent_acts_as_the_trained_model(trained):
    """``policy.safetensors`` + ``policy.json`` give SB3's deterministic action."""
    from stable_baselines3 import PPO

    from formation_env.agents.feedback import ZeroErrorPolicy

    policy = load_policy(trained)
    model = PPO.load(trained / "model.zip", device="cpu")
    assert isinstance(model.policy, ZeroErrorPolicy)
    obs = np.concatenate([_observations(2000), _zero_error(50)])
    normalized = policy.head.normalize(obs).astype(np.float32)
    output, _ = model.predict(normalized, deterministic=True)
    expected = policy.head.to_action(np.asarray(output, dtype=np.float64), obs)
    np.testing.assert_array_equal(policy.act(obs), expected)


def test_at_zero_error_the_action_is_the_reference_exactly(trained):
    policy = load_policy(trained)
    assert not np.all(policy.actor.weights[-1].numpy() == 0)
    obs = _zero_error(500)
    np.testing.assert_array_equal(policy.act(obs), obs[:, 3:])
    # and off zero error the network does act
    assert np.abs(policy.act(_observations(500)) - _observations(500)[:, 3:]).max() > 0


def test_the_zero_error_network_is_zero_there_whatever_its_weights():
    """The structure, not training, makes it: random weights, still exactly 0."""
    import torch

    from formation_env.agents.network import ActorNetwork

    generator = torch.Generator().manual_seed(0)
    shapes = [(16, 5), (16, 16), (2, 16)]
    weights = tuple(torch.randn(s, generator=generator) for s in shapes)
    biases = tuple(torch.randn(s[0], generator=generator) for s in shapes[:-1])
    actor = ActorNetwork(weights, biases + (torch.zeros(2),))
    x = torch.randn((100, 5), generator=generator).numpy()
    baseline = x.copy()
    baseline[:, :3] = 0.0
    assert np.all(actor(baseline, baseline.copy()) == 0.0)
    assert np.abs(actor(x, baseline)).max() > 0.01
    assert np.abs(actor(baseline)).max() > 0.01  # a plain MLP is not 0 there


def test_a_tiny_agent_evaluates_on_paper(trained, tmp_path, capsys):
    out = tmp_path / "evaluate"
    code = main(
        [
            "evaluate",
            "--policy",
            str(trained),
            "--scenarios",
            "paper",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    rows = json.loads((out / "summary.json").read_text())
    total = [r for r in rows if r["robot"] == "total"]
    assert len(total) == 1 and np.isfinite(total[0]["J"])


def test_the_onnx_graph_acts_as_the_torch_policy(trained, tmp_path):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    path = tmp_path / "ff.onnx"
    assert main(["export", str(trained), "--onnx", str(path)]) == 0
    torch_policy, onnx_policy = load_policy(trained), load_policy(str(path))
    obs = _observations(5000)
    np.testing.assert_allclose(onnx_policy.act(obs), torch_policy.act(obs), atol=1e-5)
    zero = _zero_error(200)
    np.testing.assert_array_equal(onnx_policy.act(zero), zero[:, 3:].astype(np.float32))


def test_the_uncentred_normalization_scales_the_errors_only():
    from stable_baselines3.common.vec_env import VecNormalize

    from formation_env.agents.feedback import UncentredErrorNormalize
    from formation_env.agents.vec_env import FormationVecEnv

    inner = FormationVecEnv(2, "paper", seed=0)
    plain = VecNormalize(inner, norm_reward=False)
    uncentred = UncentredErrorNormalize(inner, norm_reward=False)
    for venv in (plain, uncentred):
        venv.obs_rms.mean = np.array([0.3, -0.2, 0.1, 0.25, 0.05])
        venv.obs_rms.var = np.array([0.5, 0.4, 0.3, 0.01, 0.02])
    obs = _observations(10).astype(np.float32)
    scale = np.sqrt(plain.obs_rms.var + plain.epsilon)
    np.testing.assert_allclose(
        uncentred.normalize_obs(obs)[:, :3], obs[:, :3] / scale[:3], rtol=1e-6
    )
    np.testing.assert_array_equal(
        uncentred.normalize_obs(obs)[:, 3:], plain.normalize_obs(obs)[:, 3:]
    )
    inner.close()


@pytest.mark.parametrize(
    ("lines", "kind", "match"),
    [
        ("feedforward: true\n", "ppo-residual", "feedforward is for the ppo kind"),
        (
            "feedforward: false\nzero_error_feedback: true\n",
            None,
            "zero_error_feedback needs feedforward",
        ),
        ("feedforward: 1\n", None, "feedforward must be true, false or null"),
        ("zero_error_feedback: yes please\n", None, "zero_error_feedback must be"),
    ],
)
def test_misused_options_are_refused(tmp_path, lines, kind, match):
    path = tmp_path / "bad.yaml"
    path.write_text(TINY + lines)
    with pytest.raises(ValueError, match=match) as error:
        TrainConfig.from_yaml(path, kind=kind)
    assert str(path) in str(error.value)


def test_a_misused_option_stops_formation_train_before_it_writes(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(TINY + "feedforward: true\n")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stopped:
        main(
            ["train", "--algo", "ppo", "--kind", "ppo-residual", "--scenario",
             "random", "--timesteps", "256", "--config", str(path), "--out",
             str(out), "--no-progress"]
        )  # fmt: skip
    assert stopped.value.code == 2
    assert "feedforward is for the ppo kind" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_a_residual_agent_may_zero_its_correction_at_zero_error(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY + "zero_error_feedback: true\n")
    out = tmp_path / "run"
    train(
        "random", 256, out, seed=0, config=config, progress=False, kind="ppo-residual"
    )
    policy = load_policy(out)
    assert policy.head.kind == "ppo-residual" and policy.head.zero_error
    obs = _zero_error(100)
    rhlf = formation_env.rhlf_feedback(obs).action
    np.testing.assert_array_equal(policy.act(obs), rhlf)


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"kind": "ppo-residual", "feedforward": True}, "feedforward is for the ppo"),
        ({"zero_error": True}, "zero_error needs feedforward"),
        (
            {"feedforward": True, "zero_error": True, "obs_mean": (0.1, 0, 0, 0, 0)},
            "must not centre the error entries",
        ),
        ({"feedforward": "yes"}, "feedforward must be true or false"),
    ],
)
def test_a_head_refuses_what_it_cannot_mean(fields, match):
    with pytest.raises(ValueError, match=match):
        PolicyHead(**fields)


def test_a_zero_error_agent_with_an_output_bias_is_refused(trained, tmp_path):
    import shutil

    import torch

    from formation_env.agents.network import ActorNetwork

    copy = tmp_path / "copy"
    shutil.copytree(trained, copy)
    actor = ActorNetwork.load(copy / "policy.safetensors")
    biases = actor.biases[:-1] + (torch.full((2,), 0.01),)
    ActorNetwork(actor.weights, biases).save(copy / "policy.safetensors")
    with pytest.raises(ValueError, match="output layer has a bias"):
        load_policy(copy)


def test_a_checkpoint_finds_the_wrappers_under_a_shaped_reward():
    """The run's state goes back on the wrapper that holds it, not on one above.

    ``RootErrorReward`` over ``ResidualActions`` (a ``feedforward`` run with
    ``error_root_weight``): attribute reads pass through a wrapper, writes do
    not, so ``_chain`` walks the wrappers.
    """
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from formation_env.agents.checkpoints import _chain, restore_run_state, run_state
    from formation_env.agents.residual import ResidualActions
    from formation_env.agents.reward_shaping import RootErrorReward
    from formation_env.agents.vec_env import FormationVecEnv

    formation = FormationVecEnv(2, "paper", seed=0)
    residual = ResidualActions(formation, PolicyHead(feedforward=True))
    venv = VecNormalize(VecMonitor(RootErrorReward(residual, 0.1, 0.1)))
    venv.reset()
    assert _chain(venv)[2:] == (residual, formation)
    state = run_state(venv)
    venv.step(np.zeros((venv.num_envs, 2), dtype=np.float32))
    restore_run_state(venv, state)
    np.testing.assert_array_equal(residual._obs, state["residual_obs"])
    assert "_obs" not in vars(venv.venv.venv)  # nothing left on RootErrorReward
    venv.close()
