"""Checkpoints of an interrupted optimization: the state dict, atomic save, checked load.

Owns the checkpoint dict; it must not decide when to checkpoint (optimize.py does) nor
write files itself (cache.py does).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..cache import CorruptCacheError, load_state, save_state
from ..config import Config
from ..errors import InputError
from .adam import Adam

if TYPE_CHECKING:  # for the annotations only: the checkpoint reads any optimizer's state dict
    from .pyramid import PyramidAdam

#: Version of the checkpoint dict (2: a checked file, cache.py).
FORMAT = 2


def checkpoint_state(scale: int, it: int, tex: torch.Tensor, opt: Adam | PyramidAdam,
                     rng: np.random.Generator, history: list, cfg: Config) -> dict:
    """Everything :func:`sb_mitsuba.optim.optimize.optimize` needs to continue at (scale, it)."""
    return {"scale": scale, "iteration": it, "texture": tex.detach().clone(),
            "optimizer": opt.state_dict(), "rng": rng.bit_generator.state,
            "history": list(history), "config": cfg.to_dict(), "format": FORMAT}


def save_checkpoint(path: str | Path, scale: int, it: int, tex: torch.Tensor,
                    opt: Adam | PyramidAdam, rng: np.random.Generator, history: list,
                    cfg: Config) -> None:
    """Write the state at (scale, it) (:func:`checkpoint_state`) atomically as a checked file
    (:func:`sb_mitsuba.cache.save_state`)."""
    state = checkpoint_state(scale, it, tex, opt, rng, history, cfg)
    save_state(path, state)


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint; raises InputError when it is missing or corrupt."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"no checkpoint at {path}; nothing to resume")
    try:
        # weights_only=False: the file is our own (checksummed) and holds numpy RNG state.
        state = load_state(path, weights_only=False)
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise CorruptCacheError("unknown format")
    except CorruptCacheError as e:
        raise InputError(f"checkpoint {path} is corrupt ({e}); start a new run instead") from None
    return state


def check_resumable(state: dict, cfg: Config) -> None:
    """Raise InputError unless ``state`` was made with ``cfg`` (its step counts aside)."""
    saved = dict(state.get("config", {}))
    for k in ("iterations", "checkpoint_every"):
        saved.pop(k, None)
    now = {k: v for k, v in cfg.to_dict().items() if k in saved}
    diff = sorted(k for k in saved if saved[k] != now.get(k))
    if diff:
        raise InputError(f"--resume: the checkpoint was made with other parameters "
                         f"({', '.join(diff)}); resume with the same config")
