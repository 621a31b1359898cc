"""Behaviour cloning of a follower from a Minari dataset, scored by formation evaluate.

1. The dataset: ``formation dataset --policy EXPERT --scenario S --seeds N``
   (run here when ``--dataset`` is not on Minari's data path yet; never
   overwritten), loaded with ``minari.load_dataset``.
2. The clone: an MLP (tanh hidden layers) fitted to the dataset's
   ``(observation, action)`` pairs by least squares on the actions scaled
   onto ``[-1, 1]``, its inputs normalized by the dataset's mean and
   variance; torch, seeded, one thread, so a seed gives the same clone.
3. The export: the clone as ONNX (``formation_env.agents.onnx_policy.export_onnx``,
   the exporter of ``formation export``: normalization, network, output
   bounded and mapped onto the limits (22)) in ``--out``, so
   ``formation evaluate --policy OUT/policy.onnx`` runs it without torch.
4. The score: ``formation evaluate`` of the clone and the expert on the
   paper scenario and on held-out seeds of ``S`` (the dataset's seeds are
   ``0 .. N-1``; these are ``1000 ..``), every follower driven by the
   policy; the last line is ``RESULT {json}``.

Needs the ``dataset``, ``rl`` (torch) and ``onnx`` extras::

    python examples/behaviour_cloning.py                 # the documented run
    python examples/behaviour_cloning.py --episodes 2 --epochs 2 --eval-seeds 1  # smoke
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import minari
import numpy as np
import torch

from formation_env.agents.onnx_policy import export_onnx
from formation_env.agents.policy import PolicyHead
from formation_env.cli import main as formation
from formation_env.evaluation.dataset import dataset_path
from formation_env.model.unicycle import InputLimits
from formation_env.storage.output_folder import staged_output

EXAMPLE = "examples/behaviour_cloning.py"
"""The marker of the folder this example writes (``output_folder``)."""

CLIP_OBS = 10.0
"""The normalized observations are clipped to this (in standard deviations)."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The example's command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expert", default="rhlf-rh", help="the dataset's policy")
    parser.add_argument("--scenario", default="random", help="the dataset's scenario")
    parser.add_argument("--episodes", type=int, default=50, help="dataset seeds")
    parser.add_argument("--max-cycles", type=int, default=None, help="steps cap")
    parser.add_argument("--dataset", default=None, help="Minari id (default derived)")
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--eval-seeds", type=int, default=20, help="held-out seeds")
    parser.add_argument("--out", type=Path, default=Path("runs/behaviour_cloning"))
    return parser.parse_args(argv)


def dataset_of(args: argparse.Namespace) -> Any:
    """The dataset, written by ``formation dataset`` first if it is not there."""
    suffix = "" if args.max_cycles is None else f"-{args.max_cycles}"
    dataset_id = (
        args.dataset or f"formation_env/{args.scenario}/{args.expert}{suffix}-v0"
    )
    if not (dataset_path(dataset_id) / "data").is_dir():
        words = ["dataset", "--policy", args.expert, "--scenario", args.scenario]
        words += ["--seeds", str(args.episodes), "--id", dataset_id]
        if args.max_cycles is not None:
            words += ["--option", f"max_cycles={args.max_cycles}"]
        formation(words)
    return minari.load_dataset(dataset_id)


def pairs(dataset: Any) -> tuple[np.ndarray, np.ndarray]:
    """Every step's ``(observation, action)``, stacked over episodes."""
    obs, act = [], []
    for episode in dataset.iterate_episodes():
        obs.append(episode.observations[:-1])
        act.append(episode.actions)
    return np.concatenate(obs).astype(np.float64), np.concatenate(act)


def fit(
    obs: np.ndarray, actions: np.ndarray, limits: InputLimits, args: argparse.Namespace
) -> tuple[SimpleNamespace, float]:
    """The clone, as ``export_onnx`` takes it, and its final training loss."""
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    mean, var = obs.mean(axis=0), obs.var(axis=0)
    centre = (np.array(limits.high) + np.array(limits.low)) / 2
    half = (np.array(limits.high) - np.array(limits.low)) / 2
    x = np.clip((obs - mean) / np.sqrt(var + 1e-8), -CLIP_OBS, CLIP_OBS)
    y = (actions - centre) / half
    x_t = torch.tensor(x, dtype=torch.float32)
    y_t = torch.tensor(y, dtype=torch.float32)
    sizes = [5, *args.hidden, 2]
    layers: list[torch.nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, args.epochs)
    order = torch.Generator().manual_seed(args.seed)
    loss = torch.tensor(float("nan"))
    for _ in range(args.epochs):
        for batch in torch.randperm(len(x_t), generator=order).split(args.batch):
            loss = torch.nn.functional.mse_loss(net(x_t[batch]), y_t[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        schedule.step()
    with torch.no_grad():
        final = float(torch.nn.functional.mse_loss(net(x_t), y_t))
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    clone = SimpleNamespace(
        head=PolicyHead(
            kind="ppo",
            obs_mean=tuple(mean.tolist()),
            obs_var=tuple(var.tolist()),
            epsilon=1e-8,
            clip_obs=CLIP_OBS,
        ),
        actor=SimpleNamespace(
            weights=[m.weight.detach() for m in linears],
            biases=[m.bias.detach() for m in linears],
        ),
    )
    return clone, final


def total_j(folder: Path, policy: str) -> float:
    """The mean total J of ``policy`` in a ``formation evaluate`` summary."""
    rows = json.loads((folder / "summary.json").read_text())
    (row,) = [r for r in rows if r["policy"] == policy and r["robot"] == "total"]
    return float(row["J"])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Dataset, clone, export, score; the ``RESULT`` line, returned too."""
    args = parse_args(argv)
    dataset = dataset_of(args)
    space = dataset.action_space
    low, high = space.low.astype(float), space.high.astype(float)
    limits = InputLimits(low[0], high[0], low[1], high[1])
    obs, actions = pairs(dataset)
    start = time.perf_counter()
    clone, loss = fit(obs, actions, limits, args)
    seconds = time.perf_counter() - start
    with staged_output(args.out, EXAMPLE) as stage:
        export_onnx(clone, stage / "policy.onnx", limits)
    policy = str(args.out / "policy.onnx")
    cap = [] if args.max_cycles is None else [f"--option=max_cycles={args.max_cycles}"]
    scores: dict[str, dict[str, float]] = {}
    for scenario, seeds, first in (
        ("paper", 1, 0),
        (args.scenario, args.eval_seeds, 1000),
    ):
        where = args.out.with_name(f"{args.out.name}-evaluate-{scenario}")
        formation(
            ["evaluate", "--policy", policy, args.expert, "--scenarios", scenario]
            + ["--seeds", str(seeds), "--seed-start", str(first), "--out", str(where)]
            + ["--no-progress", *cap]
        )
        scores[scenario] = {
            "clone": total_j(where, policy),
            "expert": total_j(where, args.expert),
        }
    for scenario, score in scores.items():
        print(
            f"{scenario}: J of the clone {score['clone']:.4f}, of the expert "
            f"{args.expert} {score['expert']:.4f} (total over the followers)"
        )
    result = {
        "dataset": dataset.spec.dataset_id,
        "episodes": dataset.total_episodes,
        "steps": dataset.total_steps,
        "epochs": args.epochs,
        "seed": args.seed,
        "train_seconds": round(seconds, 1),
        "loss": loss,
        "J": scores,
    }
    print("RESULT " + json.dumps(result))
    return result


if __name__ == "__main__":
    main()
