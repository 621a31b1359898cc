"""Throughput of the formation env, the batched simulator, RH-LF and PPO, vs peers.

One command (``make bench``)::

    .venv/bin/python scripts/benchmark.py [--quick] [--seconds S] [--no-peers]

prints, on this machine, in one process (numpy and the numba kernels are
single-threaded; torch is set to one thread, also for the peers):

- ``FormationEnv`` steps/s on ``paper`` (random actions, resets included);
- batched formation-steps/s and robot-steps/s for B in 1, 64, 1024, 4096;
- RH-LF feedback-mode actions/s on batches of observations;
- SB3 PPO training env-steps/s on ``FormationVecEnv`` and the share of the
  training wall time spent in the env (by cProfile, and by a timer), with
  the training set-up (``prefetch``: the next episodes drawn in a worker
  process), over 16 rollouts (5 episodes of every formation, so that the
  auto-resets count as in a long run) after a first run of 16 rollouts
  from the first reset (whose share is printed too), and the worker's CPU
  time;
- the peak memory;
- MPE2 ``simple_spread`` (parallel, continuous, N=3) and VMAS ``navigation``
  (3 agents, CPU) on the same settings, with the ratio ours/theirs;
- a soak (``--soak N``, 1,000,000 formation-steps by default, 20,000 with
  ``--quick``, 0 to skip): random, extreme and alternating-saturation actions
  over every scenario, with the realism options off and on, through
  ``BatchedFormationEnv`` (and a share through ``FormationEnv``), counting
  failures (an exception, a NaN or inf anywhere, a robot beyond
  ``SOAK_BOUND`` m);

and a table of the targets with the measured values. The peers come from the
``bench`` extra (``pip install -e '.[bench]'``); a peer that does not import
is reported as such.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import platform
import pstats
import resource
import sys
import time
import tracemalloc
import warnings
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import formation_env  # noqa: E402
from formation_env.batch import BatchedFormationEnv  # noqa: E402
from formation_env.control import rhlf_feedback  # noqa: E402

BATCH_SIZES = (1, 64, 1024, 4096)
MPE2_SPREAD_REFERENCE = 3_800.0  # steps/s, from the issue (this kind of machine)

results: dict[str, float] = {}


CLOCK = time.process_time
"""Rates are per second of this process's CPU time (one thread): what one idle
core gives, even when other work shares the machine; the wall-clock share is
printed with each section."""

cpu_share: list[float] = []


def timed_loop(step: Callable[[int], Any], seconds: float, min_iters: int = 3) -> float:
    """Iterations per CPU second of ``step(i)``, run for about ``seconds``."""
    step(0)  # warm-up
    start, wall = CLOCK(), time.perf_counter()
    iters = 0
    while iters < min_iters or CLOCK() - start < seconds:
        step(iters)
        iters += 1
    used = CLOCK() - start
    cpu_share.append(used / max(time.perf_counter() - wall, 1e-9))
    return iters / used


def line(label: str, value: float, unit: str, extra: str = "") -> None:
    print(f"  {label:<44s} {value:>14,.0f} {unit:<22s}{extra}")


def ratio_text(ours: float, theirs: float | None) -> str:
    return "" if not theirs else f"  ours/theirs = {ours / theirs:,.1f}x"


# ------------------------------------------------------------------ single env


def formation_env_rate(seconds: float) -> float:
    """``FormationEnv`` on ``paper``: random actions in the Box, resets included."""
    env = formation_env.parallel_env("paper")
    return parallel_env_rate(env, env.limits.low, env.limits.high, seconds)


def parallel_env_rate(env: Any, low: Any, high: Any, seconds: float) -> float:
    """Steps/s of a PettingZoo parallel env: uniform random actions in
    ``[low, high]`` from a pool, resets included."""
    env.reset(seed=0)
    agents = list(env.possible_agents)
    pool = np.random.default_rng(0).uniform(
        low, high, (4096, len(agents)) + np.shape(low)
    )
    pool = pool.astype(np.float32)

    def step(i: int) -> None:
        if not env.agents:
            env.reset()
        a = pool[i & 4095]
        env.step({agent: a[j] for j, agent in enumerate(agents)})

    return timed_loop(step, seconds)


def mpe2_rate(seconds: float) -> float | None:
    """MPE2 ``simple_spread`` (N=3, continuous), same loop."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    env = simple_spread_v3.parallel_env(N=3, continuous_actions=True)
    space = env.action_space(env.possible_agents[0])
    return parallel_env_rate(env, space.low, space.high, seconds)


# --------------------------------------------------------------------- batched


def batched_rate(batch: int, seconds: float) -> float:
    """``BatchedFormationEnv`` formation-steps/s on ``paper`` (auto-reset on)."""
    env = BatchedFormationEnv(batch, "paper")
    env.reset(seed=0)
    low, high = env.limits.low, env.limits.high
    pool = np.random.default_rng(0).uniform(low, high, (8, batch, env.n_agents, 2))

    def step(i: int) -> None:
        env.step(pool[i & 7])

    return batch * timed_loop(step, seconds)


def vmas_rate(batch: int, seconds: float, max_steps: int) -> float | None:
    """VMAS ``navigation`` (3 agents, CPU) env-steps/s, resets included."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = vmas.make_env(
            "navigation",
            num_envs=batch,
            device="cpu",
            continuous_actions=True,
            n_agents=3,
            max_steps=max_steps,
            seed=0,
        )
    env.reset()
    gen = torch.Generator().manual_seed(0)
    pool = torch.rand((8, 3, batch, 2), generator=gen) * 2.0 - 1.0

    def step(i: int) -> None:
        _, _, dones, _ = env.step(list(pool[i & 7]))
        if bool(dones.any()):
            for index in torch.nonzero(dones).flatten().tolist():
                env.reset_at(index)

    return batch * timed_loop(step, seconds)


# ----------------------------------------------------------------------- RH-LF


def rhlf_rate(batch: int, seconds: float) -> float:
    """RH-LF feedback law (eq. 14, gains 23, switch, clipping) actions/s."""
    rng = np.random.default_rng(0)
    obs = np.empty((batch, 5))
    obs[:, :2] = rng.normal(0.0, 0.5, (batch, 2))
    obs[:, 2] = rng.uniform(-np.pi, np.pi, batch)
    obs[:, 3] = rng.uniform(0.1, 0.5, batch)
    obs[:, 4] = rng.uniform(-0.3, 0.3, batch)
    return batch * timed_loop(lambda _: rhlf_feedback(obs), seconds)


def rhlf_policy_rate(batch: int, seconds: float) -> float | None:
    """``baselines.RHLFPolicy("feedback").act`` (with its input checks)."""
    try:
        from baselines import RHLFPolicy
    except ImportError:
        return None
    policy = RHLFPolicy("feedback")
    rng = np.random.default_rng(0)
    obs = np.empty((batch, 5))
    obs[:, :2] = rng.normal(0.0, 0.5, (batch, 2))
    obs[:, 2] = rng.uniform(-np.pi, np.pi, batch)
    obs[:, 3] = rng.uniform(0.1, 0.5, batch)
    obs[:, 4] = rng.uniform(-0.3, 0.3, batch)
    return batch * timed_loop(lambda _: policy.act(obs), seconds)


# ------------------------------------------------------------------------- PPO


def ppo_figures(formations: int, timesteps: int) -> dict[str, float] | None:
    """PPO on ``FormationVecEnv``: env-steps/s, and the env's share of wall time."""
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from agents.vec_env import FormationVecEnv
    except ImportError:
        return None
    torch.set_num_threads(1)

    class TimedVecEnv(FormationVecEnv):
        env_seconds = 0.0

        def step_wait(self):  # type: ignore[no-untyped-def]
            start = time.perf_counter()
            out = super().step_wait()
            TimedVecEnv.env_seconds += time.perf_counter() - start
            return out

        def reset(self):  # type: ignore[no-untyped-def]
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
    # Then the same run goes on, as a long training run does: timed, then
    # profiled.
    TimedVecEnv.env_seconds = 0.0
    start = time.perf_counter()
    ppo.learn(timesteps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    timer_share = TimedVecEnv.env_seconds / wall
    profiler = cProfile.Profile()
    profiler.enable()
    ppo.learn(timesteps, reset_num_timesteps=False)
    profiler.disable()
    venv.close()  # joins the worker, so its CPU time is counted below
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker = (children.ru_utime + children.ru_stime) - (
        children_before.ru_utime + children_before.ru_stime
    )
    stats = pstats.Stats(profiler)
    total = max(v[3] for v in stats.stats.values())  # type: ignore[attr-defined]
    # FormationVecEnv.step_wait and .reset (agents/vec_env.py), cumulative.
    env_time = sum(
        v[3]
        for (filename, _, name), v in stats.stats.items()  # type: ignore[attr-defined]
        if filename.endswith(os.path.join("agents", "vec_env.py"))
        and name in ("step_wait", "reset")
    )
    return {
        "rate": timesteps / wall,
        "timer_share": timer_share,
        "profile_share": env_time / total,
        "start_share": start_share,
        "worker_seconds": worker,
        "steps": float(3 * timesteps),
        "num_envs": float(venv.num_envs),
    }


# --------------------------------------------------------------------- memory


def batched_memory(batch: int, steps: int) -> float:
    """Peak traced allocation (MB) of a ``B``-formation env over ``steps``."""
    tracemalloc.start()
    env = BatchedFormationEnv(batch, "paper")
    env.reset(seed=0)
    actions = np.zeros((batch, env.n_agents, 2))
    for _ in range(steps):
        env.step(actions)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


# ------------------------------------------------------------------------ soak

SOAK_BOUND = 500.0
"""m: no robot of any scenario gets this far from the origin (failure if so)."""

REALISM_ON = {
    "pose_noise": (0.05, 0.05, 0.05),
    "actuator_noise": (0.05, 0.05),
    "delay": 3,
    "safety_radius": 0.2,
    "avoidance": True,
}

SOAK_CONFIGS: list[tuple[str, str, dict[str, Any], dict[str, Any]]] = [
    ("paper", "paper", {}, {}),
    ("straight", "straight", {"n_robots": 3}, {}),
    ("circle", "circle", {}, {}),
    ("s_curve", "s_curve", {}, {}),
    ("random", "random", {}, {}),
    ("paper + realism", "paper", {}, REALISM_ON),
    ("straight + realism", "straight", {"n_robots": 3}, REALISM_ON),
    ("circle + realism", "circle", {}, REALISM_ON),
    ("s_curve + realism", "s_curve", {}, REALISM_ON),
    ("random + realism", "random", {}, REALISM_ON),
    (
        "random, randomized + contacts end",
        "random",
        {
            "noise_range": (0.0, 0.1),
            "actuator_noise_range": (0.0, 0.05),
            "delay_range": (0, 5),
            "limit_scale_range": (0.6, 1.2),
        },
        {"safety_radius": 0.2, "terminate_on_contact": True, "avoidance": True},
    ),
    (
        "paper, per-robot limits, agent leader",
        "paper",
        {},
        {
            "robot_limits": [
                ((-0.5, 0.6), (-0.5, 0.5)),
                ((-0.2, 0.4), (-0.3, 0.3)),
                ((-0.5, 0.7), (-0.6, 0.6)),
            ],
            "leader": "agent",
            "normalize_actions": True,
        },
    ),
]


def soak_actions(rng: np.random.Generator, k: int, shape: tuple[int, ...]) -> Any:
    """Random, extreme, far-out or alternating-saturation actions (by ``k``)."""
    kind = k % 4
    if kind == 0:
        return rng.uniform(-1.5, 1.5, shape)
    if kind == 1:
        return rng.choice([-1.0, 1.0], shape) * rng.choice([0.6, 5.0, 1e9], shape)
    if kind == 2:
        sign = 1.0 if (k // 4) % 2 else -1.0
        return np.full(shape, sign)
    return rng.normal(0.0, 0.3, shape)


def soak_batched(
    name: str,
    scenario: str,
    scenario_options: dict[str, Any],
    options: dict[str, Any],
    steps: int,
    batch: int,
    seed: int,
) -> tuple[int, int, list[str]]:
    """Formation-steps run and failures of one configuration (batched)."""
    failures: list[str] = []
    done = 0
    opts = dict(options)
    leader = opts.pop("leader", "rhlf")
    normalize = opts.pop("normalize_actions", False)

    def build() -> BatchedFormationEnv:
        env = BatchedFormationEnv(
            batch,
            scenario,
            scenario_options,
            leader=leader,
            normalize_actions=normalize,
            **opts,
        )
        env.reset(seed=seed + 1000 * len(failures))
        return env

    env = build()
    rng = np.random.default_rng(seed)
    shape = (batch, env.n_agents, 2)
    k = 0
    while done < steps:
        try:
            out = env.step(soak_actions(rng, k, shape))
            for field, value in out._asdict().items():
                if value is not None and not np.all(np.isfinite(value)):
                    raise FloatingPointError(f"non-finite {field}")
            poses = env.poses
            if not np.all(np.isfinite(poses)):
                raise FloatingPointError("non-finite poses")
            if np.abs(poses[..., :2]).max() > SOAK_BOUND:
                raise FloatingPointError("a robot beyond the bound")
        except Exception as error:  # every failure is counted, then carry on
            failures.append(f"{name}: step {k}: {type(error).__name__}: {error}")
            env = build()
        done += batch
        k += 1
    return done, len(failures), failures[:3]


def soak_single(steps: int, seed: int) -> tuple[int, int, list[str]]:
    """Steps and failures of ``FormationEnv`` (PettingZoo glue, infos, state)."""
    failures: list[str] = []
    done = 0
    rng = np.random.default_rng(seed)
    k = 0
    for name, scenario, scenario_options, options in SOAK_CONFIGS:
        env = formation_env.parallel_env(scenario, **scenario_options, **options)
        env.reset(seed=seed)
        for _ in range(steps // len(SOAK_CONFIGS)):
            try:
                if not env.agents:
                    env.reset()
                actions = soak_actions(rng, k, (len(env.agents), 2))
                obs, rewards, _, _, infos = env.step(
                    {a: actions[i] for i, a in enumerate(env.agents)}
                )
                values = [*obs.values(), *rewards.values(), env.state()]
                for info in infos.values():
                    values.extend(float(np.sum(v)) for v in info.values())
                if not all(np.all(np.isfinite(v)) for v in values):
                    raise FloatingPointError("non-finite output")
            except Exception as error:
                failures.append(f"{name} (env): {type(error).__name__}: {error}")
                env.reset(seed=seed + len(failures))
            done += 1
            k += 1
    return done, len(failures), failures[:3]


def soak(total: int, seed: int = 0, batch: int = 64) -> dict[str, float]:
    """Drive every configuration with adversarial actions; print the figures."""
    single = max(total // 50, len(SOAK_CONFIGS))  # 2% through FormationEnv
    share = max((total - single) // len(SOAK_CONFIGS), batch)
    start, wall = CLOCK(), time.perf_counter()
    steps = failures = 0
    messages: list[str] = []
    for index, (name, scenario, scenario_options, options) in enumerate(SOAK_CONFIGS):
        began = CLOCK()
        done, failed, first = soak_batched(
            name, scenario, scenario_options, options, share, batch, seed + index
        )
        used = CLOCK() - began
        line(
            f"{name}",
            done,
            "formation-steps",
            f"  {failed} failures, {done / max(used, 1e-9):,.0f}/s",
        )
        steps += done
        failures += failed
        messages.extend(first)
    done, failed, first = soak_single(single, seed)
    line(
        "FormationEnv, every configuration above", done, "steps", f"  {failed} failures"
    )
    steps += done
    failures += failed
    messages.extend(first)
    used = CLOCK() - start
    print(
        f"  soak: {steps:,} steps in {used:.1f} CPU-s ({steps / max(used, 1e-9):,.0f} "
        f"steps/s; {time.perf_counter() - wall:.1f} s wall), {failures} failures"
    )
    for message in messages:
        print(f"    {message}")
    return {
        "steps": float(steps),
        "rate": steps / max(used, 1e-9),
        "failures": failures,
    }


# ------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (~1 min)")
    parser.add_argument("--seconds", type=float, default=None, help="per figure")
    parser.add_argument("--no-peers", action="store_true", help="skip MPE2, VMAS")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO run")
    parser.add_argument(
        "--soak",
        type=int,
        default=None,
        metavar="N",
        help="soak steps (default 1,000,000; 20,000 with --quick; 0 skips it)",
    )
    args = parser.parse_args(argv)
    if args.soak is not None and args.soak < 0:
        parser.error(f"--soak must be >= 0, got {args.soak}")
    seconds = args.seconds or (0.5 if args.quick else 2.0)
    peers = not args.no_peers

    import numpy

    print("formation_env benchmark")
    print(
        f"  python {platform.python_version()}, numpy {numpy.__version__}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"one process, {seconds:g} CPU-s per figure; rates per CPU second"
    )

    print("\nSingle env (PettingZoo parallel API, random actions, resets included)")
    ours = formation_env_rate(seconds)
    results["env"] = ours
    theirs = mpe2_rate(seconds) if peers else None
    results["mpe2"] = theirs or 0.0
    line("FormationEnv 'paper' (3 robots, 2 agents)", ours, "steps/s")
    if theirs is None:
        print("  MPE2 simple_spread: not measured (pip install -e '.[bench]')")
    else:
        line(
            "MPE2 simple_spread (N=3, continuous)",
            theirs,
            "steps/s",
            ratio_text(ours, theirs),
        )

    print(
        "\nBatched (BatchedFormationEnv 'paper', 3 robots, auto-reset; "
        "numba kernels, one thread)"
    )
    print("  vs VMAS navigation (3 agents, CPU, torch 1 thread, max_steps 705)")
    for batch in BATCH_SIZES:
        rate = batched_rate(batch, seconds)
        results[f"batch{batch}"] = rate
        vmas = vmas_rate(batch, seconds, 705) if peers else None
        line(f"B = {batch:>4d} formation-steps/s", rate, "formation-steps/s")
        line("         robot-steps/s", 3 * rate, "robot-steps/s")
        if vmas is not None:
            results[f"vmas{batch}"] = vmas
            line(
                f"  VMAS num_envs = {batch:>4d}",
                vmas,
                "env-steps/s",
                ratio_text(rate, vmas),
            )
    if peers and "vmas1" not in results:
        print("  VMAS: not measured (pip install -e '.[bench]')")

    print("\nRH-LF feedback law (eq. 14, gains 23, switch, clipping), batched")
    for batch in (8192, 65536, 1048576):
        rate = rhlf_rate(batch, seconds)
        results[f"rhlf{batch}"] = rate
        line(f"rhlf_feedback, {batch:>7d} observations/call", rate, "actions/s")
    policy_rate = rhlf_policy_rate(8192, seconds)
    if policy_rate is not None:
        line("RHLFPolicy('feedback').act, 8192/call", policy_rate, "actions/s")

    if not args.no_ppo:
        formations = 32
        # One rollout is 128 steps of 64 slots; an episode of 'random' is 400
        # steps: 16 rollouts hold 5 episodes of every formation (8 in --quick:
        # 2.5). Three runs: from the first reset, then on: timed, profiled.
        timesteps = 8 * 8192 if args.quick else 16 * 8192
        print(
            f"\nSB3 PPO on FormationVecEnv ({formations} formations 'random' = "
            f"{2 * formations} slots; the training config agents/config/random.yaml:"
            " n_steps 128, batch 2048, 5 epochs, 64x64; torch 1 thread; wall time)"
        )
        ppo = ppo_figures(formations, timesteps)
        if ppo is None:
            print("  not measured: stable-baselines3 / torch missing (the rl extra)")
        else:
            results["ppo_rate"] = ppo["rate"]
            results["ppo_share"] = ppo["profile_share"]
            line("training env-steps/s", ppo["rate"], "env-steps/s")
            print(
                f"  {'env share of training wall time':<44s} "
                f"{100 * ppo['profile_share']:>13.1f}% (cProfile), "
                f"{100 * ppo['timer_share']:.1f}% (timer)"
            )
            print(
                f"  {'  the first run, from the first reset':<44s} "
                f"{100 * ppo['start_share']:>13.1f}% (timer)"
            )
            print(
                f"  {'  episode-draw worker (other core), CPU':<44s} "
                f"{ppo['worker_seconds']:>13.2f} s over the three runs"
            )

    if cpu_share:
        print(
            f"\n  (this process had {100 * min(cpu_share):.0f}-"
            f"{100 * max(cpu_share):.0f}% of a core during the timed loops)"
        )

    print("\nMemory")
    traced = batched_memory(4096, 50)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    line("BatchedFormationEnv B=4096, peak allocation", traced, "MB (tracemalloc)")
    line("peak resident memory of this process", peak, "MB (ru_maxrss)")

    soak_steps = (
        args.soak if args.soak is not None else (20_000 if args.quick else 1_000_000)
    )
    if soak_steps:
        print(
            f"\nSoak ({soak_steps:,} steps: random, extreme, far-out and alternating "
            "actions; every scenario, realism off and on; batched B=64, 2% single env)"
        )
        figures = soak(soak_steps)
        results["soak_failures"] = figures["failures"]
        results["soak_steps"] = figures["steps"]

    print("\nTargets")
    mpe2 = results["mpe2"] or MPE2_SPREAD_REFERENCE
    source = "measured" if results["mpe2"] else "the issue's figure"
    rows = [
        (
            f"FormationEnv >= 5x MPE2 ({source})",
            results["env"] / mpe2,
            5.0,
            "x",
        ),
        (
            "batched B=4096 >= 1,000,000 formation-steps/s",
            results["batch4096"],
            1e6,
            "",
        ),
        (
            "RH-LF feedback >= 10,000,000 actions/s (8192/call)",
            results["rhlf8192"],
            1e7,
            "",
        ),
    ]
    for label, value, target, unit in rows:
        status = "met" if value >= target else "NOT met"
        print(f"  {label:<52s} {value:>14,.1f}{unit}  {status}")
    if "soak_failures" in results:
        failed = int(results["soak_failures"])
        label = f"soak: zero failures in {int(results['soak_steps']):,} steps"
        status = "met" if failed == 0 else "NOT met"
        print(f"  {label:<52s} {failed:>14d}   {status}")
    if "ppo_share" in results:
        share = results["ppo_share"]
        status = "met" if share <= 0.10 else "NOT met"
        label = "PPO: env <= 10% of training wall time (cProfile)"
        print(f"  {label:<52s} {100 * share:>13.1f}%  {status}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
