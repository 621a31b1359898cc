"""NMPC distilled into a network (``--policy nmpc-distill``).

``nmpc`` (``formation_env.baselines.nmpc``) optimizes ``J`` over a 1.5 s
horizon at every step, from what a follower observes: its observation
``(x_e, y_e, theta_e, v_r, omega_r)`` (the error (5) and the reference
velocities), its previous observation and its own last input, from which it
measures the body twist the desired pose moves with (``measured_twist``).
This follower sees the same and answers with a small ``tanh`` MLP, no
solver. Its input is the observation, the twist less ``(v_r, 0, omega_r)``
and the last input less ``(v_r, omega_r)`` (``TwistHistory.features``: the
twist gated as ``nmpc`` gates it), scaled; its action

    (v, omega) = clip((v_r, omega_r) + S W (h(x) - h(x0)))  to (22),

``h`` the hidden layers, ``W`` the output layer (no bias), ``S`` the
half-ranges of (22), ``x0`` the input with everything but ``v_r, omega_r``
set to 0. At zero error, with the desired pose moving at the reference
velocities and the last input the reference's, the action is exactly
``(v_r, omega_r)``, so the error dynamics (6) keep the error at 0
(``agents/feedback.py``'s construction).

Two optional layouts (``policy.json``'s ``past_inputs`` and
``twist_features``, recipe keys of the same names): ``past_inputs: K`` adds
the ``K`` inputs before the last one, each less ``(v_r, omega_r)`` (so the
network sees its last ``K + 1`` inputs: under a measurement delay of ``d <=
K`` steps it knows every input applied since the pose it observes was
measured); ``twist_features: false`` drops the twist (3 features; under pose
noise it is mostly noise). At zero error along the reference both are 0, so
the zero-error property holds in every layout.

The policy keeps, per row count, the last error, the inputs it returned and
the last measured twist (as ``nmpc`` does); ``reset`` forgets them. The
weights are ``policy.safetensors`` (raw arrays, read with
``safetensors.numpy``: nothing executed) and ``policy.json`` (``"kind":
"nmpc-distill"``, the layer widths, the layout when not the default);
inference is numpy (no torch).
``formation_env.agents.nmpc_distill_training`` makes them: behaviour
cloning and DAgger on ``nmpc``'s inputs, then evolution strategies on ``J``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.baselines.nmpc import (
    MAX_MEASURED_SPEED,
    NMPCConfig,
    measured_twist,
)
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray
from formation_env.policy import ArrayPolicy, check_observation
from formation_env.storage.files import atomic_path, atomic_write_text

from .network import MAX_WEIGHTS_BYTES
from .policy import check_layer_head

KIND = "nmpc-distill"
"""The ``kind`` of ``policy.json``."""

WEIGHTS_FILE = "policy.safetensors"
HEAD_FILE = "policy.json"

FEATURES = 10
"""The network's input: observation (5), twist less the reference's (3), last
input less the reference velocities (2) (the default layout)."""

MAX_PAST_INPUTS = 20
"""The most earlier inputs a layout may add (``past_inputs``)."""


def feature_count(past_inputs: int = 0, twist_features: bool = True) -> int:
    """The network's input width: 5 (+ 3 twist) + 2 (+ 2 per past input)."""
    return 5 + (3 if twist_features else 0) + 2 + 2 * past_inputs


def check_layout(past_inputs: Any, twist_features: Any) -> None:
    """``past_inputs`` an integer ``0 .. MAX_PAST_INPUTS``, ``twist_features`` a bool.

    Raises:
        ValueError: naming the field, what it is and what is allowed.
    """
    if (
        not isinstance(past_inputs, int)
        or isinstance(past_inputs, bool)
        or not 0 <= past_inputs <= MAX_PAST_INPUTS
    ):
        raise ValueError(
            f"past_inputs must be an integer 0 .. {MAX_PAST_INPUTS}, got "
            f"{past_inputs!r}"
        )
    if not isinstance(twist_features, bool):
        raise ValueError(
            f"twist_features must be true or false, got {twist_features!r}"
        )


def feature_scale(count: int) -> FloatArray:
    """What each of ``count`` features is divided by: ``FEATURE_SCALE``'s units."""
    return np.array([0.5, 0.5, math.pi] + [0.5] * (count - 3))


def keep_mask(count: int) -> np.ndarray:
    """The entries ``x0`` keeps (``v_r, omega_r``) among ``count`` features."""
    keep = np.zeros(count, dtype=bool)
    keep[3:5] = True
    return keep

FEATURE_SCALE = np.array([0.5, 0.5, math.pi, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
"""Each feature is divided by this (m, m, rad, then m/s and rad/s) ..."""

FEATURE_CLIP = 5.0
"""... and clipped to ``+-FEATURE_CLIP``."""

KEEP = np.zeros(FEATURES, dtype=bool)
KEEP[3:5] = True
"""The entries ``x0`` keeps (``v_r, omega_r``); the others are 0 there."""

LOW = np.array([PAPER_LIMITS.v_min, PAPER_LIMITS.omega_min])
HIGH = np.array([PAPER_LIMITS.v_max, PAPER_LIMITS.omega_max])
HALF = (HIGH - LOW) / 2
"""The limits (22) and their half-ranges ``S``."""

NMPC = NMPCConfig()
"""The teacher's settings: its step (the env's ``dt``) and ``measured_jump``."""

WEIGHT_DTYPES = (np.float32, np.float64)
"""The dtypes a network's tensors may have (read as float64)."""


class TwistHistory:
    """Per row: the last error, the input applied after it, the last twist.

    With ``past_inputs`` ``K`` also the ``K`` inputs before the last one;
    without ``twist_features`` the twist is not a feature.
    """

    def __init__(self, past_inputs: int = 0, twist_features: bool = True) -> None:
        check_layout(past_inputs, twist_features)
        self.past_inputs = past_inputs
        self.twist_features = twist_features
        self.count = feature_count(past_inputs, twist_features)
        self.scale = feature_scale(self.count)
        self.previous: FloatArray | None = None
        self.applied: FloatArray | None = None
        self.twist: FloatArray | None = None
        self.past: FloatArray | None = None  # (N, K, 2), the newest first

    def features(self, obs: FloatArray) -> FloatArray:
        """``(N, count)`` network inputs at ``(N, 5)`` observations (5).

        The twist is ``NMPCPolicy``'s: measured (``measured_twist``) unless
        faster than ``MAX_MEASURED_SPEED``, or moved by more than
        ``measured_jump`` since the last measurement, or the first; then
        ``(v_r, 0, omega_r)``. Before the first input, the last input is
        the reference's, clipped to (22), and so are the past inputs.
        """
        observed = np.column_stack((obs[:, 3], np.zeros(len(obs)), obs[:, 4]))
        if self.previous is None or self.applied is None:
            twist, applied = observed, np.clip(obs[:, 3:5], LOW, HIGH)
        else:
            measured = measured_twist(
                self.previous, obs[:, :3], self.applied, NMPC.step
            )
            ok = np.all(np.abs(measured) <= MAX_MEASURED_SPEED, axis=-1)
            jump = NMPC.measured_jump
            if self.twist is None:
                ok &= False
            elif jump is not None:
                ok &= np.all(np.abs(measured - self.twist) <= jump, axis=-1)
            self.twist = measured
            twist = np.where(ok[:, None], measured, observed)
            applied = self.applied
        parts = [obs]
        if self.twist_features:
            parts.append(twist - observed)
        parts.append(applied - obs[:, 3:5])
        if self.past_inputs:
            if self.past is None:
                self.past = np.repeat(
                    np.clip(obs[:, None, 3:5], LOW, HIGH), self.past_inputs, axis=1
                )
            parts.append((self.past - obs[:, None, 3:5]).reshape(len(obs), -1))
        x = np.concatenate(parts, axis=1)
        return np.clip(x / self.scale, -FEATURE_CLIP, FEATURE_CLIP)

    def update(self, obs: FloatArray, applied: FloatArray) -> None:
        """After acting: remember the error and the input applied."""
        if self.past_inputs and self.past is not None:
            last = (
                self.applied
                if self.applied is not None
                else np.clip(obs[:, 3:5], LOW, HIGH)
            )
            self.past = np.concatenate((last[:, None, :], self.past[:, :-1]), axis=1)
        self.previous = np.array(obs[:, :3], dtype=np.float64)
        self.applied = np.array(applied, dtype=np.float64)


def shapes(hidden: list[int], features: int = FEATURES) -> list[tuple[int, ...]]:
    """``(w0, b0, w1, b1, ..., W)``: the hidden layers, then ``W`` (no bias)."""
    widths = [features, *hidden]
    out: list[tuple[int, ...]] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        out += [(b, a), (b,)]
    return [*out, (2, widths[-1])]


def unpack(
    vectors: FloatArray, hidden: list[int], features: int = FEATURES
) -> list[FloatArray]:
    """``(P, n)`` parameter vectors to per-member arrays ``(P, *shape)``."""
    needed = sum(int(np.prod(s)) for s in shapes(hidden, features))
    if vectors.ndim != 2 or vectors.shape[1] != needed:
        raise ValueError(
            f"parameter vectors must be (P, {needed}) for the layers {hidden} on "
            f"{features} features, got {vectors.shape}"
        )
    arrays, at = [], 0
    for shape in shapes(hidden, features):
        size = int(np.prod(shape))
        arrays.append(vectors[:, at : at + size].reshape((len(vectors), *shape)))
        at += size
    return arrays


def population_forward(
    arrays: list[FloatArray], x: FloatArray, obs: FloatArray
) -> FloatArray:
    """Actions ``(P * n, 2)`` inside (22): member ``p`` acts on rows ``p * n ..``.

    ``arrays`` from ``unpack``, ``x`` the features ``(P * n, FEATURES)`` of
    the observations ``obs`` ``(P * n, 5)``.
    """
    members, count = arrays[0].shape[0], arrays[0].shape[2]
    h = x.reshape(members, -1, count)
    h0 = np.where(keep_mask(count), h, 0.0)
    layers = arrays[:-1]
    for w, b in zip(layers[0::2], layers[1::2], strict=True):
        h = np.tanh(np.einsum("pni,poi->pno", h, w) + b[:, None, :])
        h0 = np.tanh(np.einsum("pni,poi->pno", h0, w) + b[:, None, :])
    out = np.einsum("pni,poi->pno", h - h0, arrays[-1]).reshape(-1, 2)
    return np.clip(obs[:, 3:5] + HALF * out, LOW, HIGH)


@dataclass(frozen=True)
class DistillHead:
    """``policy.json``: what the agent is, its layer widths, its layout.

    ``past_inputs`` and ``twist_features`` are optional in the file (the
    defaults: the 10 features of ``FEATURES``).
    """

    hidden: tuple[int, ...] = (64, 64)
    kind: str = KIND
    past_inputs: int = 0
    twist_features: bool = True

    def __post_init__(self) -> None:
        check_layer_head(self.kind, KIND, self.hidden)
        check_layout(self.past_inputs, self.twist_features)

    def record(self) -> dict[str, Any]:
        """The JSON fields: the layout only when it is not the default."""
        out = asdict(self)
        for name in ("past_inputs", "twist_features"):
            if out[name] == getattr(DistillHead, name):
                del out[name]
        return out


class NMPCDistillPolicy(ArrayPolicy):
    """The distilled follower: the policy interface, stateful like ``nmpc``.

    Args:
        vector: The network's parameters flattened in ``shapes`` order.
        hidden: Its hidden layer widths.
        path: Where it was loaded from, for messages.
        past_inputs: Earlier inputs among the features (``TwistHistory``).
        twist_features: Whether the twist is among them.
    """

    name = KIND

    def __init__(
        self,
        vector: FloatArray,
        hidden: list[int],
        path: str = "",
        past_inputs: int = 0,
        twist_features: bool = True,
    ) -> None:
        vector = np.asarray(vector, dtype=np.float64)
        if not np.all(np.isfinite(vector)):
            raise ValueError("the network's parameters must be finite")
        check_layout(past_inputs, twist_features)
        self.hidden = list(hidden)
        self.past_inputs = past_inputs
        self.twist_features = twist_features
        self.vector = vector
        self.arrays = unpack(
            vector[None, :], self.hidden, feature_count(past_inputs, twist_features)
        )
        self.path = path
        self._history: dict[int, TwistHistory] = {}

    def __repr__(self) -> str:
        return f"NMPCDistillPolicy({self.path!r})"

    def reset(self) -> None:
        """Start of an episode: forget the last observations and inputs."""
        self._history.clear()

    def act(self, obs: Any) -> FloatArray:
        """Actions ``(..., 2)`` inside (22) for observations ``(..., 5)``."""
        array = check_observation(obs)
        flat = array.reshape(-1, 5)
        history = self._history.get(len(flat))
        if history is None:
            history = TwistHistory(self.past_inputs, self.twist_features)
            self._history[len(flat)] = history
        action = population_forward(self.arrays, history.features(flat), flat)
        history.update(flat, action)
        return action.reshape(array.shape[:-1] + (2,))


def save_nmpc_distill(
    directory: str | Path,
    vector: FloatArray,
    hidden: list[int],
    past_inputs: int = 0,
    twist_features: bool = True,
) -> None:
    """Write an agent: ``policy.safetensors`` (the arrays) and ``policy.json``."""
    from safetensors.numpy import save_file

    head = DistillHead(
        hidden=tuple(int(h) for h in hidden),
        past_inputs=past_inputs,
        twist_features=twist_features,
    )
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    count = feature_count(past_inputs, twist_features)
    arrays = [a[0] for a in unpack(np.asarray(vector)[None, :], list(hidden), count)]
    tensors = {
        name: np.ascontiguousarray(a)
        for name, a in zip(_names(len(hidden)), arrays, strict=True)
    }
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp), metadata={"format": f"formation-env-{KIND}/1"})
    atomic_write_text(directory / HEAD_FILE, json.dumps(head.record(), indent=2))


def _names(layers: int) -> list[str]:
    """The tensors' names in ``shapes`` order."""
    names = []
    for i in range(layers):
        names += [f"layers.{i}.weight", f"layers.{i}.bias"]
    return [*names, "out.weight"]


def load_nmpc_distill(path: str | Path) -> NMPCDistillPolicy:
    """Load an agent: a directory, or the shipped name ``"nmpc-distill"``.

    Raises:
        FileNotFoundError: no such agent, or a file of it is missing.
        ValueError: its files are there but not a valid agent (naming why).
    """
    from .policy import read_numpy_agent

    directory, head, weights_file, tensors = read_numpy_agent(
        path, KIND, DistillHead, HEAD_FILE, WEIGHTS_FILE, MAX_WEIGHTS_BYTES
    )
    hidden = list(head.hidden)
    count = feature_count(head.past_inputs, head.twist_features)
    try:
        names = _names(len(hidden))
        if set(tensors) != set(names):
            raise ValueError(f"it must hold exactly the arrays {sorted(names)}")
        parts = []
        for name, shape in zip(names, shapes(hidden, count), strict=True):
            tensor = tensors[name]
            if tensor.shape != shape:
                raise ValueError(
                    f"the tensor {name} is {tensor.shape}, policy.json's layers "
                    f"{hidden} on {count} features need {shape}"
                )
            parts.append(tensor.astype(np.float64).ravel())
        return NMPCDistillPolicy(
            np.concatenate(parts),
            hidden,
            str(directory),
            head.past_inputs,
            head.twist_features,
        )
    except ValueError as error:
        raise ValueError(
            f"{weights_file} is not a valid {KIND} network: {error}"
        ) from error
