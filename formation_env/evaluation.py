"""Evaluation harness: run any policy on scenarios and seeds, log and score it.

``run_episode`` drives ``FormationEnv`` with a policy (the interface of
``formation_env.policy``) and keeps an ``EpisodeLog``: time, poses, desired
and reference poses, errors, actions as asked and as applied, formation
parameters actual and desired, and the policy's diagnostics if it has any.
``episode_metrics`` scores a log per follower and in total; ``evaluate``
does both over policies x scenarios x seeds. Logs and metrics are saved as
CSV and JSON; the same seeds give the same numbers (the env and the
baselines are deterministic). Policy timings are kept apart from the
metrics, since they are not reproducible.

Metrics, per follower (``robot_j``) and, in brackets, how the total row
combines them:

* ``J``: ``sum_k L(e(t_k)) dt`` with ``L`` of (13) after each step, i.e.
  minus the episode return (sum);
* ``rms_position_error``, ``max_position_error``: of ``sqrt(x_e^2 + y_e^2)``
  over ``t >= settle_time``, in m (RMS pooled over followers; max);
* ``rms_heading_error``, ``max_heading_error``: of ``theta_e`` over
  ``t >= settle_time``, in rad (pooled; max);
* ``settling_time``: the first ``t`` after which the position error stays
  ``<= tolerance``, in s, NaN if it does not (max, NaN if any is);
* ``effort``: ``sum_k (v^2 + omega^2) dt`` of the applied inputs (sum);
* ``feedback_effort``: ``sum_k ((v - v_r)^2 + (omega - omega_r)^2) dt``, the
  part of the input beyond the reference (sum);
* ``saturated_fraction``: the fraction of steps whose applied input lies on
  a limit of (22) (mean);
* ``min_distance``: the closest approach to any other robot, in m (min over
  all pairs of robots).

With a ``safety_radius`` (an env option) or obstacles (the ``paper``
garden, or a scenario's ``obstacles``), the rows also have
(``SAFETY_METRICS``):

* ``contacts``: the number of sampled states ``t_0 .. t_K`` in which the
  robot touches another robot (centres closer than twice the radius) or an
  obstacle (closer than the radius), with the env's ``safety_radius``
  (the total: states in which any robot does);
* ``min_obstacle_distance``: the closest approach to an obstacle, in m,
  negative inside one (min).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .env import FormationEnv
from .files import atomic_open, atomic_write_text
from .obstacles import contacts, nearest_obstacle, nearest_robot
from .policy import as_policy
from .realism import REALISM_DEFAULTS, RealismOptions
from .unicycle import FloatArray, InputLimits, wrap_angle

METRICS = (
    "J",
    "rms_position_error",
    "max_position_error",
    "rms_heading_error",
    "max_heading_error",
    "settling_time",
    "effort",
    "feedback_effort",
    "saturated_fraction",
    "min_distance",
)
"""The metrics of ``episode_metrics``, in table order."""

SAFETY_METRICS = ("contacts", "min_obstacle_distance")
"""The metrics added with a safety radius or obstacles (see the module)."""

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

DEFAULT_SETTLE_TIME = 20.0
"""Errors are scored from this time on (s)."""

DEFAULT_TOLERANCE = 0.1
"""Position error (m) under which a follower counts as settled."""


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
    step_seconds: float = math.nan  # mean wall time of one policy call (not saved)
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


# --------------------------------------------------------------------- running


def policy_name(policy: Any) -> str:
    """A short name for tables: the policy's ``name``, else its class name."""
    return str(getattr(policy, "name", None) or type(policy).__name__)


def run_episode(
    policy: Any,
    scenario: str = "paper",
    seed: int | None = 0,
    env_options: Mapping[str, Any] | None = None,
    *,
    name: str | None = None,
    progress: bool = False,
) -> EpisodeLog:
    """Run one episode of ``policy`` and log it.

    Args:
        policy: Anything with the policy interface (``act`` on arrays, or the
            PettingZoo dict form); wrapped by ``as_policy``.
        scenario: A scenario name.
        seed: The env's seed (same seed, same episode).
        env_options: Keyword options of ``formation_env.parallel_env``.
        name: The policy's name in the log (default: its ``name``).
        progress: Show a progress bar over the steps (needs tqdm).

    Returns:
        The episode log.
    """
    pol: Any = as_policy(policy)
    env = FormationEnv(scenario, **dict(env_options or {}))
    observations, infos = env.reset(seed=seed)
    reset = getattr(pol, "reset", None)
    if callable(reset):
        reset()
    sim = env.sim
    assert sim is not None
    agents = list(env.agents)
    robots = [int(a.split("_")[1]) - 1 for a in agents]
    with_diagnostics = callable(getattr(pol, "act_with_diagnostics", None))
    states: dict[str, list[np.ndarray]] = {k: [] for k in STATE_ARRAYS}
    steps: dict[str, list[np.ndarray]] = {"action": [], "applied": [], "clipped": []}
    diagnostics: dict[str, list[np.ndarray]] = {}
    avoiding: list[np.ndarray] = []
    terminated = False

    def record(infos: Mapping[str, Mapping[str, Any]]) -> None:
        tracking = sim.tracking
        states["time"].append(np.asarray(sim.time[0]))
        states["poses"].append(np.array(sim.poses[0]))
        states["desired"].append(np.array(tracking.desired[0]))
        states["reference"].append(np.array(sim.row("pose")[0]))
        states["error"].append(np.array(tracking.error[0]))
        states["reference_velocity"].append(np.array(tracking.observation[0, :, 3:]))
        states["cost"].append(np.array(tracking.cost[0]))
        states["formation"].append(np.stack([infos[a]["formation"] for a in agents]))
        states["formation_desired"].append(
            np.stack([infos[a]["formation_desired"] for a in agents])
        )

    record(infos)
    total = env.scenario.num_steps(env.dt)
    if env.max_cycles is not None:
        total = min(total, int(env.max_cycles))
    bar = progress_bar(total, "step", progress, f"{name or policy_name(pol)}")
    elapsed = 0.0
    while env.agents:
        obs = np.stack([observations[a] for a in agents]).astype(np.float64)
        start = time.perf_counter()
        if with_diagnostics:
            action, diag = pol.act_with_diagnostics(obs)
        else:
            action, diag = pol.act(obs), {}
        elapsed += time.perf_counter() - start
        action = np.asarray(action, dtype=np.float64).reshape(len(agents), 2)
        observations, _, terminations, _, infos = env.step(
            {a: action[i] for i, a in enumerate(agents)}
        )
        terminated = terminated or any(terminations.values())
        if env.realism.avoidance:
            avoiding.append(np.array([infos[a]["avoiding"] for a in agents]))
        steps["action"].append(action)
        steps["applied"].append(np.stack([infos[a]["action_applied"] for a in agents]))
        steps["clipped"].append(np.array([infos[a]["clipped"] for a in agents]))
        for key, value in diag.items():
            diagnostics.setdefault(key, []).append(np.asarray(value).reshape(-1))
        record(infos)
        bar.update(1)
    bar.close()
    n_steps = len(steps["action"])
    leaders = [list(lead) for lead in env.scenario.graph.leaders]
    return EpisodeLog(
        policy=name or policy_name(pol),
        scenario=scenario,
        seed=seed,
        dt=env.dt,
        agents=agents,
        robots=robots,
        leaders=leaders,
        limits=env.limits,
        **{k: np.stack(v) for k, v in states.items()},
        action=np.stack(steps["action"]),
        action_applied=np.stack(steps["applied"]),
        clipped=np.stack(steps["clipped"]),
        diagnostics={k: np.stack(v) for k, v in diagnostics.items()},
        step_seconds=elapsed / max(n_steps, 1),
        obstacles=[np.array(p) for p in env.scenario.obstacles],
        safety_radius=env.realism.safety_radius,
        realism=realism_record(env.realism),
        terminated=terminated,
        avoiding=np.stack(avoiding) if avoiding else None,
    )


# --------------------------------------------------------------------- metrics


def settling_time(time: FloatArray, error: FloatArray, tolerance: float) -> float:
    """First time after which ``error`` stays ``<= tolerance``; NaN if never."""
    above = np.flatnonzero(error > tolerance)
    if above.size == 0:
        return float(time[0])
    if above[-1] == error.shape[0] - 1:
        return math.nan
    return float(time[above[-1] + 1])


def on_limit(action: FloatArray, limits: InputLimits) -> np.ndarray:
    """``(...)`` whether an input of ``(..., 2)`` lies on a limit of (22)."""
    low = np.isclose(action, limits.low, rtol=0.0, atol=1e-9)
    high = np.isclose(action, limits.high, rtol=0.0, atol=1e-9)
    return np.any(low | high, axis=-1)


def episode_metrics(
    log: EpisodeLog,
    settle_time: float = DEFAULT_SETTLE_TIME,
    tolerance: float = DEFAULT_TOLERANCE,
) -> list[dict[str, Any]]:
    """The metrics of ``METRICS`` per agent and in total (``robot="total"``).

    Args:
        log: An episode log.
        settle_time: Errors are scored over ``t >= settle_time`` (s).
        tolerance: Position error (m) for the settling time.

    Returns:
        One row per agent, then the total row; each with ``policy``,
        ``scenario``, ``seed``, ``robot`` and the metrics.
    """
    dt = log.dt
    rows = log.robots
    error = log.error[:, rows]  # (K + 1, A, 3)
    position = np.hypot(error[..., 0], error[..., 1])  # (K + 1, A)
    heading = np.abs(error[..., 2])
    late = log.time >= settle_time - 1e-9
    if not np.any(late):
        late = np.zeros_like(late)
        late[-1] = True
    applied = log.action_applied  # (K, A, 2)
    reference = log.reference_velocity[:-1, rows]  # (K, A, 2) at each step's start
    saturated = on_limit(applied, log.limits) | log.clipped
    gaps = log.poses[:, :, None, :2] - log.poses[:, None, :, :2]
    distance = np.hypot(gaps[..., 0], gaps[..., 1])  # (K + 1, n, n)
    n = log.n_robots
    distance[:, np.arange(n), np.arange(n)] = np.inf
    closest = distance.min(axis=0)  # (n, n)

    def rms(values: FloatArray) -> float:
        return float(np.sqrt(np.mean(np.square(values))))

    per_agent = {
        "J": np.sum(log.cost[1:, rows], axis=0) * dt,
        "rms_position_error": [rms(position[late, a]) for a in range(len(rows))],
        "max_position_error": position[late].max(axis=0),
        "rms_heading_error": [rms(heading[late, a]) for a in range(len(rows))],
        "max_heading_error": heading[late].max(axis=0),
        "settling_time": [
            settling_time(log.time, position[:, a], tolerance) for a in range(len(rows))
        ],
        "effort": np.sum(np.square(applied), axis=(0, 2)) * dt,
        "feedback_effort": np.sum(np.square(applied - reference), axis=(0, 2)) * dt,
        "saturated_fraction": np.mean(saturated, axis=0),
        "min_distance": closest[rows].min(axis=-1),
    }
    safety: dict[str, FloatArray] = {}
    safety_total: dict[str, float] = {}
    if log.obstacles:
        from .obstacles import pack_polygons

        vertices, valid = pack_polygons(log.obstacles)
        obstacle = nearest_obstacle(log.poses[..., :2], vertices, valid)  # (K+1, n)
    else:
        obstacle = np.full(log.poses.shape[:2], np.inf)
    if log.safety_radius is not None:
        touching = contacts(nearest_robot(log.poses), obstacle, log.safety_radius)
        safety["contacts"] = np.sum(touching[:, rows], axis=0).astype(float)
        safety_total["contacts"] = float(np.sum(np.any(touching, axis=1)))
    if log.obstacles:
        safety["min_obstacle_distance"] = obstacle[:, rows].min(axis=0)
        safety_total["min_obstacle_distance"] = float(obstacle.min())
    per_agent.update(safety)
    head = {"policy": log.policy, "scenario": log.scenario, "seed": log.seed}
    out = [
        {**head, "robot": agent, **{k: float(v[a]) for k, v in per_agent.items()}}
        for a, agent in enumerate(log.agents)
    ]
    settle = per_agent["settling_time"]
    out.append(
        {
            **head,
            "robot": "total",
            "J": float(np.sum(per_agent["J"])),
            "rms_position_error": rms(position[late]),
            "max_position_error": float(np.max(per_agent["max_position_error"])),
            "rms_heading_error": rms(heading[late]),
            "max_heading_error": float(np.max(per_agent["max_heading_error"])),
            "settling_time": float(np.max(settle)),  # NaN if any is NaN
            "effort": float(np.sum(per_agent["effort"])),
            "feedback_effort": float(np.sum(per_agent["feedback_effort"])),
            "saturated_fraction": float(np.mean(saturated)),
            "min_distance": float(closest.min()),
            **safety_total,
        }
    )
    return out


# ------------------------------------------------------------------ evaluation


@dataclass
class Evaluation:
    """Metrics of every episode and the mean time per policy call."""

    rows: list[dict[str, Any]]
    step_ms: dict[str, float]  # policy name -> mean ms per control step
    logs: list[EpisodeLog] = field(default_factory=list)

    def summary(self) -> list[dict[str, Any]]:
        """Mean (NaN-aware) of every metric over seeds, per policy/scenario/robot."""
        return summarize(self.rows)


def evaluate(
    policies: Mapping[str, Any],
    scenarios: Sequence[str],
    seeds: Iterable[int],
    env_options: Mapping[str, Any] | None = None,
    *,
    settle_time: float = DEFAULT_SETTLE_TIME,
    tolerance: float = DEFAULT_TOLERANCE,
    keep_logs: bool = False,
    progress: bool = False,
) -> Evaluation:
    """Run every policy on every scenario and seed, and score the episodes.

    Args:
        policies: Names to policies.
        scenarios: Scenario names.
        seeds: The env seeds.
        env_options: Options for every env (``formation_env.parallel_env``).
        settle_time: See ``episode_metrics``.
        tolerance: See ``episode_metrics``.
        keep_logs: Keep the episode logs in the result.
        progress: Show a progress bar (needs tqdm, the ``plots`` extra).

    Returns:
        The rows of every episode's metrics and the timings.
    """
    seeds = list(seeds)
    jobs = [(p, s, seed) for p in policies for s in scenarios for seed in seeds]
    bar = progress_bar(len(jobs), "episode", progress, "evaluate")
    rows: list[dict[str, Any]] = []
    logs: list[EpisodeLog] = []
    seconds: dict[str, list[float]] = {}
    try:
        for pname, scenario, seed in jobs:
            log = run_episode(policies[pname], scenario, seed, env_options, name=pname)
            rows.extend(episode_metrics(log, settle_time, tolerance))
            seconds.setdefault(pname, []).append(log.step_seconds)
            if keep_logs:
                logs.append(log)
            bar.update(1)
    finally:
        bar.close()
    step_ms = {p: 1e3 * float(np.mean(s)) for p, s in seconds.items()}
    return Evaluation(rows, step_ms, logs)


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Mean of every metric over seeds per ``(policy, scenario, robot)``.

    NaN values (a follower that never settled) are left out of the mean; the
    count of seeds that settled is ``settled``.
    """
    groups: dict[tuple[Any, Any, Any], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["policy"], row["scenario"], row["robot"]), []).append(
            row
        )
    out = []
    for (pname, scenario, robot), members in groups.items():
        entry: dict[str, Any] = {
            "policy": pname,
            "scenario": scenario,
            "robot": robot,
            "episodes": len(members),
        }
        present = [k for k in SAFETY_METRICS if any(k in m for m in members)]
        for metric in (*METRICS, *present):
            values = np.array(
                [m.get(metric, math.nan) for m in members], dtype=np.float64
            )
            finite = values[np.isfinite(values)]
            entry[metric] = float(np.mean(finite)) if finite.size else math.nan
        entry["settled"] = int(
            np.sum(np.isfinite([m["settling_time"] for m in members]))
        )
        out.append(entry)
    return out


# ---------------------------------------------------------------------- saving


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_rows(
    rows: Sequence[Mapping[str, Any]], path_stem: str | Path
) -> tuple[Path, Path]:
    """Write rows of metrics as ``<stem>.csv`` and ``<stem>.json``.

    Non-finite numbers are empty cells in the CSV and ``null`` in the JSON.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    csv_path, json_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    json_rows = [{k: _json_value(v) for k, v in row.items()} for row in rows]
    text = json.dumps(json_rows, indent=1, allow_nan=False) + "\n"
    with atomic_open(csv_path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k)) for k in columns})
    atomic_write_text(json_path, text)
    return csv_path, json_path


def _csv_value(value: Any) -> Any:
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return value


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

    Raises:
        ValueError: the file is not valid JSON or not an episode log.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        return EpisodeLog.from_json(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not a JSON episode log: {error}") from error
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise ValueError(
            f"{path} is not an episode log written by save_log: {error!r}"
        ) from error


# ---------------------------------------------------------------------- output


def format_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    digits: int = 4,
) -> str:
    """A plain-text table of ``rows`` with the given columns."""

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return "-" if not math.isfinite(value) else f"{value:.{digits}g}"
        return str(value)

    body = [[cell(row.get(c, "")) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in body)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines.extend(
        "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) for r in body
    )
    return "\n".join(lines)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, unit: str, enabled: bool, desc: str = "") -> Any:
    """A tqdm bar of ``total`` ``unit`` on stderr (a terminal), or a no-op.

    The bar is off when ``enabled`` is False, without tqdm, and when stderr is
    not a terminal.
    """
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(
        total=total, unit=unit, desc=desc, dynamic_ncols=True, leave=False, disable=None
    )


def time_per_step(
    policy: Any, n_agents: int = 3, steps: int = 300, seed: int = 0
) -> float:
    """Mean wall time (ms) of one control step of ``policy`` for ``n_agents``.

    The observations are random draws of plausible errors and reference
    velocities; a benchmark to print, not to assert on.
    """
    pol = as_policy(policy)
    rng = np.random.default_rng(seed)
    obs = np.empty((steps, n_agents, 5))
    obs[..., :2] = rng.normal(0.0, 0.5, (steps, n_agents, 2))
    obs[..., 2] = wrap_angle(rng.normal(0.0, 1.0, (steps, n_agents)))
    obs[..., 3] = rng.uniform(0.1, 0.5, (steps, n_agents))
    obs[..., 4] = rng.uniform(-0.3, 0.3, (steps, n_agents))
    pol.act(obs[0])  # warm up
    start = time.perf_counter()
    for k in range(steps):
        pol.act(obs[k])
    return 1e3 * (time.perf_counter() - start) / steps
