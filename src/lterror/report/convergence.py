"""Figures and the report section of budget ladders (:func:`lterror.convergence`).

- :func:`rungs_figure`: the time-normalised ESE means of all rungs of a ladder on shared axes, one
  colour ramp from the shortest to the longest budget (the style of Celarek et al. 2019, figure
  6): where a longer rung's curve lies above a shorter one's, that frequency range converges
  slower than 1/T (METHOD.md section 4).
- :func:`rate_figure`: the fitted exponent alpha per frequency bin with its 95 % bootstrap band,
  the band fits (low, mid, high thirds) as horizontal segments, and the line alpha = 1.
- :func:`convergence_context`: a report section's time to target (every algorithm) and, per ladder,
  the two figures, the rungs and a verdict per band, for templates/convergence.html.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from lterror.report._style import plain, plt, style

__all__ = ["rungs_figure", "rate_figure", "convergence_context", "convergence_figures", "ladders"]


def ladders(descriptors: Sequence) -> list[str]:
    """The algorithms of a section with a ladder of two rungs or more, in order of first rung."""
    seen: dict[str, set] = {}
    for d in descriptors:
        if getattr(d, "rung", None):
            seen.setdefault(d.rung["ladder"], set()).add(d.rung["multiple"])
    return [name for name, multiples in seen.items() if len(multiples) >= 2]


def rungs_figure(fit, *, width: float = 5.0, height: float = 3.4):
    """The time-normalised ESE mean of every rung of ``fit`` (a :class:`~lterror.convergence.LadderFit`),
    light to dark as the budget grows; the mean line of rung ``i`` has gid ``rung-mean-i``."""
    ramp = plt.get_cmap("viridis")
    with style():
        fig, ax = plt.subplots(figsize=(width, height), layout="constrained")
        k = len(fit.rungs)
        for i, (r, curve) in enumerate(zip(fit.rungs, fit.ese_means)):
            color = ramp(0.85 - 0.75 * i / max(k - 1, 1))
            ax.plot(fit.frequency[1:], np.asarray(curve)[1:], color=color, linewidth=1.4, gid=f"rung-mean-{i}",
                    label=f"{r['multiple']}x: {r['spp']:.4g} spp, {r['seconds']:.3g} s/run")
        ax.set_yscale("log")
        ax.set_xlabel("frequency (cycles per pixel)")
        ax.set_ylabel("error power (time-normalised)")
        ax.grid(True, which="major", color="0.9", linewidth=0.6)
        ax.set_axisbelow(True)
        legend = ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), frameon=False, borderaxespad=0.0,
                           title=f"{plain(fit.algorithm)}: ensemble means of the rungs (N = "
                                 f"{', '.join(str(r['n']) for r in fit.rungs)});\ncurves on top of each other: "
                                 "1/T; a longer rung above: slower", alignment="left")
        legend.get_title().set_fontsize(7.5)
    return fig


def rate_figure(fit, *, width: float = 5.0, height: float = 3.0):
    """alpha per frequency bin with its 95 % band (gid ``rate-bins``, ``rate-band``), the three
    band fits (``rate-low``, ...) and the line alpha = 1 (``rate-one``)."""
    alpha, lo, hi = (np.asarray(x, dtype=float) for x in fit.per_bin)
    f = np.asarray(fit.frequency, dtype=float)
    with style():
        fig, ax = plt.subplots(figsize=(width, height), layout="constrained")
        ok = np.isfinite(lo) & np.isfinite(hi)
        ax.fill_between(f, np.where(ok, lo, np.nan), np.where(ok, hi, np.nan), color="#0072B2", alpha=0.2,
                        linewidth=0, gid="rate-band", label="95 % interval per bin")
        ax.plot(f, alpha, color="#0072B2", linewidth=1.4, gid="rate-bins", label="alpha per bin")
        ax.axhline(1.0, color="0.3", linestyle="--", linewidth=0.9, gid="rate-one", label="alpha = 1 (1/T)")
        for band, (start, stop) in fit.band_bins.items():
            b = fit.bands[band]
            x0, x1 = f[start], f[min(stop, len(f)) - 1]
            ax.plot([x0, x1], [b.alpha, b.alpha], color="#D55E00", linewidth=2.2, gid=f"rate-{band}",
                    label="band fits (low, mid, high)" if band == "low" else None)
            if b.alpha_ci95 is not None:
                ax.fill_between([x0, x1], [b.alpha_ci95[0]] * 2, [b.alpha_ci95[1]] * 2, color="#D55E00",
                                alpha=0.15, linewidth=0)
        ax.set_xlabel("frequency (cycles per pixel)")
        ax.set_ylabel("alpha (error power ~ T^-alpha)")
        ax.grid(True, which="major", color="0.9", linewidth=0.6)
        ax.set_axisbelow(True)
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), frameon=False, borderaxespad=0.0, ncols=2,
                  fontsize=7.5)
    return fig


def convergence_figures(descriptors: Sequence, folder: str) -> dict[str, tuple[str, tuple[str, ...]]]:
    """The figure files of a section's ladders (key -> base path, formats), for the report's plan."""
    from lterror.naming import slugify

    figs = {}
    for i, name in enumerate(ladders(descriptors)):
        figs[f"ladder-rungs-{i}"] = (f"{folder}/ladder-{i:02d}-{slugify(name)}-rungs", (".svg", ".png"))
        figs[f"ladder-rate-{i}"] = (f"{folder}/ladder-{i:02d}-{slugify(name)}-rate", (".svg", ".png"))
    return figs


def convergence_context(descriptors: Sequence, save: Callable, figure: Callable) -> dict:
    """A section's time to target and ladders (templates/convergence.html).

    ``targets``: per algorithm (rung 1 of a ladder) T* to the scene's best RMSE at its budget, its
    interval, method and the equal-quality time ratio (:func:`lterror.target.time_to_target`);
    ``ladders``: per ladder its rungs, verdicts, notes and two figures. ``save(fig, key)`` writes
    a figure under a key of :func:`convergence_figures` and returns its paths; ``figure(path, alt,
    extra)`` makes the template's figure record.
    """
    from lterror.convergence import convergence
    from lterror.errors import LterrorError, warn
    from lterror.target import time_to_target

    names = ladders(descriptors)
    result = None
    out: dict = {"ladders": [], "targets": [], "target_rmse": None}
    if names:
        try:
            result = convergence([d for d in descriptors if getattr(d, "rung", None)])
        except LterrorError as exc:
            warn(f"the convergence of {', '.join(names)} is not shown in the report ({exc})")
            out["ladders"] = [{"name": n, "not_shown": str(exc)} for n in names]
            names = []
    try:
        targets = time_to_target(descriptors, rates=result)
    except LterrorError as exc:
        warn(f"the time to target is not shown in the report ({exc})")
        targets = []
    out["targets"] = [{"name": t.name, "seconds": f"{t.seconds:.3g}", "method": t.method,
                       "ci": None if t.seconds_ci95 is None else [f"{x:.3g}" for x in t.seconds_ci95],
                       "ratio": f"{t.ratio:.3g}", "notes": list(t.notes)} for t in targets]
    out["target_rmse"] = f"{targets[0].target_rmse:.4g}" if targets else None
    for i, name in enumerate(names):
        fit = next(f for f in result.fits if f.algorithm == name)
        rungs = save(rungs_figure(fit), f"ladder-rungs-{i}")
        rate = save(rate_figure(fit), f"ladder-rate-{i}")
        out["ladders"].append({
            "name": name, "not_shown": None, "time": fit.time, "with_reference": fit.with_reference,
            "rungs": [{"multiple": r["multiple"], "n": r["n"], "spp": f"{r['spp']:.4g}",
                       "seconds": f"{r['seconds']:.3g}"} for r in fit.rungs],
            "verdicts": fit.verdicts(), "notes": list(fit.notes),
            "rungs_figure": figure(rungs[0], f"ESE means of the rungs of {name}", rungs[1:]),
            "rate_figure": figure(rate[0], f"convergence rate per frequency of {name}", rate[1:])})
    return out
