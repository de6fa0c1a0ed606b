"""Policy checkpoints: weights as arrays plus metadata, in one .npz that needs neither torch nor pickle."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zenfleet.robot_io.observation_spec import OBS_DIM, OBS_LAYOUT_VERSION

FORMAT = "zenfleet-policy-1"


@dataclass(frozen=True)
class PolicyMeta:
    hidden: int
    obs_layout_version: int = OBS_LAYOUT_VERSION
    obs_dim: int = OBS_DIM
    topology: str = ""
    training_seed: int = -1
    extra: dict = field(default_factory=dict)  # e.g. steps trained, git revision


def layer_names() -> list[str]:
    """Weight names in network order: three (linear, layernorm) blocks and the head."""
    names = []
    for k in range(3):
        names += [f"body.{3 * k}.weight", f"body.{3 * k}.bias", f"body.{3 * k + 2}.weight", f"body.{3 * k + 2}.bias"]
    return names + ["head.weight", "head.bias"]


def save_checkpoint(path: str | Path, weights: dict[str, np.ndarray], meta: PolicyMeta) -> None:
    missing = set(layer_names()) - set(weights)
    if missing:
        raise ValueError(f"weights lack {sorted(missing)}")
    header = json.dumps({"format": FORMAT, **asdict(meta)}, sort_keys=True)
    arrays = {name: np.asarray(weights[name], dtype=np.float32) for name in layer_names()}
    with open(path, "wb") as fh:
        np.savez(fh, __meta__=np.frombuffer(header.encode(), dtype=np.uint8), **arrays)


def load_checkpoint(path: str | Path) -> tuple[dict[str, np.ndarray], PolicyMeta]:
    """(weights, metadata); a ValueError says what is wrong with a file that is not a usable checkpoint."""
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["__meta__"]).decode())
            weights = {name: z[name] for name in layer_names()}
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path} is not a zenfleet policy checkpoint: {exc}") from None
    if not isinstance(header, dict) or header.pop("format", None) != FORMAT:
        raise ValueError(f"{path}: unknown checkpoint format")
    try:
        meta = PolicyMeta(**header)
    except TypeError as exc:
        raise ValueError(f"{path}: checkpoint metadata does not match this build: {exc}") from None
    if meta.obs_layout_version != OBS_LAYOUT_VERSION or meta.obs_dim != OBS_DIM:
        raise ValueError(f"{path}: trained for observation layout v{meta.obs_layout_version} ({meta.obs_dim} dims), "
                         f"this build uses v{OBS_LAYOUT_VERSION} ({OBS_DIM} dims)")
    if weights["head.weight"].shape[1] != meta.hidden:
        raise ValueError(f"{path}: weights do not match hidden={meta.hidden}")
    return weights, meta


def torch_weights(net) -> dict[str, np.ndarray]:
    """A PolicyNet's state as float32 arrays (the checkpoint's weights)."""
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
