"""Each policy's position error over time on ``paper`` against the optimum's.

::

    .venv/bin/python scripts/optimum_figure.py --optimum runs/optimum \
        --out docs/figures/optimum_errors.png [--policy rhlf rhlf-rh ...]

replays ``actions.npy`` of ``formation optimum --scenario paper --seed 0
--out DIR`` and runs every policy on the same episode, and plots, per
follower, the distance ``|p_d - p|`` from its desired position (SBOC (4),
SSOC) after each step, on a log scale.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import formation_env
from formation_env.evaluation import resolve_policy


def position_errors(policy: object | None, actions: np.ndarray | None) -> np.ndarray:
    """``(T, m)`` each follower's distance from its desired position."""
    env = formation_env.parallel_env(scenario="paper")
    observations, _ = env.reset(seed=0)
    agents = list(env.possible_agents)
    if policy is not None:
        policy.reset()  # type: ignore[attr-defined]
    out, t = [], 0
    while env.agents:
        if policy is None:
            assert actions is not None
            step = {a: actions[t, i] for i, a in enumerate(agents)}
        else:
            step = policy(observations)  # type: ignore[operator]
        observations, _, _, _, infos = env.step(step)
        out.append(
            [
                np.hypot(
                    *infos[a]["desired_pose"][:2]
                    - env.unwrapped.sim.poses[0, int(a.rpartition("_")[2]) - 1, :2]
                )
                for a in agents
            ]
        )
        t += 1
    return np.array(out)


def main() -> None:
    """Draw the figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--optimum", type=Path, default=Path("runs/optimum"))
    parser.add_argument(
        "--out", type=Path, default=Path("docs/figures/optimum_errors.png")
    )
    parser.add_argument(
        "--policy", nargs="+", default=["rhlf", "rhlf-rh", "kanayama", "nmpc", "ppo"]
    )
    args = parser.parse_args()
    import matplotlib.pyplot as plt

    curves = {p: position_errors(resolve_policy(p), None) for p in args.policy}
    curves["optimum J*"] = position_errors(None, np.load(args.optimum / "actions.npy"))
    time = 0.1 * np.arange(1, len(curves["optimum J*"]) + 1)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for a, ax in enumerate(axes):
        for name, errors in curves.items():
            style = {"color": "k", "lw": 2.0} if name == "optimum J*" else {"lw": 1.0}
            ax.semilogy(time, np.maximum(errors[:, a], 1e-6), label=name, **style)
        ax.set_ylabel(f"robot_{a + 2}: |p_d - p| (m)")
        ax.set_ylim(1e-5, 3)
        for start, end in ((10, 24), (44, 60)):
            ax.axvspan(start, end, color="0.9", zorder=0)
    axes[0].legend(ncol=3, fontsize=8)
    axes[1].set_xlabel("t (s); shaded: the formation switches")
    fig.suptitle("paper: position error of each policy and of the episode optimum")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote: {args.out}")


if __name__ == "__main__":
    main()
