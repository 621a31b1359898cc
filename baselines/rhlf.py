"""The paper's RH-LF controller as a policy over the observation alone.

Two modes:

* ``"feedback"``: the law (14) with the gains (23), the linear-feedback
  switch of section 3.2 and a guard on ``k1``, clipped to (22)
  (``formation_env.model.control.rhlf_feedback``);
* ``"receding-horizon"``: the paper's Fig. 4 procedure: at each control
  instant the gains inside the feasible set (16) whose predicted closed loop
  minimizes ``J`` (9) over the horizon ``T``
  (``formation_env.baselines.receding_horizon``),
  applied for one ``dt``.

Both report per step which branch of the law ran, whether the error lies in
the terminal region (19) and whether the output saturated.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_env.model.control import RHLFGains, rhlf_action, rhlf_feedback
from formation_env.model.tracking import CostWeights
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.policy import ArrayPolicy, check_observation

from .receding_horizon import RecedingHorizonConfig, plan

RHLFMode = Literal["feedback", "receding-horizon"]
MODES: tuple[str, ...] = ("feedback", "receding-horizon")

BRANCH_NAMES = ("rhlf", "switch", "guard")
"""Names of the branches ``formation_env.model.control.BRANCH_*`` (0, 1, 2)."""


class RHLFStep(NamedTuple):
    """One control step of ``RHLFPolicy``: the action and its diagnostics."""

    action: FloatArray  # (..., 2) inside the limits (22)
    branch: NDArray[np.int8]  # (...) 0 law (14)/(23), 1 switch (3.2), 2 guard
    terminal_region: NDArray[np.bool_]  # (...) the error lies in (19)
    saturated: NDArray[np.bool_]  # (...) the unclipped output left (22)
    gains: FloatArray  # (..., 3) k1, k2, k3 as used


def in_terminal_region(
    observation: ArrayLike, gains: ArrayLike, limits: InputLimits = PAPER_LIMITS
) -> NDArray[np.bool_]:
    """Whether the error lies in the terminal region (19).

    With the law's gains ``k = (k1, k2, k3)`` at the observation, (19) reads
    ``(v_min - v_r cos theta_e) / k1 <= x_e <= (v_max - v_r cos theta_e) / k1``
    and ``(omega_min - omega_r + k3 pi) / k2 <= y_e <= (omega_max - omega_r -
    k3 pi) / k2`` (``v_min, omega_min`` are the lower limits of (22), the
    paper's ``-v_min, -omega_min``). It is (18), where the law (14) stays
    inside the limits (17), made to hold for every ``theta_e`` in
    ``(-pi, pi]``; the ``y_e`` interval is empty where ``|omega_r| + k3 pi``
    exceeds the ``omega`` limits.

    Args:
        observation: ``(..., 5)`` observations ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: ``(..., 3)`` the gains ``k1, k2, k3`` (all > 0).
        limits: The input limits (22).
    """
    obs = np.asarray(observation, dtype=np.float64)
    k = np.asarray(gains, dtype=np.float64)
    x_e, y_e, theta_e = obs[..., 0], obs[..., 1], obs[..., 2]
    v_r, omega_r = obs[..., 3], obs[..., 4]
    k1, k2, k3 = k[..., 0], k[..., 1], k[..., 2]
    feed_v = v_r * np.cos(theta_e)
    x_ok = (k1 * x_e >= limits.v_min - feed_v) & (k1 * x_e <= limits.v_max - feed_v)
    reach = k3 * np.pi
    y_ok = (k2 * y_e >= limits.omega_min - omega_r + reach) & (
        k2 * y_e <= limits.omega_max - omega_r - reach
    )
    return np.asarray(x_ok & y_ok)


class RHLFPolicy(ArrayPolicy):
    """The RH-LF controller of Chen, Sun and Yang (2008) as a policy.

    Feedback mode: eq. (14),
    ``v = v_r cos(theta_e) + k1 x_e``, ``omega = omega_r + k2 y_e + k3 theta_e``
    with the gains (23) ``k1 = 0.1 + q1 + q2 y_e^2 / x_e^2``,
    ``k2 = 0.1 + v_r sin(theta_e) / theta_e``, ``k3 = 0.1 + q3`` (``0.1`` is
    ``margin``). Where ``|x_e| <= x_eps`` and ``|y_e| >= y_eps`` the switch of
    section 3.2 holds ``x_e`` (``x_e' = 0`` in (6)): ``v = v_r cos(theta_e) +
    y_e omega``. (The paper prints ``k1 = -y_e omega / x_e``; with (6) it is
    ``+y_e omega / x_e`` that gives ``x_e' = 0``, as the paper says it should.)
    Guard: elsewhere ``k1`` grows like ``y_e^2 / x_e^2`` as ``x_e -> 0``; it is
    capped at ``k1_max``. Both inputs are clipped to (22).

    Receding-horizon mode: at each step the gains are chosen within (16) by
    the search of ``formation_env.baselines.receding_horizon.plan`` (candidates
    ``receding_horizon``), which never predicts a larger ``J`` than the gains
    (23).

    Args:
        mode: ``"feedback"`` or ``"receding-horizon"``.
        q1: Weight of ``x_e^2`` in (13) (paper: 0.1).
        q2: Weight of ``y_e^2`` in (13) (paper: 0.1).
        q3: Weight of ``theta_e^2`` in (13) (paper: 0.05).
        x_eps: The switch runs where ``|x_e| <= x_eps`` (m; default 0.01) ...
        y_eps: ... and ``|y_e| >= y_eps`` (m; default 0.1, ``>> x_eps``).
        k1_max: The guard: the cap on ``k1`` (1/s; default 10).
        margin: By how much the gains (23) exceed the bounds (16) (default 0.1).
        limits: The input limits (22).
        receding_horizon: Horizon, step and candidate gains of the
            receding-horizon mode.

    >>> import numpy as np
    >>> policy = RHLFPolicy()
    >>> policy.act(np.array([0.0, 0.0, 0.0, 0.3, 0.1]))
    array([0.3, 0.1])
    """

    def __init__(
        self,
        mode: RHLFMode = "feedback",
        *,
        q1: float = 0.1,
        q2: float = 0.1,
        q3: float = 0.05,
        x_eps: float = 0.01,
        y_eps: float = 0.1,
        k1_max: float = 10.0,
        margin: float = 0.1,
        limits: InputLimits = PAPER_LIMITS,
        receding_horizon: RecedingHorizonConfig | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.gains = RHLFGains(
            weights=CostWeights(q1, q2, q3),
            margin=margin,
            x_eps=x_eps,
            y_eps=y_eps,
            k1_max=k1_max,
            limits=limits,
        )
        self.receding_horizon = receding_horizon or RecedingHorizonConfig()
        self.name = "rhlf" if mode == "feedback" else "rhlf-rh"

    def __repr__(self) -> str:
        return f"RHLFPolicy(mode={self.mode!r}, gains={self.gains})"

    def step(self, obs: ArrayLike) -> RHLFStep:
        """The action and diagnostics for observations ``(..., 5)``.

        The observations pass ``formation_env.policy.check_observation``
        (``theta_e`` wrapped, magnitudes bounded, NaN refused).
        """
        array = check_observation(obs)
        if self.mode == "feedback":
            out = rhlf_feedback(array, self.gains)
            action, branch, saturated, k = out
        else:
            flat = array.reshape(-1, 5)
            chosen = plan(flat, self.gains, self.receding_horizon)
            lead = array.shape[:-1]
            action = chosen.action.reshape(lead + (2,))
            branch = chosen.branch.reshape(lead)
            saturated = chosen.saturated.reshape(lead)
            k = chosen.gains.reshape(lead + (3,))
        region = in_terminal_region(array, k, self.gains.limits)
        return RHLFStep(action, branch, region, saturated, k)

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` inside (22) for observations ``(..., 5)``.

        The action of ``step`` without its diagnostics (the same numbers).
        """
        if self.mode == "feedback":
            return rhlf_action(check_observation(obs), self.gains)
        return self.step(obs).action

    def act_with_diagnostics(
        self, obs: ArrayLike
    ) -> tuple[FloatArray, dict[str, np.ndarray]]:
        """Actions and per-step diagnostics: branch, terminal region, saturation."""
        out = self.step(obs)
        return out.action, {
            "branch": out.branch,
            "terminal_region": out.terminal_region,
            "saturated": out.saturated,
        }
