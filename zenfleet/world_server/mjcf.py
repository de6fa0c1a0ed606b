"""MJCF of the arena generated from the world config, so the model can never drift from the config."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from zenfleet.config.schema import PALETTE, WorldConfig

# Geom groups: rays see GROUP_SOLID only; GROUP_FLOOR and GROUP_MARKER are excluded from sensing.
GROUP_SOLID = 0
GROUP_FLOOR = 2
GROUP_MARKER = 3
GROUP_CONTACT = 4  # collision proxies: neither sensed nor drawn
# Contact bits: every solid touches every solid; the floor touches only boxes, through explicit pairs.
SOLID_BIT = 2


def robot_name(i: int) -> str:
    return f"robot_{i}"


def box_name(colour: str) -> str:
    return f"box_{colour}"


def obstacle_name(j: int) -> str:
    return f"obstacle_{j}"


WALL_NAMES = ("wall_north", "wall_south", "wall_east", "wall_west")


def _f(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _rgba(colour: str, alpha: float = 1.0) -> str:
    return _f(*PALETTE[colour], alpha)


def build_mjcf(cfg: WorldConfig) -> str:
    """The MJCF document (a string) for `cfg`: walls, cylinders, goal zones, boxes and N planar robots."""
    root = ET.Element("mujoco", model="zenfleet_arena")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    # The implicit integrator treats the servos' velocity feedback implicitly (stable at stiff gains and
    # 5-10 ms steps). implicitfast was measured 15 % cheaper but made acceleration depend on the heading
    # (a robot at yaw 1 rad covered 11 % less in its first step than one at yaw 0); implicit is isotropic.
    # Elliptic friction cones for the same reason (a pyramidal cone's friction depends on the direction a box
    # slides in); with the Newton solver they were also 9 % cheaper here (bench/world_step.py).
    ET.SubElement(root, "option", timestep=repr(cfg.sim_dt_s), integrator="implicit", cone="elliptic")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
        rgb1="0.82 0.82 0.80", rgb2="0.74 0.74 0.72",
    )
    ET.SubElement(asset, "material", name="floor", texture="grid", texrepeat="10 10")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="sun", pos="0 0 8", dir="0 0 -1", directional="true")
    _add_static(world, cfg)
    for zone in cfg.goal_zones:
        ET.SubElement(
            world, "geom", name=f"goal_{zone.colour}", type="box", pos=_f(zone.x_m, zone.y_m, 0.001),
            size=_f(zone.width_m / 2, zone.height_m / 2, 0.001), rgba=_rgba(zone.colour, 0.35),
            contype="0", conaffinity="0", group=str(GROUP_MARKER),
        )
    for i in range(cfg.n_robots):
        _add_robot(world, cfg, i)
    for zone in cfg.goal_zones:
        _add_box(world, cfg, zone.colour)

    contact = ET.SubElement(root, "contact")
    mu = cfg.arena.floor_friction
    for zone in cfg.goal_zones:
        ET.SubElement(
            contact, "pair", geom1="floor", geom2=box_name(zone.colour), condim="3",
            friction=_f(mu, mu, 0.005, 0.0001, 0.0001),
        )

    actuator = ET.SubElement(root, "actuator")
    r = cfg.robot
    for i in range(cfg.n_robots):
        name = robot_name(i)
        # Force along the heading (site x axis) and across it (site y axis): a differential drive's
        # forward servo and its tyres' lateral grip. The lateral servo's setpoint is always 0.
        ET.SubElement(
            actuator, "velocity", name=f"{name}_drive", site=f"{name}_base", gear="1 0 0 0 0 0",
            kv=repr(r.speed_gain_n_per_mps), forcerange=_f(-r.force_limit_n, r.force_limit_n),
        )
        ET.SubElement(
            actuator, "velocity", name=f"{name}_grip", site=f"{name}_base", gear="0 1 0 0 0 0",
            kv=repr(r.lateral_gain_n_per_mps), forcerange=_f(-r.lateral_force_limit_n, r.lateral_force_limit_n),
        )
        ET.SubElement(
            actuator, "velocity", name=f"{name}_turn", joint=f"{name}_yaw",
            kv=repr(r.turn_gain_nm_per_radps), forcerange=_f(-r.torque_limit_nm, r.torque_limit_nm),
        )
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def _add_static(world: ET.Element, cfg: WorldConfig) -> None:
    half, t, h = cfg.arena.size_m / 2, cfg.arena.wall_thickness_m, cfg.arena.wall_height_m
    ET.SubElement(
        world, "geom", name="floor", type="plane", size=_f(half + t, half + t, 0.1), material="floor",
        contype="0", conaffinity="0", group=str(GROUP_FLOOR),
    )
    walls = {
        "wall_north": ((0.0, half + t / 2), (half + t, t / 2)),
        "wall_south": ((0.0, -half - t / 2), (half + t, t / 2)),
        "wall_east": ((half + t / 2, 0.0), (t / 2, half + t)),
        "wall_west": ((-half - t / 2, 0.0), (t / 2, half + t)),
    }
    for name in WALL_NAMES:
        (x, y), (sx, sy) = walls[name]
        ET.SubElement(
            world, "geom", name=name, type="box", pos=_f(x, y, h / 2), size=_f(sx, sy, h / 2),
            rgba="0.45 0.45 0.50 1", contype=str(SOLID_BIT), conaffinity=str(SOLID_BIT), group=str(GROUP_SOLID),
            friction=_f(cfg.robot.contact_friction, 0.005, 0.0001),
        )
    for j, ob in enumerate(cfg.obstacles):
        ET.SubElement(
            world, "geom", name=obstacle_name(j), type="cylinder", pos=_f(ob.x_m, ob.y_m, ob.height_m / 2),
            size=_f(ob.radius_m, ob.height_m / 2), rgba="0.35 0.30 0.28 1", contype=str(SOLID_BIT),
            conaffinity=str(SOLID_BIT), group=str(GROUP_SOLID), friction=_f(cfg.robot.contact_friction, 0.005, 0.0001),
        )


def _add_robot(world: ET.Element, cfg: WorldConfig, i: int) -> None:
    r = cfg.robot
    name = robot_name(i)
    # Planar body: slide x, slide y (world axes, since the hinge comes last) and yaw. It floats a hair above
    # the floor, so no floor friction: the servos and the lateral grip are the drive train.
    body = ET.SubElement(world, "body", name=name, pos=_f(0, 0, r.height_m / 2 + 0.001))
    ET.SubElement(body, "joint", name=f"{name}_x", type="slide", axis="1 0 0")
    ET.SubElement(body, "joint", name=f"{name}_y", type="slide", axis="0 1 0")
    ET.SubElement(body, "joint", name=f"{name}_yaw", type="hinge", axis="0 0 1")
    # The chassis as the LiDAR and the viewer see it (and its mass); it touches nothing itself. Contacts go
    # through a sphere of the same radius at mid-height: everything a robot meets has vertical sides reaching
    # above and below that sphere, so in the plane the contacts are the chassis's, and sphere contacts are
    # closed-form where a cylinder's need the iterative convex solver (about a quarter of the physics time).
    ET.SubElement(
        body, "geom", name=f"{name}_chassis", type="cylinder", size=_f(r.radius_m, r.height_m / 2),
        mass=repr(r.mass_kg), rgba="0.20 0.22 0.25 1", contype="0", conaffinity="0", group=str(GROUP_SOLID),
    )
    ET.SubElement(
        body, "geom", name=f"{name}_contact", type="sphere", size=_f(r.radius_m), mass="0",
        contype=str(SOLID_BIT), conaffinity=str(SOLID_BIT), group=str(GROUP_CONTACT),
        friction=_f(r.contact_friction, 0.005, 0.0001),
    )
    ET.SubElement(
        body, "geom", name=f"{name}_heading", type="box", pos=_f(r.radius_m * 0.6, 0, r.height_m / 2),
        size=_f(r.radius_m * 0.35, 0.015, 0.004), mass="0", rgba="0.95 0.95 0.95 1",
        contype="0", conaffinity="0", group=str(GROUP_MARKER),
    )
    ET.SubElement(body, "site", name=f"{name}_base", pos="0 0 0", size="0.01")


def _add_box(world: ET.Element, cfg: WorldConfig, colour: str) -> None:
    s = cfg.box.size_m / 2
    body = ET.SubElement(world, "body", name=box_name(colour), pos=_f(0, 0, s))
    ET.SubElement(body, "freejoint", name=f"{box_name(colour)}_free")
    ET.SubElement(
        body, "geom", name=box_name(colour), type="box", size=_f(s, s, s), mass=repr(cfg.box.mass_kg),
        rgba=_rgba(colour), contype=str(SOLID_BIT), conaffinity=str(SOLID_BIT), group=str(GROUP_SOLID),
        friction=_f(cfg.robot.contact_friction, 0.005, 0.0001),
    )
