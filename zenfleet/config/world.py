"""The world's configuration schema: arena, robots, sensors, boxes (the paper's setup as defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenfleet.config.errors import (
    MAX_WAIT_S,
    PROBABILITY,
    ConfigError,
    Range,
    require,
    require_int,
    require_non_negative,
    require_positive,
)

MAX_ROBOTS = 1000  # a fleet's size: the router's ACL, the certificates and the id lists all scale with it
MAX_EPISODE_STEPS = 10_000_000  # 23 simulated days at 0.2 s: anything more is a typo
MAX_MAP_CELLS_PER_SIDE = 1000  # every robot holds a map of (cells per side)^2 float32
MAX_MAP_CELLS_TOTAL = 10**8  # robots x map cells: the world joins every robot's map
ROBOTS = Range(1, MAX_ROBOTS, integer=True)
EPISODE_STEPS = Range(1, MAX_EPISODE_STEPS, integer=True)
TICKS = Range(0, MAX_EPISODE_STEPS, integer=True)  # a tick of an episode, or a period in ticks (0: never)
SIZE_M = Range(0.0, 100.0, lo_open=True)  # a body's dimension
MASS_KG = Range(0.0, 1000.0, lo_open=True)
FRICTION = Range(0.0, 10.0)
NOISE = Range(0.0, 100.0)  # a standard deviation, in its quantity's unit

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



@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle given by its centre and size, in metres (arena frame, origin at the centre)."""

    x_m: float
    y_m: float
    width_m: float
    height_m: float

    def validate(self) -> None:
        require_number_fields(self, ("x_m", "y_m"), Range())  # finite; the arena bounds them
        require_number_fields(self, ("width_m", "height_m"), SIZE_M)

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
        require_positive(self.size_m, "size_m", 1000.0)
        require_number_fields(self, ("wall_thickness_m", "wall_height_m"), SIZE_M)
        FRICTION.check(self.floor_friction, "floor_friction")


@dataclass(frozen=True)
class ObstacleConfig:
    """A static cylinder."""

    x_m: float
    y_m: float
    radius_m: float = 0.2
    height_m: float = 0.5

    def validate(self) -> None:
        require_number_fields(self, ("x_m", "y_m"), Range())  # finite; the arena bounds them
        require_number_fields(self, ("radius_m", "height_m"), SIZE_M)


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
        SIZE_M.check(self.size_m, "size_m")
        MASS_KG.check(self.mass_kg, "mass_kg")
        require_non_negative(self.min_clearance_m, "min_clearance_m", 100.0)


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
        require_number_fields(self, ("radius_m", "height_m", "wheel_base_m"), SIZE_M)
        MASS_KG.check(self.mass_kg, "mass_kg")
        require_number_fields(self, ("forward_speed_mps", "reverse_speed_mps", "turn_rate_radps"),
                              Range(0.0, 100.0, lo_open=True))
        require_number_fields(self, ("speed_gain_n_per_mps", "force_limit_n", "lateral_gain_n_per_mps",
                                     "lateral_force_limit_n", "turn_gain_nm_per_radps", "torque_limit_nm"),
                              Range(0.0, 1e6, lo_open=True))
        FRICTION.check(self.contact_friction, "contact_friction")
        require_non_negative(self.start_clearance_m, "start_clearance_m", 100.0)


@dataclass(frozen=True)
class LidarConfig:
    n_beams: int = 360
    max_range_m: float = 8.0
    min_range_m: float = 0.12
    noise_std_m: float = 0.01
    dropout_prob: float = 0.0  # a beam returns nothing (reported at max range)
    height_m: float = 0.17

    def validate(self) -> None:
        require_int(self.n_beams, "n_beams", 1, 10_000)
        require_positive(self.max_range_m, "max_range_m", 1000.0)
        Range(0.0, self.max_range_m, hi_open=True).check(self.min_range_m, "min_range_m")
        NOISE.check(self.noise_std_m, "noise_std_m")
        PROBABILITY.check(self.dropout_prob, "dropout_prob")
        SIZE_M.check(self.height_m, "height_m")


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry (distance; heading comes from the gyro): a per-wheel scale error drawn at reset plus
    per-step noise. Heading drift is set by world.imu.gyro_bias_std_radps."""

    wheel_scale_std: float = 0.01
    noise_std_m_per_sqrt_m: float = 0.005

    def validate(self) -> None:
        require_non_negative(self.wheel_scale_std, "wheel_scale_std", 1.0)
        NOISE.check(self.noise_std_m_per_sqrt_m, "noise_std_m_per_sqrt_m")


@dataclass(frozen=True)
class ImuConfig:
    gyro_noise_std_radps: float = 0.005
    gyro_bias_std_radps: float = 0.0005  # after the start-up calibration at standstill (TurtleBot3 does one)
    accel_noise_std_mps2: float = 0.05

    def validate(self) -> None:
        require_number_fields(self, ("gyro_noise_std_radps", "gyro_bias_std_radps", "accel_noise_std_mps2"), NOISE)


@dataclass(frozen=True)
class BoxDetectorConfig:
    """Colour-blob detector: boxes in line of sight within range and field of view."""

    range_m: float = 4.0
    fov_deg: float = 360.0
    range_noise_std_m: float = 0.02
    bearing_noise_std_rad: float = 0.01

    def validate(self) -> None:
        require_positive(self.range_m, "range_m", 1000.0)
        require_positive(self.fov_deg, "fov_deg", 360.0)
        require_number_fields(self, ("range_noise_std_m", "bearing_noise_std_rad"), NOISE)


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
        ROBOTS.check(self.n_robots, "n_robots")
        Range(0.001, 10.0).check(self.ctrl_dt_s, "ctrl_dt_s")
        require_positive(self.sim_dt_s, "sim_dt_s")  # at most ctrl_dt_s: the ratio below
        ratio = self.ctrl_dt_s / self.sim_dt_s
        require(
            abs(ratio - round(ratio)) < 1e-9 and 1 <= round(ratio) <= 10_000,
            "sim_dt_s",
            f"physics step {self.sim_dt_s} s must divide the control step ctrl_dt_s={self.ctrl_dt_s} s "
            "(at most 10000 physics steps per control step)",
        )
        EPISODE_STEPS.check(self.episode_steps, "episode_steps")
        require_non_negative(self.delivery_hold_s, "delivery_hold_s", MAX_WAIT_S)
        require_positive(self.map_cell_m, "map_cell_m")
        half = self.arena.size_m / 2
        require(self.map_cell_m <= half, "map_cell_m", "must be smaller than the arena")
        cells = math.ceil(self.arena.size_m / self.map_cell_m)
        require(cells <= MAX_MAP_CELLS_PER_SIDE, "map_cell_m",
                f"{cells} map cells across the arena; at most {MAX_MAP_CELLS_PER_SIDE}")
        require(self.n_robots * cells**2 <= MAX_MAP_CELLS_TOTAL, "map_cell_m",
                f"{self.n_robots} robots x {cells}^2 map cells exceed {MAX_MAP_CELLS_TOTAL:.0e}")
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
        require(len(self.obstacles) <= 1000, "obstacles", f"at most 1000 (got {len(self.obstacles)})")

    def steps_for(self, seconds: float) -> int:
        """Control steps of an episode `seconds` (> 0) long: at least one, at most MAX_EPISODE_STEPS."""
        steps = seconds / self.ctrl_dt_s
        if not steps <= MAX_EPISODE_STEPS:  # before round(): an infinite quotient cannot be rounded
            raise ConfigError("world.episode_steps", f"{seconds:g} s is more than {MAX_EPISODE_STEPS} control steps "
                                                     f"of {self.ctrl_dt_s:g} s")
        return max(1, round(steps))


def require_number_fields(obj: object, names: tuple[str, ...], rule: Range) -> None:
    """Each named field of `obj` obeys `rule` (the error names the field)."""
    for name in names:
        rule.check(getattr(obj, name), name)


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
    return (n_rows + 1) // 2 * n_even + n_rows // 2 * n_odd  # even rows hold n_even, odd rows n_odd


def _require_inside(rect: Rect, half: float, key: str) -> None:
    x0, x1, y0, y1 = rect.bounds
    require(
        x0 >= -half and x1 <= half and y0 >= -half and y1 <= half,
        key,
        f"rectangle x [{x0:g}, {x1:g}] y [{y0:g}, {y1:g}] lies outside the arena (+-{half:g} m)",
    )
