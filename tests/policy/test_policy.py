"""PolicyNet architecture and init, checkpoints, numpy runtime parity, sampling, and the network controller."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from zenfleet.config import load_config
from zenfleet.config.errors import ConfigError
from zenfleet.policy.checkpoint import FORMAT, PolicyMeta, layer_names, load_checkpoint, save_checkpoint, torch_weights
from zenfleet.policy.network import PolicyNet, init_policy, n_parameters
from zenfleet.policy.runtime import NumpyPolicy, sample_actions
from zenfleet.robot_agent.controllers import (
    N_UNIFORMS,
    NetworkController,
    RandomController,
    make_controller,
    robot_rng,
)
from zenfleet.robot_io.actions import N_ACTIONS
from zenfleet.robot_io.observation_spec import OBS_DIM, layout_version

REPO = Path(__file__).resolve().parents[2]
U_BELOW_1 = np.nextafter(1.0, 0.0)


def _perturbed(hidden: int, seed: int) -> PolicyNet:
    """Seeded weights with non-trivial LayerNorm affine parameters (a trained net's, not init's 1/0)."""
    net = init_policy(hidden, seed)
    gen = torch.Generator().manual_seed(seed + 1000)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.LayerNorm):
                m.weight.copy_(1.0 + 0.5 * torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(0.3 * torch.randn(m.bias.shape, generator=gen))
    return net


def _torch_logits(net: PolicyNet, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return net(torch.from_numpy(np.asarray(obs, dtype=np.float32))).numpy()


def _write_raw(path: Path, header: dict, weights: dict[str, np.ndarray]) -> None:
    """A checkpoint written by hand the way save_checkpoint does (JSON header as uint8 bytes)."""
    blob = np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, __meta__=blob, **weights)


# --- 1. architecture and parameter count --------------------------------------------------------------------

@pytest.mark.parametrize("hidden", [1, 7, 32, 128, 512])
def test_parameter_count_matches_paper_formula(hidden):
    net = PolicyNet(hidden)
    expected = 2 * hidden * hidden + 95 * hidden + 5
    assert sum(p.numel() for p in net.parameters()) == expected
    assert n_parameters(hidden) == expected


def test_parameter_count_concrete_values():
    assert n_parameters(1) == 102
    assert n_parameters(128) == 2 * 128 * 128 + 95 * 128 + 5 == 44933
    assert sum(p.numel() for p in PolicyNet(128).parameters()) == 44933


@pytest.mark.parametrize("hidden", [1, 7, 32])
def test_architecture_layers_in_order(hidden):
    net = PolicyNet(hidden)
    assert OBS_DIM == 81 and N_ACTIONS == 5
    body = list(net.body)
    assert [type(m) for m in body] == [nn.Linear, nn.ReLU, nn.LayerNorm] * 3
    linears = [m for m in body if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(81, hidden), (hidden, hidden), (hidden, hidden)]
    for m in body:
        if isinstance(m, nn.LayerNorm):
            assert tuple(m.normalized_shape) == (hidden,)
            assert m.eps == pytest.approx(1e-5)
    assert isinstance(net.head, nn.Linear)
    assert (net.head.in_features, net.head.out_features) == (hidden, 5)
    # the checkpoint's names are exactly the state dict's, in network order
    assert list(net.state_dict().keys()) == layer_names()


@pytest.mark.parametrize("batch", [1, 3, 64])
def test_forward_output_shape(batch):
    net = init_policy(16, 0)
    out = net(torch.zeros(batch, 81))
    assert out.shape == (batch, 5)
    assert out.dtype == torch.float32
    with pytest.raises(RuntimeError):
        net(torch.zeros(batch, 80))


# --- 2. init_policy determinism --------------------------------------------------------------------------------

def _flat(net: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in net.parameters()])


def test_init_policy_same_seed_same_weights():
    a, b = init_policy(32, 7), init_policy(32, 7)
    assert torch.equal(_flat(a), _flat(b))
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)


def test_init_policy_different_seeds_differ():
    a, b = _flat(init_policy(32, 1)), _flat(init_policy(32, 2))
    assert not torch.equal(a, b)
    # every linear layer differs, not just one
    sa, sb = init_policy(32, 1).state_dict(), init_policy(32, 2).state_dict()
    for name in ("body.0.weight", "body.3.weight", "body.6.weight", "head.weight", "head.bias"):
        assert not torch.equal(sa[name], sb[name]), name


def test_init_policy_ignores_global_rng_state():
    torch.manual_seed(0)
    a = init_policy(32, 5)
    torch.manual_seed(12345)
    torch.rand(1000)  # advance the global stream too
    b = init_policy(32, 5)
    assert torch.equal(_flat(a), _flat(b))


def test_init_policy_uses_torch_default_bounds():
    """Linear weights and biases from U(-1/sqrt(fan_in), 1/sqrt(fan_in)); LayerNorm left at 1 and 0."""
    net = init_policy(8, 0)
    for m in net.modules():
        if isinstance(m, nn.Linear):
            bound = 1.0 / m.in_features ** 0.5
            assert m.weight.abs().max().item() <= bound
            assert m.bias.abs().max().item() <= bound
            assert m.weight.abs().max().item() > 0.5 * bound  # actually filled from U(-b, b)
        if isinstance(m, nn.LayerNorm):
            assert torch.equal(m.weight, torch.ones(8)) and torch.equal(m.bias, torch.zeros(8))


# --- 3. checkpoints --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("hidden", [7, 32])
def test_checkpoint_round_trip(tmp_path, hidden):
    net = _perturbed(hidden, 3)
    weights = torch_weights(net)
    meta = PolicyMeta(hidden=hidden, obs_layout_version=1, topology="mh", training_seed=42, extra={"steps": 10})
    path = tmp_path / "p.npz"
    save_checkpoint(path, weights, meta)
    loaded, loaded_meta = load_checkpoint(path)
    assert list(loaded) == layer_names()
    for name in layer_names():
        assert loaded[name].dtype == np.float32
        assert loaded[name].shape == weights[name].shape
        np.testing.assert_array_equal(loaded[name], weights[name])
    assert loaded_meta == meta
    assert loaded_meta.obs_layout_version == 1 and loaded_meta.target_box == "nearest"
    assert loaded_meta.obs_dim == 81
    assert loaded_meta.topology == "mh" and loaded_meta.training_seed == 42 and loaded_meta.extra == {"steps": 10}


def test_checkpoint_header_is_json_without_pickle(tmp_path):
    path = tmp_path / "p.npz"
    save_checkpoint(path, torch_weights(init_policy(4, 0)), PolicyMeta(hidden=4, obs_layout_version=1, topology="ring"))
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"__meta__", *layer_names()}
        header = json.loads(bytes(z["__meta__"]).decode())
    assert header["format"] == FORMAT == "zenfleet-policy-1"
    assert header["hidden"] == 4 and header["topology"] == "ring" and header["obs_dim"] == 81


def test_save_checkpoint_rejects_missing_weights(tmp_path):
    weights = torch_weights(init_policy(4, 0))
    del weights["head.bias"]
    with pytest.raises(ValueError, match="head.bias"):
        save_checkpoint(tmp_path / "p.npz", weights, PolicyMeta(hidden=4, obs_layout_version=1))


def test_torch_weights_are_float32_copies():
    net = init_policy(4, 0)
    w = torch_weights(net)
    assert list(w) == layer_names()
    assert all(v.dtype == np.float32 for v in w.values())
    assert w["body.0.weight"].shape == (4, 81) and w["head.weight"].shape == (5, 4)


def test_load_text_file_is_value_error(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("this is not a checkpoint\n")
    with pytest.raises(ValueError, match="is not a zenfleet policy checkpoint"):
        load_checkpoint(path)


def test_load_missing_file_is_value_error(tmp_path):
    with pytest.raises(ValueError, match="is not a zenfleet policy checkpoint"):
        load_checkpoint(tmp_path / "absent.npz")


def test_load_npz_without_header_is_value_error(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez(path, **torch_weights(init_policy(4, 0)))
    with pytest.raises(ValueError, match="is not a zenfleet policy checkpoint"):
        load_checkpoint(path)


def test_load_npz_missing_layer_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    weights = torch_weights(init_policy(4, 0))
    del weights["body.3.weight"]
    _write_raw(path, {"format": FORMAT, **asdict(PolicyMeta(hidden=4, obs_layout_version=1))}, weights)
    with pytest.raises(ValueError, match="is not a zenfleet policy checkpoint"):
        load_checkpoint(path)


def test_load_wrong_format_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    header = {"format": "something-else", **asdict(PolicyMeta(hidden=4, obs_layout_version=1))}
    _write_raw(path, header, torch_weights(init_policy(4, 0)))
    with pytest.raises(ValueError, match="unknown checkpoint format"):
        load_checkpoint(path)


def test_load_other_layout_version_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    header = {"format": FORMAT, **asdict(PolicyMeta(hidden=4, obs_layout_version=3))}
    _write_raw(path, header, torch_weights(init_policy(4, 0)))
    with pytest.raises(ValueError, match=r"layout v3 \(81 dims\).*this build knows v1 to v2 \(81 dims\)"):
        load_checkpoint(path)


@pytest.mark.parametrize("target_box, version", [("nearest", 1), ("assigned", 2)])
def test_checkpoints_record_their_target_box_rule_and_a_mismatch_names_the_key(tmp_path, target_box, version):
    cfg = load_config(None, ["policy.hidden=4", f'policy.target_box="{target_box}"'])
    meta = PolicyMeta.of(cfg.policy, topology="mh")
    assert (meta.hidden, meta.obs_layout_version, meta.target_box) == (4, version, target_box)
    path = tmp_path / "p.npz"
    save_checkpoint(path, torch_weights(init_policy(4, 0)), meta)
    assert load_checkpoint(path, target_box)[1] == meta
    assert NumpyPolicy.load(path, target_box).meta == meta
    other = "assigned" if target_box == "nearest" else "nearest"
    with pytest.raises(ConfigError, match=f"trained on target_box='{target_box}'.*set policy.target_box") as err:
        NumpyPolicy.load(path, other)
    assert err.value.key == "policy.target_box"


def test_load_other_obs_dim_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    weights = torch_weights(init_policy(4, 0))
    weights["body.0.weight"] = np.zeros((4, 80), dtype=np.float32)
    _write_raw(path, {"format": FORMAT, **asdict(PolicyMeta(hidden=4, obs_layout_version=1, obs_dim=80))}, weights)
    with pytest.raises(ValueError, match=r"layout v1 \(80 dims\).*this build knows v1 to v2 \(81 dims\)"):
        load_checkpoint(path)


def test_load_hidden_mismatch_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    header = {"format": FORMAT, **asdict(PolicyMeta(hidden=8, obs_layout_version=1))}
    _write_raw(path, header, torch_weights(init_policy(4, 0)))
    with pytest.raises(ValueError, match="do not match hidden=8"):
        load_checkpoint(path)


def test_load_header_with_unknown_field_is_value_error(tmp_path):
    path = tmp_path / "p.npz"
    header = {"format": FORMAT, **asdict(PolicyMeta(hidden=4, obs_layout_version=1)), "future_field": 1}
    _write_raw(path, header, torch_weights(init_policy(4, 0)))
    with pytest.raises(ValueError):
        load_checkpoint(path)


def test_checkpoint_loads_and_runs_without_torch(tmp_path):
    net = _perturbed(16, 9)
    path = tmp_path / "p.npz"
    save_checkpoint(path, torch_weights(net), PolicyMeta(hidden=16, obs_layout_version=1, topology="mh"))
    obs = np.random.default_rng(0).uniform(-1, 1, (4, OBS_DIM)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    script = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "from zenfleet.policy.runtime import NumpyPolicy\n"
        f"p = NumpyPolicy.load({str(path)!r})\n"
        f"out = p.logits(np.load({str(tmp_path / 'obs.npy')!r}))\n"
        "assert 'torch' not in sys.modules or sys.modules['torch'] is None\n"
        f"np.save({str(tmp_path / 'out.npy')!r}, out)\n"
        "print(p.meta.hidden, p.meta.topology, out.shape)\n"
    )
    res = subprocess.run([sys.executable, "-c", script], cwd=REPO, env={"PYTHONPATH": str(REPO), "PATH": ""},
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "16 mh (4, 5)"
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), _torch_logits(net, obs), atol=1e-5, rtol=0)


def test_torch_import_is_really_blocked_in_subprocess():
    """The blocking trick used above works: importing torch then fails."""
    res = subprocess.run([sys.executable, "-c", "import sys; sys.modules['torch'] = None; import torch"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "ModuleNotFoundError" in res.stderr


# --- 4. numpy / torch parity -----------------------------------------------------------------------------------

def _observations(seed: int, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "gaussian": (rng.standard_normal((n, OBS_DIM)) * 2.0).astype(np.float32),
        "realistic": rng.uniform(-1.0, 1.0, (n, OBS_DIM)).astype(np.float32),
        "zeros": np.zeros((2, OBS_DIM), dtype=np.float32),
    }


@pytest.mark.parametrize("hidden", [32, 128, 512])
@pytest.mark.parametrize("perturb", [False, True])
def test_numpy_matches_torch_batch(hidden, perturb):
    net = _perturbed(hidden, hidden) if perturb else init_policy(hidden, hidden)
    policy = NumpyPolicy(torch_weights(net), PolicyMeta(hidden=hidden, obs_layout_version=1))
    for kind, obs in _observations(hidden, 256).items():
        ours, ref = policy.logits(obs), _torch_logits(net, obs)
        assert ours.shape == (len(obs), 5) and ours.dtype == np.float32, kind
        assert np.max(np.abs(ours - ref)) <= 1e-5, (kind, np.max(np.abs(ours - ref)))
        np.testing.assert_array_equal(ours.argmax(axis=1), ref.argmax(axis=1), err_msg=kind)
        assert np.ptp(ref) > 1e-2, kind  # logits are not trivially constant


@pytest.mark.parametrize("hidden", [32, 128, 512])
def test_numpy_matches_torch_one_row_at_a_time(hidden):
    net = _perturbed(hidden, 2 * hidden)
    policy = NumpyPolicy(torch_weights(net), PolicyMeta(hidden=hidden, obs_layout_version=1))
    obs = _observations(hidden + 1, 32)["realistic"]
    batch = policy.logits(obs)
    for r in range(len(obs)):
        row = obs[r:r + 1]
        ours, ref = policy.logits(row), _torch_logits(net, row)
        assert ours.shape == (1, 5)
        assert np.max(np.abs(ours - ref)) <= 1e-5
        assert ours.argmax() == ref.argmax()
        np.testing.assert_allclose(ours[0], batch[r], atol=1e-5, rtol=0)


def test_numpy_policy_via_checkpoint_matches_torch(tmp_path):
    net = _perturbed(64, 11)
    save_checkpoint(tmp_path / "p.npz", torch_weights(net), PolicyMeta(hidden=64, obs_layout_version=1))
    policy = NumpyPolicy.load(tmp_path / "p.npz")
    assert policy.meta.hidden == 64
    obs = _observations(5, 50)["realistic"]
    assert np.max(np.abs(policy.logits(obs) - _torch_logits(net, obs))) <= 1e-5
    # float64 input is computed in float32 just the same
    np.testing.assert_array_equal(policy.logits(obs.astype(np.float64)), policy.logits(obs))


# --- 5. sample_actions -----------------------------------------------------------------------------------------

def test_sample_extreme_uniforms_give_first_and_last_action():
    logits = np.array([[0.3, -1.0, 2.0, 0.0, 0.5]] * 2, dtype=np.float32)
    np.testing.assert_array_equal(sample_actions(logits, np.array([0.0, U_BELOW_1])), [0, 4])
    f32_below_1 = np.float32(np.nextafter(np.float32(1), np.float32(0)))
    np.testing.assert_array_equal(sample_actions(logits[:1], np.array([f32_below_1], dtype=np.float32)), [4])


def test_sample_just_below_one_skips_zero_probability_tail():
    logits = np.array([[0.0, 0.0, 0.0, 0.0, -1e4], [0.0, 0.0, -np.inf, -np.inf, -np.inf]], dtype=np.float32)
    np.testing.assert_array_equal(sample_actions(logits, np.array([U_BELOW_1, U_BELOW_1])), [3, 1])


def test_sample_zero_uniform_skips_zero_probability_head():
    logits = np.array([[-np.inf, 0.0, 0.0, 0.0, 0.0], [-1e4, -1e4, 1.0, 0.0, 0.0]], dtype=np.float32)
    np.testing.assert_array_equal(sample_actions(logits, np.array([0.0, 0.0])), [1, 2])


def test_sample_interior_uniforms_follow_cdf():
    logits = np.zeros((5, 5), dtype=np.float32)  # uniform: bins of width 0.2
    u = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    np.testing.assert_array_equal(sample_actions(logits, u), [0, 1, 2, 3, 4])
    one_hot = np.array([[-50.0, -50.0, 10.0, -50.0, -50.0]] * 3, dtype=np.float32)
    np.testing.assert_array_equal(sample_actions(one_hot, np.array([0.01, 0.5, 0.99])), [2, 2, 2])


def test_sample_frequencies_match_softmax():
    n = 20000
    logits_row = np.array([1.0, -0.5, 0.2, 2.0, -1.5], dtype=np.float32)
    probs = np.exp(logits_row.astype(np.float64))
    probs /= probs.sum()
    u = np.random.default_rng(123).random(n)
    actions = sample_actions(np.tile(logits_row, (n, 1)), u)
    assert actions.shape == (n,) and actions.min() >= 0 and actions.max() <= 4
    freq = np.bincount(actions, minlength=5) / n
    sigma = np.sqrt(probs * (1 - probs) / n)
    assert np.all(np.abs(freq - probs) <= 3 * sigma), (freq, probs)


def test_sample_per_row_logits():
    logits = np.array([[10.0, 0, 0, 0, 0], [0, 0, 0, 0, 10.0], [0, 0, 10.0, 0, 0]], dtype=np.float32)
    np.testing.assert_array_equal(sample_actions(logits, np.array([0.5, 0.5, 0.5])), [0, 4, 2])


def test_sample_is_deterministic_for_same_uniforms():
    rng = np.random.default_rng(1)
    logits = rng.standard_normal((500, 5)).astype(np.float32)
    u = rng.random(500)
    a, b = sample_actions(logits, u), sample_actions(logits.copy(), u.copy())
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a)) == 5
    assert not np.array_equal(a, sample_actions(logits, np.random.default_rng(2).random(500)))


def test_sample_invariant_to_logit_shift():
    rng = np.random.default_rng(4)
    logits = rng.standard_normal((200, 5)).astype(np.float32)
    u = rng.random(200)
    np.testing.assert_array_equal(sample_actions(logits, u), sample_actions(logits + 100.0, u))


# --- controllers -----------------------------------------------------------------------------------------------

def test_network_controller_greedy_and_sampled():
    net = _perturbed(32, 1)
    policy = NumpyPolicy(torch_weights(net), PolicyMeta(hidden=32, obs_layout_version=1))
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (6, OBS_DIM)).astype(np.float32)
    uniforms = rng.random((6, N_UNIFORMS))
    ref = _torch_logits(net, obs)
    d = NetworkController(policy, greedy=True).decide(None, obs, uniforms)
    actions, intents = d.actions, d.intents
    assert actions.dtype == np.int64
    np.testing.assert_array_equal(actions, ref.argmax(axis=1))
    np.testing.assert_array_equal(intents, [-1] * 6)
    sampled = NetworkController(policy, greedy=False).decide(None, obs, uniforms).actions
    row_logits = np.concatenate([policy.logits(obs[r:r + 1]) for r in range(6)])
    np.testing.assert_array_equal(sampled, sample_actions(row_logits, uniforms[:, 0]))


def test_random_controller_maps_first_uniform_to_action():
    u = np.zeros((6, N_UNIFORMS))
    u[:, 0] = [0.0, 0.199, 0.2, 0.61, 0.99, U_BELOW_1]
    d = RandomController().decide(None, np.zeros((6, OBS_DIM)), u)
    actions, intents = d.actions, d.intents
    np.testing.assert_array_equal(actions, [0, 0, 1, 3, 4, 4])
    np.testing.assert_array_equal(intents, [-1] * 6)


def test_robot_rng_is_per_robot_and_reproducible():
    a = robot_rng(7, 3).random(5)
    np.testing.assert_array_equal(a, robot_rng(7, 3).random(5))
    assert not np.array_equal(a, robot_rng(7, 4).random(5))
    assert not np.array_equal(a, robot_rng(8, 3).random(5))


def test_make_controller_network_from_checkpoint(tmp_path):
    net = _perturbed(16, 4)
    path = tmp_path / "p.npz"
    cfg = load_config(None, ["policy.kind=network", f"policy.path={path}", "policy.sampling=greedy"])
    meta = PolicyMeta(hidden=16, obs_layout_version=layout_version(cfg.policy.target_box))  # the default's
    save_checkpoint(path, torch_weights(net), meta)
    ctrl = make_controller(cfg, 3)
    assert isinstance(ctrl, NetworkController) and ctrl.greedy
    obs = np.random.default_rng(0).uniform(-1, 1, (3, OBS_DIM)).astype(np.float32)
    actions = ctrl.decide(None, obs, np.zeros((3, N_UNIFORMS))).actions
    np.testing.assert_array_equal(actions, _torch_logits(net, obs).argmax(axis=1))


def test_make_controller_network_fresh_weights_use_run_seed():
    cfg = load_config(None, ["policy.kind=network", "policy.hidden=8", "seed=5"])
    ctrl = make_controller(cfg, 2)
    assert isinstance(ctrl, NetworkController) and not ctrl.greedy
    obs = np.random.default_rng(1).uniform(-1, 1, (2, OBS_DIM)).astype(np.float32)
    np.testing.assert_allclose(ctrl.policy.logits(obs), _torch_logits(init_policy(8, 5), obs), atol=1e-5, rtol=0)


def test_make_controller_random():
    assert isinstance(make_controller(load_config(None, ["policy.kind=random"]), 2), RandomController)
