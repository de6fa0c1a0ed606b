"""The paper's policy: 81 -> [Linear(H), ReLU, LayerNorm] x 3 -> Linear(5) logits; 2H^2 + 95H + 5 parameters."""

from __future__ import annotations

import torch
from torch import nn

from zenfleet.robot_io.actions import N_ACTIONS
from zenfleet.robot_io.observation_spec import OBS_DIM


class PolicyNet(nn.Module):
    def __init__(self, hidden: int, obs_dim: int = OBS_DIM, n_actions: int = N_ACTIONS):
        super().__init__()
        self.hidden = hidden
        layers: list[nn.Module] = []
        width = obs_dim
        for _ in range(3):
            layers += [nn.Linear(width, hidden), nn.ReLU(), nn.LayerNorm(hidden)]
            width = hidden
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(hidden, n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(obs))


def n_parameters(hidden: int) -> int:
    """The paper's count: 2H^2 + 95H + 5 (for 81 inputs and 5 actions)."""
    return 2 * hidden * hidden + 95 * hidden + 5


def init_policy(hidden: int, seed: int) -> PolicyNet:
    """Freshly initialised weights (torch's default init) from a seed, independent of global RNG state."""
    return seeded_init(PolicyNet(hidden), seed)


def seeded_init(net: nn.Module, seed: int) -> nn.Module:
    """torch's default Linear init, U(+-1/sqrt(fan_in)) for weights and biases, drawn from `seed` alone."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, nn.Linear):
                bound = 1.0 / module.in_features ** 0.5
                module.weight.uniform_(-bound, bound, generator=gen)
                module.bias.uniform_(-bound, bound, generator=gen)
    return net


class TorchPolicy:
    """A checkpoint run through torch (robot processes with --backend torch): the NumpyPolicy interface."""

    def __init__(self, weights: dict, hidden: int):
        torch.set_num_threads(1)
        self.net = PolicyNet(hidden)
        self.net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in weights.items()})
        self.net.eval()

    @classmethod
    def load(cls, path, target_box: str | None = None) -> TorchPolicy:
        from zenfleet.policy.checkpoint import load_checkpoint

        weights, meta = load_checkpoint(path, target_box)
        return cls(weights, meta.hidden)

    def logits(self, obs):
        with torch.no_grad():
            return self.net(torch.as_tensor(obs, dtype=torch.float32)).numpy()
