"""``history: K``: a ppo follower that remembers its last observations and commands.

The recipe key (``formation_env.agents.history``): the features the training
VecEnv gives the network are those the deployed policy builds on the same
episode (through auto-resets and the harness's ``reset``); at zero error in
steady state the action is the reference's velocities exactly; ``reset``
forgets; rows that change mid-episode, a bad ``K`` and an ONNX export are
refused; ``K = 0`` writes the files of a memoryless agent as before.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.history import (  # noqa: E402
    History,
    feature_dim,
    uncentred_entries,
)
from formation_env.agents.policy import PolicyHead, TrainedPolicy  # noqa: E402
from formation_env.agents.training import (  # noqa: E402
    TrainConfig,
    make_vec_env,
    train,
)
from formation_env.evaluation import run_episode  # noqa: E402

TINY = (
    "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\n"
    "checkpoint_every: 256\nprefetch: false\n"
)
REALISM = {"pose_noise": 0.02, "delay": 3, "actuator_noise": 0.02}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run with ``history: 3``, its weights moved off their start."""
    folder = tmp_path_factory.mktemp("history")
    config = folder / "tiny.yaml"
    config.write_text(TINY + "history: 3\n")
    out = folder / "run"
    train("random", 1024, out, seed=3, config=config, progress=False)
    return out


def _output(policy: TrainedPolicy, features: np.ndarray) -> np.ndarray:
    """The network's output on features, as ``TrainedPolicy.act`` computes it."""
    normalized = policy.head.normalize(features).astype(np.float32)
    baseline = normalized.copy()
    baseline[:, uncentred_entries(policy.head.history)] = 0.0
    return np.asarray(policy.actor(normalized, baseline), dtype=np.float64)


def _random_actor(history: int, seed: int = 0):
    import torch

    from formation_env.agents.network import ActorNetwork

    generator = torch.Generator().manual_seed(seed)
    shapes = [(16, feature_dim(history)), (16, 16), (2, 16)]
    weights = tuple(torch.randn(s, generator=generator) for s in shapes)
    biases = tuple(torch.randn(s[0], generator=generator) for s in shapes[:-1])
    return ActorNetwork(weights, biases + (torch.zeros(2),))


def _random_head(history: int, seed: int = 0) -> PolicyHead:
    rng = np.random.default_rng(seed)
    dim = feature_dim(history)
    mean = rng.normal(0.0, 0.2, dim)
    mean[uncentred_entries(history)] = 0.0
    return PolicyHead(
        feedforward=True,
        zero_error=True,
        history=history,
        obs_mean=tuple(mean.tolist()),
        obs_var=tuple(rng.uniform(0.01, 1.0, dim).tolist()),
    )


def _observations(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = np.empty((count, 5))
    obs[:, :2] = rng.normal(0.0, 0.5, (count, 2))
    obs[:, 2] = rng.uniform(-1.0, 1.0, count)
    obs[:, 3] = rng.uniform(0.0, 0.6, count)
    obs[:, 4] = rng.uniform(-0.5, 0.5, count)
    return obs.astype(np.float32).astype(np.float64)


def test_the_key_reaches_the_agent_and_its_record(trained):
    head = json.loads((trained / "policy.json").read_text())
    assert head["history"] == 3 and len(head["obs_mean"]) == feature_dim(3) == 26
    mask = uncentred_entries(3)
    assert all(m == 0.0 for m, off in zip(head["obs_mean"], mask, strict=True) if off)
    assert head["obs_mean"][3] != 0.0  # v_r is centred
    record = json.loads((trained / "train.json").read_text())
    assert record["config"]["history"] == 3
    policy = load_policy(trained)
    assert policy.head.history == 3 and policy.actor.input_dim == 26


def test_the_loaded_agent_acts_as_the_trained_model(trained):
    """``policy.safetensors`` gives SB3's deterministic action on the features."""
    from stable_baselines3 import PPO

    from formation_env.agents.feedback import ZeroErrorPolicy

    policy = load_policy(trained)
    model = PPO.load(trained / "model.zip", device="cpu")
    assert isinstance(model.policy, ZeroErrorPolicy)
    memory = History(3)
    for step, obs in enumerate(_observations(40).reshape(20, 2, 5)):
        if step == 0:
            memory.start(obs)
        features = memory.features(obs)
        output, _ = model.predict(
            policy.head.normalize(features).astype(np.float32), deterministic=True
        )
        expected = policy.head.to_action(np.asarray(output, dtype=np.float64), obs)
        np.testing.assert_array_equal(policy.act(obs), expected)
        memory.push(obs, expected)


def test_training_features_are_the_deployed_policys(trained):
    """On the same episodes (auto-reset included) the two build the same input.

    The training VecEnv of the recipe (``make_vec_env``: the history over the
    reference fed forward) is driven with the deployed policy's output; at
    every step its observation is the policy's features, and at an episode's
    end its ``terminal_observation`` too. The harness (``run_episode``, which
    calls ``reset``) then makes the first episode's commands again (to float32
    rounding: training steps the env on float32 actions).
    """
    policy = load_policy(trained)
    cfg = TrainConfig(num_formations=1, prefetch=False, history=3)
    options = {**REALISM, "max_cycles": 12}
    venv = make_vec_env("random", cfg, seed=7, scenario_options=options)
    try:
        features = venv.reset()
        policy.reset()
        commands: list[list[np.ndarray]] = [[]]
        ends = 0
        for _ in range(30):
            raw = features[:, :5]
            np.testing.assert_array_equal(policy.features(raw), features)
            output = _output(policy, features)
            action = policy.act(raw)
            np.testing.assert_array_equal(action, policy.head.to_action(output, raw))
            commands[-1].append(action)
            venv.step_async(output.astype(np.float32))
            features, _, dones, infos = venv.step_wait()
            if dones.all():
                final = np.stack([info["terminal_observation"] for info in infos])
                np.testing.assert_array_equal(policy.features(final[:, :5]), final)
                policy.reset()
                commands.append([])
                ends += 1
            else:
                assert not dones.any()
        assert ends == 2
    finally:
        venv.close()
    # the harness's env takes the commands in float64, training's in float32
    log = run_episode(policy, "random", 7, options)
    np.testing.assert_allclose(log.action, np.stack(commands[0]), rtol=0, atol=1e-6)


def test_at_zero_error_in_steady_state_the_action_is_the_reference_exactly():
    """The structure makes it, whatever the weights and the normalization."""
    policy = TrainedPolicy(_random_actor(4), _random_head(4))
    obs = _observations(50)
    obs[:, :3] = 0.0
    for _ in range(6):
        np.testing.assert_array_equal(policy.act(obs), obs[:, 3:])
    # off steady state (an error now, or in the history) the network acts
    off = obs.copy()
    off[:, 0] = 0.3
    assert np.abs(policy.act(off) - off[:, 3:]).max() > 1e-3
    assert np.abs(policy.act(obs) - obs[:, 3:]).max() > 1e-3


def test_reset_forgets_the_history():
    def make() -> TrainedPolicy:
        return TrainedPolicy(_random_actor(2, seed=1), _random_head(2, seed=1))

    policy = make()
    first, second = _observations(6, seed=2), _observations(2, seed=3)
    for obs in first.reshape(3, 2, 5):
        policy.act(obs)
    carried = policy.act(second)
    assert not np.array_equal(carried, make().act(second))  # it remembered
    policy.reset()
    np.testing.assert_array_equal(policy.act(second), make().act(second))


def test_the_episode_start_is_the_first_observation_held():
    """At the start the history is the first observation and a feedback of 0."""
    memory = History(2)
    obs = _observations(3)
    memory.start(obs)
    features = memory.features(obs)
    np.testing.assert_array_equal(features[:, :15], np.tile(obs, 3))
    np.testing.assert_array_equal(features[:, 15:], 0.0)
    action = obs[:, 3:] + 0.1
    memory.push(obs, action)
    later = _observations(3, seed=5)
    features = memory.features(later)
    np.testing.assert_array_equal(features[:, 5:10], obs)
    np.testing.assert_allclose(features[:, 15:17], 0.1)
    np.testing.assert_array_equal(features[:, 17:], 0.0)


def test_other_rows_mid_episode_are_refused():
    policy = TrainedPolicy(_random_actor(2), _random_head(2))
    policy.act(_observations(2))
    with pytest.raises(ValueError, match="its episode has 2"):
        policy.act(_observations(3))
    policy.reset()
    policy.act(_observations(3))  # a new episode may have other rows
    policy.reset()
    obs = _observations(2)
    policy({"follower_0": obs[0], "follower_1": obs[1]})
    with pytest.raises(ValueError, match="its episode has"):
        policy({"follower_1": obs[1], "follower_0": obs[0]})


@pytest.mark.parametrize("value", ["-1", "17", "1.5", "true", "two"])
def test_a_bad_history_is_refused(tmp_path, value):
    path = tmp_path / "bad.yaml"
    path.write_text(TINY + f"history: {value}\n")
    with pytest.raises(ValueError, match="config history must be an integer from 0"):
        TrainConfig.from_yaml(path)


def test_history_is_for_the_ppo_kind_only(tmp_path):
    path = tmp_path / "residual.yaml"
    path.write_text(TINY + "history: 2\n")
    with pytest.raises(ValueError, match="history is for the ppo kind only"):
        TrainConfig.from_yaml(path, kind="ppo-residual")
    with pytest.raises(ValueError, match="must have 19 entries"):
        PolicyHead(history=2)
    with pytest.raises(ValueError, match="takes 12 inputs"):
        TrainedPolicy(_random_actor(1), _random_head(2))


def test_a_history_agent_does_not_export_yet(trained, tmp_path):
    pytest.importorskip("onnx")
    from formation_env.agents.onnx_policy import export_onnx

    with pytest.raises(ValueError, match="does not export to ONNX yet"):
        export_onnx(load_policy(trained), tmp_path / "h.onnx")
    assert not (tmp_path / "h.onnx").exists()


def test_no_history_writes_a_memoryless_agent_as_before(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY)
    out = tmp_path / "run"
    train("random", 256, out, seed=0, config=config, progress=False)
    assert "history" not in json.loads((out / "policy.json").read_text())
    record = json.loads((out / "train.json").read_text())
    assert "history" not in record["config"]
    policy = load_policy(out)
    assert policy.memory is None and policy.actor.input_dim == 5


def test_a_resumed_history_run_ends_in_the_uninterrupted_ones_model(tmp_path):
    from formation_env.agents.network import ActorNetwork

    config = tmp_path / "tiny.yaml"
    config.write_text(TINY.replace("checkpoint_every: 256", "checkpoint_every: 1"))
    config.write_text(config.read_text() + "history: 2\n")
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    train("random", 768, straight, seed=4, config=config, progress=False)
    train("random", 512, killed, seed=4, config=config, progress=False)
    train(
        "random",
        768,
        killed,
        seed=4,
        config=config,
        resume=True,
        trust_pickles=True,
        progress=False,
    )
    a = ActorNetwork.load(straight / "policy.safetensors")
    b = ActorNetwork.load(killed / "policy.safetensors")
    for x, y in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        assert bool((x == y).all())
