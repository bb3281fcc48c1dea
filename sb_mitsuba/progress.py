"""Progress reports of the library: the :class:`Event` every phase sends to a callback.

Owns the event type only; it must not print or draw (the CLI owns the display).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Event:
    """A progress report: ``phase`` ("dictionary", "fragments", "contours", "scale 1/2", ...),
    ``done`` of ``total`` steps, and for optimization steps the current ``loss`` terms."""

    phase: str
    done: int
    total: int
    loss: dict[str, float] | None = None
    message: str | None = None


Callback = Callable[[Event], None]

