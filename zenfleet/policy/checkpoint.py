"""Policy checkpoints: weights as arrays plus metadata, in one .npz that needs neither torch nor pickle."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from zenfleet.config.errors import ConfigError
from zenfleet.robot_io.observation_spec import OBS_DIM, TARGET_BOX_RULES, layout_version

FORMAT = "zenfleet-policy-1"


@dataclass(frozen=True)
class PolicyMeta:
    hidden: int
    obs_layout_version: int  # layout_version(policy.target_box) of the observations it was trained on
    obs_dim: int = OBS_DIM
    topology: str = ""
    training_seed: int = -1
    extra: dict = field(default_factory=dict)  # e.g. steps trained, git revision

    @classmethod
    def of(cls, policy, **fields) -> PolicyMeta:
        """The metadata of weights of width policy.hidden that see policy.target_box's observation."""
        return cls(hidden=policy.hidden, obs_layout_version=layout_version(policy.target_box), **fields)

    @property
    def target_box(self) -> str:
        return TARGET_BOX_RULES[self.obs_layout_version - 1]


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


def load_checkpoint(path: str | Path, target_box: str | None = None) -> tuple[dict[str, np.ndarray], PolicyMeta]:
    """(weights, metadata); a ValueError says what is wrong with a file that is not a usable checkpoint, and a
    ConfigError at policy.target_box that it was trained on another observation than `target_box` (if given)."""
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
    known = range(1, len(TARGET_BOX_RULES) + 1)
    if meta.obs_layout_version not in known or meta.obs_dim != OBS_DIM:
        raise ValueError(f"{path}: trained for observation layout v{meta.obs_layout_version} ({meta.obs_dim} dims), "
                         f"this build knows v{known.start} to v{known.stop - 1} ({OBS_DIM} dims)")
    if target_box is not None and meta.target_box != target_box:
        raise ConfigError("policy.target_box", f"{path} was trained on target_box={meta.target_box!r} (layout "
                                               f"v{meta.obs_layout_version}), not {target_box!r}: set "
                                               f"policy.target_box=\"{meta.target_box}\"")
    if weights["head.weight"].shape[1] != meta.hidden:
        raise ValueError(f"{path}: weights do not match hidden={meta.hidden}")
    return weights, meta


def check_checkpoint(path: str | Path, target_box: str, key: str = "policy.path", context: str = "") -> None:
    """Before a run starts: a ConfigError (at `key`, or at policy.target_box for the other observation; `context`
    appended) unless `path` is a checkpoint this build can run on target_box's observation."""
    if not Path(path).is_file():
        raise ConfigError(key, f"checkpoint not found: {path}{context}")
    try:
        load_checkpoint(path, target_box)
    except ConfigError as exc:
        raise ConfigError(exc.key, f"{exc.message}{context}") from None
    except ValueError as exc:
        raise ConfigError(key, f"{exc}{context}") from None


def torch_weights(net) -> dict[str, np.ndarray]:
    """A PolicyNet's state as float32 arrays (the checkpoint's weights)."""
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
