"""Golden episodes: what the env publishes, step by step, recorded.

Each case runs one configuration (a scenario, options, a policy, a seed)
through the public API only (``formation_env.parallel_env`` or
``BatchedFormationEnv``) and records every published array, step by step:
observations, rewards, terminations, truncations and every info entry.
``golden.npz`` holds the recorded code's streams in the form of
``golden/store.py`` (exact digests for flags, names and counts; fingerprints
and snapshots for floats), and ``tests/test_golden.py`` holds the current
code to them within the tolerances of ``golden/tolerances.py``, so that
they hold on any machine: a refactor that changes a published number by
more than that fails, naming the case, the field, the step, both values
and the tolerance. Bit for bit is a claim for one machine and one set of
library versions: ``tests/test_golden.py`` checks it by running cases twice
in two processes.

Record (only when a behaviour change is intended and reviewed), from the
repository root: ``python -m tests.golden.episodes``.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .store import Recorded, Stream, save, summarize
from .tolerances import described

GOLDEN_FILE = Path(__file__).with_name("golden.npz")

RANDOM_SEEDS = tuple(range(10))
POLICIES = ("rhlf", "rhlf-rh", "kanayama", "ppo")


def make_policy(name: str) -> Any:
    """The policies of the goldens, by name."""
    if name == "rhlf":
        from formation_env.baselines import RHLFPolicy

        return RHLFPolicy()
    if name == "rhlf-rh":
        from formation_env.baselines import RHLFPolicy

        return RHLFPolicy(mode="receding-horizon")
    if name == "kanayama":
        from formation_env.baselines import KanayamaPolicy

        return KanayamaPolicy()
    if name in ("ppo", "ppo-residual"):
        from formation_env.agents import load_policy

        return load_policy(name)
    raise ValueError(name)


@dataclass
class Record:
    """The streams of one case: every published array, step by step."""

    fields: dict[str, Stream] = field(default_factory=dict)
    sums: dict[str, float] = field(default_factory=dict)
    steps: int = 0

    def add(self, name: str, value: Any) -> None:
        stream = self.fields.setdefault(name, Stream([], []))
        stream.steps.append(self.steps)
        stream.arrays.append(np.array(value, copy=True))

    def end_step(self) -> None:
        self.steps += 1


def _publish(
    record: Record,
    agents: list[str],
    observations: dict[str, Any],
    infos: dict[str, dict[str, Any]],
) -> None:
    record.add("agents", np.array(agents))
    record.add("observation", np.stack([observations[a] for a in agents]))
    for agent in agents:
        info = infos[agent]
        record.add("info_keys", np.array(sorted(info)))
        for key in sorted(info):
            record.add(f"info.{key}", info[key])


def parallel_case(
    scenario: str,
    options: dict[str, Any],
    policy: str | None,
    seed: int,
    action_seed: int | None = None,
) -> Record:
    """One episode of ``parallel_env``: the policy's actions, or random ones.

    With ``policy=None`` the actions are drawn from ``action_seed`` in a box
    wider than the action space (clipping included).
    """
    import formation_env

    env = formation_env.parallel_env(scenario, **options)
    record = Record()
    rng = np.random.default_rng(action_seed)
    actor = make_policy(policy) if policy is not None else None
    if actor is not None and hasattr(actor, "reset"):
        actor.reset()
    observations, infos = env.reset(seed=seed)
    _publish(record, list(env.agents), observations, infos)
    record.end_step()
    cost = 0.0
    while env.agents:
        agents = list(env.agents)
        if actor is None:
            low = env.action_space(agents[0]).low
            high = env.action_space(agents[0]).high
            span = high - low
            actions = {
                a: rng.uniform(low - 0.2 * span, high + 0.2 * span).astype(np.float32)
                for a in agents
            }
        else:
            actions = actor(observations)
        record.add("action", np.stack([np.asarray(actions[a]) for a in agents]))
        observations, rewards, terms, truncs, infos = env.step(actions)
        record.add("reward", np.array([rewards[a] for a in agents]))
        record.add("terminated", np.array([terms[a] for a in agents]))
        record.add("truncated", np.array([truncs[a] for a in agents]))
        for a in agents:
            assert type(terms[a]) is bool and type(truncs[a]) is bool
        cost -= sum(rewards.values())
        _publish(record, agents, observations, infos)
        record.end_step()
    record.sums["J"] = cost
    env.close()
    return record


def batched_case(
    scenario: str,
    num_formations: int,
    steps: int,
    seed: int,
    options: dict[str, Any],
    policy: str | None = "rhlf",
) -> Record:
    """``BatchedFormationEnv`` with auto-reset, driven by a policy or at random."""
    from formation_env.batch import BatchedFormationEnv

    env = BatchedFormationEnv(num_formations, scenario, **options)
    record = Record()
    obs = env.reset(seed=seed)
    record.add("observation", obs)
    record.end_step()
    actor = make_policy(policy) if policy is not None else None
    rng = np.random.default_rng(seed)
    total = 0.0
    for _ in range(steps):
        if actor is None:
            actions = rng.uniform(-1.3, 1.3, size=obs.shape[:2] + (2,))
        else:
            actions = actor.act(obs)
        out = env.step(actions)
        obs = out.observation
        total -= float(out.reward.sum())
        for name in out._fields:
            value = getattr(out, name)
            if value is not None:
                record.add(name, value)
        record.add("episode_count", env.episode_count)
        record.end_step()
    record.sums["J"] = total
    env.close()
    return record


REALISM = {
    "noise+delay": {
        "pose_noise": (0.05, 0.05, 0.03),
        "actuator_noise": (0.02, 0.02),
        "delay": 2,
    },
    "safety+termination": {"safety_radius": 0.2, "terminate_on_contact": True},
    "avoidance+obstacles": {"safety_radius": 0.1, "avoidance": True},
}


def cases() -> Iterator[tuple[str, Callable[[], Record]]]:
    """Every golden case: a name and the function that runs it."""
    for policy in POLICIES:
        yield f"paper/{policy}", lambda p=policy: parallel_case("paper", {}, p, 0)
        for seed in RANDOM_SEEDS:
            yield (
                f"random/{policy}/seed{seed}",
                lambda p=policy, s=seed: parallel_case("random", {}, p, s),
            )
    for label, options in REALISM.items():
        yield (
            f"paper/rhlf/{label}",
            lambda o=options: parallel_case("paper", o, "rhlf", 3),
        )
        for seed in (0, 1, 2):
            yield (
                f"random/rhlf/{label}/seed{seed}",
                lambda o=options, s=seed: parallel_case("random", o, "rhlf", s),
            )
    yield (
        "paper/random-actions/normalized",
        lambda: parallel_case("paper", {"normalize_actions": True}, None, 0, 7),
    )
    yield (
        "paper/random-actions/ideal-leader",
        lambda: parallel_case("paper", {"leader": "ideal"}, None, 0, 8),
    )
    yield (
        "straight/rhlf/agent-leader",
        lambda: parallel_case("straight", {"leader": "agent"}, "rhlf", 4),
    )
    yield (
        "circle/random-actions/robot-limits",
        lambda: parallel_case(
            "circle",
            {
                "robot_limits": [((-0.5, 0.6), (-0.5, 0.5))] * 2
                + [((-0.4, 0.5), (-0.4, 0.4))]
            },
            None,
            2,
            9,
        ),
    )
    yield ("s_curve/kanayama", lambda: parallel_case("s_curve", {}, "kanayama", 5))
    yield (
        "batched/random/B8/rhlf",
        lambda: batched_case("random", 8, 1000, 0, {}),
    )
    yield (
        "batched/random/B8/random-actions/normalized",
        lambda: batched_case("random", 8, 900, 3, {"normalize_actions": True}, None),
    )
    yield (
        "batched/paper/B4/rhlf/safety+termination",
        lambda: batched_case("paper", 4, 800, 1, REALISM["safety+termination"]),
    )
    yield (
        "batched/random/B4/rhlf/noise+delay",
        lambda: batched_case("random", 4, 800, 2, REALISM["noise+delay"]),
    )


def run_case(name: str) -> Record:
    """Run the golden case called ``name``."""
    table = dict(cases())
    if name not in table:
        raise KeyError(f"no golden case {name!r}; the cases: {sorted(table)}")
    return table[name]()


def recorded_form(record: Record) -> Recorded:
    """A run in its stored form (``golden/store.py``)."""
    meta, arrays = summarize(record.fields)
    return Recorded(record.steps, dict(record.sums), meta, arrays)


def record(path: Path = GOLDEN_FILE, names: list[str] | None = None) -> None:
    """Run the cases (all, or ``names``) and write their stored form to ``path``."""
    chosen = names if names is not None else [name for name, _ in cases()]
    recordings = {}
    for name in chosen:
        run = run_case(name)
        recordings[name] = recorded_form(run)
        print(f"{name}: {run.steps} steps, {run.sums}", flush=True)
    save(path, recordings, described())


def bit_digest(record: Record) -> str:
    """sha256 of every published array of a run, bit for bit (one machine)."""
    digest = hashlib.sha256()
    for name in sorted(record.fields):
        stream = record.fields[name]
        for step, array in zip(stream.steps, stream.arrays, strict=True):
            value = np.ascontiguousarray(array)
            digest.update(f"{name}{step}{value.dtype.str}{value.shape}".encode())
            digest.update(value.tobytes())
    digest.update(repr(sorted(record.sums.items())).encode())
    return digest.hexdigest()


if __name__ == "__main__":
    record(
        Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN_FILE, sys.argv[2:] or None
    )
