"""`python -m zenfleet.robot_agent`: compile the robot core's kernels into numba's cache (once; later loads)."""

from zenfleet.config import load_config
from zenfleet.robot_agent.brain import warm

if __name__ == "__main__":
    warm(load_config(None))  # kernel types depend on no config value: the defaults compile them all
