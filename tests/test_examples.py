"""The client examples of examples/ that the main venv can run, on tiny budgets.

skrl and SuperSuit + SB3 run here (the ``skrl`` and ``supersuit`` extras),
at the budgets of docs/rl_clients.md, to the J recorded there, and the
CleanRL-style PPO on the vector env (torch);
BenchMARL, AgileRL and Tianshou pin versions the main venv cannot hold and
run by ``make example-<client>`` in venvs of their own (docs/rl_clients.md).
Also: the examples' J is the evaluation harness's J, and the time-limit
flag that ``formation_env.time_limit_info`` adds reaches SB3 through
SuperSuit (and is missing without it).
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import formation_env
from formation_env.evaluation import episode_metrics, resolve_policy, run_episode
from formation_env.time_limit_info import TIME_LIMIT_KEY, TimeLimitInfo

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
sys.path.insert(0, str(EXAMPLES.parent / "scripts"))

import common  # noqa: E402


def run_example(script: str, *args: str) -> dict:
    """Run an example; its ``RESULT`` line, parsed."""
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert len(lines) == 1, done.stdout[-3000:]
    return json.loads(lines[0].removeprefix("RESULT "))


def check_result(result: dict, timesteps: int) -> None:
    assert result["timesteps"] == timesteps
    assert set(result["J"]) == {"robot_2", "robot_3"}
    costs = np.array(list(result["J"].values()))
    assert np.all(np.isfinite(costs)) and np.all(costs > 0)
    assert result["J_total"] == pytest.approx(costs.sum(), abs=1e-3)
    assert result["train_seconds"] >= 0


def test_follower_costs_is_the_harness_j():
    # J from the rewards the env returns against J the harness computes from
    # the logged errors (episode_metrics): two independent sums of (9).
    policy = resolve_policy("kanayama")

    def actor(observations):
        stacked = np.stack(list(observations.values())).astype(np.float64)
        return dict(zip(observations, policy.act(stacked), strict=True))

    costs = common.follower_costs(actor, normalize_actions=False)
    rows = episode_metrics(run_episode(policy, "paper", 0))
    harness = {row["robot"]: row["J"] for row in rows if row["robot"] != "total"}
    assert costs.keys() == harness.keys()
    for agent, cost in costs.items():
        assert cost == pytest.approx(harness[agent], rel=1e-9)


RESULTS = json.loads((EXAMPLES / "results.json").read_text())
"""The seeded runs behind docs/rl_clients.md (scripts/rl_client_numbers.py)."""

J_REL_TOLERANCE = 1e-3
"""How close a rerun's J must be to the recorded one. On the machine that
recorded them the runs give the same J to the last digit printed (every
generator is seeded, torch runs on one thread); another CPU's float32
kernels (torch's vectorized ones, MKL's code path) move the weights in
their last bits, and the tiny budgets' few gradient steps carry that into
J: measured under tests/golden/emulation.py's kernels, see
docs/rl_clients.md."""


def recorded(key: str) -> dict:
    return RESULTS["runs"][key]["tiny"]


def check_reproduces(result: dict, record: dict) -> None:
    check_result(result, record["timesteps"])
    assert result["J"].keys() == record["J"].keys()
    for agent, cost in record["J"].items():
        assert result["J"][agent] == pytest.approx(cost, rel=J_REL_TOLERANCE)


@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_skrl_example_reproduces_the_docs(algorithm):
    pytest.importorskip("skrl")
    record = recorded(f"skrl-{algorithm}")
    result = run_example(
        "skrl_ippo_mappo.py",
        "--algorithm",
        algorithm,
        "--timesteps",
        str(record["timesteps"]),
    )
    assert result["client"] == "skrl" and result["algorithm"] == algorithm.upper()
    check_reproduces(result, record)


def test_supersuit_example_reproduces_the_docs():
    pytest.importorskip("supersuit")
    record = recorded("supersuit")
    result = run_example("supersuit_sb3.py", "--timesteps", str(record["timesteps"]))
    check_reproduces(result, record)


def test_the_docs_table_is_the_recorded_runs():
    numbers = importlib.import_module("rl_client_numbers")
    text = (EXAMPLES.parent / "docs" / "rl_clients.md").read_text()
    block = text[
        text.index(numbers.START) + len(numbers.START) : text.index(numbers.END)
    ]
    assert block.strip() == numbers.render(RESULTS).strip()
    assert set(RESULTS["runs"]) == {run.key for run in numbers.RUNS}
    for run in numbers.RUNS:
        record = RESULTS["runs"][run.key]
        assert record["tiny"]["timesteps"] == run.tiny  # the example's default
        assert record["tiny"]["seed"] == numbers.SEED


def test_cleanrl_style_example_trains_on_the_next_step_vector_env():
    pytest.importorskip("torch")
    result = run_example(
        "cleanrl_ppo_vector.py",
        "--total-timesteps", "512", "--num-envs", "4", "--num-steps", "64",
    )  # fmt: skip
    assert result["timesteps"] == 512 and result["train_scenario"] == "random"
    for key in ("J_total_before", "J_total", "J_total_rhlf"):
        assert np.isfinite(result[key]) and result[key] > 0
    rhlf = sum(common.rhlf_costs().values())
    assert result["J_total_rhlf"] == pytest.approx(rhlf, abs=1e-4)


def test_examples_refuse_a_bad_budget():
    pytest.importorskip("supersuit")  # the example imports it (not in every venv)
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / "supersuit_sb3.py"), "--timesteps", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "--timesteps must be a positive integer, got 0" in done.stderr


def supersuit_episode_end_infos(wrap: bool) -> list[dict]:
    """SB3 infos at the first episode end of SuperSuit's SB3 VecEnv."""
    supersuit = pytest.importorskip("supersuit")
    env = formation_env.parallel_env("paper", normalize_actions=True, max_cycles=3)
    vec = supersuit.pettingzoo_env_to_vec_env_v1(TimeLimitInfo(env) if wrap else env)
    vec = supersuit.concat_vec_envs_v1(vec, 2, base_class="stable_baselines3")
    vec.reset()
    for _ in range(3):
        vec.step_async(np.zeros((vec.num_envs, 2), dtype=np.float32))
        _, _, dones, infos = vec.step_wait()
    assert dones.all()  # every slot's episode ends by truncation at step 3
    return infos


def test_time_limit_info_reaches_sb3_through_supersuit():
    infos = supersuit_episode_end_infos(wrap=True)
    # SB3's PPO bootstraps a slot exactly when both keys are there (its
    # collect_rollouts reads terminal_observation and TimeLimit.truncated).
    for info in infos:
        assert info[TIME_LIMIT_KEY] is True
        assert info["terminal_observation"].shape == (5,)
    without = supersuit_episode_end_infos(wrap=False)
    assert all(TIME_LIMIT_KEY not in info for info in without)


def test_time_limit_info_is_true_at_the_end_only_and_keeps_the_env():
    env = TimeLimitInfo(formation_env.parallel_env("paper", max_cycles=2))
    plain = formation_env.parallel_env("paper", max_cycles=2)
    observations, infos = env.reset(seed=0)
    expected, _ = plain.reset(seed=0)
    # not at reset: SuperSuit merges the next episode's reset infos over the
    # last step's, so a key there would reach SB3 as False
    assert all(TIME_LIMIT_KEY not in info for info in infos.values())
    actions = {agent: np.array([0.3, 0.1]) for agent in env.agents}
    for step in range(2):
        observations, rewards, _, truncations, infos = env.step(actions)
        expected, expected_rewards, _, _, _ = plain.step(actions)
        assert rewards == expected_rewards
        for agent in observations:
            np.testing.assert_array_equal(observations[agent], expected[agent])
            assert infos[agent][TIME_LIMIT_KEY] is (step == 1) is truncations[agent]
