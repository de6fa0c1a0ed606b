"""The policy network (torch, for training), its checkpoints, and a numpy runtime for robot processes."""
