"""What passes between the world and a robot's brain: the sensor frame, the actions and the observation spec."""
