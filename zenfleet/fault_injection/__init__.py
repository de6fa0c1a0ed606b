"""Fault injection for both transports: link faults in the receive path, robot faults, schedules, live control."""
