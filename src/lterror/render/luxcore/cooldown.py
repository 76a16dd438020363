"""Reading a session's film, and the cooldown check's measure: how far two chains' films differ."""

from __future__ import annotations

import dataclasses

import numpy as np


def film_rgb(lux, session) -> np.ndarray:
    """A session's RGB film as float32 linear radiance, in LuxCore's (bottom-up) row order."""
    film = session.GetFilm()
    raw = np.zeros((film.GetHeight(), film.GetWidth(), 3), dtype=np.float32)
    film.GetOutputFloat(lux.FilmOutputType.RGB, raw)
    return raw


def chain_divergence(lux, a, b) -> float:
    """Relative mean absolute difference of two paused sessions' RGB films.

    Used by the cooldown check: two single-thread sessions with the same seed, one at the
    requested large-step rate and one at LuxCore's cooldown rate 0.5, run the same chain (same
    random numbers, same decisions) until the cooldown ends, and different chains after it.
    """
    x, y = (film_rgb(lux, session).astype(np.float64) for session in (a, b))
    scale = 0.5 * (np.abs(x).mean() + np.abs(y).mean())
    return float(np.abs(x - y).mean() / scale) if scale > 0 else 0.0


@dataclasses.dataclass
class _CooldownCheck:
    divergence: list[float] = dataclasses.field(default_factory=list)
    burnin_seconds: float = 0.0  # the run's session, extended past the first burn-in target
    wall: float = 0.0  # the twin's
    cpu: float = 0.0
