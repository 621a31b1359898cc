"""The episode log: what ``run_episode`` records, and its CSV and JSON files.

An ``EpisodeLog`` holds one episode step by step: time, poses, desired and
reference poses, the Kanayama errors (5), the stage cost (13), the actions
as asked and as applied (clipped to (22)), the formation parameters actual
and desired (SBOC (4) and SSOC), and the policy's diagnostics if it has any.
``save_log`` writes it as ``<stem>.csv`` (a row per step) and
``<stem>.json``; ``load_log`` reads the JSON back.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.unicycle import FloatArray, InputLimits
from ..sim.realism import REALISM_DEFAULTS, RealismOptions
from ..storage.files import atomic_open, atomic_write_text
from ..storage.reading import parse_json, read_text

MAX_LOG_BYTES = 1 << 30
"""The largest episode log ``load_log`` reads, bytes (1 GiB)."""

STATE_ARRAYS = (
    "time",
    "poses",
    "desired",
    "reference",
    "error",
    "reference_velocity",
    "cost",
    "formation",
    "formation_desired",
)
"""The arrays of an ``EpisodeLog`` sampled at every time ``t_0 .. t_K``."""

STEP_ARRAYS = ("action", "action_applied")
"""The arrays of an ``EpisodeLog`` with one row per step."""


@dataclass
class EpisodeLog:
    """One episode, step by step (``K`` steps, ``n`` robots, ``A`` agents).

    States are sampled at ``t_0 .. t_K`` (``K + 1`` rows); the action of row
    ``k`` is held from ``t_k`` to ``t_{k+1}`` (``K`` rows). The formation
    parameters of agent ``robot_j`` are ``(l_ij, psi_ij, beta_ij, l_kj)`` to
    its leaders ``(i, k)`` (``l_kj = l_ij`` for SBOC).
    """

    policy: str
    scenario: str
    seed: int | None
    dt: float
    agents: list[str]
    robots: list[int]  # (A,) 0-based robot of each agent
    leaders: list[list[int]]  # (n,) 0-based leaders of each robot
    limits: InputLimits
    time: FloatArray  # (K + 1,)
    poses: FloatArray  # (K + 1, n, 3)
    desired: FloatArray  # (K + 1, n, 3) desired poses (R1: its reference)
    reference: FloatArray  # (K + 1, n, 3) reference poses
    error: FloatArray  # (K + 1, n, 3) Kanayama errors (5)
    reference_velocity: FloatArray  # (K + 1, n, 2) v_r, omega_r
    cost: FloatArray  # (K + 1, n) stage cost L (13)
    action: FloatArray  # (K, A, 2) as asked by the policy
    action_applied: FloatArray  # (K, A, 2) after clipping to (22)
    clipped: np.ndarray  # (K, A) the env clipped the action
    formation: FloatArray  # (K + 1, A, 4) actual l_ij, psi_ij, beta_ij, l_kj
    formation_desired: FloatArray  # (K + 1, A, 4) desired
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)  # (K, A) each
    step_seconds: float = math.nan  # mean s per policy call, the first (compile) apart
    obstacles: list[FloatArray] = field(default_factory=list)  # polygons (m, 2)
    safety_radius: float | None = None  # m, the env's (None: not checked)
    realism: dict[str, Any] = field(default_factory=dict)  # non-default options
    terminated: bool = False  # a contact ended the episode (terminate_on_contact)
    avoiding: np.ndarray | None = None  # (K, A) the A3 layer overrode the command

    @property
    def n_robots(self) -> int:
        """Number of robots ``n``."""
        return int(self.poses.shape[1])

    def columns(self) -> dict[str, np.ndarray]:
        """The log as named ``(K + 1,)`` columns (actions padded with NaN)."""
        pad = np.full((1,) + self.action.shape[1:], np.nan)
        cols: dict[str, np.ndarray] = {"t": self.time}
        for j in range(self.n_robots):
            r = j + 1
            for name, array in (
                ("", self.poses),
                ("_desired", self.desired),
                ("_ref", self.reference),
            ):
                for c, axis in enumerate(("x", "y", "theta")):
                    cols[f"{axis}{name}_{r}"] = array[:, j, c]
            for c, axis in enumerate(("x_e", "y_e", "theta_e")):
                cols[f"{axis}_{r}"] = self.error[:, j, c]
            cols[f"v_r_{r}"] = self.reference_velocity[:, j, 0]
            cols[f"omega_r_{r}"] = self.reference_velocity[:, j, 1]
            cols[f"cost_{r}"] = self.cost[:, j]
        asked = np.concatenate((self.action, pad))
        applied = np.concatenate((self.action_applied, pad))
        for a, j in enumerate(self.robots):
            r = j + 1
            cols[f"v_{r}"], cols[f"omega_{r}"] = asked[:, a, 0], asked[:, a, 1]
            cols[f"v_applied_{r}"] = applied[:, a, 0]
            cols[f"omega_applied_{r}"] = applied[:, a, 1]
            cols[f"clipped_{r}"] = np.concatenate(
                (self.clipped[:, a].astype(float), [np.nan])
            )
            for c, label in formation_labels(self.leaders, j).items():
                cols[label] = self.formation[:, a, c]
                cols[f"{label}_desired"] = self.formation_desired[:, a, c]
            for key, values in self.diagnostics.items():
                cols[f"{key}_{r}"] = np.concatenate(
                    (values[:, a].astype(float), [np.nan])
                )
        return cols

    def to_json(self) -> dict[str, Any]:
        """The log as JSON-ready nested lists."""
        arrays = {
            name: _finite_or_none(getattr(self, name))
            for name in (*STATE_ARRAYS, *STEP_ARRAYS)
        }
        return {
            "policy": self.policy,
            "scenario": self.scenario,
            "seed": self.seed,
            "dt": self.dt,
            "agents": self.agents,
            "robots": self.robots,
            "leaders": self.leaders,
            "limits": [
                self.limits.v_min,
                self.limits.v_max,
                self.limits.omega_min,
                self.limits.omega_max,
            ],
            **arrays,
            "clipped": self.clipped.astype(bool).tolist(),
            "diagnostics": {k: v.tolist() for k, v in self.diagnostics.items()},
            "obstacles": [np.asarray(p).tolist() for p in self.obstacles],
            "safety_radius": self.safety_radius,
            "realism": self.realism,
            "terminated": self.terminated,
            "avoiding": None if self.avoiding is None else self.avoiding.tolist(),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EpisodeLog:
        """Rebuild a log saved by ``to_json``."""

        def array(name: str) -> FloatArray:
            return np.array(data[name], dtype=np.float64)  # None -> nan

        return cls(
            policy=data["policy"],
            scenario=data["scenario"],
            seed=data["seed"],
            dt=float(data["dt"]),
            agents=list(data["agents"]),
            robots=[int(j) for j in data["robots"]],
            leaders=[list(lead) for lead in data["leaders"]],
            limits=InputLimits(*data["limits"]),
            time=array("time"),
            poses=array("poses"),
            desired=array("desired"),
            reference=array("reference"),
            error=array("error"),
            reference_velocity=array("reference_velocity"),
            cost=array("cost"),
            action=array("action").reshape(-1, len(data["agents"]), 2),
            action_applied=array("action_applied").reshape(-1, len(data["agents"]), 2),
            clipped=np.array(data["clipped"], dtype=bool).reshape(
                -1, len(data["agents"])
            ),
            formation=array("formation"),
            formation_desired=array("formation_desired"),
            diagnostics={k: np.array(v) for k, v in data["diagnostics"].items()},
            obstacles=[np.array(p, dtype=float) for p in data.get("obstacles", [])],
            safety_radius=data.get("safety_radius"),
            realism=dict(data.get("realism", {})),
            terminated=bool(data.get("terminated", False)),
            avoiding=(
                None
                if data.get("avoiding") is None
                else np.array(data["avoiding"], dtype=bool).reshape(
                    -1, len(data["agents"])
                )
            ),
        )


def pair_label(i: int, j: int) -> str:
    """``"12"`` for robots ``R1, R2`` (0-based ``i, j``); ``"1_12"`` past 9."""
    a, b = i + 1, j + 1
    return f"{a}{b}" if max(a, b) < 10 else f"{a}_{b}"


def formation_labels(leaders: Sequence[Sequence[int]], j: int) -> dict[int, str]:
    """Robot ``j``'s formation parameters in the log: ``{index: name}``.

    The indices are into ``(l_ij, psi_ij, beta_ij, l_kj)``; SBOC followers (and
    ``R_1``) have the first three, SSOC followers all four, named as in the
    paper's Fig. 7: ``l12, psi12, beta12`` and ``l13, psi13, beta13, l23``.
    """
    lead = list(leaders[j]) or [j]
    ij = pair_label(lead[0], j)
    labels = {0: f"l{ij}", 1: f"psi{ij}", 2: f"beta{ij}"}
    if len(lead) == 2:
        labels[3] = f"l{pair_label(lead[1], j)}"
    return labels


def realism_record(options: RealismOptions) -> dict[str, Any]:
    """The realism options that differ from their defaults, JSON-ready."""
    out: dict[str, Any] = {}
    for name, default in REALISM_DEFAULTS.items():
        value = getattr(options, name)
        if value == default:
            continue
        if name == "robot_limits":
            value = [[[m.v_min, m.v_max], [m.omega_min, m.omega_max]] for m in value]
        elif isinstance(value, tuple):
            value = list(value)
        out[name] = value
    return out


def _finite_or_none(array: np.ndarray) -> Any:
    values = np.asarray(array, dtype=np.float64)
    if np.all(np.isfinite(values)):
        return values.tolist()
    out = values.astype(object)
    out[~np.isfinite(values)] = None
    return out.tolist()


def save_log(log: EpisodeLog, path_stem: str | Path) -> tuple[Path, Path]:
    """Write an episode log as ``<stem>.csv`` (a row per step) and ``<stem>.json``."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    columns = log.columns()
    csv_path, json_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    text = json.dumps(log.to_json(), allow_nan=False) + "\n"
    table = np.column_stack(list(columns.values()))
    with atomic_open(csv_path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(list(columns))
        for values in table:
            writer.writerow(
                ["" if not np.isfinite(v) else repr(float(v)) for v in values]
            )
    atomic_write_text(json_path, text)
    return csv_path, json_path


def load_log(path: str | Path) -> EpisodeLog:
    """Read an episode log written by ``save_log`` (its JSON file).

    Read by ``formation_env.storage.reading``'s rules: a regular file of at most
    ``MAX_LOG_BYTES``, no key twice, bounded nesting and integers.

    Raises:
        ValueError: the file is not valid JSON or not an episode log.
    """
    path = Path(path)
    text = read_text(path, "episode log", MAX_LOG_BYTES)
    data = parse_json(text, f"{path} is not a JSON episode log")
    try:
        return EpisodeLog.from_json(data)
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise ValueError(
            f"{path} is not an episode log written by save_log: {error!r}"
        ) from error
