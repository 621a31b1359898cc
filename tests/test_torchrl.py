"""TorchRL over the env as it is: specs, rollouts, and the MAPPO example of the docs."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import formation_env  # noqa: E402
from formation_env import baselines  # noqa: E402
from formation_env.evaluation import episode_metrics, run_episode  # noqa: E402
from formation_env.policy import as_policy  # noqa: E402

pytestmark = pytest.mark.filterwarnings(
    # TorchRL warns that it was tested with another PettingZoo version.
    "ignore:PettingZoo in TorchRL is tested:UserWarning",
    # TorchRL 0.15's own weight updaters, made when the collector is built.
    "ignore:Creating .* which inherits from WeightUpdaterBase:DeprecationWarning",
)

DOCS = Path(__file__).resolve().parents[1] / "docs" / "rl_clients.md"
MARKER = "<!-- tests/test_torchrl.py runs the next python block -->"


def wrap(scenario: str = "paper", **options) -> PettingZooWrapper:
    return PettingZooWrapper(
        formation_env.parallel_env(scenario, **options),
        use_mask=False,
        categorical_actions=False,
        return_state=True,
        done_on_any=False,
    )


@pytest.mark.parametrize(
    ("scenario", "options", "agents"),
    [
        ("paper", {}, ["robot_2", "robot_3"]),
        (
            "random",
            {"n_robots": 4, "leader": "agent"},
            ["robot_1", "robot_2", "robot_3", "robot_4"],
        ),
    ],
)
def test_check_env_specs(scenario, options, agents):
    env = wrap(scenario, **options)
    env.set_seed(0)
    check_env_specs(env)
    assert env.group_map == {"robot": agents}
    n = len(agents)
    assert env.full_action_spec["robot", "action"].shape == (n, 2)
    assert env.full_observation_spec["robot", "observation"].shape == (n, 5)
    n_robots = options.get("n_robots", 3)
    assert env.full_observation_spec["state"].shape == (8 * n_robots,)
    env.close()


def rhlf_module() -> TensorDictModule:
    policy = baselines.RHLFPolicy()

    def act(obs: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(policy.act(obs.numpy()), dtype=torch.float32)

    return TensorDictModule(
        act, in_keys=[("robot", "observation")], out_keys=[("robot", "action")]
    )


def test_rollout_20_steps_matches_the_env():
    env = wrap("paper")
    td = env.reset(seed=0)
    rollout = env.rollout(20, rhlf_module(), auto_reset=False, tensordict=td)
    assert rollout.batch_size == (20,)
    obs = rollout["robot", "observation"]
    assert obs.shape == (20, 2, 5) and obs.dtype == torch.float32
    reward = rollout["next", "robot", "reward"]
    assert reward.shape == (20, 2, 1)
    assert not rollout["next", "done"].any()
    assert rollout["next", "state"].shape == (20, 24)

    # The same 20 steps on the env itself: the same observations and rewards.
    direct = formation_env.parallel_env("paper")
    observations, _ = direct.reset(seed=0)
    policy = baselines.RHLFPolicy()
    rewards, seen = [], []
    for _ in range(20):
        seen.append(np.stack([observations[a] for a in direct.agents]))
        observations, r, _, _, _ = direct.step(policy(observations))
        rewards.append([r[a] for a in ("robot_2", "robot_3")])
    np.testing.assert_array_equal(obs.numpy(), np.stack(seen))
    np.testing.assert_allclose(
        reward.numpy()[..., 0], np.array(rewards), rtol=1e-6, atol=1e-12
    )
    np.testing.assert_allclose(
        rollout["next", "state"][-1].numpy(), direct.state(), rtol=1e-6
    )


def test_rollout_ends_by_truncation():
    env = wrap("paper", max_cycles=20)
    td = env.reset(seed=0)
    rollout = env.rollout(50, rhlf_module(), auto_reset=False, tensordict=td)
    assert rollout.batch_size == (20,)
    assert rollout["next", "truncated"][-1].all()
    assert rollout["next", "robot", "truncated"][-1].all()
    assert not rollout["next", "robot", "terminated"].any()
    assert not rollout["next", "done"][:-1].any()


def test_rollout_random_policy_agent_leader():
    env = wrap("random", n_robots=4, leader="agent")
    env.set_seed(1)
    rollout = env.rollout(20)  # TorchRL's random policy, inside the action spec
    assert rollout["robot", "action"].shape == (20, 4, 2)
    assert torch.isfinite(rollout["next", "robot", "reward"]).all()
    assert (rollout["next", "robot", "reward"] <= 0).all()


def docs_blocks() -> list[str]:
    text = DOCS.read_text()
    blocks = re.findall(re.escape(MARKER) + r"\s*```python\n(.*?)```", text, re.S)
    assert blocks, f"no python block after {MARKER!r} in {DOCS}"
    return blocks


def test_mappo_example_of_the_docs_runs(capsys):
    training, evaluation = docs_blocks()
    namespace: dict = {"__name__": "rl_clients_example"}
    exec(compile(training, str(DOCS), "exec"), namespace)
    printed = capsys.readouterr().out
    assert printed.count("mean reward per follower step") == 2
    loss = namespace["loss"]
    assert all(torch.isfinite(p).all() for p in loss.parameters())
    assert all(p.grad is not None for p in namespace["actor_net"].parameters())

    # The docs' adapter puts the trained actor behind the section 7 interface.
    exec(compile(evaluation, str(DOCS), "exec"), namespace)
    policy = as_policy(namespace["TorchRLPolicy"]())
    action = policy.act(np.zeros((3, 2, 5)))
    assert action.shape == (3, 2, 2)
    low, high = formation_env.PAPER_LIMITS.low, formation_env.PAPER_LIMITS.high
    assert np.all(action >= low) and np.all(action <= high)
    log = run_episode(policy, "paper", 0, {"max_cycles": 30})
    total = episode_metrics(log)[-1]
    assert total["robot"] == "total" and np.isfinite(total["J"])
    assert log.action.shape == (30, 2, 2)
