"""Visualisation (the only home of `import rerun`): live streams and saved recordings of a run."""
