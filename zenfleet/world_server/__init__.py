"""The world server: MuJoCo physics of the arena, sensors and task rules (the only home of `import mujoco`).

Import `zenfleet.world_server.world` for the World; this package's own import stays light so that pure
helpers (ground truth, sensors, delivery) are usable without loading MuJoCo."""
