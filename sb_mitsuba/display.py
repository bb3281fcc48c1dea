"""The command line's display of the library's progress events: tqdm bars (:class:`Bars`) or
one JSON object per line (:class:`JsonProgress`, for programs such as the Blender add-on).

Owns the display only; the CLI (cli.py) decides which and when.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from tqdm import tqdm

from .progress import Event


class Bars:
    """One tqdm bar per phase, created when its first event arrives."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.bars: dict[str, Any] = {}

    def __call__(self, ev: Event) -> None:
        if ev.message:
            tqdm.write(f"note: {ev.message}")
        if not self.enabled:
            return
        bar = self.bars.get(ev.phase)
        if bar is None:
            bar = tqdm(total=ev.total, desc=f"{ev.phase:>16}", leave=True, dynamic_ncols=True,
                       file=sys.stderr)
            self.bars[ev.phase] = bar
        bar.n = ev.done
        if ev.loss:
            bar.set_postfix({k: f"{v:.4g}" for k, v in ev.loss.items() if k != "tv"},
                            refresh=False)
        bar.refresh()
        if ev.done >= ev.total:
            bar.close()

    def close(self) -> None:
        for b in self.bars.values():
            b.close()


class JsonProgress:
    """``--progress json``: one JSON object per line on stdout, flushed, nothing else on stdout.

    Updates: ``{"phase": str, "step": int, "total": int, "seconds_left": float | null,
    "elapsed": float}`` (``seconds_left`` of the current phase, from its rate so far; null before
    its second step), plus ``"loss"`` on optimization steps and ``"message"`` for a notice.
    Phases come in the library's order (``fragments``, ``contours``, ``dictionary``, ``scale``
    per scale) and then ``outputs``. The last line is ``{"status": "done" | "interrupted",
    "out": DIR, "texture": PNG, "glb": GLB | null, "checkpoint": PT | null, "seconds": float}``.
    Errors keep their ``error: ...`` line on stderr and exit status 2.
    """

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()
        self.phase_start: dict[str, tuple[float, int]] = {}

    def emit(self, obj: dict[str, Any]) -> None:
        self.stream.write(json.dumps(obj) + "\n")
        self.stream.flush()

    def __call__(self, ev: Event) -> None:
        now = time.perf_counter()
        t_start, s_start = self.phase_start.setdefault(ev.phase, (now, ev.done))
        rate_steps = ev.done - s_start
        left = ((now - t_start) / rate_steps * (ev.total - ev.done)) if rate_steps > 0 else None
        line: dict[str, Any] = {"phase": ev.phase, "step": ev.done, "total": ev.total,
                                "seconds_left": None if left is None else round(left, 2),
                                "elapsed": round(now - self.t0, 2)}
        if ev.loss:
            line["loss"] = {k: float(v) for k, v in ev.loss.items()}
        if ev.message:
            line["message"] = ev.message
        self.emit(line)

    def close(self) -> None:
        pass
