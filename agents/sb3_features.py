"""Observation normalization inside an SB3 policy: statistics fitted once, saved with the weights.

The env's velocity, acceleration and jerk features have standard deviations of 0.03, 0.005 and
0.001 (docs/training.md), which an MLP barely sees. MAPPO (:mod:`agents.mappo`) fits an affine
normalization on its first rollout and freezes it; :class:`NormalizedFeatures` does the same
for stable-baselines3. It is the policy's features extractor, so its statistics are buffers of
the policy's ``state_dict``: they travel in the model archive's ``policy.pth`` with the
weights, ``model.predict(raw_observation)`` normalizes by itself, and ``sb3:`` loading needs
nothing besides the archive (the allow-list of :mod:`agents.model_pickles` admits this class).

SB3's own ``VecNormalize`` would keep the statistics in a separate pickle beside the archive,
which a user could lose or mismatch, and which this project would have to unpickle.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = ["CLIP", "NormalizedFeatures", "fit_observation_statistics", "uses_normalization"]

CLIP = 10.0  # normalized features are clipped to ±CLIP, as in MAPPO's normalizer
MIN_STD = 1e-8  # a feature with a smaller spread (a constant) passes through centred


class NormalizedFeatures(BaseFeaturesExtractor):
    """``clip((obs − mean) / std, ±10)`` of a flat Box observation, with frozen statistics.

    Until :meth:`fit` is called it is the identity (mean 0, std 1), so an unfitted policy is
    SB3's default MLP policy with a clip.

    Parameters
    ----------
    observation_space
        A 1-D :class:`gymnasium.spaces.Box` (the swarm env's per-agent observation).

    Raises
    ------
    ValueError
        If the space is not a 1-D Box.
    """

    def __init__(self, observation_space: gymnasium.spaces.Box) -> None:
        if (
            not isinstance(observation_space, gymnasium.spaces.Box)
            or len(observation_space.shape) != 1
        ):
            raise ValueError(
                f"NormalizedFeatures needs a 1-D Box observation space, got {observation_space}"
            )
        size = int(observation_space.shape[0])
        super().__init__(observation_space, features_dim=size)
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def fit(self, samples: np.ndarray | torch.Tensor) -> None:
        """Set the statistics from ``(S, D)`` observations and freeze them.

        Raises
        ------
        ValueError
            If ``samples`` is not ``(S, D)`` with S >= 2, or holds NaN or infinity.
        """
        data = torch.as_tensor(np.asarray(samples, dtype=np.float32))
        if data.ndim != 2 or data.shape[1] != self.mean.shape[0] or data.shape[0] < 2:
            raise ValueError(
                f"fit needs (S >= 2, {self.mean.shape[0]}) observations, got {tuple(data.shape)}"
            )
        if not torch.isfinite(data).all():
            raise ValueError("fit: the observations hold NaN or infinity")
        std = data.std(dim=0)
        with torch.no_grad():
            self.mean.copy_(data.mean(dim=0))
            self.std.copy_(torch.where(std > MIN_STD, std, torch.ones_like(std)))
            self.fitted.fill_(True)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(b, D)`` normalized, clipped features."""
        flat = observations.reshape(observations.shape[0], -1).float()
        return ((flat - self.mean) / self.std).clamp(-CLIP, CLIP)


def uses_normalization(model: Any) -> bool:
    """Whether an SB3 model's policy normalizes with :class:`NormalizedFeatures`."""
    return isinstance(getattr(model.policy, "features_extractor", None), NormalizedFeatures)


def fit_observation_statistics(model: Any, samples: np.ndarray) -> None:
    """Fit every :class:`NormalizedFeatures` of ``model``'s policy on ``(S, D)`` samples.

    With a shared features extractor (PPO's default) that is one module; with separate actor
    and critic extractors, both get the same statistics.

    Raises
    ------
    ValueError
        If the policy has no :class:`NormalizedFeatures`, or from :meth:`NormalizedFeatures.fit`.
    """
    modules = [m for m in model.policy.modules() if isinstance(m, NormalizedFeatures)]
    if not modules:
        raise ValueError("the model's policy has no NormalizedFeatures to fit")
    for module in modules:
        module.fit(samples)
