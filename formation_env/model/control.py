"""The RH-LF feedback law, eq. (14) with the gains (23), on observations.

The law exists once, as the compiled scalar function ``margin_law_row``:
eq. (14) with any margins over the bounds (16), the switch of section 3.2,
the guard on ``k1`` and the clipping to (17)/(22). ``law_row`` is it at the
gains (23) (the env's fused step kernel calls it for the leader);
``rhlf_action``, ``rhlf_feedback`` and ``rhlf_gains`` run it in one compiled
loop over ``(..., 5)`` observations ``(x_e, y_e, theta_e, v_r, omega_r)``
(``baselines.RHLFPolicy``, feedback mode), a few microseconds for one robot
and tens of millions of actions per second in a batch; the receding-horizon
search of ``formation_env.baselines.receding_horizon`` calls it over its candidate
margins.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..compiled import compiled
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

    @functools.cached_property
    def parameters(self) -> FloatArray:
        """The law's constants as one read-only array (for the compiled law).

        ``q1, q2, q3, margin, x_eps, y_eps, k1_max, v_min, v_max, omega_min,
        omega_max``; made on first use and kept on the (frozen) gains.
        """
        q, lim = self.weights, self.limits
        params = np.array(
            [
                q.q1,
                q.q2,
                q.q3,
                self.margin,
                self.x_eps,
                self.y_eps,
                self.k1_max,
                lim.v_min,
                lim.v_max,
                lim.omega_min,
                lim.omega_max,
            ]
        )
        params.flags.writeable = False
        return params


PAPER_GAINS = RHLFGains()
"""The RH-LF law as the paper runs it: weights and limits of section 4, margin 0.1."""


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
    return _evaluate(np.asarray(observation, dtype=np.float64), gains, None, True)[5]


def law_parameters(gains: RHLFGains) -> FloatArray:
    """The law's constants as one read-only array (``RHLFGains.parameters``)."""
    return gains.parameters


@compiled
def margin_law_row(
    x_e: float,
    y_e: float,
    theta_e: float,
    v_r: float,
    omega_r: float,
    m1: float,
    m2: float,
    m3: float,
    params: FloatArray,
) -> tuple[float, float, float, float, bool, float, float, float]:
    """The law (14) with margins ``m1, m2, m3`` over the bounds (16) (compiled).

    The one RH-LF law: ``v = v_r cos(theta_e) + k1 x_e``, ``omega = omega_r +
    k2 y_e + k3 theta_e`` with ``k1 = min(m1 + q1 + q2 y_e^2 / x_e^2,
    k1_max)`` (the guard), ``k2 = m2 + v_r sin(theta_e) / theta_e``, ``k3 =
    m3 + q3``; where ``|x_e| <= x_eps`` and ``|y_e| >= y_eps`` the switch of
    section 3.2 replaces ``k1 x_e`` by ``y_e omega`` (the clipped ``omega``),
    holding ``x_e`` in (6). Both inputs are clipped to (17)/(22). The gains
    (23) are the margins ``(0.1, 0.1, 0.1)`` (``law_row``); the
    receding-horizon search of ``formation_env.baselines.receding_horizon`` runs it
    over a
    grid of margins.

    Args:
        x_e: Error along the robot's heading (5), m.
        y_e: Error across it, m.
        theta_e: Heading error in rad.
        v_r: Reference linear velocity in m/s.
        omega_r: Reference angular velocity in rad/s.
        m1: Margin of ``k1`` over its bound (16).
        m2: Margin of ``k2`` over its bound (16).
        m3: Margin of ``k3`` over its bound (16).
        params: ``law_parameters(gains)`` (its ``margin`` is not used here).

    Returns:
        The clipped ``v, omega``, the raw ``v, omega``, whether the switch
        ran, and ``k1, k2, k3``.
    """
    q1, q2, q3 = params[0], params[1], params[2]
    x_eps, y_eps, k1_max = params[4], params[5], params[6]
    v_min, v_max, omega_min, omega_max = params[7], params[8], params[9], params[10]
    # k1 -> k1_max as x_e -> 0: y_e^2 / x_e^2 is inf where x_e^2 = 0.
    x_sq = x_e * x_e
    ratio = (y_e * y_e) / x_sq if x_sq != 0.0 else np.inf
    k1 = min(ratio * q2 + (m1 + q1), k1_max)
    # unicycle.sin_ratio's sin(|a|) / |a| and the cosine of the same |a|,
    # which is cos(a) to the last bit: LLVM makes one sincos of the two
    safe = max(abs(theta_e), 1e-20)
    k2 = v_r * (math.sin(safe) / safe)
    k2 += m2
    k3 = m3 + q3
    omega_raw = k2 * y_e
    omega_raw += omega_r
    omega_raw += k3 * theta_e
    omega = max(min(omega_raw, omega_max), omega_min)
    switch = abs(x_e) <= x_eps and abs(y_e) >= y_eps
    v_raw = y_e * omega if switch else k1 * x_e
    v_raw += v_r * math.cos(safe)
    v = max(min(v_raw, v_max), v_min)
    return v, omega, v_raw, omega_raw, switch, k1, k2, k3


@compiled
def law_row(
    x_e: float,
    y_e: float,
    theta_e: float,
    v_r: float,
    omega_r: float,
    params: FloatArray,
) -> tuple[float, float, float, float, bool, float, float]:
    """Eq. (14) with the gains (23) and the switch for one observation (compiled).

    ``margin_law_row`` with every margin ``gains.margin``. ``params`` is
    ``law_parameters(gains)``. Returns the clipped ``v, omega``, the raw
    ``v, omega``, whether the switch ran, and ``k1, k2``.
    """
    margin = params[3]
    v, omega, v_raw, omega_raw, switch, k1, k2, _ = margin_law_row(
        x_e, y_e, theta_e, v_r, omega_r, margin, margin, margin, params
    )
    return v, omega, v_raw, omega_raw, switch, k1, k2


@compiled
def _law_kernel(
    obs: FloatArray,
    params: FloatArray,
    action: FloatArray,
    diagnostics: bool,
    v_raw_out: FloatArray,
    omega_raw_out: FloatArray,
    switch_out: NDArray[np.bool_],
    gains_out: FloatArray,
) -> None:
    """The law (14)/(23) (``law_row``) on ``(N, 5)`` observations, into ``(N, 2)``.

    With ``diagnostics`` also the raw ``v``, ``omega``, whether the switch
    ran, and ``k1, k2, k3``.
    """
    margin = params[3]
    for r in range(obs.shape[0]):
        v, omega, v_raw, omega_raw, switch, k1, k2, k3 = margin_law_row(
            obs[r, 0],
            obs[r, 1],
            obs[r, 2],
            obs[r, 3],
            obs[r, 4],
            margin,
            margin,
            margin,
            params,
        )
        action[r, 0] = v
        action[r, 1] = omega
        if diagnostics:
            v_raw_out[r] = v_raw
            omega_raw_out[r] = omega_raw
            switch_out[r] = switch
            gains_out[r, 0] = k1
            gains_out[r, 1] = k2
            gains_out[r, 2] = k3


def _evaluate(
    obs: FloatArray, gains: RHLFGains, out: FloatArray | None, diagnostics: bool
) -> tuple[
    FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray
]:
    """The law on ``(..., 5)`` observations.

    Returns ``(action, v_raw, omega_raw, switch, k1, gains)``: ``(..., 2)``,
    three ``(...)`` arrays and ``(..., 3)`` gains (the last five empty without
    ``diagnostics``).
    """
    if obs.shape[-1:] != (5,):
        raise ValueError(
            "observations must have shape (..., 5) = (x_e, y_e, theta_e, v_r, "
            f"omega_r), got {obs.shape}"
        )
    lead = obs.shape[:-1]
    flat = obs.reshape(-1, 5)
    rows = flat.shape[0] if diagnostics else 0
    action = np.empty((flat.shape[0], 2))
    v_raw, omega_raw = np.empty(rows), np.empty(rows)
    switch = np.empty(rows, dtype=np.bool_)
    k = np.empty((rows, 3))
    _law_kernel(
        flat, law_parameters(gains), action, diagnostics, v_raw, omega_raw, switch, k
    )
    if out is None:
        out = action.reshape(lead + (2,))
    else:
        out[...] = action.reshape(lead + (2,))
    if not diagnostics:
        return out, v_raw, omega_raw, switch, k[:, 0], k
    return (
        out,
        v_raw.reshape(lead),
        omega_raw.reshape(lead),
        switch.reshape(lead),
        k[:, 0].reshape(lead),
        k.reshape(lead + (3,)),
    )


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
    return _evaluate(np.asarray(observation, dtype=np.float64), gains, out, False)[0]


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
    action, v_raw, omega_raw, switch, k1, k = _evaluate(obs, gains, None, True)
    guard = ~switch & (k1 >= gains.k1_max)
    branch = np.where(switch, BRANCH_SWITCH, np.where(guard, BRANCH_GUARD, BRANCH_RHLF))
    saturated = (action[..., 0] != v_raw) | (action[..., 1] != omega_raw)
    return RHLFOutput(
        action=action,
        branch=branch.astype(np.int8),
        saturated=saturated,
        gains=k,
    )
