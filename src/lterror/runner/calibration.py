"""Budget calibration: the spp whose render takes an algorithm's ``target_seconds``.

An algorithm with ``target_seconds`` is calibrated once per scene, before its runs, with renders
that are not runs (their images are discarded): every worker renders at once (the concurrency of
the runs) and a measurement is the median of their times. The spp grows by doubling (by up to 16x
while far below the target) until a render takes at least the target, then the bracket is bisected
(the midpoint pulled towards the linear interpolation of the two times) until a measurement is
within 10 % of the target, or the bracket is narrower than 10 % of its spp (finer steps would
only measure timing noise); the measured spp closest to the target (in log time) wins. The result
is cached in the manifest's ``calibration`` table and reused on resume.
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from lterror.errors import RenderError
from lterror.executors import Executor, Outcome, Task
from lterror.manifest import Manifest
from lterror.runner.seeds import derive_seed

__all__ = ["calibrate", "calibration_seed"]

_CALIBRATION_TOLERANCE = 0.10
_MAX_CALIBRATION_MEASUREMENTS = 14
#: the seed layout's key of the calibration renders (:func:`calibration_seed`)
_CALIBRATION_KEY = 0x63616C69


def calibration_seed(k: int) -> int:
    """The seed of a calibration's ``k``-th render: spread over ``[0, 2**31)`` like a run's
    (:func:`lterror.runner.seeds.derive_seed` under a key of its own), so that a measurement costs
    what a run costs. The seeds used before, ``2**31 - 1 - k``, were not typical: LuxCore's
    Metropolis sampler renders seed ``2**31 - 2`` (its engine seed ``2**31 - 1``) at about twice a
    run's time, which calibrated the demo's pssmlt to 8 spp, whose runs then took 0.45 s of the
    target 0.8 s (measured four times; with these seeds 11-16 spp and runs of 0.6-0.8 s). A
    calibration image is discarded, so a run of some study with the same seed does no harm."""
    return derive_seed(_CALIBRATION_KEY, 0, k)


def _cached_calibration(man: Manifest, s, a) -> dict[str, Any] | None:
    c = man.calibration(s.name, a.name)
    if c is None or not math.isclose(c["target_seconds"], a.target_seconds):
        return None
    return {"scene": s.name, "algorithm": a.name, "target_seconds": a.target_seconds, "spp": c["spp"],
            "seconds": c["seconds"], "measurements": c["measurements"], "cached": True}


def calibrate(ex: Executor, job: str, target: float, *, label: str = "",
              tolerance: float = _CALIBRATION_TOLERANCE) -> dict[str, Any]:
    """Find the spp whose render takes about ``target`` seconds (see the module docstring).

    Returns a dict with ``spp``, ``seconds`` (its measured time), ``measurements`` (list of
    ``{"spp", "seconds", "all"}``) and ``version``.
    """
    measurements: list[dict[str, Any]] = []
    version = None

    def measure(spp: int) -> tuple[int, float]:
        """Render at ``spp`` on every worker; the budget really rendered and its median time.

        A backend may render more than asked (a sampler's minimum, structured samplers rounding
        up): the search goes on from what was rendered, not from what was asked.
        """
        nonlocal version
        seed = calibration_seed(len(measurements))  # not a run: its image is discarded
        outs: list[Outcome] = ex.broadcast(Task(job=job, seed=seed, spp=spp, out=None))
        bad = [o for o in outs if not o.ok]
        if bad:
            raise RenderError(f"calibration of {label} failed at {spp} spp: {bad[0].error}")
        times = [float(o.seconds) for o in outs]
        version = outs[0].version
        rendered = max([spp] + [int(o.spp) for o in outs if o.spp is not None])
        t = statistics.median(times)
        measurements.append({"spp": rendered, "seconds": t, "all": times})
        return rendered, t

    def close_enough(t: float) -> bool:
        return abs(t - target) <= tolerance * target

    spp, t = measure(1)
    lo: tuple[int, float] | None = None
    while t < target and not close_enough(t) and len(measurements) < _MAX_CALIBRATION_MEASUREMENTS:
        lo = (spp, t)
        ratio = target / max(t, 1e-6)
        factor = 2 if ratio < 4 else min(16, 2 ** int(math.log2(ratio) - 1))  # coarse while far below
        spp, t = measure(spp * factor)
    hi = (spp, t)
    if lo is not None and not close_enough(t):
        # stop once the bracket is narrower than the tolerance: the target's time lies between its
        # ends, so one of them is close enough, and finer steps would measure the machine's timing
        # noise (on a loaded machine that kept measurements outside 10 % for 12 renders)
        while (hi[0] - lo[0] > max(1.0, lo[0] * tolerance)
               and len(measurements) < _MAX_CALIBRATION_MEASUREMENTS):
            span = hi[0] - lo[0]
            guess = lo[0] + (target - lo[1]) / max(hi[1] - lo[1], 1e-9) * span
            mid = int(round(min(max(guess, lo[0] + span / 4), hi[0] - span / 4)))
            mid = min(max(mid, lo[0] + 1), hi[0] - 1)
            mid, tm = measure(mid)
            if close_enough(tm) or mid >= hi[0]:
                break
            if tm < target:
                lo = (mid, tm)
            else:
                hi = (mid, tm)
    best = min(measurements, key=lambda m: abs(math.log(max(m["seconds"], 1e-9) / target)))
    return {"spp": int(best["spp"]), "seconds": float(best["seconds"]), "measurements": measurements,
            "version": version}
