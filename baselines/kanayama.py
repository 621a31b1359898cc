"""The tracking law of Kanayama et al. (1990), the one the paper's error builds on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.policy import ArrayPolicy, check_observation


@dataclass(frozen=True)
class KanayamaGains:
    """Gains of Kanayama's law.

    The defaults damp the linearized lateral loop critically: about the
    reference, ``y_e'' + v_r k_theta y_e' + v_r^2 k_y y_e = 0``, critically
    damped for ``k_y = k_theta^2 / 4`` (Kanayama et al., 1990), here with a
    natural frequency ``2 v_r`` (0.6 rad/s at 0.3 m/s) that the limits (22)
    can follow.

    Attributes:
        kx: Gain on ``x_e`` (1/s).
        ky: Gain on ``y_e`` (1/m^2).
        ktheta: Gain on ``sin(theta_e)`` (1/m).
    """

    kx: float = 1.0
    ky: float = 4.0
    ktheta: float = 4.0

    def __post_init__(self) -> None:
        values = (self.kx, self.ky, self.ktheta)
        if not all(np.isfinite(values)) or min(values) <= 0:
            raise ValueError(f"Kanayama gains must be finite and > 0, got {values}")


def kanayama_law(
    observation: ArrayLike,
    gains: KanayamaGains = KanayamaGains(),
    limits: InputLimits = PAPER_LIMITS,
) -> tuple[FloatArray, np.ndarray]:
    """Kanayama's law, clipped to the limits (22).

    ``v = v_r cos(theta_e) + Kx x_e``,
    ``omega = omega_r + v_r (Ky y_e + Ktheta sin(theta_e))``.

    Args:
        observation: ``(..., 5)`` observations ``(x_e, y_e, theta_e, v_r, omega_r)``.
        gains: ``Kx, Ky, Ktheta``.
        limits: The input limits (22).

    Returns:
        Actions ``(..., 2)`` and ``(...)`` flags where the output saturated.
    """
    obs = np.asarray(observation, dtype=np.float64)
    x_e, y_e, theta_e = obs[..., 0], obs[..., 1], obs[..., 2]
    v_r, omega_r = obs[..., 3], obs[..., 4]
    raw = np.stack(
        (
            v_r * np.cos(theta_e) + gains.kx * x_e,
            omega_r + v_r * (gains.ky * y_e + gains.ktheta * np.sin(theta_e)),
        ),
        axis=-1,
    )
    action = np.clip(raw, limits.low, limits.high)
    return action, np.any(action != raw, axis=-1)


class KanayamaPolicy(ArrayPolicy):
    """Kanayama, Kimura, Miyazaki, Noguchi (1990), "A stable tracking control method".

    The law RH-LF extends: the same error (5), fixed gains and no horizon.

    Args:
        kx: Gain on ``x_e`` (1/s).
        ky: Gain on ``y_e`` (1/m^2).
        ktheta: Gain on ``sin(theta_e)`` (1/m).
        limits: The input limits (22).
    """

    name = "kanayama"

    def __init__(
        self,
        kx: float = KanayamaGains.kx,
        ky: float = KanayamaGains.ky,
        ktheta: float = KanayamaGains.ktheta,
        limits: InputLimits = PAPER_LIMITS,
    ) -> None:
        self.gains = KanayamaGains(kx, ky, ktheta)
        self.limits = limits

    def __repr__(self) -> str:
        return f"KanayamaPolicy({self.gains})"

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` inside (22) for observations ``(..., 5)``."""
        return kanayama_law(check_observation(obs), self.gains, self.limits)[0]

    def act_with_diagnostics(
        self, obs: ArrayLike
    ) -> tuple[FloatArray, dict[str, np.ndarray]]:
        """Actions and whether each saturated."""
        action, saturated = kanayama_law(
            check_observation(obs), self.gains, self.limits
        )
        return action, {"saturated": saturated}
