"""Fault injection: packet loss, link faults and robot dropout, scheduled or live."""
