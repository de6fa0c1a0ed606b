"""The distributed fleet: the `zenfleet run` launcher and the management of its processes."""
