"""Numpy inference for the policy network: what robot processes run, so they need not import torch."""

from __future__ import annotations

import numpy as np

from zenfleet.policy.checkpoint import PolicyMeta, layer_names, load_checkpoint

LAYERNORM_EPS = 1e-5  # torch.nn.LayerNorm's default


class NumpyPolicy:
    """The same arithmetic as PolicyNet, in float32: logits within 1e-5 of torch's, same greedy action."""

    def __init__(self, weights: dict[str, np.ndarray], meta: PolicyMeta):
        self.meta = meta
        names = layer_names()
        self._blocks = [tuple(np.asarray(weights[n], dtype=np.float32) for n in names[4 * k: 4 * k + 4])
                        for k in range(3)]
        self._blocks = [(w.T.copy(), b, g, beta) for w, b, g, beta in self._blocks]
        self._head_w = np.asarray(weights["head.weight"], dtype=np.float32).T.copy()
        self._head_b = np.asarray(weights["head.bias"], dtype=np.float32)

    @classmethod
    def load(cls, path, target_box: str | None = None) -> NumpyPolicy:
        return cls(*load_checkpoint(path, target_box))

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """(R, 5) logits for (R, 81) observations."""
        x = np.asarray(obs, dtype=np.float32)
        for w, b, gamma, beta in self._blocks:
            x = np.maximum(x @ w + b, 0.0)
            mean = x.mean(axis=-1, keepdims=True)
            var = ((x - mean) ** 2).mean(axis=-1, keepdims=True)
            x = (x - mean) / np.sqrt(var + LAYERNORM_EPS) * gamma + beta
        return x @ self._head_w + self._head_b


def sample_actions(logits: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Categorical samples from logits given one uniform [0, 1) per row (inverse CDF: reproducible). The
    sample is the first action whose cumulative probability exceeds u, so zero-probability actions never
    come out."""
    uniforms = np.asarray(uniforms)
    if uniforms.shape != (len(logits),):
        raise ValueError(f"need one uniform per row ({len(logits)}), got shape {uniforms.shape}")
    z = logits - logits.max(axis=-1, keepdims=True)
    p = np.exp(z.astype(np.float64))
    cdf = np.cumsum(p / p.sum(axis=-1, keepdims=True), axis=-1)
    return np.minimum((cdf <= uniforms[:, None]).sum(axis=-1), logits.shape[-1] - 1)
