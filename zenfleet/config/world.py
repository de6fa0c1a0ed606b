"""The world's configuration schema: arena, robots, sensors, boxes (the paper's setup as defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenfleet.config.errors import MAX_WAIT_S, PROBABILITY, ConfigError, Range, require
from zenfleet.config.setting import setting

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
COORD = Range()  # a position: finite; the arena bounds it (WorldConfig)
SPEED = Range(0.0, 100.0, lo_open=True)
GAIN = Range(0.0, 1e6, lo_open=True)  # a servo's gain or saturation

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

    x_m: float = setting(doc="centre, east", rule=COORD, bound="inside the arena")
    y_m: float = setting(doc="centre, north", rule=COORD, bound="inside the arena")
    width_m: float = setting(doc="size along x", rule=SIZE_M)
    height_m: float = setting(doc="size along y", rule=SIZE_M)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max)."""
        hw, hh = self.width_m / 2, self.height_m / 2
        return (self.x_m - hw, self.x_m + hw, self.y_m - hh, self.y_m + hh)


@dataclass(frozen=True)
class ArenaConfig:
    """The square arena inside its walls."""

    size_m: float = setting(10.0, "side of the square arena, inside the walls", rule=Range(0.0, 1000.0, lo_open=True))
    wall_thickness_m: float = setting(0.1, "thickness of the four walls", rule=SIZE_M)
    wall_height_m: float = setting(0.5, "height of the walls (above the LiDAR plane)", rule=SIZE_M)
    floor_friction: float = setting(0.5, "sliding friction between boxes and the floor (robots do not touch it)",
                                    rule=FRICTION)


@dataclass(frozen=True)
class ObstacleConfig:
    """A static cylinder."""

    x_m: float = setting(doc="centre, east", rule=COORD, bound="inside the arena")
    y_m: float = setting(doc="centre, north", rule=COORD, bound="inside the arena")
    radius_m: float = setting(0.2, "cylinder radius", rule=SIZE_M)
    height_m: float = setting(0.5, "cylinder height", rule=SIZE_M)


@dataclass(frozen=True)
class GoalZoneConfig:
    """A colour-matched goal zone (visual only: boxes and robots pass through it). One box per zone."""

    colour: str = setting(doc="the colour of its box", bound=f"one of {', '.join(PALETTE)}")
    x_m: float = setting(doc="centre, east", rule=COORD, bound="inside the arena")
    y_m: float = setting(doc="centre, north", rule=COORD, bound="inside the arena")
    width_m: float = setting(1.0, "size along x", rule=SIZE_M)
    height_m: float = setting(1.0, "size along y", rule=SIZE_M)

    def validate(self) -> None:
        require(self.colour in PALETTE, "colour", f"unknown colour {self.colour!r} (known: {sorted(PALETTE)})")

    @property
    def rect(self) -> Rect:
        return Rect(self.x_m, self.y_m, self.width_m, self.height_m)


@dataclass(frozen=True)
class BoxConfig:
    """The pushable cubes. Mass and floor friction decide how hard pushing is (docs/world.md, Pushing)."""

    size_m: float = setting(0.3, "cube side", rule=SIZE_M)
    mass_kg: float = setting(1.5, "one robot moves it slowly, two faster", rule=MASS_KG)
    min_clearance_m: float = setting(0.3, "gap between boxes, and from a box to a cylinder, at reset",
                                     rule=Range(0.0, 100.0))


@dataclass(frozen=True)
class RobotConfig:
    """TurtleBot3 Burger-sized differential-drive robot, driven by velocity servos along its heading."""

    radius_m: float = setting(0.105, "body radius", rule=SIZE_M)
    height_m: float = setting(0.192, "body height", rule=SIZE_M)
    mass_kg: float = setting(1.0, "body mass", rule=MASS_KG)
    wheel_base_m: float = setting(0.16, "for the odometry model", rule=SIZE_M)
    forward_speed_mps: float = setting(0.3, "action 0 (forward)", rule=SPEED)
    reverse_speed_mps: float = setting(0.2, "action 4 (reverse)", rule=SPEED)
    turn_rate_radps: float = setting(0.8, "actions 1 and 2 (turn left, right)", rule=SPEED)
    # Proportional velocity servo (force = gain * speed error, saturating): the low-level tracking loop.
    speed_gain_n_per_mps: float = setting(40.0, "forward servo: force per speed error", rule=GAIN)
    force_limit_n: float = setting(12.0, "forward servo saturation (the stall force)", rule=GAIN)
    lateral_gain_n_per_mps: float = setting(400.0, "lateral grip: forbids sideways slip up to the tyres' grip",
                                            rule=GAIN)
    lateral_force_limit_n: float = setting(8.0, "lateral grip saturation: a harder shove slides the robot",
                                           rule=GAIN)
    turn_gain_nm_per_radps: float = setting(0.2, "yaw servo gain", rule=GAIN)
    torque_limit_nm: float = setting(0.5, "yaw servo saturation", rule=GAIN)
    contact_friction: float = setting(0.3, "robot against boxes, walls and robots", rule=FRICTION)
    start_clearance_m: float = setting(0.05, "minimum gap between robots at reset", rule=Range(0.0, 100.0))


@dataclass(frozen=True)
class LidarConfig:
    """The 2-D laser scanner: beams evenly over 360 deg, beam 0 straight ahead, counter-clockwise."""

    n_beams: int = setting(360, "beams over 360 deg", rule=Range(1, 10_000, integer=True))
    max_range_m: float = setting(8.0, "no return reads this", rule=Range(0.0, 1000.0, lo_open=True))
    min_range_m: float = setting(0.12, "closer returns read max_range_m, like the TurtleBot's LDS",
                                 bound="in [0, max_range_m)")
    noise_std_m: float = setting(0.01, "Gaussian range noise", rule=NOISE)
    dropout_prob: float = setting(0.0, "a beam returns nothing (reads max_range_m)", rule=PROBABILITY)
    height_m: float = setting(0.17, "scan plane height", rule=SIZE_M)

    def validate(self) -> None:
        Range(0.0, self.max_range_m, hi_open=True).check(self.min_range_m, "min_range_m")


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry (distance; heading comes from the gyro): a per-wheel scale error drawn at reset plus
    per-step noise. Heading drift is set by world.imu.gyro_bias_std_radps."""

    wheel_scale_std: float = setting(0.01, "per-wheel scale error (drift), drawn at reset", rule=Range(0.0, 1.0))
    noise_std_m_per_sqrt_m: float = setting(0.005, "per-step wheel noise, per sqrt(m) travelled", rule=NOISE)


@dataclass(frozen=True)
class ImuConfig:
    """Gyro (yaw rate, the heading's source) and accelerometer."""

    gyro_noise_std_radps: float = setting(0.005, "yaw-rate noise", rule=NOISE)
    gyro_bias_std_radps: float = setting(0.0005, "per-robot bias after the start-up calibration at standstill "
                                                 "(TurtleBot3 does one): the heading drift", rule=NOISE)
    accel_noise_std_mps2: float = setting(0.05, "body-frame acceleration noise", rule=NOISE)


@dataclass(frozen=True)
class BoxDetectorConfig:
    """Colour-blob detector: boxes in line of sight within range and field of view."""

    range_m: float = setting(4.0, "detection range (to the box centre)", rule=Range(0.0, 1000.0, lo_open=True))
    fov_deg: float = setting(360.0, "field of view, centred ahead (the paper names no camera)",
                             rule=Range(0.0, 360.0, lo_open=True))
    range_noise_std_m: float = setting(0.02, "Gaussian noise on a detection's range", rule=NOISE)
    bearing_noise_std_rad: float = setting(0.01, "Gaussian noise on a detection's bearing", rule=NOISE)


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
    """The arena, its bodies and sensors, and the clock: a control step of ctrl_dt_s is sim_dt_s physics steps."""

    n_robots: int = setting(10, "fleet size N (must fit the start zone)", rule=ROBOTS, unit="robots")
    ctrl_dt_s: float = setting(0.2, "control step: one sensor frame and one action per robot",
                               rule=Range(0.001, 10.0))
    sim_dt_s: float = setting(0.005, "physics step", rule=Range(0.0, lo_open=True),
                              bound="divides ctrl_dt_s, at most 10000 per control step")
    episode_steps: int = setting(1500, "control steps before truncation (1500 x 0.2 s = 300 s)", rule=EPISODE_STEPS,
                                 unit="control steps")
    delivery_hold_s: float = setting(5.0, "a box must stay in its zone this long to count as delivered",
                                     rule=Range(0.0, MAX_WAIT_S))
    map_cell_m: float = setting(0.1, "ground-truth (and every robot's map) cell size", rule=Range(0.0, lo_open=True),
                                bound=f"below half the arena; at most {MAX_MAP_CELLS_PER_SIDE} cells across")
    arena: ArenaConfig = ArenaConfig()
    start_zone: Rect = setting(Rect(0.0, -3.7, 2.0, 2.0), "robots start at random poses in it, 0.05 m apart")
    box_region: Rect = setting(Rect(0.0, 0.0, 4.0, 4.0), "boxes start at random positions in it")
    obstacles: tuple[ObstacleConfig, ...] = setting(DEFAULT_OBSTACLES, "static cylinders")
    goal_zones: tuple[GoalZoneConfig, ...] = setting(DEFAULT_GOAL_ZONES, "one per box, in its colour")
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
        ratio = self.ctrl_dt_s / self.sim_dt_s
        require(
            abs(ratio - round(ratio)) < 1e-9 and 1 <= round(ratio) <= 10_000,
            "sim_dt_s",
            f"physics step {self.sim_dt_s} s must divide the control step ctrl_dt_s={self.ctrl_dt_s} s "
            "(at most 10000 physics steps per control step)",
        )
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
