"""A user's own policy, defined outside the package, for ``--policy module:attribute``.

``formation run --policy tests.example_policy:policy`` (an object),
``tests.example_policy:CautiousPolicy`` (a class: a factory),
``tests.example_policy:make_policy`` (a factory function) and
``tests.example_policy:dict_policy`` (a function of PettingZoo dicts only)
all work; so does ``tests/example_policy.py:policy``.
"""

from __future__ import annotations

import numpy as np

V_LIMITS = (-0.5, 0.6)
OMEGA_LIMITS = (-0.5, 0.5)


class CautiousPolicy:
    """Kanayama-like tracking at reduced gains: the interface, nothing clever."""

    name = "cautious"

    def __init__(self, gain: float = 0.5) -> None:
        self.gain = gain
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        x_e, y_e, theta_e, v_r, omega_r = np.moveaxis(obs, -1, 0)
        v = v_r * np.cos(theta_e) + self.gain * x_e
        omega = omega_r + v_r * (2.0 * self.gain * y_e + 2.0 * np.sin(theta_e))
        return np.stack((np.clip(v, *V_LIMITS), np.clip(omega, *OMEGA_LIMITS)), axis=-1)

    def __call__(self, observations):
        return {a: self.act(o).astype(np.float32) for a, o in observations.items()}


policy = CautiousPolicy()


def make_policy() -> CautiousPolicy:
    return CautiousPolicy(gain=0.8)


def dict_policy(observations):
    """Only the dict form: full speed ahead at the reference velocities."""
    return {
        a: np.array([o[3], o[4]], dtype=np.float32) for a, o in observations.items()
    }


not_a_policy = 42
