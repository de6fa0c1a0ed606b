"""Rewrite configs/default.toml from the embedded defaults, with section comments (run after schema changes)."""

from __future__ import annotations

from pathlib import Path

from zenfleet.config import Config, config_to_dict, dumps_toml

HEADER = """\
# zenfleet default configuration: the paper's setup (docs/configuration.md).
# This file equals the embedded defaults (a test checks it; scripts/write_default_config.py rewrites it).
# Copy it to make a preset, or override single keys: `zenfleet sim --set world.n_robots=20`.
# Units are in the key names. Arena frame: origin at the centre, x east, y north, yaw counter-clockwise.
"""

COMMENTS = {
    "[world]": "Control step 0.2 s (1500 steps = 300 s); the physics step must divide it.",
    "[world.start_zone]": "Robots start at random non-overlapping poses in this 2 m x 2 m zone (yaw uniform).",
    "[world.box_region]": "Boxes start at random positions in the central 4 m x 4 m region, clear of obstacles.",
    "[world.box]": "One robot pushes a box at ~0.11 m/s, two at ~0.20 m/s (docs/world.md, Pushing).",
    "[world.robot]": "TurtleBot3 Burger size; proportional velocity servos along the heading (docs/world.md, "
                     "Robot model).",
    "[world.odometry]": "Distance from the wheels; heading from the gyro (its bias is the heading drift).",
    "[[world.obstacles]]": "Four static cylinders, mirror-symmetric, clear of start zone, box region and goals.",
    "[[world.goal_zones]]": "One colour-matched goal zone per box, near the corners (visual only).",
    "[topology]": "fc | ring | sw | sw4 | mh | custom (path: .npy/.csv matrix or .edges list).",
    "[comm]": "One message per robot per control step to its neighbours, within the byte budget.",
    "[mapping]": "Each robot's log-odds occupancy map, and what of it is worth sending.",
    "[policy]": "baseline | wander | random | network (path: a checkpoint; empty: fresh weights of `hidden`).",
    "[fleet]": "zenfleet run: lockstep (deterministic) or realtime (paced at rtf); timeouts of the protocol.",
    "[faults]": "Receiver-side link faults, pre-run dropout; [[faults.links]] and [[faults.schedule]] "
                "(docs/faults.md).",
    "[viz]": "Rerun: none | save | spawn | connect (url) | serve; logging rates; PNG figures after the run.",
    "[train]": "zenfleet train: PPO with a centralised critic; the paper's hyperparameters (docs/training.md).",
    "[score]": "score = transport * w_trans + map_accuracy_pct * w_map - energy_j * w_energy (paper 4.8).",
}


def main() -> None:
    out, seen = [], set()
    for line in dumps_toml(config_to_dict(Config())).splitlines():
        key = line.strip()
        if key in COMMENTS and key not in seen:
            seen.add(key)
            out.append(f"# {COMMENTS[key]}")
        out.append(line)
    path = Path(__file__).resolve().parents[1] / "configs" / "default.toml"
    path.write_text(HEADER + "\n" + "\n".join(out) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
