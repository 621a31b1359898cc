"""PPO: SB3 training env-steps/s on ``FormationVecEnv`` and the env's share of it.

The training set-up of ``agents/config/random.yaml`` (``prefetch``: the
next episodes drawn in a worker process): a run of 16 rollouts from the
first reset (its share printed too), then ``repeats`` times a timed and a
profiled run of 16 rollouts (5 episodes of every formation, so that the
auto-resets count as in a long run); the share by cProfile and by a timer,
and the worker's CPU time.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import resource
import time
from typing import Any

from .measuring import Figure, NotMeasured, Run, line, reason_of, say

SECTION = "ppo"


def ppo_figures(formations: int, timesteps: int, repeats: int) -> dict[str, Any]:
    """PPO on ``FormationVecEnv``: env-steps/s, and the env's share of wall time.

    One run from the first reset, then ``repeats`` times a timed run and a
    profiled run, as a long training run goes on.

    Raises:
        NotMeasured: stable-baselines3 / torch / ``formation_env.agents.vec_env``
        missing.
    """
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from formation_env.agents.vec_env import FormationVecEnv
    except ImportError as error:
        raise NotMeasured(
            f"{reason_of(error)} (the rl extra: stable-baselines3, torch)"
        ) from error
    torch.set_num_threads(1)

    class TimedVecEnv(FormationVecEnv):
        env_seconds = 0.0

        def step_wait(self):
            start = time.perf_counter()
            out = super().step_wait()
            TimedVecEnv.env_seconds += time.perf_counter() - start
            return out

        def reset(self):
            start = time.perf_counter()
            out = super().reset()
            TimedVecEnv.env_seconds += time.perf_counter() - start
            return out

    options = {"n_robots": 3, "initial_noise": (1.0, 1.2)}

    def model(venv: FormationVecEnv) -> Any:
        # agents/config/random.yaml: VecNormalize(VecMonitor(env)), n_steps 128,
        # batch 2048, 5 epochs, a 64x64 MLP.
        wrapped = VecNormalize(VecMonitor(venv), gamma=0.99)
        return PPO(
            "MlpPolicy",
            wrapped,
            n_steps=128,
            batch_size=2048,
            n_epochs=5,
            learning_rate=3e-4,
            policy_kwargs={"net_arch": [64, 64], "log_std_init": -1.0},
            seed=0,
            device="cpu",
            verbose=0,
        )

    # The training set-up: prefetch on (agents/config/random.yaml), so the
    # next episodes are drawn by a worker process on the other core.
    children_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    venv = TimedVecEnv(formations, "random", options, seed=0, prefetch=True)
    ppo = model(venv)
    # From the first reset: the start-up (first episodes drawn in place, the
    # worker starting) included.
    TimedVecEnv.env_seconds = 0.0
    start = time.perf_counter()
    ppo.learn(timesteps)
    start_share = TimedVecEnv.env_seconds / (time.perf_counter() - start)
    rates, timer_shares, profile_shares = Figure(), Figure(), Figure()
    for _ in range(repeats):
        # Then the same run goes on, as a long training run does: timed, then
        # profiled.
        TimedVecEnv.env_seconds = 0.0
        start = time.perf_counter()
        ppo.learn(timesteps, reset_num_timesteps=False)
        wall = time.perf_counter() - start
        rates.values.append(timesteps / wall)
        timer_shares.values.append(TimedVecEnv.env_seconds / wall)
        profiler = cProfile.Profile()
        profiler.enable()
        ppo.learn(timesteps, reset_num_timesteps=False)
        profiler.disable()
        stats = pstats.Stats(profiler)
        raw = stats.stats  # type: ignore[attr-defined]
        total = max(v[3] for v in raw.values())
        # FormationVecEnv.step_wait and .reset (agents/vec_env.py), cumulative.
        env_time = sum(
            v[3]
            for (filename, _, name), v in raw.items()
            if filename.endswith(os.path.join("agents", "vec_env.py"))
            and name in ("step_wait", "reset")
        )
        profile_shares.values.append(env_time / total)
    venv.close()  # joins the worker, so its CPU time is counted below
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker = (children.ru_utime + children.ru_stime) - (
        children_before.ru_utime + children_before.ru_stime
    )
    return {
        "rate": rates,
        "timer_share": timer_shares,
        "profile_share": profile_shares,
        "start_share": start_share,
        "worker_seconds": worker,
        "runs": 1 + 2 * repeats,
    }


def run(state: Run) -> None:
    """Measure and print the section; records ``ppo_rate`` and ``ppo_share``."""
    formations = 32
    # One rollout is 128 steps of 64 slots; an episode of 'random' is 400
    # steps: 16 rollouts hold 5 episodes of every formation (8 in --quick:
    # 2.5). A run from the first reset, then K times a timed and a
    # profiled run.
    timesteps = 8 * 8192 if state.quick else 16 * 8192
    say(
        f"\nSB3 PPO on FormationVecEnv ({formations} formations 'random' = "
        f"{2 * formations} slots; the training config agents/config/random.yaml:"
        " n_steps 128, batch 2048, 5 epochs, 64x64; torch 1 thread; wall time)"
    )
    try:
        ppo: dict[str, Any] | NotMeasured = ppo_figures(
            formations, timesteps, state.repeats
        )
    except Exception as error:
        ppo = NotMeasured(reason_of(error))
    if isinstance(ppo, NotMeasured):
        state.record("ppo_share", "PPO", ppo)
        say(f"  not measured: {ppo}")
        return
    state.results["ppo_rate"] = ppo["rate"]
    state.results["ppo_share"] = ppo["profile_share"]
    line("training env-steps/s", ppo["rate"], "env-steps/s")
    profiled, timer = ppo["profile_share"], ppo["timer_share"]
    say(
        f"  {'env share of training wall time':<44s} "
        f"{100 * profiled.median:>13.1f}% (cProfile) "
        f"{Figure([100 * v for v in profiled.values]).spread('.1f', '%')}, "
        f"{100 * timer.median:.1f}% (timer) "
        f"{Figure([100 * v for v in timer.values]).spread('.1f', '%')}"
    )
    say(
        f"  {'  the first run, from the first reset':<44s} "
        f"{100 * ppo['start_share']:>13.1f}% (timer, once)"
    )
    say(
        f"  {'  episode-draw worker (other core), CPU':<44s} "
        f"{ppo['worker_seconds']:>13.2f} s over the {ppo['runs']} runs"
    )
