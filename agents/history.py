"""A follower's memory: its last ``K`` observations and commands (``history: K``).

A memoryless follower acts on its observation ``(x_e, y_e, theta_e, v_r,
omega_r)`` (eqs. (5), (7)) alone. Under a measurement delay of ``k`` steps
that observation is ``k`` steps old, and the ``k`` commands sent since are
what the follower would need to predict where it is now. A ``ppo`` agent
with ``history: K`` (``K`` in ``1 .. MAX_HISTORY``) acts on the features

    [o_t, o_{t-1}, ..., o_{t-K}, f_{t-1}, ..., f_{t-K}]     (5 + 7 K entries)

``o_s`` the observation of control step ``s`` and ``f_s = u_s - (v_r,
omega_r)_s`` the follower's command of step ``s`` (the physical action it
sent, clipped to (22), not what actuator noise made of it) less the
reference's velocities of the observation it answered: the feedback it
added to the reference. Nothing else (no delay value, no leader state).

At an episode's start the history is that of a follower that has held its
formation: the first observation repeated ``K`` times and the feedback 0
(commands equal to the reference's velocities, the feedforward action).

Zero error (``zero_error_feedback``): in steady state (every observation's
error 0, every command the reference's velocities) the error entries and
the feedback entries of the features are 0 (``uncentred_entries``): they
are scaled but not centred, and the network's output vanishes where they
are all 0, so the action is exactly ``(v_r, omega_r)``.

``History`` holds the state of a batch of rows; the training wrapper
(``formation_env.agents.history_env.HistoryFeatures``) and the deployed
policy (``formation_env.agents.policy.TrainedPolicy``) both build their
features with it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.storage.reading import shorten

OBS_DIM, ACTION_DIM = 5, 2
"""An observation's entries and a command's."""

ERROR_ENTRIES = 3
"""The observation's error entries ``(x_e, y_e, theta_e)``, eq. (5), first."""

MAX_HISTORY = 16
"""The most past steps a follower remembers (``history``)."""


def check_history(history: Any, what: str = "history") -> int:
    """``history`` as an int in ``0 .. MAX_HISTORY``.

    Raises:
        ValueError: ``"{what} must be an integer from 0 to 16 ..."``.
    """
    if (
        not isinstance(history, (int, np.integer))
        or isinstance(history, bool)
        or not 0 <= int(history) <= MAX_HISTORY
    ):
        raise ValueError(
            f"{what} must be an integer from 0 (no memory) to {MAX_HISTORY} (the "
            "past observations and commands the network sees), got "
            f"{shorten(history)}"
        )
    return int(history)


def feature_dim(history: int) -> int:
    """The network's input size with ``history`` past steps: ``5 + 7 K``."""
    return OBS_DIM + history * (OBS_DIM + ACTION_DIM)


def uncentred_entries(history: int) -> np.ndarray:
    """The features that are 0 in steady state, as a bool mask ``(5 + 7 K,)``.

    The error entries of every observation (current and past) and every
    past feedback ``f_s``: normalization scales them without centring, and
    the zero-error baseline sets them to 0. With ``history`` 0 these are the
    observation's first three entries.
    """
    mask = np.zeros(feature_dim(history), dtype=bool)
    for frame in range(history + 1):
        mask[frame * OBS_DIM : frame * OBS_DIM + ERROR_ENTRIES] = True
    mask[(history + 1) * OBS_DIM :] = True
    return mask


class History:
    """The last ``K`` observations and feedbacks of a batch of rows.

    ``start(obs)`` begins an episode for every row (or, with ``rows``, for
    some: a training slot that auto-reset), ``features(obs)`` is the
    network's input for the current observations, ``push(obs, action)``
    records the step's observations and commands (physical, ``(N, 2)``).

    Args:
        history: ``K``, in ``1 .. MAX_HISTORY``.
    """

    def __init__(self, history: int) -> None:
        self.history = check_history(history)
        if self.history == 0:
            raise ValueError("a History needs history >= 1 (0: no memory to keep)")
        self._obs: np.ndarray | None = None  # (N, K, 5), most recent first
        self._feedback: np.ndarray | None = None  # (N, K, 2), most recent first

    @property
    def rows(self) -> int | None:
        """The rows of the episode under way (None: none started)."""
        return None if self._obs is None else int(self._obs.shape[0])

    def clear(self) -> None:
        """Forget everything (the next ``start`` begins anew)."""
        self._obs = self._feedback = None

    def start(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Begin an episode: the history is ``obs`` repeated, the feedback 0.

        Args:
            obs: The first observations ``(N, 5)``.
            rows: Only these rows (indices or a bool mask) begin again; the
                others keep their history (``obs`` holds every row).
        """
        obs = self._check(obs, "start")
        filled = np.repeat(obs[:, None, :], self.history, axis=1)
        if rows is None or self._obs is None or self._feedback is None:
            self._obs = filled
            self._feedback = np.zeros((len(obs), self.history, ACTION_DIM))
            return
        if len(obs) != self.rows:
            raise ValueError(self._rows_message(len(obs)))
        self._obs[rows] = filled[rows]
        self._feedback[rows] = 0.0

    def features(self, obs: np.ndarray) -> np.ndarray:
        """``[o_t, o_{t-1} .. o_{t-K}, f_{t-1} .. f_{t-K}]`` ``(N, 5 + 7 K)``.

        Raises:
            RuntimeError: no episode started.
            ValueError: ``obs`` has another number of rows than the episode.
        """
        obs = self._check(obs, "features")
        if self._obs is None or self._feedback is None:
            raise RuntimeError("History.features before start: begin an episode")
        if len(obs) != self.rows:
            raise ValueError(self._rows_message(len(obs)))
        n = len(obs)
        return np.concatenate(
            (obs, self._obs.reshape(n, -1), self._feedback.reshape(n, -1)), axis=1
        )

    def push(self, obs: np.ndarray, action: np.ndarray) -> None:
        """Record the step: its observations ``(N, 5)`` and commands ``(N, 2)``."""
        obs = self._check(obs, "push")
        action = np.asarray(action, dtype=np.float64)
        if self._obs is None or self._feedback is None:
            raise RuntimeError("History.push before start: begin an episode")
        if len(obs) != self.rows or action.shape != (len(obs), ACTION_DIM):
            raise ValueError(
                f"History.push: observations {obs.shape} and commands "
                f"{action.shape} must be ({self.rows}, 5) and ({self.rows}, 2)"
            )
        feedback = action - obs[:, ERROR_ENTRIES:]
        self._obs = np.concatenate((obs[:, None, :], self._obs[:, :-1]), axis=1)
        self._feedback = np.concatenate(
            (feedback[:, None, :], self._feedback[:, :-1]), axis=1
        )

    def state(self) -> dict[str, Any]:
        """The arrays (for a training checkpoint)."""
        return {"obs": self._obs, "feedback": self._feedback}

    def restore(self, state: dict[str, Any]) -> None:
        """Put ``state()``'s arrays back."""
        self._obs, self._feedback = state["obs"], state["feedback"]

    def _check(self, obs: Any, where: str) -> np.ndarray:
        array = np.asarray(obs, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != OBS_DIM:
            raise ValueError(
                f"History.{where}: observations must be (N, {OBS_DIM}), got "
                f"{array.shape}"
            )
        return array

    def _rows_message(self, rows: int) -> str:
        return (
            f"a follower with history {self.history} was called with {rows} "
            f"observation rows, but its episode has {self.rows}: the rows of one "
            "episode must stay the same robots in the same order (call reset() at "
            "an episode's start)"
        )
