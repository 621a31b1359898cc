"""A feasibility prototype: ``nmpc`` distilled into an MLP follower, then ES on J.

``python scripts/nmpc_distillation.py [--out runs/nmpc-distill] [--seed S]
[--bc-episodes N] [--dagger-rounds R] [--dagger-episodes N] [--generations G]
[--eval-every E] [--held-out K]`` trains and measures a learned follower that
sees what ``nmpc`` sees (``formation_env.baselines.nmpc``): its observation
``(x_e, y_e, theta_e, v_r, omega_r)`` (5), its previous observation and the
input it applied last. From the previous and current error and that input
the desired pose's body twist is measured exactly as ``nmpc`` measures it
(``measured_twist``, with its gates ``MAX_MEASURED_SPEED`` and
``measured_jump``); the network's input is the observation, that twist less
``(v_r, 0, omega_r)`` and the last input less ``(v_r, omega_r)`` (10
numbers, scaled). Its action is

    (v, omega) = clip((v_r, omega_r) + S W (h(x) - h(x0)))  to (22),

``h`` the ``tanh`` hidden layers, ``W`` the output layer (no bias), ``S`` the
half-ranges of (22) and ``x0`` the input with everything but ``v_r,
omega_r`` set to 0: at zero error, with the desired pose moving at the
reference velocities and the last input the reference's, the action is
exactly ``(v_r, omega_r)`` and the error dynamics (6) keep the error at 0
(``agents/feedback.py``).

Training, on ``random`` training seeds only (``TRAIN_SEED_STRIDE * seed +
k``; the groups of ``agents/config/gain-schedule.yaml``):

1. behaviour cloning on ``nmpc``'s own episodes, then ``--dagger-rounds``
   rounds of DAgger: the student drives, ``nmpc`` runs in its shadow (fed
   the observations and the student's applied inputs: its warm start, the
   measured twist and the rate penalty's last input all follow the
   student's trajectory) and labels every state; least squares on the
   labels (torch);
2. evolution strategies on ``J`` (9): antithetic pairs, centred ranks,
   Adam (``agents.gain_schedule_training``'s pieces), fitness ``-mean log J``
   over ``--es-episodes`` training episodes per generation; every
   ``--eval-every`` generations the median ``J / J_rhlf-rh`` over the
   validation seeds (``VALIDATION_SEED_START + k``) is measured and the best
   snapshot kept.

Measured after DAgger and after ES: ``J`` on ``paper`` and the median per
seed of ``J / J_c`` against ``nmpc``, ``rhlf-rh`` and ``kanayama`` over the
first ``--held-out`` held-out seeds of ``formation compare``
(``HELD_OUT_SEED_START + k``; never trained or selected on). Results go to
``OUT/results.json`` and the networks to ``OUT/*.npz``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.agents.gain_schedule_training import (
    TRAIN_SEED_STRIDE,
    VALIDATION_SEED_START,
    _Adam,
    _centered_ranks,
)
from formation_env.baselines import KanayamaPolicy, NMPCPolicy, RHLFPolicy
from formation_env.baselines.nmpc import MAX_MEASURED_SPEED, measured_twist
from formation_env.batch import BatchedFormationEnv
from formation_env.evaluation.comparison import HELD_OUT_SEED_START
from formation_env.model.unicycle import PAPER_LIMITS
from formation_env.sim.batch_rollout import batch_rollout

GROUPS: tuple[dict[str, Any], ...] = (
    {},
    {},
    {"initial_noise": [1.0, 1.2]},
    {"initial_noise": [1.0, 1.2], "graph": [[1], [1, 2]]},
)
"""``random``'s options per group (``agents/config/gain-schedule.yaml``)."""

FEATURES = 10
LOW = np.array([PAPER_LIMITS.v_min, PAPER_LIMITS.omega_min])
HIGH = np.array([PAPER_LIMITS.v_max, PAPER_LIMITS.omega_max])
HALF = (HIGH - LOW) / 2
SCALE = np.array([0.5, 0.5, np.pi, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
"""Each feature is divided by this, then clipped to +-5."""
KEEP = np.zeros(FEATURES, dtype=bool)
KEEP[3:5] = True
"""``x0`` keeps only ``v_r, omega_r``."""
JUMP = 0.05
"""``NMPCConfig.measured_jump``'s default."""
DT = 0.1


class History:
    """Per row: the last error, the input applied after it, the last twist."""

    def __init__(self) -> None:
        self.previous: np.ndarray | None = None
        self.applied: np.ndarray | None = None
        self.twist: np.ndarray | None = None

    def features(self, obs: np.ndarray) -> np.ndarray:
        """``(N, 10)`` scaled features at ``(N, 5)`` observations.

        The twist is ``NMPCPolicy._twist``'s: measured, unless faster than
        ``MAX_MEASURED_SPEED`` or moved by more than ``JUMP`` since the last
        measurement (or there is none), then ``(v_r, 0, omega_r)``.
        """
        observed = np.column_stack((obs[:, 3], np.zeros(len(obs)), obs[:, 4]))
        if self.previous is None or self.applied is None:
            twist, applied = observed, np.clip(obs[:, 3:5], LOW, HIGH)
        else:
            measured = measured_twist(self.previous, obs[:, :3], self.applied, DT)
            ok = np.all(np.abs(measured) <= MAX_MEASURED_SPEED, axis=-1)
            if self.twist is None:
                ok &= False
            else:
                ok &= np.all(np.abs(measured - self.twist) <= JUMP, axis=-1)
            self.twist = measured
            twist, applied = np.where(ok[:, None], measured, observed), self.applied
        x = np.concatenate((obs, twist - observed, applied - obs[:, 3:5]), axis=1)
        return np.clip(x / SCALE, -5.0, 5.0)

    def update(self, obs: np.ndarray, applied: np.ndarray) -> None:
        """After acting: remember the error and the applied input."""
        self.previous = obs[:, :3].copy()
        self.applied = np.asarray(applied, dtype=np.float64).copy()


def shapes(hidden: list[int]) -> list[tuple[int, ...]]:
    """``(w0, b0, w1, b1, ..., w_out)``; the output layer has no bias."""
    widths = [FEATURES, *hidden]
    out: list[tuple[int, ...]] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        out += [(b, a), (b,)]
    return [*out, (2, widths[-1])]


def unpack(vectors: np.ndarray, hidden: list[int]) -> list[np.ndarray]:
    """``(P, n)`` parameter vectors to per-member arrays ``(P, *shape)``."""
    arrays, at = [], 0
    for shape in shapes(hidden):
        size = int(np.prod(shape))
        arrays.append(vectors[:, at : at + size].reshape((len(vectors), *shape)))
        at += size
    return arrays


def forward(arrays: list[np.ndarray], x: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Actions ``(P * n, 2)``: member ``p`` acts on rows ``p * n ..``."""
    p = arrays[0].shape[0]
    x = x.reshape(p, -1, FEATURES)
    x0 = np.where(KEEP, x, 0.0)
    hidden = arrays[:-1]
    for w, b in zip(hidden[0::2], hidden[1::2], strict=True):
        x = np.tanh(np.einsum("pni,poi->pno", x, w) + b[:, None, :])
        x0 = np.tanh(np.einsum("pni,poi->pno", x0, w) + b[:, None, :])
    out = np.einsum("pni,poi->pno", x - x0, arrays[-1]).reshape(-1, 2)
    return np.clip(obs[:, 3:5] + HALF * out, LOW, HIGH)


class Teacher:
    """``nmpc`` per formation (its NLPs stay small), fed the applied inputs."""

    def __init__(self, formations: int, followers: int) -> None:
        self.policies = [NMPCPolicy() for _ in range(formations)]
        self.m = followers

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``nmpc``'s inputs at ``(B * m, 5)`` observations."""
        return np.concatenate(
            [
                p.act(obs[b * self.m : (b + 1) * self.m])
                for b, p in enumerate(self.policies)
            ]
        )

    def applied(self, obs: np.ndarray, action: np.ndarray) -> None:
        """Tell each ``nmpc`` the input that was applied (not its own)."""
        for b, p in enumerate(self.policies):
            rows = slice(b * self.m, (b + 1) * self.m)
            p._last[self.m] = (obs[rows, :3].copy(), action[rows].copy())


def rollout(
    env: BatchedFormationEnv,
    seeds: list[int],
    vectors: np.ndarray | None,
    hidden: list[int],
    *,
    label: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``J`` per formation; with ``label``, the features and nmpc's inputs.

    ``vectors`` (``(P, n)``, formation blocks of ``B / P``) drive, or with
    ``None`` nmpc itself drives.
    """
    obs = env.reset(seed=list(seeds))
    history = History()
    teacher = (
        Teacher(env.num_formations, env.n_agents) if label or vectors is None else None
    )
    arrays = unpack(vectors, hidden) if vectors is not None else None
    total = np.zeros(env.num_formations)
    xs, ys = [], []
    while True:
        flat = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        x = history.features(flat)
        target = teacher.act(flat) if teacher is not None else None
        action = forward(arrays, x, flat) if arrays is not None else target
        assert action is not None
        if teacher is not None:
            teacher.applied(flat, action)
            xs.append(x)
            ys.append(target)
        history.update(flat, action)
        out = env.step(action.reshape(obs.shape[:-1] + (2,)))
        total -= out.reward.sum(axis=1)
        if (out.truncated | out.terminated).all():
            break
        obs = out.observation
    if not xs:
        return total, None, None
    return total, np.concatenate(xs), np.concatenate(ys)


def fit(
    x: np.ndarray,
    y: np.ndarray,
    obs_ref: np.ndarray,
    hidden: list[int],
    start: np.ndarray | None,
    seed: int,
    epochs: int,
) -> np.ndarray:
    """Least squares (in half-ranges of (22)) of the actions on the labels."""
    import torch

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    vector = start if start is not None else init(hidden, seed)
    params = [
        torch.tensor(a[0], requires_grad=True) for a in unpack(vector[None, :], hidden)
    ]
    xt = torch.as_tensor(x)
    target = torch.as_tensor((y - obs_ref) / HALF)
    keep = torch.as_tensor(KEEP)
    optimizer = torch.optim.Adam(params, lr=3e-3)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, epochs)
    gen = torch.Generator().manual_seed(seed)
    n = len(xt)
    for _ in range(epochs):
        order = torch.randperm(n, generator=gen)
        for i in range(0, n, 512):
            idx = order[i : i + 512]
            h = xt[idx]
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


def init(hidden: list[int], seed: int) -> np.ndarray:
    """Glorot-uniform weights, zero biases, a small output layer."""
    rng = np.random.default_rng(seed)
    parts = []
    for shape in shapes(hidden):
        if len(shape) == 1:
            parts.append(np.zeros(shape))
        else:
            bound = np.sqrt(6 / sum(shape)) * (0.1 if shape[0] == 2 else 1.0)
            parts.append(rng.uniform(-bound, bound, shape).ravel())
    return np.concatenate([p.ravel() for p in parts])


def seeds_options(per_group: int, first: int) -> tuple[list[int], list[dict[str, Any]]]:
    """Seeds ``first ..`` and their options, ``per_group`` per group."""
    seeds, options = [], []
    for g, opts in enumerate(GROUPS):
        seeds += [first + g * per_group + k for k in range(per_group)]
        options += [opts] * per_group
    return seeds, options


def classical(path: Path, held_out: int) -> dict[str, Any]:
    """Each classical controller's J on ``paper`` and the held-out seeds (cached)."""
    if path.exists():
        cached = json.loads(path.read_text())
        if len(cached["seeds"]) >= held_out:
            return cached
    seeds = [HELD_OUT_SEED_START + k for k in range(held_out)]
    out: dict[str, Any] = {"seeds": seeds}
    paper = BatchedFormationEnv(1, "paper", [{}], auto_reset=False)
    env = BatchedFormationEnv(len(seeds), "random", [{}] * len(seeds), auto_reset=False)
    for name, policy in (
        ("rhlf-rh", RHLFPolicy(mode="receding-horizon")),
        ("kanayama", KanayamaPolicy()),
    ):
        out[name] = {
            "paper": float(batch_rollout(policy.act, paper, [0]).cost[0]),
            "random": batch_rollout(policy.act, env, seeds).cost.tolist(),
        }
    out["nmpc"] = {
        "paper": float(rollout(paper, [0], None, [])[0][0]),
        "random": rollout(env, seeds, None, [])[0].tolist(),
    }
    path.write_text(json.dumps(out, indent=1))
    return out


def measure(
    vector: np.ndarray, hidden: list[int], base: dict[str, Any], held_out: int
) -> dict[str, Any]:
    """J on ``paper`` and the median J / J_c over the held-out seeds."""
    seeds = base["seeds"][:held_out]
    paper = BatchedFormationEnv(1, "paper", [{}], auto_reset=False)
    env = BatchedFormationEnv(len(seeds), "random", [{}] * len(seeds), auto_reset=False)
    j_paper = float(rollout(paper, [0], vector[None], hidden)[0][0])
    j = rollout(env, seeds, vector[None], hidden)[0]
    out: dict[str, Any] = {"paper": round(j_paper, 4), "held_out": len(seeds)}
    for name in ("nmpc", "rhlf-rh", "kanayama"):
        ratio = j / np.array(base[name]["random"][:held_out])
        out[name] = {
            "median": round(float(np.median(ratio)), 4),
            "wins": int(np.sum(ratio < 1)),
        }
    return out


def main() -> None:
    """Distil, tune, measure; print and write ``results.json``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/nmpc-distill")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--bc-episodes", type=int, default=32)
    parser.add_argument("--dagger-rounds", type=int, default=2)
    parser.add_argument("--dagger-episodes", type=int, default=32)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--generations", type=int, default=100)
    parser.add_argument("--population", type=int, default=20)
    parser.add_argument("--es-episodes", type=int, default=16)
    parser.add_argument("--sigma", type=float, default=0.01)
    parser.add_argument("--lr", type=float, default=0.005)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--validation", type=int, default=16)
    parser.add_argument("--held-out", type=int, default=20)
    parser.add_argument("--start", default=None, help="a .npz to start ES from")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hidden = list(args.hidden)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"args": vars(args), "stages": []}

    def log(line: str) -> None:
        print(f"[{time.perf_counter() - t0:7.0f} s] {line}", flush=True)

    base = classical(out.parent / "classical_held_out.json", args.held_out)
    log(
        "classical paper J: "
        + ", ".join(
            f"{k} {base[k]['paper']:.4f}" for k in ("nmpc", "rhlf-rh", "kanayama")
        )
    )

    def report(stage: str, vector: np.ndarray) -> None:
        m = measure(vector, hidden, base, args.held_out)
        m["stage"] = stage
        m["seconds"] = round(time.perf_counter() - t0, 1)
        results["stages"].append(m)
        np.savez(out / f"{stage}.npz", vector=vector, hidden=np.array(hidden))
        (out / "results.json").write_text(json.dumps(results, indent=1))
        log(
            f"{stage}: paper {m['paper']:.4f}; held-out median J/J_c "
            + ", ".join(
                f"{k} {m[k]['median']:.3f} ({m[k]['wins']})"
                for k in ("nmpc", "rhlf-rh", "kanayama")
            )
        )

    next_seed = args.seed * TRAIN_SEED_STRIDE
    if args.start:
        vector = np.load(args.start)["vector"]
    else:
        seeds, options = seeds_options(args.bc_episodes // len(GROUPS), next_seed)
        next_seed += len(seeds)
        env = BatchedFormationEnv(len(seeds), "random", options, auto_reset=False)
        _, x, y = rollout(env, seeds, None, hidden, label=True)
        assert x is not None and y is not None
        ref = x[:, 3:5] * SCALE[3:5]
        vector = fit(x, y, ref, hidden, None, args.seed, args.epochs)
        log(f"bc: {len(x)} states")
        report("bc", vector)
        for r in range(1, args.dagger_rounds + 1):
            seeds, options = seeds_options(
                args.dagger_episodes // len(GROUPS), next_seed
            )
            next_seed += len(seeds)
            env = BatchedFormationEnv(len(seeds), "random", options, auto_reset=False)
            _, xr, yr = rollout(env, seeds, vector[None], hidden, label=True)
            assert xr is not None and yr is not None
            x, y = np.concatenate([x, xr]), np.concatenate([y, yr])
            ref = x[:, 3:5] * SCALE[3:5]
            vector = fit(x, y, ref, hidden, vector, args.seed + r, args.epochs)
            log(f"dagger {r}: {len(x)} states")
            report(f"dagger{r}", vector)

    # ES on J, selected on the validation seeds by the median J / J_rhlf-rh.
    if args.generations:
        val_seeds, val_options = seeds_options(args.validation, VALIDATION_SEED_START)
        val_env = BatchedFormationEnv(
            len(val_seeds), "random", val_options, auto_reset=False
        )
        val_base = batch_rollout(
            RHLFPolicy(mode="receding-horizon").act, val_env, val_seeds
        ).cost

        def validate(v: np.ndarray) -> float:
            j = rollout(val_env, val_seeds, v[None], hidden)[0]
            return float(
                np.max(np.median((j / val_base).reshape(len(GROUPS), -1), axis=1))
            )

        best, best_ratio = vector.copy(), validate(vector)
        log(f"es 0: validation worst-group median J/J_rhlf-rh {best_ratio:.4f}")
        rng = np.random.default_rng(args.seed)
        adam = _Adam(vector.size, args.lr)
        pop = args.population
        per = max(1, args.es_episodes // len(GROUPS))
        _, options0 = seeds_options(per, 0)
        env = BatchedFormationEnv(
            pop * len(options0),
            "random",
            [o for _ in range(pop) for o in options0],
            auto_reset=False,
        )
        theta = vector.copy()
        for g in range(1, args.generations + 1):
            eps = rng.standard_normal((pop // 2, theta.size))
            vectors = np.concatenate(
                [theta + args.sigma * eps, theta - args.sigma * eps]
            )
            seeds = [next_seed + k for k in range(len(options0))]
            next_seed += len(options0)
            j = rollout(env, [s for _ in range(pop) for s in seeds], vectors, hidden)[0]
            fitness = -np.log(j).reshape(pop, -1).mean(axis=1)
            ranks = _centered_ranks(fitness)
            grad = (ranks[: pop // 2] - ranks[pop // 2 :]) @ eps / (pop * args.sigma)
            theta = theta + adam.step(grad)
            if g % args.eval_every == 0:
                ratio = validate(theta)
                log(f"es {g}: validation {ratio:.4f} (best {best_ratio:.4f})")
                if ratio < best_ratio:
                    best, best_ratio = theta.copy(), ratio
                    np.savez(out / "es_best.npz", vector=best, hidden=np.array(hidden))
        results["es_validation"] = best_ratio
        report("es", best)
    log("done")


if __name__ == "__main__":
    main()
