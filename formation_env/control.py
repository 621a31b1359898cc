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
from .unicycle import PAPER_LIMITS, FloatArray, InputLimits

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
    x_e, y_e, theta_e, v_r = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    q = gains.weights
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(x_e != 0.0, y_e**2 / x_e**2, np.inf)
    k1 = np.minimum(gains.margin + q.q1 + q.q2 * ratio, gains.k1_max)
    k2 = gains.margin + v_r * np.sinc(theta_e / np.pi)
    k3 = np.full_like(k1, gains.margin + q.q3)
    return np.stack((k1, k2, k3), axis=-1)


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
    x_e, y_e, theta_e = obs[..., 0], obs[..., 1], obs[..., 2]
    v_r, omega_r = obs[..., 3], obs[..., 4]
    k = rhlf_gains(obs, gains)
    lim = gains.limits
    omega_raw = omega_r + k[..., 1] * y_e + k[..., 2] * theta_e
    omega = np.clip(omega_raw, lim.omega_min, lim.omega_max)
    switch = (np.abs(x_e) <= gains.x_eps) & (np.abs(y_e) >= gains.y_eps)
    v_raw = v_r * np.cos(theta_e) + np.where(switch, y_e * omega, k[..., 0] * x_e)
    v = np.clip(v_raw, lim.v_min, lim.v_max)
    guard = ~switch & (k[..., 0] >= gains.k1_max)
    branch = np.where(switch, BRANCH_SWITCH, np.where(guard, BRANCH_GUARD, BRANCH_RHLF))
    saturated = (v != v_raw) | (omega != omega_raw)
    return RHLFOutput(
        action=np.stack((v, omega), axis=-1),
        branch=branch.astype(np.int8),
        saturated=saturated,
        gains=k,
    )
