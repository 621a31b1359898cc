"""Training the learned gain schedule (``formation train --kind gain-schedule``).

Two stages, both on ``random`` only (never ``paper``, never the held-out
seeds of ``formation_env.evaluation.comparison``):

1. **Distillation** (behaviour cloning + DAgger): the network is fitted to
   the margins ``rhlf-rh`` chooses (its receding-horizon search,
   ``formation_env.baselines.receding_horizon.plan``), in log space, on the states that
   ``rhlf-rh`` visits and then, for ``dagger_rounds`` rounds, on the states
   the student itself visits, labelled by the same search.
2. **Evolution strategies on J**: antithetic Gaussian perturbations of the
   network's parameters, each scored by the paper's ``J`` (9) of whole
   episodes (``BatchedFormationEnv``, every perturbation on the same
   training episodes: common random numbers), the fitness ``-mean(log J +
   late_weight * log J_late)`` (``J_late``: the part of ``J`` from
   ``late_after`` s on) ranked, then an Adam step. Every ``eval_every``
   generations the network is scored on the validation seeds
   (``VALIDATION_SEED_START + k``, ``validation_seeds`` per group of
   ``scenario_options``) by each group's median of ``J / J_rhlf-rh``; among
   the snapshots whose median late ratio ``J_late / J_late,rhlf-rh`` is at
   most 1, the one with the least worst group's median (the earliest among
   equals) is the agent. The distilled network is the first one scored.

``train.json`` records the command, seed, wall time, the recipe and the
curve (generation, env steps, seconds, validation ratio).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.batch import BatchedFormationEnv
from formation_env.sim.batch_rollout import batch_rollout
from formation_env.storage.files import atomic_write_text
from formation_env.storage.reading import shorten

from .checkpoints import (
    check_timesteps,
    clear_earlier_run,
    recorded_command,
    training_folder,
)
from .gain_schedule import (
    HEAD_FILE,
    KIND,
    LOG_CENTER,
    LOG_HALF,
    WEIGHTS_FILE,
    GainNetwork,
    GainSchedulePolicy,
    features,
    law_with_margins,
    save_gain_schedule,
)
from .recipe import CONFIG_DIR, MAX_FORMATIONS, Recipe, check_layer_widths
from .training import TrainResult

CONFIG_FILE = CONFIG_DIR / "gain-schedule.yaml"
"""The recipe's hyperparameters."""

VALIDATION_SEED_START = 500_000_000
"""Validation seeds of ``random`` are ``VALIDATION_SEED_START + k``: far above
the training seeds and below the held-out seeds of the comparison
(``formation_env.evaluation.comparison.HELD_OUT_SEED_START``)."""

TRAIN_SEED_STRIDE = 10_000_000
"""Training episodes of run seed ``s`` are seeds ``s * TRAIN_SEED_STRIDE + k``."""

MAX_RUN_SEED = VALIDATION_SEED_START // TRAIN_SEED_STRIDE - 1
"""The largest run seed whose training seeds stay below the validation seeds."""

MAX_LABELLED_EPISODES = 4096
"""The most episodes whose states distillation keeps (``bc_episodes +
dagger_rounds * dagger_episodes``; a 3-robot episode is about 110 kB)."""


def check_distill_es_recipe(
    cfg: Any, rates: tuple[str, ...], nonnegative: tuple[str, ...] = ()
) -> None:
    """The checks of a distil-then-evolve recipe (gain-schedule, nmpc-distill).

    The episode counts are integers >= 1 (``bc_epochs``, ``dagger_rounds`` and
    ``generations`` >= 0), ``es_population`` is even (antithetic pairs), the
    ``rates`` are numbers > 0 and the ``nonnegative`` ones >= 0, ``hidden``
    holds layer widths, ``scenario_options`` is a non-empty list of option
    mappings, and what is kept or stepped at once stays within
    ``MAX_LABELLED_EPISODES`` and ``MAX_FORMATIONS``.

    Raises:
        ValueError: naming the first key that is wrong, what it is and what
            is allowed.
    """
    counts = (
        "bc_episodes",
        "dagger_episodes",
        "bc_batch",
        "es_population",
        "es_episodes",
        "eval_every",
        "validation_seeds",
    )
    zeros = ("bc_epochs", "dagger_rounds", "generations")
    for name in (*counts, *zeros):
        value = getattr(cfg, name)
        low = 0 if name in zeros else 1
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(
                f"config {name} must be an integer >= {low}, got {shorten(value)}"
            )
    if cfg.es_population % 2:
        raise ValueError(
            f"config es_population must be even (antithetic pairs), got "
            f"{cfg.es_population}"
        )
    for name in (*rates, *nonnegative):
        value = getattr(cfg, name)
        zero = name in nonnegative
        if not (
            isinstance(value, (int, float))
            and not isinstance(value, bool)
            and np.isfinite(value)
            and (value >= 0 if zero else value > 0)
        ):
            bound = ">= 0" if zero else "> 0"
            raise ValueError(
                f"config {name} must be a number {bound}, got {shorten(value)}"
            )
    check_layer_widths("hidden", cfg.hidden)
    if not cfg.scenario_options or not all(
        isinstance(o, dict) for o in cfg.scenario_options
    ):
        raise ValueError(
            "config scenario_options must be a list of option mappings, got "
            f"{shorten(cfg.scenario_options)}"
        )
    groups = len(cfg.scenario_options)
    sizes = (
        (
            "bc_episodes + dagger_rounds * dagger_episodes",
            cfg.bc_episodes + cfg.dagger_rounds * cfg.dagger_episodes,
            MAX_LABELLED_EPISODES,
            "episodes whose states are kept in memory",
        ),
        (
            "es_population * es_episodes",
            cfg.es_population * max(cfg.es_episodes, groups),
            MAX_FORMATIONS,
            "formations stepped at once",
        ),
        (
            "validation_seeds * len(scenario_options)",
            cfg.validation_seeds * groups,
            MAX_FORMATIONS,
            "formations stepped at once",
        ),
    )
    for name, size, limit, what in sizes:
        if size > limit:
            raise ValueError(
                f"config {name} must be at most {limit:,} ({what}), got {size:,}"
            )


def check_distill_es_run(
    trainer: str,
    kind: str | None,
    scenario: str,
    timesteps: int,
    seed: int,
    resume: bool,
) -> None:
    """The arguments a distil-then-evolve trainer takes (``trainer``: its kind).

    Raises:
        ValueError: another ``kind``, a scenario other than ``random``, a bad
            ``timesteps``, a seed outside ``[0, MAX_RUN_SEED]``, or ``resume``.
    """
    if kind not in (None, trainer):
        raise ValueError(f"this trainer makes {trainer!r} agents, not {kind!r}")
    if scenario != "random":
        raise ValueError(
            f"{trainer} trains on 'random' only (paper is held out), got {scenario!r}"
        )
    check_timesteps(timesteps)
    if not 0 <= seed <= MAX_RUN_SEED:
        raise ValueError(
            f"{trainer}: seed must be in [0, {MAX_RUN_SEED}] (its training episodes "
            f"stay below the validation seeds), got {seed}"
        )
    if resume:
        raise ValueError(f"{trainer} runs do not resume: start over with --overwrite")


def run_in_training_folder(
    out: str | Path,
    scenario: str,
    config: str | Path | None,
    overwrite: bool,
    agent_files: tuple[str, ...],
    command: str | None,
    run: Callable[[Path, str], TrainResult],
) -> TrainResult:
    """``run(out, recorded command)`` in ``out`` held as a training folder.

    ``out`` is held by ``checkpoints.training_folder`` (its marker and lock);
    an earlier run's ``agent_files``, ``train.json`` and ``checkpoints`` are
    cleared first (only with ``overwrite``; else ``FileExistsError``).
    """
    out = Path(out)
    outputs = [out / n for n in (*agent_files, "train.json", "checkpoints")]
    with training_folder(out, scenario, config):
        clear_earlier_run(out, outputs, overwrite)
        return run(out, recorded_command(command))


@dataclass(frozen=True)
class GainScheduleConfig(Recipe):
    """The recipe: ``GainScheduleConfig.from_yaml(path)`` (``agents.recipe``).

    Attributes:
        hidden: The network's hidden layer widths.
        scenario_options: ``random``'s options per group of training
            episodes; each group gets an equal share of every batch.
        bc_episodes: Episodes of ``rhlf-rh`` whose states are labelled.
        dagger_rounds: Rounds of student rollouts labelled by the search.
        dagger_episodes: Episodes per DAgger round.
        bc_epochs: Passes over the data set per fit (0: no distillation, the
            network keeps torch's initialization; an ablation).
        bc_batch: Minibatch size of the fit.
        bc_lr: Adam learning rate of the fit.
        es_population: Perturbations per generation (even: antithetic pairs).
        es_episodes: Training episodes per generation (all perturbations
            run each of them).
        es_sigma: Standard deviation of the perturbations.
        es_lr: Adam learning rate of the ES step.
        late_weight: Shaping of the ES fitness only: ``-mean(log J +
            late_weight * log J_late)``, ``J_late`` the part of ``J`` from
            ``late_after`` s on (the steady state, where ``J`` pays little
            but the RMS error after 20 s is measured).
        late_after: When the late part starts, s. Validation keeps only
            the snapshots whose median ``J_late / J_late,rhlf-rh`` is at
            most 1 (all, if none is), then the least median ``J`` ratio.
        generations: ES generations (0: distillation only).
        eval_every: Generations between validations.
        validation_seeds: Validation seeds per group of ``scenario_options``.
    """

    hidden: tuple[int, ...] = (32, 32)
    scenario_options: tuple[dict[str, Any], ...] = ({},)
    bc_episodes: int = 64
    dagger_rounds: int = 2
    dagger_episodes: int = 64
    bc_epochs: int = 30
    bc_batch: int = 1024
    bc_lr: float = 3e-3
    es_population: int = 20
    es_episodes: int = 32
    es_sigma: float = 0.02
    es_lr: float = 0.01
    late_weight: float = 0.0
    late_after: float = 20.0
    generations: int = 200
    eval_every: int = 10
    validation_seeds: int = 48

    def __post_init__(self) -> None:
        check_distill_es_recipe(
            self,
            rates=("bc_lr", "es_sigma", "es_lr"),
            nonnegative=("late_weight", "late_after"),
        )

    def record(self) -> dict[str, Any]:
        """The recipe as JSON-ready values."""
        out = asdict(self)
        out["hidden"] = list(self.hidden)
        out["scenario_options"] = [dict(o) for o in self.scenario_options]
        return out


def _groups(cfg: GainScheduleConfig, extra: dict[str, Any]) -> list[dict[str, Any]]:
    return [{**o, **extra} for o in cfg.scenario_options]


def _seed_options(
    groups: list[dict[str, Any]], per_group: int, first: int
) -> tuple[list[int], list[dict[str, Any]]]:
    """Seeds ``first ..`` and each episode's options, ``per_group`` per group."""
    seeds, options = [], []
    for g, opts in enumerate(groups):
        seeds += [first + g * per_group + k for k in range(per_group)]
        options += [opts] * per_group
    return seeds, options


def teacher_log_margins(obs: np.ndarray) -> np.ndarray:
    """``rhlf-rh``'s chosen margins at ``(N, 5)`` observations, in log space."""
    from formation_env.baselines import RHLFPolicy
    from formation_env.baselines.receding_horizon import plan

    teacher = RHLFPolicy(mode="receding-horizon")
    return np.log(plan(obs, teacher.gains, teacher.receding_horizon).margins)


def fit(
    obs: np.ndarray,
    target: np.ndarray,
    cfg: GainScheduleConfig,
    seed: int,
    start: GainNetwork | None,
) -> GainNetwork:
    """Least squares of the network's log-margins on ``target`` (torch, Adam)."""
    import torch

    torch.manual_seed(seed)
    widths = [5, *cfg.hidden, 3]
    layers: list[Any] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        layers += [torch.nn.Linear(a, b, dtype=torch.float64), torch.nn.Tanh()]
    net = torch.nn.Sequential(*layers)
    if start is not None:
        linear = [m for m in net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for layer, w, bias in zip(linear, start.weights, start.biases, strict=True):
                layer.weight.copy_(torch.as_tensor(w))
                layer.bias.copy_(torch.as_tensor(bias))
    x = torch.as_tensor(features(obs))
    y = torch.as_tensor((target - LOG_CENTER) / LOG_HALF).clamp(-0.999, 0.999)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.bc_lr)
    generator = torch.Generator().manual_seed(seed)
    n = x.shape[0]
    for _ in range(cfg.bc_epochs):
        order = torch.randperm(n, generator=generator)
        for i in range(0, n, cfg.bc_batch):
            idx = order[i : i + cfg.bc_batch]
            loss = torch.mean((net(x[idx]) - y[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    return GainNetwork(
        tuple(m.weight.detach().numpy().copy() for m in linear),
        tuple(m.bias.detach().numpy().copy() for m in linear),
    )


def population_act(vectors: np.ndarray, hidden: list[int], per_member: int) -> Any:
    """``act`` for ``P`` networks: member ``p`` acts on rows ``p * per_member ..``."""
    shapes = GainNetwork.shapes(hidden)
    p = vectors.shape[0]
    arrays, at = [], 0
    for shape in shapes:
        size = int(np.prod(shape))
        arrays.append(vectors[:, at : at + size].reshape((p, *shape)))
        at += size
    weights, biases = arrays[0::2], arrays[1::2]

    def act(obs: np.ndarray) -> np.ndarray:
        x = features(obs).reshape(p, per_member, 5)
        for w, b in zip(weights, biases, strict=True):
            x = np.tanh(np.einsum("pni,poi->pno", x, w) + b[:, None, :])
        margins = np.exp(LOG_CENTER + LOG_HALF * x).reshape(-1, 3)
        return law_with_margins(obs, margins)

    return act


class _Adam:
    def __init__(self, size: int, lr: float) -> None:
        self.m, self.v, self.t, self.lr = np.zeros(size), np.zeros(size), 0, lr

    def step(self, gradient: np.ndarray) -> np.ndarray:
        self.t += 1
        self.m = 0.9 * self.m + 0.1 * gradient
        self.v = 0.999 * self.v + 0.001 * gradient**2
        m_hat = self.m / (1 - 0.9**self.t)
        v_hat = self.v / (1 - 0.999**self.t)
        return self.lr * m_hat / (np.sqrt(v_hat) + 1e-8)


def _centered_ranks(values: np.ndarray) -> np.ndarray:
    ranks = np.empty(len(values))
    ranks[np.argsort(values)] = np.arange(len(values))
    return ranks / (len(values) - 1) - 0.5


def train(
    scenario: str = "random",
    timesteps: int = 1,
    out: str | Path = "runs/gain-schedule",
    *,
    seed: int = 0,
    config: str | Path | None = None,
    resume: bool = False,
    trust_pickles: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    kind: str | None = KIND,
    scenario_options: dict[str, Any] | None = None,
    command: str | None = None,
    log: Any = None,
) -> TrainResult:
    """Distil ``rhlf-rh`` into the network, tune it on ``J`` by ES, write the best.

    The arguments are ``formation_env.agents.training.train``'s (``formation train``);
    ``timesteps`` caps the ES generations' env steps (one per follower and
    control step), the config's ``generations`` the generations.

    Raises:
        FileExistsError: ``out`` holds a run and not ``overwrite``.
        ValueError: a bad config, ``resume``, a scenario other than
            ``random``, a seed above ``MAX_RUN_SEED``, or another ``kind``.
    """
    check_distill_es_run(KIND, kind, scenario, timesteps, seed, resume)
    say = log or (lambda line: print(line, file=sys.stderr))
    cfg = GainScheduleConfig.from_yaml(config if config is not None else CONFIG_FILE)
    extra = dict(scenario_options or {})
    return run_in_training_folder(
        out,
        scenario,
        config,
        overwrite,
        (WEIGHTS_FILE, HEAD_FILE),
        command,
        lambda folder, recorded: _train(
            cfg, folder, timesteps, seed, extra, recorded, say
        ),
    )


def _train(
    cfg: GainScheduleConfig,
    out: Path,
    timesteps: int,
    seed: int,
    extra: dict[str, Any],
    command: str,
    say: Any,
) -> TrainResult:
    from formation_env.baselines import RHLFPolicy

    start = time.perf_counter()
    groups = _groups(cfg, extra)
    next_seed = seed * TRAIN_SEED_STRIDE
    hidden = list(cfg.hidden)
    rng = np.random.default_rng(seed)

    # Validation: rhlf-rh's J once, the ratio of every candidate to it.
    val_seeds, val_options = _seed_options(
        groups, cfg.validation_seeds, VALIDATION_SEED_START
    )
    val_env = BatchedFormationEnv(
        len(val_seeds), "random", val_options, auto_reset=False
    )
    teacher = RHLFPolicy(mode="receding-horizon")
    base = batch_rollout(teacher.act, val_env, val_seeds, late_after=cfg.late_after)

    def validate(network: GainNetwork) -> tuple[list[float], float]:
        """Per group the median J / J_rhlf-rh; the median late ratio of all."""
        mine = batch_rollout(
            GainSchedulePolicy(network).act,
            val_env,
            val_seeds,
            late_after=cfg.late_after,
        )
        ratios = (mine.cost / base.cost).reshape(len(groups), -1)
        return (
            [float(r) for r in np.median(ratios, axis=1)],
            float(np.median(mine.late_cost / base.late_cost)),
        )

    # 1. Behaviour cloning on rhlf-rh's states, then DAgger on the student's.
    seeds, options = _seed_options(
        groups, cfg.bc_episodes // len(groups) or 1, next_seed
    )
    next_seed += len(seeds)
    env = BatchedFormationEnv(len(seeds), "random", options, auto_reset=False)
    states = batch_rollout(teacher.act, env, seeds, record=True).states
    assert states is not None
    labels = teacher_log_margins(states)
    network = fit(states, labels, cfg, seed, None)
    curve: list[dict[str, Any]] = []
    env_steps = 0

    def score(stage: str, generation: int) -> None:
        per_group, late = validate(network)
        ratio = max(per_group)
        entry = {
            "stage": stage,
            "generation": generation,
            "env_steps": env_steps,
            "seconds": round(time.perf_counter() - start, 1),
            "validation_ratio": round(ratio, 6),
            "validation_group_ratios": [round(r, 6) for r in per_group],
            "validation_late_ratio": round(late, 6),
        }
        curve.append(entry)
        snapshot = out / "checkpoints" / f"{stage}_{generation:05d}"
        save_gain_schedule(snapshot, network)
        entry["snapshot"] = str(snapshot.relative_to(out))
        say(
            f"{KIND}: {stage} {generation}: validation median J / J_rhlf-rh "
            f"per group {' '.join(f'{r:.4f}' for r in per_group)}, late "
            f"{late:.4f} ({entry['seconds']:.0f} s)"
        )

    score("bc", 0)
    for round_ in range(1, cfg.dagger_rounds + 1):
        seeds, options = _seed_options(
            groups, cfg.dagger_episodes // len(groups) or 1, next_seed
        )
        next_seed += len(seeds)
        env = BatchedFormationEnv(len(seeds), "random", options, auto_reset=False)
        visited = batch_rollout(
            GainSchedulePolicy(network).act, env, seeds, record=True
        ).states
        assert visited is not None
        states = np.concatenate([states, visited])
        labels = np.concatenate([labels, teacher_log_margins(visited)])
        network = fit(states, labels, cfg, seed + round_, network)
        score("dagger", round_)

    # 2. ES on J.
    per_group = max(1, cfg.es_episodes // len(groups))
    seeds0, options0 = _seed_options(groups, per_group, 0)
    pop = cfg.es_population
    env = BatchedFormationEnv(
        pop * len(seeds0),
        "random",
        [o for _ in range(pop) for o in options0],
        auto_reset=False,
    )
    theta = network.vector()
    adam = _Adam(theta.size, cfg.es_lr)
    # Every generation runs the same count of env steps: known before the first.
    env.reset(seed=[next_seed + k for _ in range(pop) for k in range(len(seeds0))])
    steps_per_generation = (
        int(env.episode_steps.max()) * env.num_formations * env.n_agents
    )
    if cfg.generations and steps_per_generation > timesteps:
        say(
            f"{KIND}: --timesteps {timesteps:,} is less than one ES generation "
            f"({steps_per_generation:,} env steps: es_population {pop} x "
            f"{len(seeds0)} episodes x {env.n_agents} followers x "
            f"{int(env.episode_steps.max())} steps): distillation only"
        )
    for generation in range(1, cfg.generations + 1):
        if env_steps + steps_per_generation > timesteps:
            break
        eps = rng.standard_normal((pop // 2, theta.size))
        vectors = np.concatenate(
            [theta + cfg.es_sigma * eps, theta - cfg.es_sigma * eps]
        )
        seeds = [next_seed + k for k in range(len(seeds0))]
        next_seed += len(seeds0)
        result = batch_rollout(
            population_act(vectors, hidden, len(seeds0) * env.n_agents),
            env,
            [s for _ in range(pop) for s in seeds],
            late_after=cfg.late_after,
        )
        taken = result.steps
        late = np.log(np.maximum(result.late_cost, 1e-300))
        log_j = np.log(result.cost) + cfg.late_weight * late
        fitness = -log_j.reshape(pop, len(seeds0)).mean(axis=1)
        ranks = _centered_ranks(fitness)
        weight = ranks[: pop // 2] - ranks[pop // 2 :]
        gradient = weight @ eps / (pop * cfg.es_sigma)
        theta = theta + adam.step(gradient)
        network = GainNetwork.from_vector(theta, hidden)
        env_steps += taken
        if generation % cfg.eval_every == 0 or generation == cfg.generations:
            score("es", generation)

    steady = [e for e in curve if e["validation_late_ratio"] <= 1.0]
    best = min(steady or curve, key=lambda e: e["validation_ratio"])
    for name in (WEIGHTS_FILE, HEAD_FILE):
        shutil.copyfile(out / best["snapshot"] / name, out / name)
    seconds = time.perf_counter() - start
    record = {
        "command": command,
        "scenario": "random",
        "seed": seed,
        "train_seconds": round(seconds, 1),
        "env_steps": env_steps,
        "options": extra,
        "config": cfg.record(),
        "validation": {
            "seeds": f"random {VALIDATION_SEED_START} ... "
            f"{VALIDATION_SEED_START + cfg.validation_seeds - 1} per group",
            "rhlf_rh_mean_J": round(float(np.mean(base.cost)), 6),
            "chosen": best["snapshot"],
            "chosen_ratio": best["validation_ratio"],
            "chosen_late_ratio": best["validation_late_ratio"],
            "curve": curve,
        },
    }
    atomic_write_text(out / "train.json", json.dumps(record, indent=2))
    say(
        f"{KIND}: kept {best['snapshot']} (validation median J / J_rhlf-rh "
        f"{best['validation_ratio']:.4f} in its worst group) after {seconds:.0f} s"
    )
    return TrainResult(
        out=out, timesteps=env_steps, seconds=seconds, steps_this_run=env_steps
    )
