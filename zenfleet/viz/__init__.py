"""Visualisation (the only home of `import rerun`): live streams and saved recordings of a run, and figures.

This package's own import stays light (no rerun): processes import the recorders only when asked to log."""


def recorder_kwargs(save: str | None, url: str | None) -> dict | None:
    """A process's --viz-save / --viz-url flags as Recorder arguments (None: no viz)."""
    if save:
        return {"save_path": save}
    return {"url": url} if url else None
