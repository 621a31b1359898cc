"""A learned gain schedule of the RH-LF law (``--policy gain-schedule``).

RH-LF's receding-horizon mode (``rhlf-rh``) chooses, at every control step,
the margins ``m = (m1, m2, m3)`` of the law (14) over the bounds (16) by a
search over 27 candidates and a 3 s prediction. This follower learns that
choice instead: a small ``tanh`` MLP maps the observation to the margins,

    m = exp(c + s * tanh(MLP(obs / OBS_SCALE))),   log m in [log M_LOW, log M_HIGH]

and the action is the law (14) with those margins, the switch of section
3.2, the guard on ``k1`` and the clipping to (22)
(``formation_env.model.control.margin_law_row``, the one law of ``rhlf`` and
``rhlf-rh``). Every margin is > 0, so the gains stay inside the feasible
set (16) and the stability condition (11) holds wherever the input does not
saturate, as for ``rhlf-rh``; the network only schedules the gains. It
reads only the observation ``(x_e, y_e, theta_e, v_r, omega_r)``.

Inference is numpy and one compiled loop (no torch, no search): a few
hundredths of a millisecond per control step. The weights are
``policy.safetensors`` (raw arrays, read with ``safetensors.numpy``: nothing
executed) and ``policy.json`` (``"kind": "gain-schedule"``, the layer
widths); ``formation_env.agents.gain_schedule_training`` makes them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.compiled import compiled
from formation_env.model.control import PAPER_GAINS, RHLFGains, margin_law_row
from formation_env.model.unicycle import FloatArray
from formation_env.policy import check_observation
from formation_env.storage.files import atomic_path, atomic_write_text

from .network import MAX_WEIGHTS_BYTES
from .policy import check_layer_head

KIND = "gain-schedule"
"""The ``kind`` of ``policy.json``."""

WEIGHTS_FILE = "policy.safetensors"
HEAD_FILE = "policy.json"

OBS_SCALE = np.array([0.5, 0.5, math.pi, 0.5, 0.5])
"""The observation is divided by this (m, m, rad, m/s, rad/s) before the MLP."""

FEATURE_CLIP = 5.0
"""Scaled observations are clipped to ``+-FEATURE_CLIP``."""

WEIGHT_DTYPES = (np.float32, np.float64)
"""The dtypes a network's tensors may have (read as float64)."""

M_LOW, M_HIGH = 0.05, 30.0
"""The margins' range: ``rhlf-rh``'s candidates (0.1 .. 5) lie inside it."""

LOG_CENTER = 0.5 * (math.log(M_LOW) + math.log(M_HIGH))
LOG_HALF = 0.5 * (math.log(M_HIGH) - math.log(M_LOW))


def features(obs: FloatArray) -> FloatArray:
    """The MLP's input ``(N, 5)``: the observation scaled, then clipped."""
    return np.clip(obs / OBS_SCALE, -FEATURE_CLIP, FEATURE_CLIP)


@dataclass(frozen=True)
class GainNetwork:
    """The MLP ``features (5,) -> tanh ... tanh -> (3,)`` as float64 arrays.

    Args:
        weights: Per layer ``(out, in)``; the last ``(3, width)``.
        biases: Per layer ``(out,)``.
    """

    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("a gain network needs as many weight matrices as biases")
        width = 5
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ValueError(
                    f"layer {i}: weights must be (out, {width}) and bias (out,), got "
                    f"{w.shape} and {b.shape}"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {i}: weights and bias must be finite")
            width = w.shape[0]
        if width != 3:
            raise ValueError(f"the output layer must have 3 rows, got {width}")

    @property
    def hidden(self) -> list[int]:
        """The hidden layer widths."""
        return [int(w.shape[0]) for w in self.weights[:-1]]

    @classmethod
    def shapes(cls, hidden: list[int]) -> list[tuple[int, ...]]:
        """The shapes of ``(w0, b0, w1, b1, ...)`` for these hidden widths."""
        widths = [5, *hidden, 3]
        out: list[tuple[int, ...]] = []
        for a, b in zip(widths[:-1], widths[1:], strict=True):
            out += [(b, a), (b,)]
        return out

    @classmethod
    def from_vector(cls, vector: FloatArray, hidden: list[int]) -> GainNetwork:
        """The network of ``vector``: its parameters flattened in ``shapes`` order."""
        shapes = cls.shapes(hidden)
        needed = sum(int(np.prod(shape)) for shape in shapes)
        if len(vector) != needed:
            raise ValueError(
                f"{len(vector)} parameters for the {needed} of the layers {hidden}"
            )
        arrays, at = [], 0
        for shape in shapes:
            size = int(np.prod(shape))
            arrays.append(
                np.array(vector[at : at + size], dtype=np.float64).reshape(shape)
            )
            at += size
        return cls(tuple(arrays[0::2]), tuple(arrays[1::2]))

    def vector(self) -> FloatArray:
        """The parameters flattened in ``shapes`` order."""
        parts = []
        for w, b in zip(self.weights, self.biases, strict=True):
            parts += [w.ravel(), b.ravel()]
        return np.concatenate(parts)

    def log_margins(self, obs: FloatArray) -> FloatArray:
        """``(N, 3)`` log-margins for ``(N, 5)`` observations."""
        x = features(obs)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w.T + b
            x = np.tanh(x)
            if i == last:
                break
        return LOG_CENTER + LOG_HALF * x


@compiled
def _law(
    obs: FloatArray, margins: FloatArray, params: FloatArray, out: FloatArray
) -> None:
    for r in range(obs.shape[0]):
        v, omega, _, _, _, _, _, _ = margin_law_row(
            obs[r, 0],
            obs[r, 1],
            obs[r, 2],
            obs[r, 3],
            obs[r, 4],
            margins[r, 0],
            margins[r, 1],
            margins[r, 2],
            params,
        )
        out[r, 0] = v
        out[r, 1] = omega


def law_with_margins(
    obs: FloatArray, margins: FloatArray, gains: RHLFGains = PAPER_GAINS
) -> FloatArray:
    """The law (14) at ``(N, 5)`` observations with per-row margins ``(N, 3)``.

    Returns ``(N, 2)`` actions inside (22) (``margin_law_row``, compiled).
    """
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    margins = np.ascontiguousarray(margins, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 5 or margins.shape != (obs.shape[0], 3):
        raise ValueError(
            f"need observations (N, 5) and margins (N, 3), got {obs.shape} and "
            f"{margins.shape}"
        )
    out = np.empty((obs.shape[0], 2))
    _law(obs, margins, gains.parameters, out)
    return out


@dataclass(frozen=True)
class GainHead:
    """``policy.json``: what the agent is and its layer widths."""

    hidden: tuple[int, ...] = (32, 32)
    kind: str = KIND

    def __post_init__(self) -> None:
        check_layer_head(self.kind, KIND, self.hidden)


class GainSchedulePolicy:
    """The law (14) with margins from a learned network: the policy interface.

    Args:
        network: The margins' network.
        path: Where it was loaded from, for messages.
    """

    name = KIND

    def __init__(self, network: GainNetwork, path: str = "") -> None:
        self.network = network
        self.path = path
        self.gains = PAPER_GAINS

    def margins(self, obs: Any) -> FloatArray:
        """``(..., 3)`` margins for observations ``(..., 5)``."""
        array = check_observation(obs)
        flat = array.reshape(-1, 5)
        return np.exp(self.network.log_margins(flat)).reshape(array.shape[:-1] + (3,))

    def act(self, obs: Any) -> FloatArray:
        """Actions ``(..., 2)`` inside (22) for observations ``(..., 5)``."""
        array = check_observation(obs)
        flat = array.reshape(-1, 5)
        margins = np.exp(self.network.log_margins(flat))
        return law_with_margins(flat, margins, self.gains).reshape(
            array.shape[:-1] + (2,)
        )

    def __call__(self, observations: dict[str, Any]) -> dict[str, FloatArray]:
        """Actions for a PettingZoo dict of observations."""
        agents = list(observations)
        if not agents:
            return {}
        actions = self.act(np.stack([observations[a] for a in agents]))
        return dict(zip(agents, actions, strict=True))

    def reset(self) -> None:
        """No per-episode state."""

    def __repr__(self) -> str:
        return f"GainSchedulePolicy({self.path!r})"


def save_gain_schedule(directory: str | Path, network: GainNetwork) -> None:
    """Write an agent: ``policy.safetensors`` (the arrays) and ``policy.json``."""
    from safetensors.numpy import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for i, (w, b) in enumerate(zip(network.weights, network.biases, strict=True)):
        tensors[f"layers.{i}.weight"] = np.ascontiguousarray(w)
        tensors[f"layers.{i}.bias"] = np.ascontiguousarray(b)
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp), metadata={"format": f"formation-env-{KIND}/1"})
    head = GainHead(hidden=tuple(network.hidden))
    atomic_write_text(directory / HEAD_FILE, json.dumps(asdict(head), indent=2))


def load_gain_schedule(path: str | Path) -> GainSchedulePolicy:
    """Load an agent: a directory, or the shipped name ``"gain-schedule"``.

    Raises:
        FileNotFoundError: no such agent, or a file of it is missing.
        ValueError: its files are there but not a valid agent (naming why).
    """
    from .policy import read_numpy_agent

    directory, head, weights_file, tensors = read_numpy_agent(
        path, KIND, GainHead, HEAD_FILE, WEIGHTS_FILE, MAX_WEIGHTS_BYTES
    )
    try:
        layers = len(head.hidden) + 1
        expected = {
            f"layers.{i}.{p}" for i in range(layers) for p in ("weight", "bias")
        }
        if set(tensors) != expected:
            raise ValueError(f"it must hold exactly the arrays {sorted(expected)}")
        network = GainNetwork(
            tuple(
                tensors[f"layers.{i}.weight"].astype(np.float64) for i in range(layers)
            ),
            tuple(
                tensors[f"layers.{i}.bias"].astype(np.float64) for i in range(layers)
            ),
        )
        if network.hidden != list(head.hidden):
            raise ValueError(
                f"its layers {network.hidden} are not policy.json's {list(head.hidden)}"
            )
    except ValueError as error:
        raise ValueError(
            f"{weights_file} is not a valid {KIND} network: {error}"
        ) from error
    return GainSchedulePolicy(network, str(directory))
