"""Experiment grids: the schema of a grid file and its expansion into one planned run per cell and replicate."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from zenfleet.comm.keys import check_run_id
from zenfleet.config import ConfigError, config_from_dict, load_config
from zenfleet.config.errors import FRACTION, POSITIVE, SEED, Range, require, require_int
from zenfleet.config.schema import HIDDEN
from zenfleet.fleet import fleet_processes
from zenfleet.policy.checkpoint import check_checkpoint
from zenfleet.sim import POLICY_KINDS

TOPOLOGIES = ("fc", "ring", "sw", "sw4", "mh", "rgg")
MAX_RUNS = 100_000  # runs in one grid: every plan is held (and its config resolved) before the first starts
MAX_JOBS = 256
_COLUMN = re.compile(r"[A-Za-z0-9_]{1,32}")


@dataclass(frozen=True)
class SweepConfig:
    """One swept configuration key (a robustness sweep): every value is crossed with the other factors."""

    key: str  # dotted config key, e.g. faults.packet_loss
    values: tuple[float, ...]
    name: str = ""  # column in the results table (default: the key's last part)

    @property
    def column(self) -> str:
        return self.name or self.key.rsplit(".", 1)[-1]

    def validate(self) -> None:
        require(bool(self.key), "key", "needs a dotted config key")
        require(1 <= len(self.values) <= MAX_RUNS, "values", f"needs 1 to {MAX_RUNS} values")
        require(bool(_COLUMN.fullmatch(self.column)), "name",
                f"the column {self.column!r} names runs too: 1-32 letters, digits or '_'")


@dataclass(frozen=True)
class DayEffectConfig:
    """A block-level ("day") perturbation: each block multiplies `key` by 1 + U(-relative, relative), drawn
    once per block from the grid's seed, the way temperature, batteries and floors vary between lab days."""

    key: str
    relative: float

    def validate(self) -> None:
        require(bool(self.key), "key", "needs a dotted config key")
        FRACTION.check(self.relative, "relative")


@dataclass(frozen=True)
class GridConfig:
    """`zenfleet grid FILE`: topology x hidden size x sweep values x replicates, in blocks."""

    name: str = "grid"
    mode: str = "fleet"  # fleet (zenfleet run, distributed) or twin (zenfleet sim, in-process)
    topologies: tuple[str, ...] = ("fc", "ring", "sw", "mh")
    hidden: tuple[int, ...] = (128,)
    replicates: int = 5  # runs per cell
    base_seed: int = 2000  # replicate r plays seed base_seed + r in every cell (paired layouts)
    blocks: int = 1  # days: runs are dealt to blocks in a seeded random order
    block_seed: int = 42
    seconds: float = 300.0
    policy: str = "policies/{topology}_h{hidden}.npz"  # template, or baseline | wander | random | network
    config: str = ""  # base preset for every run ("" = embedded defaults)
    set: tuple[str, ...] = ()  # overrides for every run
    sweeps: tuple[SweepConfig, ...] = ()  # crossed with each other and the cells
    day_effects: tuple[DayEffectConfig, ...] = ()
    jobs: int = 0  # runs at once (0: the machine's cores; on a cluster, every run submitted at once)
    cpus_per_run: float = 0.0  # CPUs a run asks of a Ray cluster (0: a fleet's processes, 1 for a twin run)

    def validate(self) -> None:
        try:
            check_run_id(self.name)  # the grid folder is named after it
        except ValueError as exc:
            raise ConfigError("name", str(exc)) from None
        require(self.mode in ("fleet", "twin"), "mode", f"must be 'fleet' or 'twin' (got {self.mode!r})")
        require(len(self.topologies) >= 1, "topologies", "needs at least one topology")
        for t in self.topologies:
            require(t in TOPOLOGIES, "topologies", f"unknown topology {t!r} (known: {', '.join(TOPOLOGIES)})")
        require(len(self.hidden) >= 1, "hidden", "needs at least one size")
        for i, h in enumerate(self.hidden):
            HIDDEN.check(h, f"hidden.{i}")
        require_int(self.replicates, "replicates", 1, MAX_RUNS)
        SEED.check(self.base_seed, "base_seed")
        SEED.check(self.block_seed, "block_seed")
        POSITIVE.check(self.seconds, "seconds")  # as control steps: check_plans, with each run's ctrl_dt_s
        require_int(self.jobs, "jobs", 0, MAX_JOBS)
        Range(0.0, 1024.0).check(self.cpus_per_run, "cpus_per_run")
        # Ray's rule for a task's CPUs: a whole number, or a fraction of one in steps of 0.0001
        c = self.cpus_per_run
        require(c == 0 or float(c).is_integer() or (c < 1 and abs(c * 10_000 - round(c * 10_000)) < 1e-6),
                "cpus_per_run", f"must be 0 (automatic), a whole number, or a fraction below 1 in steps of 0.0001 "
                f"(got {c!r})")
        columns = [s.column for s in self.sweeps]
        require(len(set(columns)) == len(columns), "sweeps", f"two sweeps share a column name: {columns}")
        runs = math.prod([len(self.topologies), len(self.hidden), self.replicates,
                          *(len(s.values) for s in self.sweeps)])
        require(runs <= MAX_RUNS, "replicates", f"the grid has {runs} runs; at most {MAX_RUNS}")
        require_int(self.blocks, "blocks", 1, runs)  # more blocks than runs leaves some empty
        require(len(self.day_effects) <= 100, "day_effects", "at most 100")
        require(len(self.set) <= 1000, "set", "at most 1000 overrides")
        try:
            self.policy.format(topology="mh", hidden=128)
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError("policy", f"a template may use only {{topology}} and {{hidden}} ({exc!r})") from None


@dataclass(frozen=True)
class GridFile:
    grid: GridConfig = field(default_factory=GridConfig)


@dataclass(frozen=True)
class RunPlan:
    """One run of a grid: its factors, and the arguments that make it."""

    name: str  # folder name under the grid's runs/
    topology: str
    hidden: int
    replicate: int
    seed: int
    block: int
    sweep: dict  # column -> value
    policy: str
    overrides: tuple[str, ...]

    def factors(self) -> dict:
        return {"run": self.name, "topology": self.topology, "hidden": self.hidden, "replicate": self.replicate,
                "seed": self.seed, "block": self.block, **self.sweep, "policy": self.policy}


def load_grid(path: str | Path, overrides: tuple[str, ...] = ()) -> GridConfig:
    """The grid in a TOML file (table [grid]), with `grid.key=value` overrides; errors name the key."""
    from zenfleet.config.loader import apply_override, read_toml

    data = read_toml(path, "grid")
    for override in overrides:
        data = apply_override(data, override if override.startswith("grid.") else f"grid.{override}")
    return config_from_dict(data, GridFile).grid


def resolve_path(relative_to: Path, text: str) -> str:
    """Relative paths in a grid file are read from the repository or working directory, then the file's folder."""
    if not text or Path(text).is_absolute() or Path(text).exists():
        return text
    beside = relative_to / text
    return str(beside) if beside.exists() else text


def expand(grid: GridConfig, base_dir: Path = Path(".")) -> list[RunPlan]:
    """Every run of the grid, in a fixed order; blocks dealt over a seeded permutation. Fails on the first bad
    run config (before anything starts), naming the key and the run."""
    cells = list(itertools.product(grid.topologies, grid.hidden, *[s.values for s in grid.sweeps],
                                   range(grid.replicates)))
    order = np.random.default_rng(grid.block_seed).permutation(len(cells))
    block_of = np.empty(len(cells), dtype=int)
    block_of[order] = np.arange(len(cells)) % grid.blocks
    day = _day_overrides(grid)
    plans = []
    for index, (topology, hidden, *rest) in enumerate(cells):
        *values, replicate = rest
        sweep = {s.column: v for s, v in zip(grid.sweeps, values, strict=True)}
        policy = grid.policy.format(topology=topology, hidden=hidden)
        if policy not in POLICY_KINDS:
            policy = resolve_path(base_dir, policy)
        block = int(block_of[index])
        overrides = (*grid.set, *(f"{s.key}={_number(v)}" for s, v in zip(grid.sweeps, values, strict=True)),
                     *day[block])
        name = "_".join([topology, f"h{hidden}", *(f"{c}{_token(v)}" for c, v in sweep.items()), f"r{replicate}"])
        plans.append(RunPlan(name, topology, hidden, replicate, grid.base_seed + replicate, block, sweep, policy,
                             overrides))
    return plans


def check_plans(grid: GridConfig, plans: list[RunPlan], base_dir: Path = Path(".")) -> dict[str, float]:
    """Resolve every run's configuration now, so a bad grid fails before the first process starts. Returns the
    CPUs each run asks of a cluster, by run name."""
    base = resolve_path(base_dir, grid.config) or None
    cpus = {}
    for plan in plans:
        try:
            check_run_id(plan.name)  # the run's folder, and its run id
        except ValueError as exc:
            raise ConfigError("grid.sweeps", f"{exc}: shorten the sweep names (run {plan.name})") from None
        try:
            cfg = load_config(base, [*plan.overrides, f'topology.name="{plan.topology}"',
                                     f"policy.hidden={plan.hidden}"])
            cfg.world.steps_for(grid.seconds)  # ConfigError at world.episode_steps if too many steps
        except ConfigError as exc:
            key = "grid.seconds" if exc.key == "world.episode_steps" else exc.key
            raise ConfigError(key, f"{exc.message} (run {plan.name})") from None
        if plan.policy not in POLICY_KINDS:
            check_checkpoint(plan.policy, cfg.policy.target_box, "grid.policy", f" (run {plan.name})")
        cpus[plan.name] = grid.cpus_per_run or (fleet_processes(cfg) if grid.mode == "fleet" else 1.0)
    return cpus


def _day_overrides(grid: GridConfig) -> list[tuple[str, ...]]:
    """Per block, the day effects as overrides of the base configuration's values."""
    if not grid.day_effects:
        return [() for _ in range(grid.blocks)]
    base = load_config(grid.config or None, grid.set)
    rng = np.random.default_rng([grid.block_seed, 1])
    factors = rng.uniform(-1.0, 1.0, size=(grid.blocks, len(grid.day_effects)))
    out = []
    for b in range(grid.blocks):
        row = []
        for k, effect in enumerate(grid.day_effects):
            value = _lookup(base, effect.key)
            row.append(f"{effect.key}={float(value * (1.0 + effect.relative * factors[b, k]))!r}")
        out.append(tuple(row))
    return out


def _token(value: float) -> str:
    """A sweep value in a run name, which is a run id: '.' becomes 'p' (0.1 -> 0p1), no '+' (1e+06 -> 1e06)."""
    return f"{value:g}".replace(".", "p").replace("+", "")


def _number(value: float) -> str:
    """A sweep value as TOML: integral values as integers, so integer keys (faults.delay_ticks) take them too."""
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _lookup(cfg, key: str) -> float:
    obj = cfg
    for part in key.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"grid.day_effects ({key})", f"no such config key {part!r}")
        obj = getattr(obj, part)
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        raise ConfigError(f"grid.day_effects ({key})", f"must name a number (is {obj!r})")
    return float(obj)
