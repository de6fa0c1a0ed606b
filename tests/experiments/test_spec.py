"""Grid files: schema errors name the key, expansion into runs, blocks and day effects."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from zenfleet.comm.keys import check_run_id
from zenfleet.config import ConfigError
from zenfleet.experiments.spec import check_plans, expand, load_grid

GRIDS = Path(__file__).resolve().parents[2] / "configs" / "grids"


def test_the_paper_grid_is_60_runs_over_20_days_with_paired_seeds():
    grid = load_grid(GRIDS / "paper.toml", ('policy="baseline"',))
    plans = expand(grid)
    assert len(plans) == 60 and len({p.name for p in plans}) == 60
    assert Counter(p.block for p in plans) == {b: 3 for b in range(20)}
    cells = Counter((p.topology, p.hidden) for p in plans)
    assert len(cells) == 12 and set(cells.values()) == {5}
    # replicate r has the same seed (layout) in every cell
    assert {p.seed for p in plans if p.replicate == 3} == {2003}


def test_day_effects_are_the_same_within_a_block_and_differ_between_blocks():
    plans = expand(load_grid(GRIDS / "paper.toml", ('policy="baseline"',)))
    by_block: dict[int, set] = {}
    for p in plans:
        by_block.setdefault(p.block, set()).add(p.overrides)
    assert all(len(v) == 1 for v in by_block.values())
    assert len({next(iter(v)) for v in by_block.values()}) == 20
    friction = [float(o.split("=")[1]) for v in by_block.values() for o in next(iter(v)) if "floor_friction" in o]
    assert all(0.45 <= f <= 0.55 for f in friction) and max(friction) - min(friction) > 0.02


def test_robustness_sweeps_have_the_paper_sizes():
    loss = expand(load_grid(GRIDS / "loss.toml", ('policy="baseline"',)))
    dropout = expand(load_grid(GRIDS / "dropout.toml", ('policy="baseline"',)))
    assert len(loss) == 140 and len(dropout) == 120
    assert sorted({p.sweep["loss"] for p in loss}) == [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3]
    p = next(p for p in dropout if p.sweep["dropout"] == 0.3)
    assert "faults.dropout=0.3" in p.overrides and p.name.endswith(f"dropout0p3_r{p.replicate}")
    assert next(p for p in dropout if p.sweep["dropout"] == 0.0).overrides == ("faults.dropout=0",)


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "g.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, key", [
    ('[grid]\nreplicats = 2\n', "grid.replicats"),
    ('[grid]\ntopologies = ["mesh"]\n', "grid.topologies"),
    ('[grid]\nmode = "cloud"\n', "grid.mode"),
    ('[grid]\nseconds = "long"\n', "grid.seconds"),
    ('[[grid.sweeps]]\nkey = "faults.packet_loss"\nvalues = []\n', "grid.sweeps.0.values"),
    ('[[grid.day_effects]]\nkey = "world.seed"\nrelative = 1.5\n', "grid.day_effects.0.relative"),
    ('[grid]\nseconds = nan\n', "grid.seconds"),
    ('[grid]\nseconds = -1.0\n', "grid.seconds"),
    ('[grid]\nreplicates = 1000000000000\n', "grid.replicates"),  # refused before any run is planned
    ('[grid]\nreplicates = 1000\n[[grid.sweeps]]\nkey = "faults.packet_loss"\nvalues = [' + "0.1, " * 200 + '0.2]\n',
     "grid.replicates"),
    ('[grid]\nreplicates = 2\nblocks = 1000000000\n', "grid.blocks"),
    ('[grid]\njobs = -1\n', "grid.jobs"),
    ('[grid]\nhidden = [128, 100000]\n', "grid.hidden.1"),
    ('[grid]\nname = "../up"\n', "grid.name"),
    ('[grid]\npolicy = "policies/{0}.npz"\n', "grid.policy"),
    ('[[grid.sweeps]]\nkey = "faults.packet_loss"\nvalues = [0.1]\nname = "p/l"\n', "grid.sweeps.0.name"),
    ('[grid]\ncpus_per_run = 1.5\n', "grid.cpus_per_run"),  # Ray takes whole CPUs, or fractions of one
    ('[grid]\ncpus_per_run = 0.00001\n', "grid.cpus_per_run"),
    ('[grid]\ncpus_per_run = -2\n', "grid.cpus_per_run"),
])
def test_bad_grid_files_name_the_key(tmp_path, text, key):
    with pytest.raises(ConfigError) as err:
        load_grid(write(tmp_path, text))
    assert err.value.key == key


def test_a_bad_run_config_fails_before_anything_runs_naming_the_key_and_the_run(tmp_path):
    grid = load_grid(write(tmp_path, '[grid]\npolicy = "baseline"\n[[grid.sweeps]]\nkey = "faults.packet_loss"\n'
                                     'values = [0.0, 1.5]\n'))
    with pytest.raises(ConfigError) as err:
        check_plans(grid, expand(grid))
    assert err.value.key == "faults.packet_loss" and "loss1p5" in err.value.message


def test_a_missing_checkpoint_and_an_unknown_day_effect_key_are_errors(tmp_path):
    grid = load_grid(write(tmp_path, '[grid]\npolicy = "nowhere/{topology}.npz"\n'))
    with pytest.raises(ConfigError, match="checkpoint not found: nowhere/fc.npz"):
        check_plans(grid, expand(grid))
    grid = load_grid(write(tmp_path, '[[grid.day_effects]]\nkey = "world.nothing"\nrelative = 0.1\n'))
    with pytest.raises(ConfigError, match="no such config key"):
        expand(grid)


def test_integer_sweeps_stay_integers(tmp_path):
    grid = load_grid(write(tmp_path, '[grid]\npolicy = "baseline"\ntopologies = ["ring"]\nreplicates = 1\n'
                                     '[[grid.sweeps]]\nkey = "faults.delay_ticks"\nvalues = [0, 2]\nname = "delay"\n'))
    plans = expand(grid)
    assert [p.overrides for p in plans] == [("faults.delay_ticks=0",), ("faults.delay_ticks=2",)]
    check_plans(grid, plans)


@pytest.mark.parametrize("path", sorted(GRIDS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_grids_run_names_are_run_ids(path):
    for plan in expand(load_grid(path, ('policy="baseline"',))):
        check_run_id(plan.name)  # a run folder's name is its run id (and a Zenoh key chunk in the fleet)


def test_seconds_too_long_for_the_control_step_fail_before_anything_runs(tmp_path):
    grid = load_grid(write(tmp_path, '[grid]\npolicy = "baseline"\ntopologies = ["ring"]\nreplicates = 1\n'
                                     'seconds = 1e300\n'))
    with pytest.raises(ConfigError) as err:
        check_plans(grid, expand(grid))
    assert err.value.key == "grid.seconds" and "control steps" in err.value.message
