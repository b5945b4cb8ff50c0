"""Watch a pipeline's mode: after each planned step, whether the swarm orbits."""

from __future__ import annotations

from collections.abc import Callable

from gcs.pipeline import TrackingPipeline


def watch_orbiting(pipeline: TrackingPipeline,
                   also: Callable[[bool], None] | None = None) -> list[bool]:
    """A list that gains, after each of ``pipeline``'s planned steps, whether it orbits
    (``pipeline.orbit`` set); ``also`` is called with that value too."""
    orbiting: list[bool] = []
    plan = pipeline.plan

    def watched(*args: object, **kwargs: object) -> object:
        out = plan(*args, **kwargs)  # type: ignore[arg-type]
        orbiting.append(pipeline.orbit is not None)
        if also is not None:
            also(orbiting[-1])
        return out

    pipeline.plan = watched  # type: ignore[method-assign]
    return orbiting
