"""The distributed fleet: the `zenfleet run` launcher and the management of its processes."""


def fleet_processes(cfg) -> int:
    """The processes of a fleet run that use a CPU: the router, the world and one per robot (the launcher and
    its fork server mostly wait)."""
    return cfg.world.n_robots + 2
