"""Trained agents behind the common policy interface (docs/policies.md).

A trained agent is a directory with ``policy.safetensors`` (the actor's
weights: raw tensors, no code; ``formation_env.agents.network``), ``policy.json`` (what
the
network's output means and the observation normalization statistics),
``model.zip`` (the stable-baselines3 PPO model with its optimizer, for
resuming training only) and, from training, ``train.json`` (the command, seed
and budget that made it). ``load_ppo(path)`` reads a ``ppo`` or
``ppo-residual`` agent (``formation_env.agents.load_policy`` reads every kind): a policy
with ``act(obs (..., 5)) -> (..., 2)`` and ``policy({agent: obs}) -> {agent:
action}``; it executes nothing from the agent's files (README, "What is safe
to load").
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from formation_env.actions import ActionMap
from formation_env.model.control import PAPER_GAINS, RHLFGains, rhlf_feedback
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.storage.files import atomic_write_text
from formation_env.storage.reading import (
    InputFileError,
    check_regular_file,
    load_json,
    parse_json,
    read_text,
    shorten,
)

from .history import (
    ERROR_ENTRIES,
    History,
    check_history,
    feature_dim,
    uncentred_entries,
)
from .network import ACTOR_FILE, ActorNetwork, actor_from_model_zip

Head = TypeVar("Head")
"""A head dataclass read by ``read_head``."""

MODELS_DIR = Path(__file__).resolve().parent / "models"
"""Where the shipped models live (``agents/models/NAME``)."""

POLICY_FILE = "policy.json"
MODEL_FILE = "model.zip"


@dataclass(frozen=True)
class PolicyHead:
    """How a network output in ``[-1, 1]^2`` becomes a physical action.

    Attributes:
        kind: ``"ppo"`` (the output, mapped affinely onto the limits (22), is
            the action) or ``"ppo-residual"`` (the RH-LF law's action plus
            ``residual_scale`` times the output in physical half-ranges).
        residual_scale: Size of the residual, as a fraction of the half-range.
        obs_mean: Observation normalization mean ``(5,)``.
        obs_var: Observation normalization variance ``(5,)``.
        clip_obs: Normalized observations are clipped to ``+-clip_obs``.
        epsilon: Added to the variance before the square root.
        feedforward: ``"ppo"`` only: the action is the reference's velocities
            ``(v_r, omega_r)`` (the observation's last two entries) plus the
            output bounded to ``[-1, 1]`` in half-ranges of (22), instead of
            the limits' centre plus it: the network learns the feedback only.
        zero_error: The network's output is ``f(x) - f(x0)``, ``x0`` the
            normalized observation with its error entries ``(x_e, y_e,
            theta_e)`` set to 0 (``ActorNetwork.__call__``'s ``baseline``):
            exactly zero at zero error. It needs ``feedforward`` (or the
            ``"ppo-residual"`` kind, whose RH-LF base is exact at zero error)
            and ``obs_mean`` 0 in the error entries (training does not centre
            them), so that zero error is ``x0``.
        history: ``"ppo"`` only: the network acts on the current observation
            and the last ``history`` observations and commands
            (``formation_env.agents.history``), ``5 + 7 history`` entries,
            which ``obs_mean`` and ``obs_var`` then have; with ``zero_error``
            the past error and feedback entries are uncentred too. 0: the
            observation alone (memoryless).
    """

    kind: str = "ppo"
    residual_scale: float = 0.3
    obs_mean: tuple[float, ...] = (0.0,) * 5
    obs_var: tuple[float, ...] = (1.0,) * 5
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    feedforward: bool = False
    zero_error: bool = False
    history: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("ppo", "ppo-residual"):
            raise ValueError(
                f"policy kind must be 'ppo' or 'ppo-residual', got {self.kind!r}"
            )
        check_history(self.history)
        if self.history and self.kind != "ppo":
            raise ValueError(
                f"history is for the ppo kind only, got history {self.history} "
                f"with kind {self.kind!r}"
            )
        dim = self.input_dim
        if len(self.obs_mean) != dim or len(self.obs_var) != dim:
            raise ValueError(
                f"obs_mean and obs_var must have {dim} entries (history "
                f"{self.history}: 5 + 7 x {self.history}), got {len(self.obs_mean)} "
                f"and {len(self.obs_var)}"
            )
        check_normalization(
            self.obs_mean,
            self.obs_var,
            (self.residual_scale, self.clip_obs, self.epsilon),
            positive=False,
            size=dim,
        )
        if self.clip_obs <= 0:
            raise ValueError(f"clip_obs must be > 0, got {self.clip_obs}")
        check_feedback_options(self.kind, self.feedforward, self.zero_error)
        mask = uncentred_entries(self.history)
        centres = tuple(np.asarray(self.obs_mean, dtype=np.float64)[mask].tolist())
        if self.zero_error and any(float(m) != 0.0 for m in centres):
            what = "x_e, y_e, theta_e" + (
                " of every observation and the past feedbacks" * bool(self.history)
            )
            raise ValueError(
                "a zero_error head must not centre the error entries (obs_mean of "
                f"{what} must be 0, got {shorten(centres)}): its network's "
                "output vanishes where the normalized error is 0"
            )

    @property
    def input_dim(self) -> int:
        """The network's input size: ``5 + 7 history``."""
        return feature_dim(self.history)

    def normalize(self, obs: FloatArray) -> FloatArray:
        """Normalize observations as VecNormalize did in training."""
        return normalize_observations(obs, self)

    def to_action(
        self,
        output: FloatArray,
        obs: FloatArray,
        limits: InputLimits = PAPER_LIMITS,
        gains: RHLFGains = PAPER_GAINS,
    ) -> FloatArray:
        """Map network outputs ``(..., 2)`` to physical actions clipped to (22).

        ``"ppo"``: the env's map of normalized actions (``ActionMap`` of
        ``formation_env.actions``, one agent with ``limits``), or with
        ``feedforward`` the reference's velocities ``obs[..., 3:]`` plus the
        output bounded to ``[-1, 1]`` in half-ranges;
        ``"ppo-residual"``: the RH-LF action plus ``residual_scale`` half-ranges
        times the output bounded to ``[-1, 1]``.
        """
        action_map = ActionMap.for_limits([limits], normalized=True)
        if self.feedforward:
            bounded = np.clip(output, -1.0, 1.0)
            reference = np.asarray(obs, dtype=np.float64)[..., ERROR_ENTRIES:]
            action = reference + action_map.half_range[0] * bounded
        elif self.kind == "ppo":
            # The map's agent axis is added, then dropped.
            command, _ = action_map.to_physical(np.asarray(output)[..., None, :])
            action = command[..., 0, :]
        else:
            bounded = np.clip(output, -1.0, 1.0)
            base = rhlf_feedback(obs, gains).action
            action = base + self.residual_scale * action_map.half_range[0] * bounded
        return np.clip(action, limits.low, limits.high)


def check_feedback_options(kind: str, feedforward: Any, zero_error: Any) -> None:
    """Refuse ``feedforward`` / ``zero_error`` where they mean nothing.

    Raises:
        ValueError: a flag is not a bool; ``feedforward`` with another kind
            than ``"ppo"`` (the ``"ppo-residual"`` base, the RH-LF law (14),
            feeds the reference forward already); ``zero_error`` for a
            ``"ppo"`` network without ``feedforward`` (its zero output is
            the limits' centre, not the reference's velocities).
    """
    for name, flag in (("feedforward", feedforward), ("zero_error", zero_error)):
        if not isinstance(flag, bool):
            raise ValueError(f"{name} must be true or false, got {shorten(flag)}")
    if feedforward and kind != "ppo":
        raise ValueError(
            f"feedforward is for the ppo kind only; a {kind} agent's base, the RH-LF "
            "law (14), feeds the reference's velocities forward already"
        )
    if zero_error and kind == "ppo" and not feedforward:
        raise ValueError(
            "zero_error needs feedforward with the ppo kind: without it a zero "
            "output is the centre of the limits (22), (0.05, 0), not the "
            "reference's velocities"
        )


def check_normalization(
    obs_mean: Any,
    obs_var: Any,
    scalars: tuple[Any, ...],
    positive: bool,
    size: int = 5,
) -> None:
    """Check a head's normalization statistics and scalars.

    Args:
        obs_mean: The observation mean, ``size`` numbers.
        obs_var: The observation variance, ``size`` numbers >= 0.
        scalars: ``(residual_scale, clip_obs, epsilon)``.
        positive: The scalars must be > 0 (else >= 0).
        size: The network's input size (5, or ``5 + 7 K`` with a history).

    Raises:
        ValueError: naming what is wrong and what is allowed.
    """
    try:
        mean = np.array(obs_mean, dtype=np.float64)
        var = np.array(obs_var, dtype=np.float64)
        values = np.array(scalars, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"obs_mean, obs_var ({size} numbers each), residual_scale, clip_obs and "
            "epsilon must be numbers"
        ) from None
    if mean.shape != (size,) or var.shape != (size,):
        raise ValueError(
            f"obs_mean and obs_var must be {size} numbers each, got shapes "
            f"{mean.shape} and {var.shape}"
        )
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))):
        raise ValueError("obs_mean and obs_var must be finite")
    if np.any(var < 0):
        raise ValueError(f"obs_var must be >= 0, got {tuple(obs_var)}")
    low = values <= 0 if positive else values < 0
    if not np.all(np.isfinite(values)) or np.any(low):
        bound = "> 0" if positive else ">= 0"
        raise ValueError(
            f"residual_scale, clip_obs and epsilon must be finite numbers {bound}, "
            f"got {values.tolist()}"
        )


def normalize_observations(obs: FloatArray, head: Any) -> FloatArray:
    """Observations normalized as ``VecNormalize`` did in training, clipped."""
    mean, var = np.asarray(head.obs_mean), np.asarray(head.obs_var)
    scaled = (obs - mean) / np.sqrt(var + head.epsilon)
    return np.clip(scaled, -head.clip_obs, head.clip_obs)


class TrainedPolicy:
    """A trained PPO actor with the common policy interface.

    An agent with a ``history`` (``formation_env.agents.history``) is
    stateful: it remembers its last observations and commands, per row of
    ``act``, from the first call after ``reset()`` (the harness calls it at
    every episode's start). Within an episode every call must have the same
    rows (the same robots in the same order; the dict form checks the agent
    names): another number of rows, or other agents, is refused.

    Args:
        actor: The deterministic actor network (``agents.network.ActorNetwork``).
        head: How its output becomes an action.
        path: Where it was loaded from, for messages.
    """

    def __init__(self, actor: ActorNetwork, head: PolicyHead, path: str = "") -> None:
        if actor.input_dim != head.input_dim:
            raise ValueError(
                f"{path or 'the agent'}: its network takes {actor.input_dim} inputs, "
                f"its head (history {head.history}) gives {head.input_dim}"
            )
        self.actor = actor
        self.head = head
        self.path = path
        self.memory = History(head.history) if head.history else None
        self._agents: list[str] | None = None
        self._mask = uncentred_entries(head.history)

    def features(self, flat: FloatArray) -> FloatArray:
        """The network's input ``(N, 5 + 7 K)`` for observations ``(N, 5)``.

        The observations themselves without a history; with one, the
        history's features (its episode begun at the first call after
        ``reset``). Nothing is recorded.
        """
        if self.memory is None:
            return flat
        if self.memory.rows is None:
            self.memory.start(flat)
        return self.memory.features(flat)

    def act(self, obs: Any) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)``."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1:] != (5,):
            raise ValueError(f"observations must have shape (..., 5), got {obs.shape}")
        flat = obs.reshape(-1, 5)
        features = self.features(flat)
        normalized = self.head.normalize(features).astype(np.float32)
        baseline = None
        if self.head.zero_error:
            baseline = normalized.copy()
            if self.memory is None:
                baseline[:, :ERROR_ENTRIES] = 0.0
            else:
                baseline[:, self._mask] = 0.0
        output = self.actor(normalized, baseline)
        action = self.head.to_action(np.asarray(output, dtype=np.float64), flat)
        if self.memory is not None:
            self.memory.push(flat, action)
        return action.reshape(obs.shape[:-1] + (2,))

    def __call__(self, observations: dict[str, Any]) -> dict[str, FloatArray]:
        """Actions for a PettingZoo dict of observations."""
        agents = list(observations)
        if not agents:
            return {}
        if self.memory is not None:
            if self.memory.rows is None:
                self._agents = agents
            elif agents != self._agents:
                raise ValueError(
                    f"a follower with history {self.head.history} was called with "
                    f"the agents {agents}, but its episode has {self._agents}: call "
                    "reset() at an episode's start"
                )
        actions = self.act(np.stack([observations[a] for a in agents]))
        return dict(zip(agents, actions, strict=True))

    def reset(self) -> None:
        """Start of an episode: forget the history (none without one)."""
        if self.memory is not None:
            self.memory.clear()
        self._agents = None

    def __repr__(self) -> str:
        memory = f", history {self.head.history}" * bool(self.head.history)
        return f"TrainedPolicy({self.head.kind}{memory}, {self.path!r})"


def read_head(path: str | Path, head_type: type[Head], label: str) -> Head:
    """A head dataclass from its JSON file (``policy.json``), fields checked.

    The file is read by ``formation_env.storage.reading``'s rules (a regular file of
    at most 1 MiB, no key twice, bounded nesting and integers). Lists become
    tuples. A file that is not a JSON object, or has an unknown or wrong
    field, is refused naming the file and what was wrong.

    Raises:
        ValueError: ``"{path} is not a valid {label}: ..."``, or the file is
            not a regular file.
    """
    allowed = sorted(vars(head_type)["__dataclass_fields__"])
    raw = parse_json(read_text(path, label), f"{path} is not a valid {label}")
    try:
        if not isinstance(raw, dict):
            raise ValueError(f"it must hold a JSON object with the keys {allowed}")
        unknown = sorted(set(raw) - set(allowed))
        if unknown:
            raise ValueError(
                f"unknown key(s) {shorten(unknown)}; the keys are {allowed}"
            )
        fields: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()
        }
        return head_type(**fields)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path} is not a valid {label}: {error}") from error


def check_layer_head(kind: str, expected: str, hidden: tuple[int, ...]) -> None:
    """The fields of a numpy agent's ``policy.json``: its kind and layer widths.

    Raises:
        ValueError: ``kind`` is not ``expected``, or ``hidden`` is empty or
            holds anything but positive integers.
    """
    if kind != expected:
        raise ValueError(f"kind must be {expected!r}, got {kind!r}")
    if not hidden or not all(
        isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden
    ):
        raise ValueError(f"hidden must be positive layer widths, got {hidden}")


NUMPY_WEIGHT_DTYPES = (np.float32, np.float64)
"""The dtypes the tensors of a numpy-inference agent may have (read as float64)."""


def read_numpy_agent(
    path: str | Path,
    kind: str,
    head_type: type[Head],
    head_name: str,
    weights_name: str,
    max_bytes: int,
) -> tuple[Path, Head, Path, dict[str, np.ndarray]]:
    """The files of an agent whose network runs in numpy (gain-schedule, nmpc-distill).

    ``path`` is a directory or a shipped name; ``head_name`` (its
    ``policy.json``) is read by ``read_head``, ``weights_name`` (its
    ``policy.safetensors``) by safetensors' numpy reader, nothing executed,
    after ``check_regular_file`` (at most ``max_bytes``). Every tensor must be
    float32 or float64.

    Returns:
        The directory, the head, the weights file and the tensors, by name.

    Raises:
        FileNotFoundError: no such agent, or a file of it is missing.
        ValueError: the head or the weights are not valid, naming the file and why.
    """
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    directory = resolve_model_dir(path)
    head_file, weights_file = directory / head_name, directory / weights_name
    for file in (head_file, weights_file):
        if not file.exists():  # a FIFO or device is refused when read
            raise FileNotFoundError(
                f"{directory} is not a {kind} agent: no {file.name}"
            )
    head = read_head(head_file, head_type, f"{kind} policy file")
    check_regular_file(weights_file, f"{kind} network", max_bytes)
    try:
        tensors = load_file(str(weights_file))
    except (SafetensorError, OSError, ValueError) as error:
        raise ValueError(
            f"{weights_file} is not a valid {kind} network: {error}"
        ) from error
    for name in sorted(tensors):
        if tensors[name].dtype not in NUMPY_WEIGHT_DTYPES:
            raise ValueError(
                f"{weights_file} is not a valid {kind} network: the tensor {name} is "
                f"{tensors[name].dtype}; allowed dtypes: "
                + ", ".join(str(np.dtype(d)) for d in NUMPY_WEIGHT_DTYPES)
            )
    return directory, head, weights_file, tensors


def head_kind(directory: str | Path) -> str | None:
    """The ``kind`` that ``DIRECTORY/policy.json`` names, or None.

    None when the file is missing, cannot be read (``formation_env.storage.reading``'s
    rules: a FIFO or device is not read) or names no kind.
    """
    try:
        raw = load_json(Path(directory) / POLICY_FILE, "policy file")
    except InputFileError:
        return None
    kind = raw.get("kind") if isinstance(raw, dict) else None
    return kind if isinstance(kind, str) else None


def save_head(directory: Path, head: PolicyHead) -> None:
    """Write ``policy.json`` (atomically: a temporary file, then a rename).

    ``history`` is written only when it is not 0, so that a memoryless
    agent's file is the one earlier versions wrote and read.
    """
    fields = asdict(head)
    if not head.history:
        del fields["history"]
    atomic_write_text(Path(directory) / POLICY_FILE, json.dumps(fields, indent=2))


def shipped_names() -> list[str]:
    """The names of the shipped models (``agents/models/NAME``)."""
    if not MODELS_DIR.is_dir():
        return []
    return sorted(p.name for p in MODELS_DIR.iterdir() if p.is_dir())


def resolve_model_dir(path: str | Path) -> Path:
    """A model directory: the name of a shipped model (``"ppo"``), or a path.

    A shipped name always means the shipped model, whatever the working
    directory holds; a directory of the same name is named by a path
    (``./ppo``). A ``Path`` object is always a path.
    """
    names = shipped_names()
    if isinstance(path, str) and path in names:
        return MODELS_DIR / path
    candidate = Path(path)
    if candidate.is_dir():
        return candidate
    raise FileNotFoundError(
        f"no trained agent at {str(path)!r}: give a directory with {MODEL_FILE} and "
        f"{POLICY_FILE} (from `formation train`) or a shipped model name {names}"
    )


def load_ppo(path: str | Path) -> TrainedPolicy:
    """Load a ``ppo`` or ``ppo-residual`` agent: a directory or a shipped name.

    Nothing from the agent's files is executed: the actor comes from
    ``policy.safetensors`` (or, for an agent without one, from the tensors of
    its ``model.zip``'s ``policy.pth``, read with ``weights_only=True``, the
    pickled entries of ``data`` never deserialized), the head from
    ``policy.json``. ``formation_env.agents.load_policy`` loads every kind
    (``formation_env.agents.kinds``).

    Raises:
        FileNotFoundError: the directory or one of its files is missing.
        ValueError: a file is there but not a valid agent.
    """
    directory = resolve_model_dir(path)
    head_file, model_file = directory / POLICY_FILE, directory / MODEL_FILE
    actor_file = directory / ACTOR_FILE
    if not head_file.exists():  # a FIFO or device is refused by read_head
        raise FileNotFoundError(f"{directory} is not a trained agent: no {POLICY_FILE}")
    if not (actor_file.is_file() or model_file.is_file()):
        raise FileNotFoundError(
            f"{directory} is not a trained agent: no {ACTOR_FILE} (nor {MODEL_FILE})"
        )
    head = read_head(head_file, PolicyHead, "policy file")
    if actor_file.is_file():
        actor = ActorNetwork.load(actor_file)
    else:
        actor = actor_from_model_zip(model_file)
    if head.zero_error and bool((actor.biases[-1] != 0).any()):
        raise ValueError(
            f"{directory}: its policy.json says zero_error, but the network's "
            "output layer has a bias (a zero_error network's is 0): not a valid agent"
        )
    return TrainedPolicy(actor, head, str(directory))
