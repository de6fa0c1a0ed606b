"""The robot's brain, transport-free: controllers and (later) maps, observations and policies."""
