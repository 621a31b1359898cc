"""Soak: adversarial actions through every scenario, realism off and on; failures.

Random, extreme, far-out and alternating-saturation actions
(``soak_actions``) over ``SOAK_CONFIGS``, through ``BatchedFormationEnv``
(B = 64) and a share (2%) through ``FormationEnv``; a failure is an
exception, a NaN or inf anywhere, or a robot beyond ``SOAK_BOUND`` m.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .measuring import CLOCK, Figure, NotMeasured, Run, package, reason_of, say

SECTION = "soak"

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


def run(state: Run) -> None:
    """Run and print the section; records ``soak_failures`` and the steps done."""
    steps = state.soak_steps
    say(
        f"\nSoak ({steps:,} steps: random, extreme, far-out and alternating "
        "actions; every scenario, realism off and on; batched B=64, 2% single env)"
    )
    try:
        figures = soak(steps)
        state.results["soak_failures"] = Figure([float(figures["failures"])])
        state.notes["soak_steps"] = int(figures["steps"])
    except Exception as error:
        state.record("soak_failures", "soak", NotMeasured(reason_of(error)))
        say(f"  not measured: {state.results['soak_failures']}")
