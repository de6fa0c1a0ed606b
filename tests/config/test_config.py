"""Config schema, presets, overrides and the errors that name the offending key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from zenfleet.config import (
    Config,
    ConfigError,
    config_from_dict,
    config_to_dict,
    dumps_toml,
    load_config,
    save_config,
    validated,
)
from zenfleet.config import cli as config_cli

REPO = Path(__file__).resolve().parents[2]


def test_default_preset_is_the_embedded_default():
    assert load_config(REPO / "configs" / "default.toml") == Config()


def test_defaults_match_the_paper():
    w = load_config().world
    assert (w.n_robots, w.ctrl_dt_s, w.episode_steps, w.arena.size_m) == (10, 0.2, 1500, 10.0)
    assert w.substeps * w.sim_dt_s == pytest.approx(0.2)
    assert len(w.obstacles) == 4 and len(w.goal_zones) == 4 and w.box.size_m == 0.3
    assert (w.start_zone.width_m, w.start_zone.height_m) == (2.0, 2.0)
    assert (w.box_region.width_m, w.box_region.height_m) == (4.0, 4.0)
    assert (w.lidar.n_beams, w.lidar.max_range_m) == (360, 8.0)
    assert (w.robot.forward_speed_mps, w.robot.turn_rate_radps, w.robot.reverse_speed_mps) == (0.3, 0.8, 0.2)
    assert w.delivery_hold_steps == 25


def test_round_trip_through_toml(tmp_path):
    cfg = load_config(None, ["world.n_robots=20", "seed=7", "world.lidar.noise_std_m=0.123456789",
                             "world.obstacles.2.radius_m=0.25", "world.goal_zones.0.colour=\"purple\""])
    path = tmp_path / "resolved.toml"
    save_config(cfg, path)
    assert load_config(path) == cfg
    assert tomllib.loads(dumps_toml(config_to_dict(cfg))) == config_to_dict(cfg)


def test_overrides_apply_in_order_and_parse_toml_values():
    cfg = load_config(None, ["world.n_robots=20", "world.n_robots=12", "world.sim_dt_s=0.01"])
    assert cfg.world.n_robots == 12 and cfg.world.sim_dt_s == 0.01 and cfg.world.substeps == 20
    cfg = load_config(None, ["world.goal_zones.1.colour=purple"])  # bare words are strings
    assert cfg.world.goal_zones[1].colour == "purple"
    assert load_config(None, ["world.lidar.n_beams=90"]).world.lidar.n_beams == 90


def test_preset_file_merges_over_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("seed = 3\n[world]\nn_robots = 4\n[world.lidar]\nnoise_std_m = 0.0\n")
    cfg = load_config(path, ["world.n_robots=5"])
    assert (cfg.seed, cfg.world.n_robots, cfg.world.lidar.noise_std_m) == (3, 5, 0.0)
    assert cfg.world.lidar.max_range_m == 8.0  # untouched keys keep their defaults


def test_arrays_of_tables_replace_whole_and_fill_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[[world.obstacles]]\nx_m = 1.0\ny_m = 3.0\n")
    cfg = load_config(path)
    assert len(cfg.world.obstacles) == 1 and cfg.world.obstacles[0].radius_m == 0.2


BAD = [
    (["world.n_robot=3"], "world.n_robot", "unknown key"),
    (["colour=red"], "colour", "unknown key"),
    (["world.lidar.beams=3"], "world.lidar.beams", "unknown key"),
    (["world.n_robots=\"ten\""], "world.n_robots", "expected an integer"),
    (["world.n_robots=2.5"], "world.n_robots", "expected an integer"),
    (["world.ctrl_dt_s=true"], "world.ctrl_dt_s", "expected a number"),
    (["world.lidar=3"], "world.lidar", "expected a table"),
    (["world.obstacles=1"], "world.obstacles", "expected an array"),
    (["world.sim_dt_s=0.003"], "world.sim_dt_s", "must divide the control step"),
    (["world.sim_dt_s=0.3"], "world.sim_dt_s", "must divide the control step"),
    (["world.lidar.dropout_prob=1.5"], "world.lidar.dropout_prob", "probability"),
    (["world.lidar.dropout_prob=-0.1"], "world.lidar.dropout_prob", "probability"),
    (["world.box_region.x_m=4.0"], "world.box_region", "outside the arena"),
    (["world.box_region.width_m=12.0"], "world.box_region", "outside the arena"),
    (["world.start_zone.y_m=-4.5"], "world.start_zone", "outside the arena"),
    (["world.goal_zones.2.x_m=-5.0"], "world.goal_zones.2", "outside the arena"),
    (["world.obstacles.1.x_m=6.0"], "world.obstacles.1", "leaves the arena"),
    (["world.start_zone.width_m=0"], "world.start_zone.width_m", "in (0, 100]"),
    (["world.n_robots=0"], "world.n_robots", "in [1, 1000]"),
    (["world.n_robots=-3"], "world.n_robots", "in [1, 1000]"),
    (["world.n_robots=80"], "world.n_robots", "do not fit"),
    (["world.goal_zones.0.colour=mauve"], "world.goal_zones.0.colour", "unknown colour"),
    (["world.goal_zones.0.colour=green"], "world.goal_zones", "distinct"),
    (["world.lidar.n_beams=0"], "world.lidar.n_beams", "in [1, 10000]"),
    (["world.box_detector.fov_deg=400"], "world.box_detector.fov_deg", "(0, 360]"),
    (["world.obstacles.9.x_m=1"], "world.obstacles.9", "index"),
    (["world.n_robots.x=1"], "world.n_robots", "not a table"),
    (["seed=-1"], "seed", "an integer in [0, "),
    (["world.lidar.noise_std_m=nan"], "world.lidar.noise_std_m", "finite"),
    (["no_equals_sign"], "no_equals_sign", "key=value"),
]


@pytest.mark.parametrize("overrides,key,fragment", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_config_names_the_key(overrides, key, fragment):
    with pytest.raises(ConfigError) as info:
        load_config(None, overrides)
    assert info.value.key == key
    assert f"'{key}'" in str(info.value)
    assert fragment in str(info.value)


def test_missing_required_key_in_an_array_item(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[[world.obstacles]]\nx_m = 1.0\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == "world.obstacles.0.y_m"


def test_file_errors_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[world\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_configs_built_in_code_are_checked_the_same_way():
    import dataclasses

    cfg = Config()
    bad = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, n_robots=0))
    with pytest.raises(ConfigError) as info:
        validated(bad)
    assert info.value.key == "world.n_robots"
    assert config_from_dict(config_to_dict(cfg)) == cfg


def test_config_command_prints_and_rejects(capsys, tmp_path):
    assert config_cli.main(["--set", "world.n_robots=3"]) == 0
    out = capsys.readouterr().out
    assert tomllib.loads(out)["world"]["n_robots"] == 3
    assert config_cli.main(["--set", "world.bogus=1"]) == 2
    assert "'world.bogus'" in capsys.readouterr().err
    out_path = tmp_path / "c.toml"
    assert config_cli.main(["--seed", "9", "--out", str(out_path)]) == 0
    assert load_config(out_path).seed == 9
