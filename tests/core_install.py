"""Checks of the core install: ``pip install formation-env`` from a wheel, no extra.

Run by ``make test-core`` with the python of ``.venv-core``, a venv that holds
the wheel built from this tree and its dependencies only (no matplotlib, no
torch, no pytest). Each check prints its name and ``ok``, or the reason it
failed; the script exits 1 if any failed. Not collected by pytest (it is
not a ``test_*.py`` file): the main venv has every extra.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, render_test

import formation_env
from formation_env.extras import install_hint

CHECKS: list[Callable[[], None]] = []
FORMATION = Path(sys.executable).parent / "formation"
"""The console script of the wheel."""


def check(function: Callable[[], None]) -> Callable[[], None]:
    CHECKS.append(function)
    return function


def formation(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(FORMATION), *argv], capture_output=True, text=True, timeout=600
    )


@check
def the_package_is_the_wheel_and_no_extra_is_installed() -> None:
    assert "site-packages" in Path(formation_env.__file__).parts, formation_env.__file__
    present = [
        name
        for name in ("matplotlib", "torch", "stable_baselines3", "casadi", "ray")
        if importlib.util.find_spec(name) is not None
    ]
    assert not present, f"not a core install: {present} import"


@check
def the_envs_advertise_only_rgb_array() -> None:
    assert formation_env.FormationEnv.metadata["render_modes"] == ["rgb_array"]
    follower = gymnasium.make("formation_env/Follower-v0")
    assert follower.metadata["render_modes"] == ["rgb_array"]


@check
def gymnasium_check_env_with_its_render_check() -> None:
    for render_mode in (None, "rgb_array"):
        env = gymnasium.make("formation_env/Follower-v0", render_mode=render_mode)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        env.close()
        about_render = [str(w.message) for w in caught if "render" in str(w.message)]
        assert not about_render, about_render


@check
def rgb_array_frames_are_drawn_and_change() -> None:
    env = formation_env.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.shape == (480, 480, 3), first.shape
    for _ in range(20):
        env.step({agent: np.array([0.3, 0.0], np.float32) for agent in env.agents})
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)
    assert len(np.unique(later.reshape(-1, 3), axis=0)) > 3  # robots, paths, grid


@check
def pettingzoo_render_test_and_parallel_api_test() -> None:
    render_test(lambda render_mode=None: formation_env.env(
        "paper", render_mode=render_mode, max_cycles=20
    ))
    parallel_api_test(formation_env.parallel_env("paper", max_cycles=50), 60)


@check
def human_mode_says_what_to_install_at_reset() -> None:
    env = formation_env.parallel_env("paper", render_mode="human")
    try:
        env.reset(seed=0)
    except ImportError as error:
        assert 'pip install "formation-env[render]"' in str(error), error
    else:
        raise AssertionError("render_mode='human' reset without matplotlib")


@check
def the_install_hints_are_for_a_wheel() -> None:
    assert install_hint("rl") == 'pip install "formation-env[rl]"', install_hint("rl")


def refused_before_any_work(argv: list[str], needs: str, extra: str) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        done = formation(*argv, "--out", str(out))
        assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
        assert needs in done.stderr, done.stderr[-2000:]
        assert f'pip install "formation-env[{extra}]"' in done.stderr, done.stderr
        assert "Traceback" not in done.stderr, done.stderr
        assert not out.exists(), "the refused command wrote its --out"
    return done.stderr


@check
def train_on_core_is_refused_at_once_with_the_hint() -> None:
    refused_before_any_work(
        ["train", "--kind", "gain-schedule", "--timesteps", "1000"], "torch", "rl"
    )
    refused_before_any_work(["train", "--timesteps", "1000"], "torch", "rl")


@check
def run_names_the_plots_extra_and_no_option_that_would_not_help() -> None:
    argv = ["run", "--policy", "rhlf", "--animation", "none"]
    error = refused_before_any_work(argv, "matplotlib", "plots")
    assert "--animation none" not in error, error


@check
def compare_names_the_plots_extra_before_any_work() -> None:
    argv = ["compare", "--policy", "gain-schedule", "--seeds", "1"]
    refused_before_any_work(argv, "matplotlib", "plots")


@check
def a_shipped_ppo_agent_names_the_rl_extra() -> None:
    refused_before_any_work(["evaluate", "--policy", "ppo"], "torch", "rl")


def evaluates_without_torch(name: str) -> None:
    """The shipped agent ``name`` acts and ``formation evaluate`` runs it, no torch."""
    from formation_env.agents import load_policy

    policy = load_policy(name)
    observation = np.array([[0.5, -0.3, 0.2, 0.3, 0.05]], dtype=np.float32)
    action = np.asarray(policy.act(observation))
    assert action.shape == (1, 2) and np.isfinite(action).all(), action
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["evaluate", "--policy", name, "--seeds", "1"]
        argv += ["--option", "max_cycles=30", "--no-progress", "--out", tmp]
        done = formation(*argv)
        assert done.returncode == 0, done.stderr[-2000:]
        assert name in done.stdout, done.stdout[-2000:]
    assert "torch" not in sys.modules
    assert "casadi" not in sys.modules


@check
def the_shipped_gain_schedule_agent_evaluates_without_torch() -> None:
    evaluates_without_torch("gain-schedule")


@check
def the_shipped_nmpc_distill_agent_evaluates_without_torch_or_casadi() -> None:
    evaluates_without_torch("nmpc-distill")


@check
def a_realism_nmpc_distill_agent_runs_under_noise_and_delay_without_torch() -> None:
    # the layout of agents/config/nmpc-distill-realism.yaml (past inputs, no
    # twist), written with numpy and safetensors only, evaluated under realism
    from formation_env.agents import load_policy
    from formation_env.agents.nmpc_distill import (
        feature_count,
        save_nmpc_distill,
        shapes,
    )

    size = sum(int(np.prod(s)) for s in shapes([16], feature_count(5, False)))
    vector = np.random.default_rng(0).normal(0.0, 0.1, size)
    with tempfile.TemporaryDirectory() as tmp:
        agent = Path(tmp) / "agent"
        save_nmpc_distill(agent, vector, [16], past_inputs=5, twist_features=False)
        policy = load_policy(str(agent))
        action = np.asarray(policy.act(np.array([[0.5, -0.3, 0.2, 0.3, 0.05]])))
        assert action.shape == (1, 2) and np.isfinite(action).all(), action
        argv = ["evaluate", "--policy", str(agent), "--seeds", "1", "--no-progress"]
        argv += ["--option", "pose_noise=0.02", "--option", "delay=3"]
        argv += ["--option", "max_cycles=30", "--out", str(Path(tmp) / "out")]
        done = formation(*argv)
        assert done.returncode == 0, done.stderr[-2000:]
    assert "torch" not in sys.modules
    assert "casadi" not in sys.modules


def main() -> int:
    failed = []
    for function in CHECKS:
        name = function.__name__.replace("_", " ")
        try:
            function()
        except Exception:
            failed.append(name)
            print(f"FAILED {name}\n{traceback.format_exc()}", flush=True)
        else:
            print(f"ok     {name}", flush=True)
    print(f"core install: {len(CHECKS) - len(failed)} of {len(CHECKS)} checks passed")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
