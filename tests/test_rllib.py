"""Ray RLlib: a short local training, its checkpoint behind the policy interface.

Needs the ``rllib`` extra (it pins gymnasium 1.2.x, so ``make test-rllib``
runs this in ``.venv-rllib``); skipped where Ray RLlib is absent.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import ray  # noqa: E402
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402
from ray.rllib.utils.spaces.space_utils import unsquash_action  # noqa: E402

import formation_env  # noqa: E402
from formation_env.agents import rllib  # noqa: E402
from formation_env.agents.rllib import (  # noqa: E402
    RLLIB_POLICY_FILE,
    ActionMap,
    RLlibPolicy,
    RLlibPPOConfig,
    load_rllib_policy,
    train_rllib,
)
from formation_env.cli import main as formation  # noqa: E402
from formation_env.evaluation import episode_metrics, evaluate, run_episode  # noqa: E402

pytestmark = pytest.mark.filterwarnings(
    "ignore::DeprecationWarning",  # Ray's own, at start-up and in RLlib
    "ignore::ResourceWarning",
    "ignore:.*Overriding environment rllib-multi-agent-env:UserWarning",
)

ROOT = Path(__file__).resolve().parent.parent
TINY = RLlibPPOConfig(train_batch_size=200, minibatch_size=100, num_epochs=1)
LOW, HIGH = formation_env.PAPER_LIMITS.low, formation_env.PAPER_LIMITS.high


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray for the module (train_rllib uses it and leaves it running)."""
    started = not ray.is_initialized()
    if started:
        ray.init(
            address="local", num_cpus=2, include_dashboard=False, log_to_driver=False
        )
    yield
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def shared_agent(ray_instance, tmp_path_factory):
    """One iteration of shared-policy PPO on paper, sampling in the driver."""
    out = tmp_path_factory.mktemp("rllib") / "shared"
    result = train_rllib(
        "paper",
        out,
        timesteps=1,  # the first iteration reaches it
        seed=3,
        policies="shared",
        num_env_runners=0,
        ppo=TINY,
        command="formation train --backend rllib (test)",
        log=None,
    )
    return out, result


@pytest.fixture(scope="module")
def per_follower_agent(ray_instance, tmp_path_factory):
    """One iteration with a module per follower and one sampling actor."""
    out = tmp_path_factory.mktemp("rllib") / "per-follower"
    result = train_rllib(
        "paper",
        out,
        iterations=1,
        seed=4,
        policies="per-follower",
        num_env_runners=1,
        ppo=TINY,
        log=None,
    )
    return out, result


def obs_batch(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.normal(scale=0.5, size=(n, 5))
    obs[:, 3] = rng.uniform(0.0, 0.6, n)
    return obs.astype(np.float32)


# -------------------------------------------------------------- training


def test_training_writes_a_described_checkpoint(shared_agent):
    out, result = shared_agent
    assert result.iterations == 1
    assert result.env_steps >= TINY.train_batch_size
    assert result.agent_steps == 2 * result.env_steps  # two followers
    assert len(result.iteration_seconds) == 1
    assert (out / "rllib_checkpoint.json").is_file()  # RLlib's own marker
    assert (out / "learner_group" / "learner" / "rl_module" / "shared").is_dir()
    record = json.loads((out / RLLIB_POLICY_FILE).read_text())
    assert record["format"] == "formation-rllib-policy"
    assert record["policies"] == "shared"
    assert record["policy_mapping"] == {"robot_2": "shared", "robot_3": "shared"}
    assert record["scenario"] == "paper" and record["seed"] == 3
    assert record["command"] == "formation train --backend rllib (test)"
    assert record["iterations"] == 1 and record["ray_version"] == ray.__version__
    assert record["action"]["space_low"] == pytest.approx(LOW)
    lines = (out / rllib.PROGRESS_FILE).read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [1]


def test_per_follower_training_with_an_env_runner(per_follower_agent):
    out, result = per_follower_agent
    assert result.iterations == 1 and result.agent_steps >= 2 * 200
    record = json.loads((out / RLLIB_POLICY_FILE).read_text())
    assert record["policy_mapping"] == {"robot_2": "robot_2", "robot_3": "robot_3"}
    assert record["num_env_runners"] == 1
    for module in ("robot_2", "robot_3"):
        assert (out / record["modules"][module]).is_dir()


def test_refuses_to_overwrite_and_bad_arguments(shared_agent, tmp_path):
    out, _ = shared_agent
    with pytest.raises(FileExistsError, match="already holds"):
        train_rllib("paper", out, iterations=1, ppo=TINY, log=None)
    with pytest.raises(ValueError, match="iterations or timesteps"):
        train_rllib("paper", tmp_path / "a", log=None)
    with pytest.raises(ValueError, match="policies must be one of"):
        train_rllib("paper", tmp_path / "b", iterations=1, policies="each", log=None)
    with pytest.raises(ValueError, match="iterations must be a positive"):
        train_rllib("paper", tmp_path / "c", iterations=0, log=None)
    with pytest.raises(ValueError, match="unknown option"):
        train_rllib("paper", tmp_path / "d", iterations=1, env_options={"x": 1})
    assert not (tmp_path / "d").exists()


# --------------------------------------------------------------- loading


def test_loaded_policy_has_the_section_7_interface(shared_agent):
    out, _ = shared_agent
    policy = load_rllib_policy(out)
    assert isinstance(policy, RLlibPolicy)
    obs = obs_batch(6)
    action = policy.act(obs)
    assert action.shape == (6, 2) and action.dtype == np.float64
    assert np.all(action >= LOW) and np.all(action <= HIGH)
    np.testing.assert_array_equal(policy.act(obs), action)  # deterministic
    assert policy.act(obs.reshape(2, 3, 5)).shape == (2, 3, 2)
    # float32 matmuls may round differently with the batch size
    np.testing.assert_allclose(policy.act(obs[0]), action[0], rtol=1e-5, atol=1e-7)
    as_dict = policy({"robot_3": obs[0], "robot_2": obs[1]})
    assert list(as_dict) == ["robot_3", "robot_2"]
    assert as_dict["robot_2"].dtype == np.float32
    np.testing.assert_allclose(as_dict["robot_3"], action[0], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(as_dict["robot_2"], action[1], rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="shape"):
        policy.act(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        policy.act(np.full(5, np.nan))


def test_loaded_policy_is_the_module_mean_as_rllib_maps_it(shared_agent):
    """forward_inference, the distribution's mean, RLlib's unsquash, then (22)."""
    import torch

    out, _ = shared_agent
    policy = load_rllib_policy(out)
    module = policy.modules["shared"]
    obs = obs_batch(5, seed=1)
    logits = module.forward_inference({"obs": torch.as_tensor(obs)})
    mean = logits["action_dist_inputs"][:, :2].detach().numpy()
    env = formation_env.parallel_env("paper")
    space = env.action_space("robot_2")
    expected = np.clip(unsquash_action(mean, space), LOW, HIGH)
    np.testing.assert_allclose(policy.act(obs), expected, rtol=1e-6, atol=1e-7)


def test_per_follower_policy_uses_each_agents_module(per_follower_agent):
    out, _ = per_follower_agent
    policy = load_rllib_policy(out)
    assert sorted(policy.modules) == ["robot_2", "robot_3"]
    assert policy.agents == ["robot_2", "robot_3"]
    assert policy.default_module == "robot_2"
    obs = obs_batch(2, seed=2)
    as_dict = policy({"robot_3": obs[1], "robot_2": obs[0]})
    # (A, 5) with A = the trained agents: row i is agent i (the harness's order).
    action = policy.act(obs)
    np.testing.assert_allclose(action[0], as_dict["robot_2"], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(action[1], as_dict["robot_3"], rtol=1e-5, atol=1e-7)
    assert policy.act(np.stack([obs, obs])).shape == (2, 2, 2)
    # Any other shape: every row to the first follower's module.
    three = policy.act(np.stack([obs[1], obs[1], obs[1]]))
    solo = policy({"robot_2": obs[1]})["robot_2"]
    np.testing.assert_allclose(three, np.tile(solo, (3, 1)), rtol=1e-5, atol=1e-7)
    assert not np.allclose(as_dict["robot_2"], policy({"robot_3": obs[0]})["robot_3"])


def test_a_bare_rllib_checkpoint_loads_too(shared_agent, tmp_path):
    out, _ = shared_agent
    bare = tmp_path / "bare"
    shutil.copytree(out, bare)
    (bare / RLLIB_POLICY_FILE).unlink()
    obs = obs_batch(4, seed=5)
    np.testing.assert_allclose(
        load_rllib_policy(bare).act(obs), load_rllib_policy(out).act(obs), rtol=1e-6
    )


def test_a_bare_checkpoint_with_a_module_per_follower(per_follower_agent, tmp_path):
    """Modules named like the agents drive them; other names are refused."""
    out, _ = per_follower_agent
    bare = tmp_path / "bare"
    shutil.copytree(out, bare)
    (bare / RLLIB_POLICY_FILE).unlink()
    policy = load_rllib_policy(bare)
    assert policy.mapping == {"robot_2": "robot_2", "robot_3": "robot_3"}
    assert policy.default_module == "robot_2"
    obs = obs_batch(2, seed=6)
    np.testing.assert_allclose(
        policy.act(obs), load_rllib_policy(out).act(obs), rtol=1e-6
    )
    modules = bare / "learner_group" / "learner" / "rl_module"
    (modules / "robot_3").rename(modules / "follower_b")
    with pytest.raises(ValueError, match="which agent uses which is unknown"):
        load_rllib_policy(bare)


def test_env_order_sorts_by_robot_row():
    names = ["robot_10", "shared", "robot_3", "robot_2"]
    assert rllib.env_order(names) == ["robot_2", "robot_3", "robot_10", "shared"]


def test_load_errors(tmp_path, shared_agent):
    with pytest.raises(FileNotFoundError, match="no RLlib agent"):
        load_rllib_policy(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(shared_agent[0], broken)
    (broken / RLLIB_POLICY_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="not a valid RLlib policy file"):
        load_rllib_policy(broken)
    assert rllib.is_rllib_checkpoint(shared_agent[0])
    assert not rllib.is_rllib_checkpoint(tmp_path)


def test_action_map_matches_rllib_and_the_env():
    rng = np.random.default_rng(0)
    outputs = rng.normal(scale=1.5, size=(50, 2))  # also outside [-1, 1]
    env = formation_env.parallel_env("paper")
    space = env.action_space("robot_2")
    expected = np.clip(unsquash_action(outputs, space), LOW, HIGH)
    np.testing.assert_allclose(
        ActionMap.for_space(space.low, space.high)(outputs), expected, rtol=1e-6
    )
    # normalize_actions=True: the env's Box(-1, 1) and its own affine map.
    normalized = formation_env.parallel_env("paper", normalize_actions=True)
    space = normalized.action_space("robot_2")
    mapping = ActionMap.for_space(space.low, space.high)
    assert mapping.env_normalize_actions
    normalized.reset(seed=0)
    for out in outputs[:5]:
        env_action = unsquash_action(out, space).astype(np.float32)
        _, _, _, _, infos = normalized.step(
            {"robot_2": env_action, "robot_3": env_action}
        )
        np.testing.assert_allclose(
            infos["robot_2"]["action_applied"], mapping(out), rtol=1e-6, atol=1e-7
        )
    # Given RLlib's unsquashed action in float64, the env's map bit for bit.
    normalized.reset(seed=0)
    for out in outputs[5:10]:
        env_action = unsquash_action(out, space).astype(np.float64)
        _, _, _, _, infos = normalized.step(
            {"robot_2": env_action, "robot_3": env_action}
        )
        np.testing.assert_array_equal(infos["robot_2"]["action_applied"], mapping(out))


def test_import_without_ray_names_the_extra(monkeypatch):
    code = (
        "import sys, formation_env.agents.rllib;"
        "assert 'ray' not in sys.modules, 'ray imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    monkeypatch.setitem(sys.modules, "ray.rllib", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[rllib\]"'):
        rllib.require_rllib()


# -------------------------------------------- the harness and the wrapper


def test_an_episode_of_paper_through_the_harness(shared_agent):
    out, _ = shared_agent
    policy = load_rllib_policy(out)
    log = run_episode(policy, "paper", seed=0)
    steps = formation_env.parallel_env("paper").scenario.num_steps(0.1)
    assert log.action.shape == (steps, 2, 2)
    assert np.all(log.action_applied >= LOW) and np.all(log.action_applied <= HIGH)
    total = episode_metrics(log)[-1]
    assert total["robot"] == "total" and np.isfinite(total["J"]) and total["J"] > 0
    again = evaluate({"rllib": policy}, ["paper"], [0]).rows
    assert again[-1]["J"] == pytest.approx(total["J"])


def test_formation_evaluate_run_and_compare_take_the_checkpoint(shared_agent, tmp_path):
    out, _ = shared_agent
    with pytest.raises(SystemExit):  # pickles: refused unless trusted
        formation(["evaluate", "--policy", str(out), "--out", str(tmp_path / "n")])
    short = ["--option", "max_cycles=40", "--no-progress", "--trust-pickles"]
    argv = ["evaluate", "--policy", str(out), "rhlf", "--out", str(tmp_path / "e")]
    assert formation(argv + short) == 0
    rows = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert {r["policy"] for r in rows} == {str(out), "rhlf"}
    argv = ["run", "--policy", str(out), "--compare", "rhlf", "--animation", "none"]
    assert formation(argv + ["--out", str(tmp_path / "r")] + short) == 0
    assert (tmp_path / "r" / "comparison.json").is_file()
    argv = ["compare", "--policy", str(out), "--seeds", "1", "--no-progress"]
    assert formation(argv + ["--out", str(tmp_path / "c"), "--trust-pickles"]) == 0
    assert str(out) in (tmp_path / "c" / "comparison.md").read_text()


def test_formation_train_backend_rllib(ray_instance, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["train", "--backend", "rllib", "--scenario", "paper", "--out", str(out)]
    argv += ["--iterations", "1", "--train-batch-size", "200", "--seed", "5"]
    assert formation(argv + ["--policies", "per-follower", "--no-progress"]) == 0
    closing = capsys.readouterr().out.strip().splitlines()[-1]
    assert closing.startswith("trained 1 iterations")
    assert f"formation evaluate --policy {out.resolve()} --trust-pickles" in closing
    record = json.loads((out / RLLIB_POLICY_FILE).read_text())
    assert record["command"].startswith("formation train --backend rllib")
    assert record["seed"] == 5 and record["policies"] == "per-follower"
    assert record["ppo"]["train_batch_size"] == 200
    assert sorted(load_rllib_policy(out).modules) == ["robot_2", "robot_3"]
    with pytest.raises(SystemExit):  # a usage error: no budget
        formation(["train", "--backend", "rllib", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit):  # SB3's --resume is not RLlib's
        formation(
            ["train", "--backend", "rllib", "--iterations", "1", "--resume"]
            + ["--out", str(tmp_path / "y")]
        )
    err = capsys.readouterr().err
    assert "--iterations or --timesteps" in err and "for --backend sb3 only" in err


def test_rllib_wrapper_as_it_is_renders_and_runs_an_episode(shared_agent):
    out, _ = shared_agent
    policy = load_rllib_policy(out)
    env = ParallelPettingZooEnv(
        formation_env.parallel_env("paper", render_mode="rgb_array", max_cycles=25)
    )
    obs, infos = env.reset(seed=0)
    assert sorted(obs) == ["robot_2", "robot_3"] and set(infos) == set(obs)
    steps, total = 0, 0.0
    while True:
        # The wrapper's own agent order, whatever it is: the env reads by name.
        actions = {a: policy({a: obs[a]})[a] for a in env.agents}
        obs, rewards, terminateds, truncateds, _ = env.step(actions)
        steps += 1
        total += sum(rewards.values())
        if truncateds["__all__"] or terminateds["__all__"]:
            break
    assert steps == 25 and truncateds["__all__"] and not terminateds["__all__"]
    assert total < 0
    frame = env.render()  # calls the env's render(self.render_mode) (None)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    env.close()


def test_action_order_does_not_matter():
    """RLlib sends action dicts in its own order; the env reads them by name."""
    first = formation_env.parallel_env("paper")
    second = formation_env.parallel_env("paper")
    first.reset(seed=0)
    second.reset(seed=0)
    a2, a3 = np.array([0.3, 0.1], np.float32), np.array([0.2, -0.2], np.float32)
    one = first.step({"robot_2": a2, "robot_3": a3})
    two = second.step({"robot_3": a3, "robot_2": a2})
    for agent in ("robot_2", "robot_3"):
        np.testing.assert_array_equal(one[0][agent], two[0][agent])
        assert one[1][agent] == two[1][agent]
