"""The time each algorithm needs to reach a target error, and its ratio to the fastest.

Two ways, from descriptors only:

- **per second** (METHOD.md 3.6): an unbiased algorithm whose error variance falls as 1/time has
  expected MSE ``mse / T`` after T seconds, so ``T* = mse / RMSE_target**2``, with the interval of
  ``mse`` (``mse_ci95``; reference-less, the corrected ``mse_corrected`` and its interval)
  divided by the same. This is exact only where per second holds: independent Monte Carlo.
- **from a ladder's rate** (:func:`lterror.convergence`): the total MSE fitted as
  ``MSE = C T**-alpha`` over the rungs gives ``T* = (C / RMSE_target**2) ** (1 / alpha)``; its
  interval is ``T* exp(+- t se)``, ``se`` the spread of ``log T*`` over the fit's bootstrap
  replicates (corrected, with Student's t, as alpha's interval in :mod:`lterror.convergence`). This is the honest answer for Markov
  chains, QMC and biased but consistent algorithms (within the ladder's range; outside it the
  rate is extrapolated, and the result says so).

The default target is the best algorithm's RMSE at its budget: the one with the lowest mse per
second, at its measured mean seconds per run (so that its own T* is its budget). The equal-quality
time ratio of each algorithm is ``T* / T*_best``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lterror.convergence import t975
from lterror.errors import InputError

__all__ = ["TargetTime", "time_to_target"]


@dataclass(frozen=True)
class TargetTime:
    """One algorithm's time to the target RMSE.

    Attributes
    ----------
    scene, name : str
        The descriptor's scene and name (rung 1 of a ladder: the algorithm's own).
    target_rmse : float
        RMSE_target (image units).
    seconds, seconds_ci95 : float, tuple of float or None
        T* and its 95 % interval.
    method : str
        ``"per-second"`` or ``"ladder"``.
    per_second_holds : bool
        Whether the backend's facts say independent Monte Carlo (and unbiased): nothing else known,
        True.
    ratio : float
        ``T* / T*`` of the scene's fastest algorithm (1 for it).
    notes : tuple of str
        Where the answer is weaker: the per-second rule applied where it does not hold (no
        ladder), a T* outside the ladder's range.
    """

    scene: str | None
    name: str
    target_rmse: float
    seconds: float
    seconds_ci95: tuple[float, float] | None
    method: str
    per_second_holds: bool
    ratio: float
    notes: tuple[str, ...] = ()


def _per_second(d) -> tuple[float, tuple[float, float]]:
    if d.mse_corrected is not None and d.mse_corrected_ci95 is not None:
        return float(d.mse_corrected), tuple(float(x) for x in d.mse_corrected_ci95)
    return float(d.mse), tuple(float(x) for x in d.mse_ci95)


def _reasons(d) -> list[str]:
    from lterror.report.html import per_second_reasons

    return per_second_reasons((d.study_facts or {}).get("facts") or [])


def time_to_target(descriptors: Sequence, *, target_rmse: float | None = None, rates=None,
                   resamples: int = 2000, seed: int = 0) -> list[TargetTime]:
    """T* of every algorithm of every scene among ``descriptors``.

    Parameters
    ----------
    descriptors : sequence of Descriptor or path-like
        One per algorithm and scene, and for algorithms with a budget ladder all its rungs (rung 1
        is the algorithm's row; the rungs give its rate).
    target_rmse : float, optional, keyword-only
        RMSE_target in image units; default, per scene: the best algorithm's RMSE at its budget.
    rates : ConvergenceResult, optional, keyword-only
        Fits to use; by default :func:`lterror.convergence` of the descriptors' ladders.
    resamples, seed : int, keyword-only
        For the convergence fit when ``rates`` is not given.

    Returns
    -------
    list of TargetTime
        Per scene in the order first seen, algorithms in the order given.
    """
    from lterror.convergence import convergence
    from lterror.descriptor import Descriptor, load

    if target_rmse is not None and not (math.isfinite(target_rmse) and target_rmse > 0):
        raise InputError(f"--target-rmse {target_rmse!r}: give a positive RMSE in the images' units")
    ds = [d if isinstance(d, Descriptor) else load(d) for d in descriptors]
    if not ds:
        raise InputError("no descriptors: give one per algorithm")
    if rates is None and any(d.rung is not None and d.rung.get("multiple", 1) != 1 for d in ds):
        rates = convergence(ds, resamples=resamples, seed=seed)
    fits = {(f.scene, f.algorithm): f for f in (rates.fits if rates is not None else [])}
    rows: list[TargetTime] = []
    scenes: dict = {}
    for d in ds:
        if d.rung is None or d.rung.get("multiple", 1) == 1:
            scenes.setdefault(d.scene, []).append(d)
    for scene, group in scenes.items():
        per_second = [_per_second(d) for d in group]
        if target_rmse is None:
            best = int(np.argmin([m for m, _ in per_second]))
            budget = float(group[best].time_per_sample) * float(group[best].mean_spp)
            target = math.sqrt(per_second[best][0] / budget)
        else:
            target = float(target_rmse)
        r2 = target * target
        found = []
        for d, (mse, (lo, hi)) in zip(group, per_second):
            reasons = _reasons(d)
            fit = fits.get((d.scene, (d.rung or {}).get("ladder", d.name)))
            notes = []
            if fit is not None:
                log_c, alpha = fit.mse.log_c, fit.mse.alpha
                t = math.exp((log_c - math.log(r2)) / alpha) if alpha > 0 else math.inf
                rep = fit.mse.replicates
                ci = None
                if rep is not None and alpha > 0:
                    # log T* of each bootstrap replicate; its spread as alpha's (lterror.convergence):
                    # corrected by sqrt(N / (N - 1)), times Student's t with N - 1 degrees of freedom
                    with np.errstate(divide="ignore", invalid="ignore"):
                        logs = np.where(rep[:, 1] > 0, (rep[:, 0] - math.log(r2)) / rep[:, 1], np.nan)
                    n = min(int(r["n"]) for r in fit.rungs)
                    if np.mean(~np.isfinite(logs)) <= 0.025:
                        se = float(np.nanstd(logs, ddof=1)) * math.sqrt(n / (n - 1))
                        half = t975(n - 1) * se
                        ci = (t * math.exp(-half), t * math.exp(half))
                if not min(fit.times) <= t <= max(fit.times):
                    notes.append(f"T* = {t:.3g} s lies outside the ladder's {min(fit.times):.3g}-{max(fit.times):.3g} s: "
                                 "the rate is extrapolated")
                found.append((d, t, ci, "ladder", not reasons, notes))
            else:
                if reasons:
                    notes.append("per second does not hold (" + "; ".join(reasons) + "): T* describes the runs' "
                                 "own budget only; render a budget ladder (budgets = [1, 2, 4, 8]) to measure its rate")
                found.append((d, mse / r2, (lo / r2, hi / r2), "per-second", not reasons, notes))
        fastest = min(t for _, t, *_ in found)
        for d, t, ci, method, holds, notes in found:
            rows.append(TargetTime(scene=scene, name=str((d.rung or {}).get("ladder", d.name)), target_rmse=target,
                                   seconds=float(t), seconds_ci95=ci, method=method, per_second_holds=holds,
                                   ratio=float(t / fastest) if fastest > 0 else math.nan, notes=tuple(notes)))
    return rows
