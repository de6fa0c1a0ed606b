"""Zenoh transport (the only home of `import zenoh`): router, sessions, ACLs and wire messages."""
