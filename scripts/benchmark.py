"""Throughput of the formation env, the batched simulator, RH-LF and PPO, vs peers.

One command (``make bench``)::

    .venv/bin/python scripts/benchmark.py [--quick] [--repeats K] [--seconds S]
        [--sections single,batched,gymnasium,rhlf,ppo,memory,soak]
        [--no-peers] [--no-ppo]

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
- MPE2 ``simple_spread`` (parallel, continuous, N=3; the newest
  ``simple_spread_vN`` that the installed mpe2 ships) and VMAS ``navigation``
  (3 agents, CPU) on the same settings, with the ratio ours/theirs;
- a soak (``--soak N``, 1,000,000 formation-steps by default, 20,000 with
  ``--quick``, 0 to skip): random, extreme and alternating-saturation actions
  over every scenario, with the realism options off and on, through
  ``BatchedFormationEnv`` (and a share through ``FormationEnv``), counting
  failures (an exception, a NaN or inf anywhere, a robot beyond
  ``SOAK_BOUND`` m);

and a table of the targets with the measured values.

Every rate is measured ``--repeats`` times (3 by default), our figure and its
peer's taken in turns, and printed as the median with the min-max over the
repeats; a ratio ours/theirs is taken per repeat (the two measured one after
the other) and printed the same way. The targets are judged on the medians.

Nothing is ever substituted for a measurement: the peers come from the
``bench`` extra (``pip install -e '.[bench]'``), and a peer that does not
import or run, or a figure of ours that fails, is printed as not measured,
with the reason; every target that depends on it is NOT MEASURED, and the
script exits with status 1 (0 when every figure and target was measured,
whether the targets are met or not).
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import importlib.util
import os
import platform
import pstats
import re
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from importlib import metadata
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

BATCH_SIZES = (1, 64, 1024, 4096)
RHLF_BATCHES = (8192, 65536, 1048576)
SECTIONS = ("single", "batched", "gymnasium", "rhlf", "ppo", "memory", "soak")

CLOCK = time.process_time
"""Rates are per second of this process's CPU time (one thread): what one idle
core gives, even when other work shares the machine; the wall-clock share is
printed with each section."""

cpu_share: list[float] = []


class NotMeasured(Exception):
    """A figure that could not be measured; the message says why."""


def reason_of(error: BaseException) -> str:
    """One line: the exception's type and message."""
    if isinstance(error, NotMeasured):
        return str(error)
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


@dataclass
class Figure:
    """One figure's values over the repeats (the median is the figure)."""

    values: list[float] = dataclass_field(default_factory=list)

    @property
    def median(self) -> float:
        return float(statistics.median(self.values))

    @property
    def low(self) -> float:
        return float(min(self.values))

    @property
    def high(self) -> float:
        return float(max(self.values))

    def spread(self, fmt: str = ",.0f", suffix: str = "") -> str:
        """``[min - max over k]`` of the repeats."""
        k = len(self.values)
        if k == 1:
            return "[1 run]"
        return (
            f"[{self.low:{fmt}}{suffix} - {self.high:{fmt}}{suffix}, "
            f"{k} run{'s' if k != 1 else ''}]"
        )


Result = Figure | NotMeasured


def paired_ratio(ours: Result | None, theirs: Result | None) -> Result:
    """Ours/theirs per repeat (measured in turns), or why it is not measured."""
    for name, result in (("ours", ours), ("the peer", theirs)):
        if result is None:
            return NotMeasured(f"{name}: not run")
        if isinstance(result, NotMeasured):
            return NotMeasured(f"{name}: {result}")
    assert isinstance(ours, Figure) and isinstance(theirs, Figure)
    pairs = list(zip(ours.values, theirs.values, strict=False))
    if not pairs:
        return NotMeasured("no repeat measured both")
    return Figure([a / b for a, b in pairs])


def package() -> Any:
    """``formation_env``, imported on first use (a failure is a reason, not a crash).

    Raises:
        NotMeasured: it does not import.
    """
    try:
        return importlib.import_module("formation_env")
    except Exception as error:
        raise NotMeasured(
            f"formation_env does not import: {reason_of(error)}"
        ) from error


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


Setup = Callable[[], tuple[Callable[[int], Any], float]]
"""Builds a figure's loop: ``(step, scale)``; the figure is ``scale`` x its rate."""


def measure(
    setups: Sequence[tuple[str, Setup]], repeats: int, seconds: float
) -> dict[str, Result]:
    """Each figure ``repeats`` times, in turns (a, b, a, b, ...)."""
    out: dict[str, Result] = {}
    loops: dict[str, tuple[Callable[[int], Any], float]] = {}
    for key, setup in setups:
        try:
            loops[key] = setup()
            out[key] = Figure()
        except Exception as error:  # reported, never substituted
            out[key] = NotMeasured(reason_of(error))
    for _ in range(repeats):
        for key, (step, scale) in loops.items():
            figure = out[key]
            if not isinstance(figure, Figure):
                continue
            try:
                figure.values.append(scale * timed_loop(step, seconds))
            except Exception as error:
                out[key] = NotMeasured(reason_of(error))
    return out


def say(text: str = "") -> None:
    print(text, flush=True)


def line(label: str, result: Result, unit: str, extra: str = "") -> None:
    """A figure: its median, unit and spread; or why it is not measured."""
    if isinstance(result, NotMeasured):
        say(f"  {label:<44s} not measured: {result}")
    else:
        say(
            f"  {label:<44s} {result.median:>14,.0f} {unit:<20s}"
            f"{result.spread()}{extra}"
        )


def ratio_text(ratio: Result) -> str:
    if isinstance(ratio, NotMeasured):
        return ""
    return f"  ours/theirs = {ratio.median:,.1f}x {ratio.spread('.1f', 'x')}"


# ----------------------------------------------------------------------- peers


def version_of(distribution: str, module: Any = None) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return str(getattr(module, "__version__", "?"))


SPREAD_NAME = re.compile(r"^simple_spread_v(\d+)$")


def load_mpe2() -> tuple[Any, str]:
    """The newest ``mpe2.simple_spread_vN`` that imports, and what it is.

    Raises:
        NotMeasured: mpe2 does not import, or none of its ``simple_spread_vN``.
    """
    try:
        mpe2 = importlib.import_module("mpe2")
    except Exception as error:
        raise NotMeasured(
            f"mpe2 does not import ({reason_of(error)}); "
            "install the bench extra: pip install -e '.[bench]'"
        ) from error
    version = version_of("mpe2", mpe2)
    names = {str(name) for name in dir(mpe2)}
    try:
        import pkgutil

        names.update(info.name for info in pkgutil.iter_modules(mpe2.__path__))
    except Exception:  # a namespace or a stand-in without __path__
        pass
    found = sorted(
        (int(match.group(1)) for name in names if (match := SPREAD_NAME.match(name))),
        reverse=True,
    )
    if not found:
        raise NotMeasured(f"mpe2 {version} has no simple_spread_vN module")
    failed: list[str] = []
    for n in found:
        try:
            module = importlib.import_module(f"mpe2.simple_spread_v{n}")
        except Exception as error:
            failed.append(f"simple_spread_v{n}: {reason_of(error)}")
            continue
        newest = "the newest" if not failed else "; newer failed: " + "; ".join(failed)
        return module, f"mpe2 {version}, simple_spread_v{n} ({newest})"
    raise NotMeasured(
        f"no simple_spread_vN of mpe2 {version} imports: " + "; ".join(failed)
    )


def load_vmas() -> tuple[Any, Any, str]:
    """``(torch, vmas, what it is)``.

    Raises:
        NotMeasured: torch or vmas does not import.
    """
    try:
        torch = importlib.import_module("torch")
        vmas = importlib.import_module("vmas")
    except Exception as error:
        raise NotMeasured(
            f"vmas does not import ({reason_of(error)}); "
            "install the bench extra: pip install -e '.[bench]'"
        ) from error
    return (
        torch,
        vmas,
        f"vmas {version_of('vmas', vmas)}, torch {version_of('torch', torch)}",
    )


# ------------------------------------------------------------------ single env


def parallel_env_loop(env: Any, low: Any, high: Any) -> Callable[[int], Any]:
    """Steps of a PettingZoo parallel env: uniform random actions in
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

    return step


def formation_env_setup() -> tuple[Callable[[int], Any], float]:
    """``FormationEnv`` on ``paper``: random actions in the Box, resets included."""
    env = package().parallel_env("paper")
    return parallel_env_loop(env, env.limits.low, env.limits.high), 1.0


def mpe2_setup(module: Any) -> Setup:
    """MPE2 ``simple_spread`` (N=3, continuous), the same loop."""

    def setup() -> tuple[Callable[[int], Any], float]:
        env = module.parallel_env(N=3, continuous_actions=True)
        space = env.action_space(env.possible_agents[0])
        return parallel_env_loop(env, space.low, space.high), 1.0

    return setup


# --------------------------------------------------------------------- batched


def batched_setup(batch: int) -> Setup:
    """``BatchedFormationEnv`` formation-steps/s on ``paper`` (auto-reset on)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from formation_env.batch import BatchedFormationEnv

        env = BatchedFormationEnv(batch, "paper")
        env.reset(seed=0)
        low, high = env.limits.low, env.limits.high
        pool = np.random.default_rng(0).uniform(low, high, (8, batch, env.n_agents, 2))

        def step(i: int) -> None:
            env.step(pool[i & 7])

        return step, float(batch)

    return setup


GYMNASIUM_COPIES = 1024
"""Copies of ``formation_env/Follower-v0`` in the vector-env figures."""


def follower_vector_setup(copies: int, sync: bool) -> Setup:
    """``Follower-v0`` env-steps/s: its vector form, or ``SyncVectorEnv`` of it."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from gymnasium.vector import AutoresetMode, SyncVectorEnv

        from formation_env.follower import FollowerEnv, FollowerVectorEnv

        if sync:
            env: Any = SyncVectorEnv(
                [lambda: FollowerEnv("paper") for _ in range(copies)],
                autoreset_mode=AutoresetMode.SAME_STEP,
            )
        else:
            env = FollowerVectorEnv(copies, "paper")
        env.reset(seed=0)
        low, high = env.single_action_space.low, env.single_action_space.high
        pool = np.random.default_rng(0).uniform(low, high, (8, copies, 2))
        pool = pool.astype(np.float32)

        def step(i: int) -> None:
            env.step(pool[i & 7])

        return step, float(copies)

    return setup


def vmas_setup(torch: Any, vmas: Any, batch: int, max_steps: int) -> Setup:
    """VMAS ``navigation`` (3 agents, CPU) env-steps/s, resets included."""

    def setup() -> tuple[Callable[[int], Any], float]:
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

        return step, float(batch)

    return setup


# ----------------------------------------------------------------------- RH-LF


def observations(batch: int) -> Any:
    rng = np.random.default_rng(0)
    obs = np.empty((batch, 5))
    obs[:, :2] = rng.normal(0.0, 0.5, (batch, 2))
    obs[:, 2] = rng.uniform(-np.pi, np.pi, batch)
    obs[:, 3] = rng.uniform(0.1, 0.5, batch)
    obs[:, 4] = rng.uniform(-0.3, 0.3, batch)
    return obs


def rhlf_setup(batch: int) -> Setup:
    """RH-LF feedback law (eq. 14, gains 23, switch, clipping) actions/s."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from formation_env.control import rhlf_feedback

        obs = observations(batch)
        return (lambda _: rhlf_feedback(obs)), float(batch)

    return setup


def rhlf_policy_setup(batch: int) -> Setup:
    """``baselines.RHLFPolicy("feedback").act`` (with its input checks)."""

    def setup() -> tuple[Callable[[int], Any], float]:
        from baselines import RHLFPolicy

        policy = RHLFPolicy("feedback")
        obs = observations(batch)
        return (lambda _: policy.act(obs)), float(batch)

    return setup


# ------------------------------------------------------------------------- PPO


def ppo_figures(formations: int, timesteps: int, repeats: int) -> dict[str, Any]:
    """PPO on ``FormationVecEnv``: env-steps/s, and the env's share of wall time.

    One run from the first reset, then ``repeats`` times a timed run and a
    profiled run, as a long training run goes on.

    Raises:
        NotMeasured: stable-baselines3 / torch / ``agents.vec_env`` missing.
    """
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from agents.vec_env import FormationVecEnv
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


# --------------------------------------------------------------------- memory


def batched_memory(batch: int, steps: int) -> float:
    """Peak traced allocation (MB) of a ``B``-formation env over ``steps``."""
    from formation_env.batch import BatchedFormationEnv

    tracemalloc.start()
    try:
        env = BatchedFormationEnv(batch, "paper")
        env.reset(seed=0)
        actions = np.zeros((batch, env.n_agents, 2))
        for _ in range(steps):
            env.step(actions)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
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
    from formation_env.batch import BatchedFormationEnv

    failures: list[str] = []
    done = 0
    opts = dict(options)
    leader = opts.pop("leader", "rhlf")
    normalize = opts.pop("normalize_actions", False)

    def build() -> Any:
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
        env = package().parallel_env(scenario, **scenario_options, **options)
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
        say(
            f"  {name:<44s} {done:>14,d} formation-steps     {failed} failures, "
            f"{done / max(used, 1e-9):,.0f}/s"
        )
        steps += done
        failures += failed
        messages.extend(first)
    done, failed, first = soak_single(single, seed)
    label = "FormationEnv, every configuration above"
    say(f"  {label:<44s} {done:>14,d} steps               {failed} failures")
    steps += done
    failures += failed
    messages.extend(first)
    used = CLOCK() - start
    say(
        f"  soak: {steps:,} steps in {used:.1f} CPU-s ({steps / max(used, 1e-9):,.0f} "
        f"steps/s; {time.perf_counter() - wall:.1f} s wall), {failures} failures"
    )
    for message in messages:
        say(f"    {message}")
    return {
        "steps": float(steps),
        "rate": steps / max(used, 1e-9),
        "failures": failures,
    }


# ------------------------------------------------------------------------ main


def tree_of_package() -> str:
    """Where ``formation_env`` is imported from, and that tree's commit."""
    spec = importlib.util.find_spec("formation_env")
    if spec is None or not spec.origin:
        return "formation_env: not found"
    path = os.path.abspath(spec.origin)
    root = os.path.dirname(os.path.dirname(path))
    text = f"formation_env from {path}"
    try:
        commit = subprocess.run(
            ["git", "-C", root, "log", "-1", "--format=%h %s"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--", "formation_env"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.splitlines()
    except Exception:
        return text + " (not a git tree)"
    text += f"\n  tree at commit {commit[:72]}"
    if changed:
        text += f" (+ {len(changed)} uncommitted changes under formation_env/)"
    return text


@dataclass
class Target:
    """A target: the figure it is judged on (its median), the bound, the test."""

    label: str
    result: Result
    bound: float
    at_most: bool = False
    scale: float = 1.0
    fmt: str = ",.0f"
    suffix: str = ""

    def row(self, width: int) -> tuple[str, bool]:
        """The table's row, and whether it was measured."""
        head = f"  {self.label:<{width}s}"
        result = self.result
        if isinstance(result, NotMeasured):
            return f"{head} NOT MEASURED ({result})", False
        median = result.median
        met = median <= self.bound if self.at_most else median >= self.bound
        shown = Figure([self.scale * v for v in result.values])
        value = f"{shown.median:{self.fmt}}{self.suffix}"
        spread = shown.spread(self.fmt, self.suffix)
        return f"{head} {value:>14s} {spread:<34s} {'met' if met else 'NOT met'}", True


def parse_sections(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = sorted(set(names) - set(SECTIONS))
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown section(s) {', '.join(unknown)}; "
            f"choose from {', '.join(SECTIONS)}"
        )
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs (0.5 CPU-s per figure)"
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="CPU-s per figure and repeat"
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        metavar="K",
        help="measure every figure K times; print the median and min-max (3)",
    )
    parser.add_argument(
        "--sections",
        type=parse_sections,
        default=list(SECTIONS),
        metavar="LIST",
        help=f"comma-separated, from {','.join(SECTIONS)} (all)",
    )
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
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.seconds is not None and args.seconds < 0:
        parser.error(f"--seconds must be >= 0, got {args.seconds}")
    seconds = args.seconds if args.seconds is not None else 0.5 if args.quick else 1.5
    repeats = args.repeats
    soak_steps = (
        args.soak if args.soak is not None else (20_000 if args.quick else 1_000_000)
    )
    skipped: dict[str, str] = {
        name: "not run (--sections)" for name in SECTIONS if name not in args.sections
    }
    if args.no_ppo:
        skipped.setdefault("ppo", "not run (--no-ppo)")
    if soak_steps == 0:
        skipped.setdefault("soak", "not run (--soak 0)")
    run = [name for name in SECTIONS if name not in skipped]
    cpu_share.clear()
    results: dict[str, Result] = {}
    missing: list[str] = []  # what was to be measured and was not

    def record(key: str, label: str, result: Result) -> Result:
        results[key] = result
        if isinstance(result, NotMeasured):
            missing.append(f"{label}: {result}")
        return result

    say("formation_env benchmark")
    say(
        f"  python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"one process; {repeats} repeat{'s' if repeats != 1 else ''} of "
        f"{seconds:g} CPU-s per figure; rates per CPU second, median "
        "[min - max over the repeats]"
    )
    say(f"  {tree_of_package()}")
    say(f"  sections: {', '.join(run) or 'none'}")

    # The peers: loaded (never substituted) for the sections that use them.
    mpe2: tuple[Any, str] | NotMeasured = NotMeasured("not run (--sections)")
    vmas: tuple[Any, Any, str] | NotMeasured = NotMeasured("not run (--sections)")
    say("\nPeers")
    for key, section, name, loader in (
        ("mpe2", "single", "MPE2", load_mpe2),
        ("vmas", "batched", "VMAS", load_vmas),
    ):
        if section not in run:
            continue
        peer: Any
        if args.no_peers:
            peer = NotMeasured("skipped (--no-peers)")
        else:
            try:
                peer = loader()
            except Exception as error:
                peer = NotMeasured(reason_of(error))
        if isinstance(peer, NotMeasured):
            say(f"  {name}: not measured: {peer}")
            missing.append(f"{name}: {peer}")
        else:
            say(f"  {name}: {peer[-1]}")
        if key == "mpe2":
            mpe2 = peer
        else:
            vmas = peer

    if "single" in run:
        say("\nSingle env (PettingZoo parallel API, random actions, resets included)")
        setups: list[tuple[str, Setup]] = [("env", formation_env_setup)]
        if not isinstance(mpe2, NotMeasured):
            setups.append(("mpe2", mpe2_setup(mpe2[0])))
        out = measure(setups, repeats, seconds)
        ours = record("env", "FormationEnv 'paper'", out["env"])
        if isinstance(mpe2, NotMeasured):
            theirs: Result = mpe2
            results["mpe2"] = mpe2
        else:
            theirs = record("mpe2", "MPE2 simple_spread", out["mpe2"])
        results["env/mpe2"] = paired_ratio(ours, theirs)
        line("FormationEnv 'paper' (3 robots, 2 agents)", ours, "steps/s")
        name = "simple_spread"
        if not isinstance(mpe2, NotMeasured):
            name = mpe2[0].__name__.rpartition(".")[2]
        line(
            f"MPE2 {name} (N=3, continuous)",
            theirs,
            "steps/s",
            ratio_text(results["env/mpe2"]),
        )

    if "batched" in run:
        say(
            "\nBatched (BatchedFormationEnv 'paper', 3 robots, auto-reset; "
            "numba kernels, one thread)"
        )
        say("  vs VMAS navigation (3 agents, CPU, torch 1 thread, max_steps 705)")
        for batch in BATCH_SIZES:
            setups = [("ours", batched_setup(batch))]
            if not isinstance(vmas, NotMeasured):
                setups.append(("vmas", vmas_setup(vmas[0], vmas[1], batch, 705)))
            out = measure(setups, repeats, seconds)
            rate = record(f"batch{batch}", f"batched B={batch}", out["ours"])
            line(f"B = {batch:>4d} formation-steps/s", rate, "formation-steps/s")
            if isinstance(rate, Figure):
                robots = Figure([3 * v for v in rate.values])
                line("         robot-steps/s", robots, "robot-steps/s")
            if isinstance(vmas, NotMeasured):
                peer_rate: Result = vmas
            else:
                peer_rate = record(f"vmas{batch}", f"VMAS B={batch}", out["vmas"])
            line(
                f"  VMAS num_envs = {batch:>4d}",
                peer_rate,
                "env-steps/s",
                ratio_text(paired_ratio(rate, peer_rate)),
            )

    if "gymnasium" in run:
        copies = GYMNASIUM_COPIES
        say(
            f"\nGymnasium face (formation_env/Follower-v0 'paper', {copies} copies, "
            "the other robots on RH-LF; same-step autoreset)"
        )
        out = measure(
            [
                ("vector", follower_vector_setup(copies, sync=False)),
                ("sync", follower_vector_setup(copies, sync=True)),
            ],
            repeats,
            seconds,
        )
        vector_rate = record("gym_vector", "FollowerVectorEnv", out["vector"])
        sync_rate = record("gym_sync", "SyncVectorEnv(FollowerEnv)", out["sync"])
        results["gym/sync"] = paired_ratio(vector_rate, sync_rate)
        line("FollowerVectorEnv (batched simulator)", vector_rate, "env-steps/s")
        line(
            "SyncVectorEnv of FollowerEnv",
            sync_rate,
            "env-steps/s",
            ratio_text(results["gym/sync"]),
        )

    if "rhlf" in run:
        say("\nRH-LF feedback law (eq. 14, gains 23, switch, clipping), batched")
        setups = [(f"rhlf{batch}", rhlf_setup(batch)) for batch in RHLF_BATCHES]
        setups.append(("policy8192", rhlf_policy_setup(8192)))
        out = measure(setups, repeats, seconds)
        for batch in RHLF_BATCHES:
            label = f"rhlf_feedback, {batch:>7d} observations/call"
            line(label, record(f"rhlf{batch}", label, out[f"rhlf{batch}"]), "actions/s")
        label = "RHLFPolicy('feedback').act, 8192/call"
        line(label, record("policy8192", label, out["policy8192"]), "actions/s")

    if "ppo" in run:
        formations = 32
        # One rollout is 128 steps of 64 slots; an episode of 'random' is 400
        # steps: 16 rollouts hold 5 episodes of every formation (8 in --quick:
        # 2.5). A run from the first reset, then K times a timed and a
        # profiled run.
        timesteps = 8 * 8192 if args.quick else 16 * 8192
        say(
            f"\nSB3 PPO on FormationVecEnv ({formations} formations 'random' = "
            f"{2 * formations} slots; the training config agents/config/random.yaml:"
            " n_steps 128, batch 2048, 5 epochs, 64x64; torch 1 thread; wall time)"
        )
        try:
            ppo: dict[str, Any] | NotMeasured = ppo_figures(
                formations, timesteps, repeats
            )
        except Exception as error:
            ppo = NotMeasured(reason_of(error))
        if isinstance(ppo, NotMeasured):
            record("ppo_share", "PPO", ppo)
            say(f"  not measured: {ppo}")
        else:
            results["ppo_rate"] = ppo["rate"]
            results["ppo_share"] = ppo["profile_share"]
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

    if cpu_share:
        say(
            f"\n  (this process had {100 * min(cpu_share):.0f}-"
            f"{100 * max(cpu_share):.0f}% of a core during the timed loops)"
        )

    if "memory" in run:
        say("\nMemory")
        try:
            traced = f"{batched_memory(4096, 50):>14,.0f} MB (tracemalloc)"
        except Exception as error:
            traced = f"not measured: {reason_of(error)}"
            missing.append(f"memory: {reason_of(error)}")
        say(f"  {'BatchedFormationEnv B=4096, peak allocation':<44s} {traced}")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        label = "peak resident memory of this process"
        say(f"  {label:<44s} {peak:>14,.0f} MB (ru_maxrss)")

    soak_label = "soak: zero failures"
    if "soak" in run:
        say(
            f"\nSoak ({soak_steps:,} steps: random, extreme, far-out and alternating "
            "actions; every scenario, realism off and on; batched B=64, 2% single env)"
        )
        try:
            figures = soak(soak_steps)
            results["soak_failures"] = Figure([float(figures["failures"])])
            soak_label += f" in {int(figures['steps']):,} steps (once)"
        except Exception as error:
            record("soak_failures", "soak", NotMeasured(reason_of(error)))
            say(f"  not measured: {results['soak_failures']}")

    def result(key: str, section: str) -> Result:
        if key in results:
            return results[key]
        return NotMeasured(skipped.get(section, "not run"))

    say("\nTargets (judged on the median)")
    targets = [
        Target(
            "FormationEnv 'paper' >= 15x MPE2 simple_spread steps/s "
            "(measured in the same run)",
            result("env/mpe2", "single"),
            15.0,
            fmt=",.1f",
            suffix="x",
        ),
        Target(
            "batched B=4096 >= 1,000,000 formation-steps/s",
            result("batch4096", "batched"),
            1e6,
        ),
        Target(
            f"Follower-v0 vector env >= 10x SyncVectorEnv at {GYMNASIUM_COPIES} "
            "copies",
            result("gym/sync", "gymnasium"),
            10.0,
            fmt=",.1f",
            suffix="x",
        ),
        Target(
            "RH-LF feedback >= 10,000,000 actions/s (8192/call)",
            result("rhlf8192", "rhlf"),
            1e7,
        ),
        Target(soak_label, result("soak_failures", "soak"), 0.0, at_most=True),
        Target(
            "PPO: env <= 10% of training wall time (cProfile)",
            result("ppo_share", "ppo"),
            0.10,
            at_most=True,
            scale=100.0,
            fmt=".1f",
            suffix="%",
        ),
    ]
    width = max(len(target.label) for target in targets)
    unmeasured = 0
    for target in targets:
        text, measured = target.row(width)
        say(text)
        unmeasured += not measured
    if missing or unmeasured:
        say(
            f"\nNOT MEASURED: {unmeasured} of {len(targets)} targets; "
            f"{len(missing)} figures or peers:"
        )
        for text in missing:
            say(f"  {text}")
        say("exit status 1: the benchmark is incomplete")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
