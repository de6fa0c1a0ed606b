"""The configuration reference is generated from the schema: complete, documented and never stale."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest

from zenfleet.config import Config, ConfigError, config_from_dict, config_to_dict
from zenfleet.config import cli as config_cli
from zenfleet.config.reference import reference_markdown
from zenfleet.config.setting import check_settings, setting, unit_of

DOC = Path(__file__).resolve().parents[2] / "docs" / "configuration.md"


def leaf_fields(cls=Config, prefix=""):
    """(dotted key, field) of every value of the schema; arrays of tables as `key[].field`."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint, key = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hint):
            yield from leaf_fields(hint, key + ".")
        elif typing.get_origin(hint) is tuple and dataclasses.is_dataclass(typing.get_args(hint)[0]):
            yield key, f
            yield from leaf_fields(typing.get_args(hint)[0], key + "[].")
        else:
            yield key, f


def test_the_committed_reference_is_the_generated_one():
    assert DOC.read_text() == reference_markdown(), (
        "docs/configuration.md is stale: regenerate it with `zenfleet config --reference --out docs/configuration.md`")


def test_every_key_is_a_documented_row():
    text = reference_markdown()
    for key, f in leaf_fields():
        assert f.metadata.get("doc"), f"{key} has no doc: declare it with setting(default, doc, ...)"
        assert f"| `{key}` |" in text, key


def test_rows_give_type_default_unit_and_range():
    rows = {line.split("|")[1].strip(" `"): [c.strip() for c in line.split("|")[2:-1]]
            for line in reference_markdown().splitlines() if line.startswith("| `")}
    assert rows["world.sim_dt_s"][:4] == ["number", "`0.005`", "s",
                                          "> 0; divides ctrl_dt_s, at most 10000 per control step"]
    assert rows["world.start_zone.y_m"][1:3] == ["`-3.7`", "m"]  # the default configuration's value, not the class's
    assert rows["topology.name"][3] == "one of `fc`, `ring`, `sw`, `sw4`, `mh`, `rgg`, `custom`"
    assert rows["train.eval_seeds"][:2] == ["array of integers", "`[1000, 1001, 1002]`"]
    assert rows["world.goal_zones"][1] == "4 entries (below)"
    assert rows["world.robot.speed_gain_n_per_mps"][2] == "N/(m/s)"
    assert rows["faults.jitter_ms"][2] == "ms"


def test_the_range_in_the_reference_is_the_one_enforced():
    """Each documented range is the rule loading checks: a value just outside it names the key."""
    data = config_to_dict(Config())
    data["world"]["lidar"]["noise_std_m"] = 100.5  # allowed: in [0, 100]
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    assert exc.value.key == "world.lidar.noise_std_m"
    data = config_to_dict(Config())
    data["train"]["eval_seeds"] = [1, -1]
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    assert exc.value.key == "train.eval_seeds.1"


def test_units_come_from_the_names_unless_given():
    @dataclasses.dataclass(frozen=True)
    class Example:
        hold_s: float = setting(1.0, "a time")
        turn_gain_nm_per_radps: float = setting(1.0, "a gain")
        count: int = setting(3, "how many", unit="robots")
        plain: float = setting(0.5, "no unit")

    units = {f.name: unit_of(f) for f in dataclasses.fields(Example)}
    assert units == {"hold_s": "s", "turn_gain_nm_per_radps": "N m/(rad/s)", "count": "robots", "plain": ""}


def test_check_settings_names_the_field():
    from zenfleet.config.errors import Range

    @dataclasses.dataclass(frozen=True)
    class Example:
        ok: int = setting(1, "fine", rule=Range(0, 5, integer=True))
        items: tuple[int, ...] = setting((1, 9), "each in range", rule=Range(0, 5, integer=True))

    with pytest.raises(ConfigError) as exc:
        check_settings(Example())
    assert exc.value.key == "items.1"


def test_zenfleet_config_reference(capsys, tmp_path):
    assert config_cli.main(["--reference"]) == 0
    assert capsys.readouterr().out == reference_markdown()
    out = tmp_path / "ref.md"
    assert config_cli.main(["--reference", "--out", str(out)]) == 0
    assert out.read_text() == reference_markdown()
    with pytest.raises(SystemExit) as exc:
        config_cli.main(["--reference", "--set", "seed=1"])
    assert exc.value.code == 2
