"""A PPO actor whose feedback is exactly zero at zero error (``zero_error_feedback``).

A follower holds its formation when, at zero error ``(x_e, y_e, theta_e) =
0`` (eq. (5)), it drives at the reference's velocities ``(v_r, omega_r)``:
then the error dynamics (6) keep the error at 0. A plain MLP's output there
is whatever its biases make it, and its offset over its feedback gain is
the error it settles at. With the reference fed forward (the head's
``feedforward``: action = ``(v_r, omega_r)`` + feedback) this module makes
the feedback vanish at zero error by construction:

    feedback(x) = W (h(x) - h(x0)),

``h`` the hidden layers, ``W`` the output layer without bias, ``x`` the
normalized observation and ``x0`` it with the error entries set to 0. For
``x0`` to be zero error the normalization must not centre the error entries
(``UncentredErrorNormalize``: scaled by their running standard deviation,
not shifted). The critic is the usual MLP. Inference
(``formation_env.agents.network.ActorNetwork.__call__`` with a ``baseline``)
runs the same operations.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.torch_layers import MlpExtractor
from stable_baselines3.common.vec_env import VecNormalize

from .history import ERROR_ENTRIES, check_history, uncentred_entries


def zero_error_baseline(features: torch.Tensor, history: int = 0) -> torch.Tensor:
    """``features`` ``(N, 5 + 7 K)`` with the error entries set to 0 (``x0``).

    With a ``history`` ``K``, every entry of
    ``formation_env.agents.history.uncentred_entries`` (the past errors and
    feedbacks too) is set to 0: the features of the steady state.
    """
    if history:
        keep = torch.as_tensor(~uncentred_entries(history), dtype=features.dtype)
        return features * keep
    zeros = torch.zeros_like(features[:, :ERROR_ENTRIES])
    return torch.cat([zeros, features[:, ERROR_ENTRIES:]], dim=1)


class ZeroErrorExtractor(MlpExtractor):
    """``MlpExtractor`` whose actor latent is ``h(x) - h(x0)`` (0 at zero error)."""

    history: int = 0

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        """The policy latent: the hidden layers on ``x`` less those on ``x0``."""
        return self.policy_net(features) - self.policy_net(
            zero_error_baseline(features, self.history)
        )


class ZeroErrorPolicy(ActorCriticPolicy):
    """``MlpPolicy`` with ``ZeroErrorExtractor`` and an action head held at bias 0.

    The mean action is ``W (h(x) - h(x0))``: exactly 0 where the normalized
    error is 0. The Gaussian noise of training is around it; evaluation takes
    the mean.
    """

    def __init__(self, *args: Any, history: int = 0, **kwargs: Any) -> None:
        self.zero_error_history = check_history(history)
        super().__init__(*args, **kwargs)
        bias = cast(torch.nn.Linear, self.action_net).bias
        with torch.no_grad():
            bias.zero_()
        bias.requires_grad_(False)  # Adam skips a parameter without a gradient

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = ZeroErrorExtractor(
            self.features_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            device=self.device,
        )
        self.mlp_extractor.history = self.zero_error_history

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        if self.zero_error_history:
            data["history"] = self.zero_error_history
        return data


class UncentredErrorNormalize(VecNormalize):
    """``VecNormalize`` that scales the error entries without centring them.

    The error entries are divided by ``sqrt(var + epsilon)`` of their
    running statistics but not shifted by their mean, so zero error stays
    0; the reference's velocities are normalized as ``VecNormalize`` does.
    The trained head stores ``obs_mean`` 0 for the error entries
    (``uncentred_mean``). With a ``history`` the uncentred entries are
    ``formation_env.agents.history.uncentred_entries``.
    """

    history: int = 0

    def _normalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        mean = uncentred_mean(obs_rms.mean, self.history)
        scaled = (obs - mean) / np.sqrt(obs_rms.var + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs)

    def _unnormalize_obs(self, obs: np.ndarray, obs_rms: RunningMeanStd) -> np.ndarray:
        return (obs * np.sqrt(obs_rms.var + self.epsilon)) + uncentred_mean(
            obs_rms.mean, self.history
        )


def uncentred_mean(mean: Any, history: int = 0) -> np.ndarray:
    """The running mean with its error entries set to 0 (what is subtracted)."""
    value = np.array(mean, dtype=np.float64)
    if history:
        value[..., uncentred_entries(history)] = 0.0
    else:
        value[..., :ERROR_ENTRIES] = 0.0
    return value
