"""Deployment: a trained follower exported as ONNX and run with onnxruntime."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.onnx_policy import OnnxPolicy, export_onnx  # noqa: E402
from formation_env.cli import main  # noqa: E402


def _observations(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = np.empty((count, 5))
    obs[:, :2] = rng.normal(0.0, 1.5, (count, 2))  # beyond the clip of the normalizer
    obs[:, 2] = rng.uniform(-np.pi, np.pi, count)
    obs[:, 3] = rng.uniform(0.0, 0.6, count)
    obs[:, 4] = rng.uniform(-0.5, 0.5, count)
    return obs


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = tmp_path_factory.mktemp("onnx") / "ppo.onnx"
    assert main(["export", "ppo", "--onnx", str(path)]) == 0
    return path


def test_onnx_actions_equal_the_torch_policys(exported):
    torch_policy, onnx_policy = load_policy("ppo"), load_policy(str(exported))
    assert isinstance(onnx_policy, OnnxPolicy)
    obs = _observations(10_000)
    np.testing.assert_allclose(onnx_policy.act(obs), torch_policy.act(obs), atol=1e-5)
    # inside (22) up to float32's rounding of the limits (the env's action Box)
    assert np.all(onnx_policy.act(obs) <= np.float32([0.6, 0.5]))
    assert np.all(onnx_policy.act(obs) >= np.float32([-0.5, -0.5]))


def test_the_onnx_policy_runs_an_episode_like_the_torch_one(exported):
    import formation_env

    costs = []
    for policy in (load_policy("ppo"), load_policy(str(exported))):
        env = formation_env.parallel_env("paper")
        observations, _ = env.reset(seed=0)
        cost = 0.0
        while env.agents:
            observations, rewards, *_ = env.step(policy(observations))
            cost -= sum(rewards.values())
        costs.append(cost)
    assert costs[1] == pytest.approx(costs[0], rel=1e-3)


def test_inference_needs_no_torch(exported):
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "sys.modules['stable_baselines3'] = None\n"
        "import numpy as np\n"
        "from agents import load_policy\n"
        f"policy = load_policy({str(exported)!r})\n"
        "print(policy.act(np.zeros((2, 5))).shape)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert done.stdout.strip() == "(2, 2)"


def test_residual_agents_and_bad_files_are_refused(tmp_path, exported):
    with pytest.raises(ValueError, match="only ppo agents can be exported"):
        export_onnx(load_policy("ppo-residual"), tmp_path / "r.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="is an ONNX policy|not a valid ONNX model"):
        load_policy(str(bad))
    with pytest.raises(FileNotFoundError, match="no ONNX policy"):
        OnnxPolicy(tmp_path / "missing.onnx")
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 5\)"):
        load_policy(str(exported)).act(np.zeros((2, 4)))
    with pytest.raises(SystemExit):
        main(["export", "ppo", "--onnx", str(tmp_path / "x.txt")])
