"""Typed, frozen configuration schema: the dataclass defaults are the paper's setup (SPEC, World)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from zenfleet.config.errors import ConfigError

# Colour names a box / goal zone may use, with their display RGB.
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.90, 0.15, 0.15),
    "green": (0.15, 0.75, 0.25),
    "blue": (0.15, 0.35, 0.90),
    "yellow": (0.95, 0.85, 0.10),
    "orange": (0.95, 0.55, 0.10),
    "purple": (0.60, 0.25, 0.80),
    "cyan": (0.10, 0.80, 0.85),
    "magenta": (0.90, 0.20, 0.70),
}


def require(ok: bool, key: str, message: str) -> None:
    """Raise a ConfigError naming `key` (relative to the table being checked) unless `ok`."""
    if not ok:
        raise ConfigError(key, message)


def require_probability(value: float, key: str) -> None:
    require(0.0 <= value <= 1.0, key, f"must be a probability in [0, 1] (got {value})")


def require_positive(value: float, key: str) -> None:
    require(value > 0, key, f"must be > 0 (got {value})")


def require_non_negative(value: float, key: str) -> None:
    require(value >= 0, key, f"must be >= 0 (got {value})")


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle given by its centre and size, in metres (arena frame, origin at the centre)."""

    x_m: float
    y_m: float
    width_m: float
    height_m: float

    def validate(self) -> None:
        require_positive(self.width_m, "width_m")
        require_positive(self.height_m, "height_m")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max)."""
        hw, hh = self.width_m / 2, self.height_m / 2
        return (self.x_m - hw, self.x_m + hw, self.y_m - hh, self.y_m + hh)


@dataclass(frozen=True)
class ArenaConfig:
    size_m: float = 10.0
    wall_thickness_m: float = 0.1
    wall_height_m: float = 0.5
    floor_friction: float = 0.5  # sliding friction between boxes and the floor (robots do not touch it)

    def validate(self) -> None:
        require_positive(self.size_m, "size_m")
        require_positive(self.wall_thickness_m, "wall_thickness_m")
        require_positive(self.wall_height_m, "wall_height_m")
        require_non_negative(self.floor_friction, "floor_friction")


@dataclass(frozen=True)
class ObstacleConfig:
    """A static cylinder."""

    x_m: float
    y_m: float
    radius_m: float = 0.2
    height_m: float = 0.5

    def validate(self) -> None:
        require_positive(self.radius_m, "radius_m")
        require_positive(self.height_m, "height_m")


@dataclass(frozen=True)
class GoalZoneConfig:
    """A colour-matched goal zone (visual only: boxes and robots pass through it). One box per zone."""

    colour: str
    x_m: float
    y_m: float
    width_m: float = 1.0
    height_m: float = 1.0

    def validate(self) -> None:
        require(self.colour in PALETTE, "colour", f"unknown colour {self.colour!r} (known: {sorted(PALETTE)})")
        self.rect.validate()

    @property
    def rect(self) -> Rect:
        return Rect(self.x_m, self.y_m, self.width_m, self.height_m)


@dataclass(frozen=True)
class BoxConfig:
    """The pushable cubes. Mass and floor friction decide how hard pushing is (see README, Pushing)."""

    size_m: float = 0.3
    mass_kg: float = 1.5
    min_clearance_m: float = 0.3  # between boxes, and box to obstacle, at reset

    def validate(self) -> None:
        require_positive(self.size_m, "size_m")
        require_positive(self.mass_kg, "mass_kg")
        require_non_negative(self.min_clearance_m, "min_clearance_m")


@dataclass(frozen=True)
class RobotConfig:
    """TurtleBot3 Burger-sized differential-drive robot, driven by velocity servos along its heading."""

    radius_m: float = 0.105
    height_m: float = 0.192
    mass_kg: float = 1.0
    wheel_base_m: float = 0.16
    forward_speed_mps: float = 0.3
    reverse_speed_mps: float = 0.2
    turn_rate_radps: float = 0.8
    # Proportional velocity servo (force = gain * speed error, saturating): the low-level tracking loop.
    speed_gain_n_per_mps: float = 40.0
    force_limit_n: float = 12.0
    lateral_gain_n_per_mps: float = 400.0  # forbids sideways slip up to the tyres' grip
    lateral_force_limit_n: float = 8.0
    turn_gain_nm_per_radps: float = 0.2
    torque_limit_nm: float = 0.5
    contact_friction: float = 0.3  # robot against boxes, walls and robots
    start_clearance_m: float = 0.05  # minimum gap between robots at reset

    def validate(self) -> None:
        for name in (
            "radius_m", "height_m", "mass_kg", "wheel_base_m", "forward_speed_mps", "reverse_speed_mps",
            "turn_rate_radps", "speed_gain_n_per_mps", "force_limit_n", "lateral_gain_n_per_mps",
            "lateral_force_limit_n", "turn_gain_nm_per_radps", "torque_limit_nm",
        ):
            require_positive(getattr(self, name), name)
        require_non_negative(self.contact_friction, "contact_friction")
        require_non_negative(self.start_clearance_m, "start_clearance_m")


@dataclass(frozen=True)
class LidarConfig:
    n_beams: int = 360
    max_range_m: float = 8.0
    min_range_m: float = 0.12
    noise_std_m: float = 0.01
    dropout_prob: float = 0.0  # a beam returns nothing (reported at max range)
    height_m: float = 0.17

    def validate(self) -> None:
        require(self.n_beams >= 1, "n_beams", f"must be >= 1 (got {self.n_beams})")
        require_positive(self.max_range_m, "max_range_m")
        require(0 <= self.min_range_m < self.max_range_m, "min_range_m", "must be in [0, max_range_m)")
        require_non_negative(self.noise_std_m, "noise_std_m")
        require_probability(self.dropout_prob, "dropout_prob")
        require_positive(self.height_m, "height_m")


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry (distance; heading comes from the gyro): a per-wheel scale error drawn at reset plus
    per-step noise. Heading drift is set by world.imu.gyro_bias_std_radps."""

    wheel_scale_std: float = 0.01
    noise_std_m_per_sqrt_m: float = 0.005

    def validate(self) -> None:
        require_non_negative(self.wheel_scale_std, "wheel_scale_std")
        require_non_negative(self.noise_std_m_per_sqrt_m, "noise_std_m_per_sqrt_m")


@dataclass(frozen=True)
class ImuConfig:
    gyro_noise_std_radps: float = 0.005
    gyro_bias_std_radps: float = 0.0005  # after the start-up calibration at standstill (TurtleBot3 does one)
    accel_noise_std_mps2: float = 0.05

    def validate(self) -> None:
        require_non_negative(self.gyro_noise_std_radps, "gyro_noise_std_radps")
        require_non_negative(self.gyro_bias_std_radps, "gyro_bias_std_radps")
        require_non_negative(self.accel_noise_std_mps2, "accel_noise_std_mps2")


@dataclass(frozen=True)
class BoxDetectorConfig:
    """Colour-blob detector: boxes in line of sight within range and field of view."""

    range_m: float = 4.0
    fov_deg: float = 360.0
    range_noise_std_m: float = 0.02
    bearing_noise_std_rad: float = 0.01

    def validate(self) -> None:
        require_positive(self.range_m, "range_m")
        require(0 < self.fov_deg <= 360, "fov_deg", f"must be in (0, 360] (got {self.fov_deg})")
        require_non_negative(self.range_noise_std_m, "range_noise_std_m")
        require_non_negative(self.bearing_noise_std_rad, "bearing_noise_std_rad")


DEFAULT_OBSTACLES = (
    ObstacleConfig(2.6, 1.0),
    ObstacleConfig(-2.6, 1.0),
    ObstacleConfig(-2.6, -1.0),
    ObstacleConfig(2.6, -1.0),
)
DEFAULT_GOAL_ZONES = (
    GoalZoneConfig("red", 4.2, 4.2),
    GoalZoneConfig("green", -4.2, 4.2),
    GoalZoneConfig("blue", -4.2, -4.2),
    GoalZoneConfig("yellow", 4.2, -4.2),
)


@dataclass(frozen=True)
class WorldConfig:
    n_robots: int = 10
    ctrl_dt_s: float = 0.2
    sim_dt_s: float = 0.005
    episode_steps: int = 1500
    delivery_hold_s: float = 5.0
    map_cell_m: float = 0.1
    arena: ArenaConfig = ArenaConfig()
    start_zone: Rect = Rect(0.0, -3.7, 2.0, 2.0)
    box_region: Rect = Rect(0.0, 0.0, 4.0, 4.0)
    obstacles: tuple[ObstacleConfig, ...] = DEFAULT_OBSTACLES
    goal_zones: tuple[GoalZoneConfig, ...] = DEFAULT_GOAL_ZONES
    box: BoxConfig = BoxConfig()
    robot: RobotConfig = RobotConfig()
    lidar: LidarConfig = LidarConfig()
    odometry: OdometryConfig = OdometryConfig()
    imu: ImuConfig = ImuConfig()
    box_detector: BoxDetectorConfig = BoxDetectorConfig()

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return round(self.ctrl_dt_s / self.sim_dt_s)

    @property
    def delivery_hold_steps(self) -> int:
        """Control steps a box must stay in its zone (5 s / 0.2 s = 25)."""
        return math.ceil(self.delivery_hold_s / self.ctrl_dt_s - 1e-9)

    def validate(self) -> None:
        require(self.n_robots >= 1, "n_robots", f"must be >= 1 (got {self.n_robots})")
        require_positive(self.ctrl_dt_s, "ctrl_dt_s")
        require_positive(self.sim_dt_s, "sim_dt_s")
        ratio = self.ctrl_dt_s / self.sim_dt_s
        require(
            abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1,
            "sim_dt_s",
            f"physics step {self.sim_dt_s} s must divide the control step ctrl_dt_s={self.ctrl_dt_s} s",
        )
        require(self.episode_steps >= 1, "episode_steps", f"must be >= 1 (got {self.episode_steps})")
        require_non_negative(self.delivery_hold_s, "delivery_hold_s")
        require_positive(self.map_cell_m, "map_cell_m")
        half = self.arena.size_m / 2
        require(self.map_cell_m <= half, "map_cell_m", "must be smaller than the arena")
        _require_inside(self.start_zone, half, "start_zone")
        _require_inside(self.box_region, half, "box_region")
        for i, zone in enumerate(self.goal_zones):
            _require_inside(zone.rect, half, f"goal_zones.{i}")
        for i, ob in enumerate(self.obstacles):
            inside = abs(ob.x_m) + ob.radius_m <= half and abs(ob.y_m) + ob.radius_m <= half
            require(inside, f"obstacles.{i}", f"cylinder at ({ob.x_m}, {ob.y_m}) leaves the arena (+-{half} m)")
        require(len(self.goal_zones) >= 1, "goal_zones", "at least one goal zone (and so one box) is needed")
        colours = [z.colour for z in self.goal_zones]
        require(len(set(colours)) == len(colours), "goal_zones", f"colours must be distinct (got {colours})")
        x0, x1, y0, y1 = self.box_region.bounds
        require(
            x1 - x0 >= self.box.size_m and y1 - y0 >= self.box.size_m,
            "box_region",
            f"must be at least one box ({self.box.size_m} m) wide",
        )
        capacity = start_zone_capacity(self.start_zone, self.robot.radius_m, self.robot.start_clearance_m)
        require(
            self.n_robots <= capacity,
            "n_robots",
            f"{self.n_robots} robots do not fit without overlap in the start zone "
            f"({self.start_zone.width_m} x {self.start_zone.height_m} m holds at most {capacity}): "
            "enlarge world.start_zone",
        )


def start_zone_capacity(zone: Rect, radius_m: float, clearance_m: float) -> int:
    """How many robots a hexagonal lattice places in the zone without overlap (the reset's fallback)."""
    spacing = 2 * radius_m + clearance_m
    usable_w, usable_h = zone.width_m - 2 * radius_m, zone.height_m - 2 * radius_m
    if usable_w < 0 or usable_h < 0:
        return 0
    row_pitch = spacing * math.sqrt(3) / 2
    n_rows = int(math.floor(usable_h / row_pitch + 1e-9)) + 1
    n_even = int(math.floor(usable_w / spacing + 1e-9)) + 1
    n_odd = int(math.floor((usable_w - spacing / 2) / spacing + 1e-9)) + 1 if usable_w >= spacing / 2 else 0
    return sum(n_even if r % 2 == 0 else n_odd for r in range(n_rows))


def _require_inside(rect: Rect, half: float, key: str) -> None:
    x0, x1, y0, y1 = rect.bounds
    require(
        x0 >= -half and x1 <= half and y0 >= -half and y1 <= half,
        key,
        f"rectangle x [{x0:g}, {x1:g}] y [{y0:g}, {y1:g}] lies outside the arena (+-{half:g} m)",
    )


TOPOLOGY_NAMES = ("fc", "ring", "sw", "sw4", "mh", "custom")


@dataclass(frozen=True)
class TopologyConfig:
    """Who hears whom. `sw` is Watts-Strogatz k=2 (pinned edge list at N=10), `sw4` its k=4 reading; `mh` has
    `modules` complete modules in a chain of bridges; `custom` reads `path`. After dropout the topology is
    rebuilt over the survivors (`preserve`) or the dead are just removed (`none`)."""

    name: Literal["fc", "ring", "sw", "sw4", "mh", "custom"] = "mh"
    path: str = ""
    modules: int = 2
    sw_p: float = 0.1
    sw_seed: int = 1
    dropout_mode: Literal["preserve", "none"] = "preserve"

    def validate(self) -> None:
        require(self.modules >= 1, "modules", f"must be >= 1 (got {self.modules})")
        require_probability(self.sw_p, "sw_p")
        require(self.sw_seed >= 0, "sw_seed", f"must be >= 0 (got {self.sw_seed})")
        require(self.name != "custom" or bool(self.path), "path", "topology 'custom' needs an adjacency file path")


@dataclass(frozen=True)
class MappingConfig:
    """Each robot's log-odds occupancy map (cells of world.map_cell_m) and what of it is worth sharing."""

    l_occ: float = 0.85  # a return: p = 0.7
    l_free: float = -0.4  # a pass-through: p = 0.4
    l_max: float = 4.0  # clamp (p = 0.982), and the scale of the int8 values on the wire
    class_threshold: float = 0.2  # |L| above this classifies a cell free / occupied; else unknown
    share_threshold: float = 0.3  # a cell is re-sent when its log-odds moved this much since last sent

    def validate(self) -> None:
        require_positive(self.l_occ, "l_occ")
        require(self.l_free < 0, "l_free", f"must be < 0 (got {self.l_free})")
        require(self.l_max >= max(self.l_occ, -self.l_free), "l_max", "must be at least |l_occ| and |l_free|")
        require(0 <= self.class_threshold < self.l_max, "class_threshold", "must be in [0, l_max)")
        require_positive(self.share_threshold, "share_threshold")


@dataclass(frozen=True)
class CommConfig:
    """Robot-to-robot messages: one per control step to the neighbours (SPEC, Communication)."""

    budget_bytes: int = 600  # ~250 kbps shared by 10 robots at 5 Hz
    energy_per_message_j: float = 0.01  # charged per message received
    neighbour_memory_ticks: int = 5  # the observation forgets a neighbour not heard from for this long

    def validate(self) -> None:
        require(self.budget_bytes >= 128, "budget_bytes", f"must be >= 128 (got {self.budget_bytes})")
        require_non_negative(self.energy_per_message_j, "energy_per_message_j")
        require(self.neighbour_memory_ticks >= 1, "neighbour_memory_ticks", "must be >= 1")


@dataclass(frozen=True)
class PolicyConfig:
    """What drives the robots: the scripted `baseline`, `wander`, `random`, or a `network` (a checkpoint at
    `path`, or freshly initialised weights of width `hidden` when path is empty)."""

    kind: Literal["baseline", "wander", "random", "network"] = "baseline"
    path: str = ""
    hidden: int = 128
    sampling: Literal["sample", "greedy"] = "sample"

    def validate(self) -> None:
        require(self.hidden >= 1, "hidden", f"must be >= 1 (got {self.hidden})")


@dataclass(frozen=True)
class ScoreConfig:
    """score = transport * w_trans + map_accuracy_pct * w_map - energy_j * w_energy (paper 4.8)."""

    w_trans: float = 10.0
    w_map: float = 1.0
    w_energy: float = 1.0

    def validate(self) -> None:
        for name in ("w_trans", "w_map", "w_energy"):
            require_non_negative(getattr(self, name), name)


@dataclass(frozen=True)
class FleetConfig:
    """The distributed fleet (`zenfleet run`): lockstep (tick t+1 starts when every live robot has acted for
    tick t; deterministic) or real time (paced at `rtf` x real time; late robots keep their last action)."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    rtf: float = 1.0
    backend: Literal["numpy", "torch"] = "numpy"  # policy inference in robot processes
    startup_timeout_s: float = 60.0  # for every process to be ready
    action_timeout_s: float = 10.0  # lockstep: a live robot silent this long is recorded as missing the tick
    message_timeout_s: float = 5.0  # lockstep: how long a robot waits for a live neighbour's message
    resend_s: float = 0.5  # lockstep: sensors are re-sent to a robot that has not acted after this long
    report_timeout_s: float = 15.0  # end of run: how long the world waits for the robots' reports
    progress_every_ticks: int = 25

    def validate(self) -> None:
        require_positive(self.rtf, "rtf")
        for name in ("startup_timeout_s", "action_timeout_s", "message_timeout_s", "resend_s", "report_timeout_s"):
            require_positive(getattr(self, name), name)
        require(self.progress_every_ticks >= 1, "progress_every_ticks", "must be >= 1")


FAULT_ACTIONS = ("loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence", "kill", "hang",
                 "revive")


@dataclass(frozen=True)
class LinkLossConfig:
    """A per-link loss override: `link` is "A-B" (both directions) or "A>B" (A to B only)."""

    link: str
    loss: float

    def validate(self) -> None:
        require_probability(self.loss, "loss")


@dataclass(frozen=True)
class ScheduledFaultConfig:
    """A fault applied at a tick boundary: e.g. {tick = 100, action = "cut", target = "3-8"},
    {tick = 200, action = "loss", args = [0.2]}, {tick = 300, action = "kill", target = "4"}."""

    tick: int
    action: Literal["loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence", "kill", "hang",
                    "revive"]
    target: str = ""
    args: tuple[float, ...] = ()

    def validate(self) -> None:
        require(self.tick >= 0, "tick", f"must be >= 0 (got {self.tick})")


@dataclass(frozen=True)
class FaultsConfig:
    """Faults (SPEC, Faults): receiver-side loss (Bernoulli, or Gilbert-Elliott bursts), delay, per-link
    overrides, pre-run dropout of a fraction of the robots, and a schedule of faults at given ticks."""

    packet_loss: float = 0.0
    burst_loss: float = 0.0  # mean loss of the burst model (0: Bernoulli packet_loss instead)
    burst_length: float = 1.0  # mean burst length, messages
    delay_ticks: int = 0  # lockstep: extra ticks before a message is delivered
    jitter_ticks: int = 0  # lockstep: uniform extra 0..jitter_ticks
    delay_ms: float = 0.0  # real time: extra milliseconds
    jitter_ms: float = 0.0
    dropout: float = 0.0  # fraction of robots removed before the run (seeded, uniform without replacement)
    links: tuple[LinkLossConfig, ...] = ()
    schedule: tuple[ScheduledFaultConfig, ...] = ()

    def validate(self) -> None:
        require_probability(self.packet_loss, "packet_loss")
        require_probability(self.burst_loss, "burst_loss")
        require(not (self.packet_loss > 0 and self.burst_loss > 0), "burst_loss",
                "use either packet_loss (Bernoulli) or burst_loss (Gilbert-Elliott), not both")
        require(self.burst_length >= 1.0, "burst_length", f"must be >= 1 message (got {self.burst_length})")
        for name in ("delay_ticks", "jitter_ticks"):
            require(getattr(self, name) >= 0, name, "must be >= 0")
        require_non_negative(self.delay_ms, "delay_ms")
        require_non_negative(self.jitter_ms, "jitter_ms")
        require(0.0 <= self.dropout < 1.0, "dropout", f"must be in [0, 1) (got {self.dropout})")


@dataclass(frozen=True)
class Config:
    """Root of the configuration: everything a run needs, saved resolved into every run folder."""

    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)

    def validate(self) -> None:
        require(self.seed >= 0, "seed", f"must be >= 0 (got {self.seed})")
        from zenfleet.fault_injection.plan import check_faults  # the fault grammar lives with the faults

        check_faults(self.faults, self.world.n_robots)
