"""The RH-LF feedback law, eq. (14) with the gains (23), on observations.

Pure functions over ``(..., 5)`` observations ``(x_e, y_e, theta_e, v_r,
omega_r)``; used by the env's leader and by ``baselines.RHLFPolicy``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .tracking import PAPER_WEIGHTS, CostWeights
from .unicycle import PAPER_LIMITS, FloatArray, InputLimits, sin_ratio

BRANCH_RHLF = 0
"""The law (14) with the gains (23)."""
BRANCH_SWITCH = 1
"""The linear-feedback switch of section 3.2 (``x_e`` held)."""
BRANCH_GUARD = 2
"""The law (14) with ``k1`` capped at ``k1_max`` (``x_e -> 0``)."""


@dataclass(frozen=True)
class RHLFGains:
    """Parameters of the RH-LF law.

    Attributes:
        weights: ``q1, q2, q3`` of the stage cost (13); the gains (23) use them.
        margin: The 0.1 by which the gains (23) exceed the bounds (16).
        x_eps: The switch of section 3.2 runs where ``|x_e| <= x_eps`` ...
        y_eps: ... and ``|y_e| >= y_eps`` (the paper asks ``y_eps >> x_eps``).
        k1_max: Guard: ``k1`` of (23) grows like ``y_e^2 / x_e^2`` as
            ``x_e -> 0``; it is capped here (the branch reports it).
        limits: Input limits (22); the output is clipped to them.
    """

    weights: CostWeights = PAPER_WEIGHTS
    margin: float = 0.1
    x_eps: float = 0.01
    y_eps: float = 0.1
    k1_max: float = 10.0
    limits: InputLimits = PAPER_LIMITS

    def __post_init__(self) -> None:
        if not (self.margin > 0 and self.k1_max > 0):
            raise ValueError(
                f"margin and k1_max must be > 0, got {self.margin}, {self.k1_max}"
            )
        if not (0 <= self.x_eps < self.y_eps):
            raise ValueError(
                f"need 0 <= x_eps < y_eps (section 3.2), got {self.x_eps}, {self.y_eps}"
            )


PAPER_GAINS = RHLFGains()


class RHLFOutput(NamedTuple):
    """Output of the RH-LF law: the clipped action and diagnostics."""

    action: FloatArray  # (..., 2) inside the limits (22)
    branch: NDArray[np.int8]  # (...) BRANCH_RHLF, BRANCH_SWITCH or BRANCH_GUARD
    saturated: NDArray[np.bool_]  # (...) the unclipped output left the limits
    gains: FloatArray  # (..., 3) k1, k2, k3 as used


def rhlf_gains(observation: ArrayLike, gains: RHLFGains = PAPER_GAINS) -> FloatArray:
    """The gains (23) of the RH-LF law.

    ``k1 = m + q1 + q2 y_e^2 / x_e^2``, ``k2 = m + v_r sin(theta_e) / theta_e``,
    ``k3 = m + q3`` (``m = 0.1``). They exceed the bounds (16) by ``m``, so
    (11) holds. ``k1`` is capped at ``k1_max`` (and is ``k1_max`` at ``x_e = 0``).
    """
    obs = np.asarray(observation, dtype=np.float64)
    k1, k2, k3 = _gains(obs, gains)
    k = np.empty(obs.shape[:-1] + (3,))
    k[..., 0], k[..., 1], k[..., 2] = k1, k2, k3
    return k


def _gains(obs: FloatArray, gains: RHLFGains) -> tuple[FloatArray, FloatArray, float]:
    """``k1, k2`` of (23) as arrays and the constant ``k3``."""
    q = gains.weights
    # k1 -> k1_max as x_e -> 0: the ratio y_e^2 / x_e^2 is inf where x_e^2 = 0.
    x_sq = np.square(obs[..., 0])
    ratio = np.divide(
        np.square(obs[..., 1]),
        x_sq,
        out=np.full(np.shape(x_sq), np.inf),
        where=x_sq != 0.0,
    )
    k1 = np.minimum(ratio * q.q2 + (gains.margin + q.q1), gains.k1_max)
    k2 = obs[..., 3] * sin_ratio(obs[..., 2])
    k2 += gains.margin
    return k1, k2, gains.margin + q.q3


def _law(
    obs: FloatArray, gains: RHLFGains, out: FloatArray | None
) -> tuple[
    FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray, float
]:
    """Eq. (14) with the switch: ``(action, v_raw, omega_raw, switch, k1, k2, k3)``."""
    x_e, y_e, theta_e = obs[..., 0], obs[..., 1], obs[..., 2]
    k1, k2, k3 = _gains(obs, gains)
    lim = gains.limits
    if out is None:
        out = np.empty(obs.shape[:-1] + (2,))
    omega_raw = k2 * y_e
    omega_raw += obs[..., 4]
    omega_raw += k3 * theta_e
    omega = out[..., 1]
    np.minimum(omega_raw, lim.omega_max, out=omega)
    np.maximum(omega, lim.omega_min, out=omega)
    magnitude = np.abs(obs[..., :2])
    switch = magnitude[..., 0] <= gains.x_eps
    switch &= magnitude[..., 1] >= gains.y_eps
    v_raw = np.where(switch, y_e * omega, k1 * x_e)
    v_raw += obs[..., 3] * np.cos(theta_e)
    v = out[..., 0]
    np.minimum(v_raw, lim.v_max, out=v)
    np.maximum(v, lim.v_min, out=v)
    return out, v_raw, omega_raw, switch, k1, k2, k3


def rhlf_action(
    observation: ArrayLike,
    gains: RHLFGains = PAPER_GAINS,
    out: FloatArray | None = None,
) -> FloatArray:
    """The action of the RH-LF law, eq. (14), alone (see ``rhlf_feedback``).

    Args:
        observation: ``(..., 5)`` ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: The law's parameters.
        out: Optional float64 array ``(..., 2)`` for the action.

    Returns:
        ``(..., 2)`` actions ``(v, omega)`` inside the limits (22).
    """
    return _law(np.asarray(observation, dtype=np.float64), gains, out)[0]


def rhlf_feedback(observation: ArrayLike, gains: RHLFGains = PAPER_GAINS) -> RHLFOutput:
    """The RH-LF feedback law, eq. (14), with the switch of section 3.2.

    ``v = v_r cos(theta_e) + k1 x_e``, ``omega = omega_r + k2 y_e + k3 theta_e``
    with the gains (23). Where ``|x_e| <= x_eps`` and ``|y_e| >= y_eps`` the
    switch sets ``k1 x_e = y_e omega``, i.e. ``v = v_r cos(theta_e) + y_e omega``,
    which makes ``x_e' = 0`` in (6) while ``y_e, theta_e`` converge. Both
    inputs are clipped to the limits (22); the switch uses the clipped
    ``omega`` so that it holds ``x_e`` with the input actually applied.

    Args:
        observation: ``(..., 5)`` ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: The law's parameters.

    Returns:
        The clipped action ``(..., 2)`` with the branch taken, whether the
        output saturated, and the gains.
    """
    obs = np.asarray(observation, dtype=np.float64)
    action, v_raw, omega_raw, switch, k1, k2, k3 = _law(obs, gains, None)
    guard = ~switch & (k1 >= gains.k1_max)
    branch = np.where(switch, BRANCH_SWITCH, np.where(guard, BRANCH_GUARD, BRANCH_RHLF))
    saturated = (action[..., 0] != v_raw) | (action[..., 1] != omega_raw)
    k = np.empty(obs.shape[:-1] + (3,))
    k[..., 0], k[..., 1], k[..., 2] = k1, k2, k3
    return RHLFOutput(
        action=action,
        branch=branch.astype(np.int8),
        saturated=saturated,
        gains=k,
    )
