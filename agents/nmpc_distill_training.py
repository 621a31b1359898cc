"""Training the distilled NMPC follower (``formation train --kind nmpc-distill``).

Two stages, both on ``random`` only (never ``paper``, never the held-out
seeds of ``formation_env.evaluation.comparison``), the episodes and the
validation as ``formation_env.agents.gain_schedule_training``'s:

1. **Distillation** (behaviour cloning + DAgger): least squares of the
   network's action (in half-ranges of (22)) on ``nmpc``'s inputs, on the
   states of ``nmpc``'s own episodes and then, for ``dagger_rounds``
   rounds, on the states the student visits. There ``nmpc`` runs in the
   student's shadow: it sees the same observations and is told the
   student's applied inputs (``NMPCPolicy.record_applied``), so its
   measured twist and its rate penalty follow the student's trajectory, as
   the student's own inputs do. One ``nmpc`` per formation (its NLP stays
   small). With ``teacher: privileged`` the teacher is privileged: it sees
   the true error (``env.sim.tracking.error``, what ``FormationEnv.state``
   uses) with the observation's ``v_r, omega_r`` instead of the measured
   (noisy, delayed) observation, so under realism its labels are what
   ``nmpc`` would do knowing the current error; the student still sees only
   its measured features (with ``past_inputs``, its own earlier inputs).
2. **Evolution strategies on J** (9): antithetic Gaussian perturbations of
   the parameters, each scored on the same training episodes
   (``BatchedFormationEnv``), fitness ``-mean log J``, centred ranks, Adam.
   Every ``eval_every`` generations the network is scored on the validation
   seeds (``VALIDATION_SEED_START + k``, ``validation_seeds`` per group of
   ``scenario_options``) by each group's median ``J / J_c`` for each
   controller ``c`` of ``validation_baselines`` (``rhlf-rh`` by default),
   the worst of them per group; the snapshot with the least worst group's
   median (the earliest among equals; the distilled network is the first
   scored) is the agent.

``train.json`` records the command, seed, wall time, the recipe and the
curve.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.batch import BatchedFormationEnv
from formation_env.extras import require
from formation_env.sim.batch_rollout import batch_rollout
from formation_env.storage.files import atomic_write_text

from .gain_schedule_training import (
    TRAIN_SEED_STRIDE,
    VALIDATION_SEED_START,
    _Adam,
    _centered_ranks,
    _seed_options,
    check_distill_es_recipe,
    check_distill_es_run,
    run_in_training_folder,
)
from .nmpc_distill import (
    FEATURES,
    HALF,
    HEAD_FILE,
    KIND,
    WEIGHTS_FILE,
    TwistHistory,
    check_layout,
    feature_count,
    keep_mask,
    population_forward,
    save_nmpc_distill,
    shapes,
    unpack,
)
from .recipe import CONFIG_DIR, Recipe
from .training import TrainResult

CONFIG_FILE = CONFIG_DIR / "nmpc-distill.yaml"
"""The recipe's hyperparameters."""

TEACHERS = ("measured", "privileged")
"""What the teacher sees: the student's observation, or the true error."""

VALIDATION_BASELINES = ("rhlf", "rhlf-rh", "kanayama", "nmpc")
"""The controllers a recipe may validate against."""


@dataclass(frozen=True)
class NMPCDistillConfig(Recipe):
    """The recipe: ``NMPCDistillConfig.from_yaml(path)`` (``agents.recipe``).

    Attributes:
        hidden: The network's hidden layer widths.
        scenario_options: ``random``'s options per group of training
            episodes; each group gets an equal share of every batch.
        bc_episodes: Episodes of ``nmpc`` whose states are labelled.
        dagger_rounds: Rounds of student episodes labelled by ``nmpc``.
        dagger_episodes: Episodes per DAgger round.
        bc_epochs: Passes over the data set per fit (0: no fit).
        bc_batch: Minibatch size of the fit.
        bc_lr: Adam learning rate of the fit (cosine-annealed to 0).
        es_population: Perturbations per generation (even: antithetic pairs).
        es_episodes: Training episodes per generation.
        es_sigma: Standard deviation of the perturbations.
        es_lr: Adam learning rate of the ES step.
        generations: ES generations (0: distillation only).
        eval_every: Generations between validations.
        validation_seeds: Validation seeds per group of ``scenario_options``.
        past_inputs: Earlier inputs among the student's features
            (``TwistHistory``; 0: none).
        twist_features: Whether the measured twist is among them.
        teacher: ``"measured"`` (the student's observation) or
            ``"privileged"`` (the true error, ``teacher_observation``).
        validation_baselines: The controllers ``c`` of the validation's
            ``J / J_c`` (the worst counts).
    """

    hidden: tuple[int, ...] = (64, 64)
    scenario_options: tuple[dict[str, Any], ...] = ({},)
    bc_episodes: int = 64
    dagger_rounds: int = 2
    dagger_episodes: int = 64
    bc_epochs: int = 40
    bc_batch: int = 512
    bc_lr: float = 3e-3
    es_population: int = 20
    es_episodes: int = 32
    es_sigma: float = 0.01
    es_lr: float = 0.005
    generations: int = 120
    eval_every: int = 10
    validation_seeds: int = 16
    past_inputs: int = 0
    twist_features: bool = True
    teacher: str = "measured"
    validation_baselines: tuple[str, ...] = ("rhlf-rh",)

    def __post_init__(self) -> None:
        check_distill_es_recipe(self, rates=("bc_lr", "es_sigma", "es_lr"))
        try:
            check_layout(self.past_inputs, self.twist_features)
        except ValueError as error:
            raise ValueError(f"config {error}") from None
        if self.teacher not in TEACHERS:
            raise ValueError(
                f"config teacher must be one of {list(TEACHERS)}, got "
                f"{self.teacher!r}"
            )
        names = self.validation_baselines
        if (
            not isinstance(names, tuple)
            or not names
            or not all(isinstance(n, str) and n in VALIDATION_BASELINES for n in names)
            or len(set(names)) != len(names)
        ):
            raise ValueError(
                f"config validation_baselines must be a non-empty list of distinct "
                f"names of {list(VALIDATION_BASELINES)}, got {names!r}"
            )

    @property
    def features(self) -> int:
        """The student's input width."""
        return feature_count(self.past_inputs, self.twist_features)

    def record(self) -> dict[str, Any]:
        """The recipe as JSON-ready values."""
        out = asdict(self)
        out["hidden"] = list(self.hidden)
        out["scenario_options"] = [dict(o) for o in self.scenario_options]
        out["validation_baselines"] = list(self.validation_baselines)
        return out


class ShadowTeacher:
    """One ``nmpc`` per formation, told the inputs the driver applied."""

    def __init__(self, formations: int, followers: int) -> None:
        from formation_env.baselines import NMPCPolicy

        self.policies = [NMPCPolicy() for _ in range(formations)]
        self.followers = followers

    def _rows(self, b: int) -> slice:
        return slice(b * self.followers, (b + 1) * self.followers)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``nmpc``'s inputs at the ``(B * m, 5)`` observations."""
        return np.concatenate(
            [p.act(obs[self._rows(b)]) for b, p in enumerate(self.policies)]
        )

    def applied(self, obs: np.ndarray, action: np.ndarray) -> None:
        """Tell each ``nmpc`` the inputs applied (``NMPCPolicy.record_applied``)."""
        for b, p in enumerate(self.policies):
            p.record_applied(obs[self._rows(b)], action[self._rows(b)])


class Rollout:
    """What ``rollout`` measured: ``J`` per formation, the labelled states."""

    def __init__(self, cost: np.ndarray, steps: int) -> None:
        self.cost = cost
        self.steps = steps
        self.features: np.ndarray | None = None
        self.observations: np.ndarray | None = None
        self.labels: np.ndarray | None = None


def teacher_observation(env: BatchedFormationEnv, flat: np.ndarray) -> np.ndarray:
    """``(B * m, 5)``: the followers' true errors (5) and ``flat``'s ``v_r, omega_r``.

    ``flat`` is ``env``'s observation (measured: noisy, delayed), flattened.
    """
    error = env.sim.tracking.error[:, env.agent_rows].reshape(-1, 3)
    return np.concatenate((error, flat[:, 3:5]), axis=1)


def rollout(
    env: BatchedFormationEnv,
    seeds: list[int],
    vectors: np.ndarray | None,
    hidden: list[int],
    *,
    label: bool = False,
    past_inputs: int = 0,
    twist_features: bool = True,
    teacher_kind: str = "measured",
) -> Rollout:
    """One episode per formation: ``P`` networks, or ``nmpc`` itself.

    ``vectors`` ``(P, n)``: member ``p`` drives the formations ``p * B / P
    ..``; ``None``: ``nmpc`` drives. With ``label`` (or ``None``), ``nmpc``
    labels every state (run in the driver's shadow) and the features,
    observations and labels are kept. ``nmpc`` sees the observation, or with
    ``teacher_kind`` ``"privileged"`` ``teacher_observation``. The networks'
    features are ``TwistHistory(past_inputs, twist_features)``'s.

    Raises:
        ValueError: the episodes end at different steps.
    """
    obs = env.reset(seed=list(seeds))
    history = TwistHistory(past_inputs, twist_features)
    privileged = teacher_kind == "privileged"
    teacher = (
        ShadowTeacher(env.num_formations, env.n_agents)
        if label or vectors is None
        else None
    )
    arrays = (
        unpack(vectors, hidden, history.count) if vectors is not None else None
    )
    total = np.zeros(env.num_formations)
    xs, os, ys = [], [], []
    count = 0
    while True:
        flat = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        x = history.features(flat)
        seen = teacher_observation(env, flat) if privileged else flat
        target = teacher.act(seen) if teacher is not None else None
        if arrays is not None:
            action = population_forward(arrays, x, flat)
        else:
            assert target is not None
            action = target
        if teacher is not None:
            assert target is not None
            teacher.applied(seen, action)
            xs.append(x)
            os.append(flat)
            ys.append(target)
        history.update(flat, action)
        out = env.step(action.reshape(obs.shape[:-1] + (2,)))
        count += 1
        total -= out.reward.sum(axis=1)
        ended = out.truncated | out.terminated
        if ended.all():
            break
        if ended.any():
            raise ValueError("the episodes of a rollout must end at the same step")
        obs = out.observation
    result = Rollout(total, count * flat.shape[0])
    if xs:
        result.features = np.concatenate(xs)
        result.observations = np.concatenate(os)
        result.labels = np.concatenate(ys)
    return result


def classical_policy(name: str) -> Any:
    """A new classical controller by its name (one of ``VALIDATION_BASELINES``)."""
    from formation_env.baselines import KanayamaPolicy, NMPCPolicy, RHLFPolicy

    if name == "rhlf":
        return RHLFPolicy()
    if name == "rhlf-rh":
        return RHLFPolicy(mode="receding-horizon")
    if name == "kanayama":
        return KanayamaPolicy()
    if name == "nmpc":
        return NMPCPolicy()
    raise ValueError(
        f"no classical controller {name!r}; known: {list(VALIDATION_BASELINES)}"
    )


class SizedEpisodes:
    """Episodes of ``random`` of several robot counts, one batch per count.

    A ``BatchedFormationEnv`` holds formations of one robot count; a recipe's
    groups may differ in ``n_robots``. Each of ``members`` networks runs every
    episode: batch ``c`` holds, member by member, the episodes of count
    ``c`` (in ``options`` order), so ``rollout``'s member ``p`` drives the
    ``p``-th block of every batch. Costs come back member by member, each in
    ``options`` order.

    Args:
        options: ``random``'s options of each episode.
        members: The networks (or 1: one driver) that run every episode.
    """

    def __init__(self, options: list[dict[str, Any]], members: int = 1) -> None:
        by_count: dict[Any, list[int]] = {}
        for i, opts in enumerate(options):
            by_count.setdefault(opts.get("n_robots"), []).append(i)
        self.episodes = len(options)
        self.members = members
        self.parts = [
            (
                np.array(rows),
                BatchedFormationEnv(
                    members * len(rows),
                    "random",
                    [options[i] for _ in range(members) for i in rows],
                    auto_reset=False,
                ),
            )
            for rows in by_count.values()
        ]

    def env_steps(self, seeds: list[int]) -> int:
        """Env steps (one per follower and control step) of a run on ``seeds``."""
        total = 0
        for rows, env in self.parts:
            env.reset(seed=[seeds[i] for _ in range(self.members) for i in rows])
            total += int(env.episode_steps.max()) * env.num_formations * env.n_agents
        return total

    def run(self, seeds: list[int], drive: Any) -> Rollout:
        """``drive(env, seeds)`` (a ``Rollout``) on every batch, merged.

        ``seeds`` one per episode; the result's ``cost`` is ``(members *
        episodes,)``, member by member, and the labelled states of every
        batch are concatenated.
        """
        cost = np.zeros((self.members, self.episodes))
        steps, kept = 0, []
        for rows, env in self.parts:
            got = drive(env, [seeds[i] for _ in range(self.members) for i in rows])
            cost[:, rows] = got.cost.reshape(self.members, len(rows))
            steps += got.steps
            if got.features is not None:
                kept.append((got.features, got.observations, got.labels))
        result = Rollout(cost.ravel(), steps)
        if kept:
            result.features, result.observations, result.labels = (
                np.concatenate(parts) for parts in zip(*kept, strict=True)
            )
        return result

    def rollout(
        self,
        seeds: list[int],
        vectors: np.ndarray | None,
        hidden: list[int],
        **options: Any,
    ) -> Rollout:
        """``rollout`` (with its keyword ``options``) on every batch."""
        return self.run(
            seeds, lambda env, ss: rollout(env, ss, vectors, hidden, **options)
        )


def initial_vector(
    hidden: list[int], seed: int, features: int = FEATURES
) -> np.ndarray:
    """Glorot-uniform weights (the output layer's a tenth), zero biases."""
    rng = np.random.default_rng(seed)
    parts = []
    for shape in shapes(hidden, features):
        if len(shape) == 1:
            parts.append(np.zeros(shape))
        else:
            bound = np.sqrt(6 / sum(shape)) * (0.1 if shape[0] == 2 else 1.0)
            parts.append(rng.uniform(-bound, bound, shape).ravel())
    return np.concatenate([p.ravel() for p in parts])


def fit(
    features: np.ndarray,
    observations: np.ndarray,
    labels: np.ndarray,
    cfg: NMPCDistillConfig,
    seed: int,
    start: np.ndarray,
) -> np.ndarray:
    """Least squares of the action, in half-ranges of (22), on the labels (torch).

    The unclipped action ``(v_r, omega_r) + S W (h(x) - h(x0))`` against
    ``nmpc``'s input (inside (22)); Adam, the rate cosine-annealed to 0 over
    ``bc_epochs``. Returns the parameters flattened.
    """
    import torch

    torch.manual_seed(seed)
    hidden = list(cfg.hidden)
    params = [
        torch.tensor(a[0].copy(), requires_grad=True)
        for a in unpack(start[None, :], hidden, features.shape[1])
    ]
    x = torch.as_tensor(features)
    target = torch.as_tensor((labels - observations[:, 3:5]) / HALF)
    keep = torch.as_tensor(keep_mask(features.shape[1]))
    optimizer = torch.optim.Adam(params, lr=cfg.bc_lr)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimizer, max(cfg.bc_epochs, 1)
    )
    generator = torch.Generator().manual_seed(seed)
    n = x.shape[0]
    for _ in range(cfg.bc_epochs):
        order = torch.randperm(n, generator=generator)
        for i in range(0, n, cfg.bc_batch):
            idx = order[i : i + cfg.bc_batch]
            h = x[idx]
            h0 = torch.where(keep, h, torch.zeros_like(h))
            for w, b in zip(params[:-1:2], params[1:-1:2], strict=True):
                h = torch.tanh(h @ w.T + b)
                h0 = torch.tanh(h0 @ w.T + b)
            loss = torch.mean(((h - h0) @ params[-1].T - target[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        scheduler.step()
    return np.concatenate([p.detach().numpy().ravel() for p in params])


def train(
    scenario: str = "random",
    timesteps: int = 1,
    out: str | Path = "runs/nmpc-distill",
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
    """Distil ``nmpc`` into the network, tune it on ``J`` by ES, write the best.

    The arguments are ``formation_env.agents.training.train``'s (``formation
    train``); ``timesteps`` caps the ES generations' env steps (one per
    follower and control step), the config's ``generations`` the
    generations.

    Raises:
        FileExistsError: ``out`` holds a run and not ``overwrite``.
        ValueError: a bad config, ``resume``, a scenario other than
            ``random``, a seed above ``MAX_RUN_SEED``, or another ``kind``.
        ImportError: without CasADi (the ``mpc`` extra), before anything is
            written.
    """
    check_distill_es_run(KIND, kind, scenario, timesteps, seed, resume)
    require("mpc", "casadi", what=f"training a {KIND} agent (its teacher is nmpc)")
    say = log or (lambda line: print(line, file=sys.stderr))
    cfg = NMPCDistillConfig.from_yaml(config if config is not None else CONFIG_FILE)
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
    cfg: NMPCDistillConfig,
    out: Path,
    timesteps: int,
    seed: int,
    extra: dict[str, Any],
    command: str,
    say: Any,
) -> TrainResult:
    import torch

    torch.set_num_threads(1)
    start = time.perf_counter()
    groups = [{**o, **extra} for o in cfg.scenario_options]
    next_seed = seed * TRAIN_SEED_STRIDE
    hidden = list(cfg.hidden)
    layout: dict[str, Any] = {
        "past_inputs": cfg.past_inputs,
        "twist_features": cfg.twist_features,
    }
    rng = np.random.default_rng(seed)

    val_seeds, val_options = _seed_options(
        groups, cfg.validation_seeds, VALIDATION_SEED_START
    )
    validation = SizedEpisodes(val_options)

    def classical(name: str) -> np.ndarray:
        """``J`` of the controller ``name`` (a new one per batch) per episode."""

        def drive(env: BatchedFormationEnv, seeds: list[int]) -> Rollout:
            policy = classical_policy(name)
            return Rollout(batch_rollout(policy.act, env, seeds).cost, 0)

        return validation.run(val_seeds, drive).cost

    bases = {name: classical(name) for name in cfg.validation_baselines}
    against = "J / J_" + "|".join(cfg.validation_baselines)

    def validate(vector: np.ndarray) -> dict[str, list[float]]:
        """Per baseline and group the median J / J_c."""
        mine = validation.rollout(
            val_seeds, vector[None, :], hidden, teacher_kind=cfg.teacher, **layout
        ).cost
        return {
            name: [
                float(r)
                for r in np.median((mine / base).reshape(len(groups), -1), axis=1)
            ]
            for name, base in bases.items()
        }

    curve: list[dict[str, Any]] = []
    env_steps = 0

    def score(stage: str, generation: int, vector: np.ndarray) -> None:
        per_baseline = validate(vector)
        per_group = [max(r) for r in zip(*per_baseline.values(), strict=True)]
        entry: dict[str, Any] = {
            "stage": stage,
            "generation": generation,
            "env_steps": env_steps,
            "seconds": round(time.perf_counter() - start, 1),
            "validation_ratio": round(max(per_group), 6),
            "validation_group_ratios": [round(r, 6) for r in per_group],
        }
        if len(per_baseline) > 1:
            entry["validation_baseline_ratios"] = {
                name: [round(r, 6) for r in ratios]
                for name, ratios in per_baseline.items()
            }
        snapshot = out / "checkpoints" / f"{stage}_{generation:05d}"
        save_nmpc_distill(snapshot, vector, hidden, **layout)
        entry["snapshot"] = str(snapshot.relative_to(out))
        curve.append(entry)
        say(
            f"{KIND}: {stage} {generation}: validation median {against} per "
            f"group {' '.join(f'{r:.4f}' for r in per_group)} "
            f"({entry['seconds']:.0f} s)"
        )

    # 1. Behaviour cloning on nmpc's episodes, then DAgger on the student's.
    vector = initial_vector(hidden, seed, cfg.features)
    data: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for round_ in range(cfg.dagger_rounds + 1):
        episodes = cfg.bc_episodes if round_ == 0 else cfg.dagger_episodes
        seeds, options = _seed_options(groups, episodes // len(groups) or 1, next_seed)
        next_seed += len(seeds)
        driver = None if round_ == 0 else vector[None, :]
        got = SizedEpisodes(options).rollout(
            seeds, driver, hidden, label=True, teacher_kind=cfg.teacher, **layout
        )
        assert got.features is not None
        assert got.observations is not None and got.labels is not None
        data.append((got.features, got.observations, got.labels))
        x, o, y = (np.concatenate(parts) for parts in zip(*data, strict=True))
        vector = fit(x, o, y, cfg, seed + round_, vector)
        score("bc" if round_ == 0 else "dagger", round_, vector)

    # 2. ES on J.
    pop = cfg.es_population
    per_group = max(1, cfg.es_episodes // len(groups))
    seeds0, options0 = _seed_options(groups, per_group, 0)
    population = SizedEpisodes(options0, members=pop)
    steps_per_generation = population.env_steps(
        [next_seed + k for k in range(len(seeds0))]
    )
    if cfg.generations and steps_per_generation > timesteps:
        say(
            f"{KIND}: --timesteps {timesteps:,} is less than one ES generation "
            f"({steps_per_generation:,} env steps): distillation only"
        )
    theta = vector
    adam = _Adam(theta.size, cfg.es_lr)
    for generation in range(1, cfg.generations + 1):
        if env_steps + steps_per_generation > timesteps:
            break
        eps = rng.standard_normal((pop // 2, theta.size))
        vectors = np.concatenate(
            [theta + cfg.es_sigma * eps, theta - cfg.es_sigma * eps]
        )
        seeds = [next_seed + k for k in range(len(seeds0))]
        next_seed += len(seeds0)
        result = population.rollout(
            seeds, vectors, hidden, teacher_kind=cfg.teacher, **layout
        )
        fitness = -np.log(result.cost).reshape(pop, len(seeds0)).mean(axis=1)
        ranks = _centered_ranks(fitness)
        gradient = (ranks[: pop // 2] - ranks[pop // 2 :]) @ eps / (pop * cfg.es_sigma)
        theta = theta + adam.step(gradient)
        env_steps += result.steps
        if generation % cfg.eval_every == 0 or generation == cfg.generations:
            score("es", generation, theta)

    best = min(curve, key=lambda e: e["validation_ratio"])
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
        "features": cfg.features,
        "validation": {
            "seeds": f"random {VALIDATION_SEED_START} ... "
            f"{VALIDATION_SEED_START + cfg.validation_seeds - 1} per group",
            **{
                f"{name.replace('-', '_')}_mean_J": round(float(np.mean(base)), 6)
                for name, base in bases.items()
            },
            "chosen": best["snapshot"],
            "chosen_ratio": best["validation_ratio"],
            "curve": curve,
        },
    }
    atomic_write_text(out / "train.json", json.dumps(record, indent=2))
    say(
        f"{KIND}: kept {best['snapshot']} (validation median {against} "
        f"{best['validation_ratio']:.4f} in its worst group) after {seconds:.0f} s"
    )
    return TrainResult(
        out=out, timesteps=env_steps, seconds=seconds, steps_this_run=env_steps
    )
