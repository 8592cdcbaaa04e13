"""The protocol every integrator follows, so ``RenderSession.render(integrator=...)`` is
the one render loop (sync, passes into a film, checkpoints, the result)."""

from __future__ import annotations

from typing import Protocol


class Integrator(Protocol):
    """One sample pass at a time into a film, from the session's prepared arrays."""

    name: str  # recorded in the result's stats and in checkpoints
    resumable: bool  # a pass does not depend on the total pass count: films can be continued

    def settings(self) -> dict:
        """What the images depend on besides the session's options (JSON-able): checked
        when a checkpoint is continued and reported in the result's stats."""

    def checkpoint_defaults(self) -> dict:
        """Values of ``settings`` entries that older checkpoints did not record."""

    def render_pass(self, prepared, camera_model, film, sample_index, options, stats) -> None:
        """Trace and shade pass ``sample_index`` for every pixel, adding into ``film``."""

    def summary(self, stats) -> dict:
        """Integrator-specific entries of the result's stats."""
