"""The keys of a LuxCore ``[[algorithm]]`` table, declared once, their checks (:func:`settings`),
the algorithm's facts, and the depth and seed LuxCore is given."""

from __future__ import annotations

from typing import Any

from lterror.errors import RenderError
from lterror.render.base import Option, OptionError

ENGINES = {"path": "PATHCPU", "bdpt": "BIDIRCPU", "vcm": "BIDIRVMCPU", "lighttracer": "LIGHTCPU"}
INTEGRATORS = tuple(ENGINES)
SAMPLERS = ("random", "sobol", "metropolis")
#: below this budget LuxCore's metropolis sampler is mis-normalised (0.88 of the reference at 2 spp)
METROPOLIS_MIN_SPP = 4
#: LuxCore keeps the large-step rate at 0.5 for at least 500 k large steps (about 1 M samples)
METROPOLIS_COOLDOWN_SAMPLES = 1_000_000
#: LuxCore tests its luminance estimate every 250 k cooldown large steps, about 500 k samples
COOLDOWN_CHECK_STEP = 500_000
#: default (minimum) burn-in; with the cooldown check it grows by COOLDOWN_CHECK_STEP until the
#: cooldown is seen to be over. LuxCore's k-th test falls near k * 500 k samples (+- 1.4 k * sqrt(k):
#: large steps are a coin flip), so ours come 50 k samples after each of its tests
DEFAULT_BURNIN_SAMPLES = 1_050_000
#: the check gives up here (the cooldown's 1 % criterion can take long on heavy-tailed scenes)
DEFAULT_BURNIN_MAX_SAMPLES = 16_000_000
#: relative mean absolute difference of the two chains' films above which they have diverged:
#: while they are one chain the films differ by the pause overshoot only (1e-7 to 2e-5 measured),
#: 50 k samples after the cooldown's end by 7e-3 to 2e-2 (cornell, 32x32, at 1-1.5 M samples)
DIVERGED = 1e-3
#: LuxCore's renderengine.seed is an unsigned 32-bit integer clamped to >= 1
SEED_SPACE = 2**32 - 1
#: LuxCore's depth for max_depth = -1 (unlimited): long enough that nothing measurable is cut
UNLIMITED_DEPTH = 1024

#: every key of a luxcore [[algorithm]] table, declared once (LuxCoreBackend.options)
OPTIONS: tuple[Option, ...] = (
    Option("integrator", "choice", "path", "path (PATHCPU), bdpt (BIDIRCPU), vcm (BIDIRVMCPU: vertex connection "
           "and merging, biased but consistent), lighttracer (LIGHTCPU)", choices=INTEGRATORS),
    Option("sampler", "choice", "random", "random, sobol (low discrepancy) or metropolis (PSSMLT)", choices=SAMPLERS),
    Option("max_depth", "integer", None, "longest path, in Mitsuba's segments", minimum=2, also=(-1,),
           default_doc="the scene's"),
    Option("spp", "integer", None, "samples per pixel (or target_seconds)", minimum=1),
    Option("rr_depth", "integer", 3, "LuxCore's Russian-roulette start depth", minimum=1, applies="integrator = path"),
    # LuxCore's own defaults, except the burn-in, which is lterror's
    Option("large_step_rate", "number", 0.4, "PSSMLT's large-mutation probability", minimum=0, maximum=1,
           applies="sampler = metropolis"),
    Option("max_consecutive_reject", "integer", 512, "rejections before a forced accept", minimum=1,
           applies="sampler = metropolis"),
    Option("image_mutation_rate", "number", 0.1, "image-space mutation size", minimum=0, maximum=1,
           applies="sampler = metropolis"),
    Option("burnin_samples", "integer", DEFAULT_BURNIN_SAMPLES, "samples rendered and discarded before each run "
           f"(at least {METROPOLIS_COOLDOWN_SAMPLES:_} unless large_step_rate = 0.5)".replace("_", " "), minimum=0,
           hint="samples, not spp", applies="sampler = metropolis"),
    Option("burnin_in_seconds", "boolean", True, "whether a run's seconds include its burn-in",
           applies="sampler = metropolis"),
    Option("cooldown_check", "boolean", True, "extend the burn-in until a same-seed twin chain shows LuxCore's "
           "cooldown is over (needs threads = 1)", applies="sampler = metropolis"),
    Option("burnin_max_samples", "integer", DEFAULT_BURNIN_MAX_SAMPLES, "where the cooldown check gives up "
           "(>= burnin_samples)", minimum=0, applies="sampler = metropolis"),
    Option("start_radius", "number", 0.003, "bidirvm.startradius.scale", minimum=0, open=True,
           hint="a fraction of the scene's size", applies="integrator = vcm"),
    Option("alpha", "number", 0.95, "radius reduction per pass", minimum=0, maximum=1, open=True,
           applies="integrator = vcm"),
    Option("light_paths", "integer", 16384, "light paths per pass", minimum=1, applies="integrator = vcm"),
)
_BY_KEY = {o.key: o for o in OPTIONS}
METROPOLIS_KEYS = tuple(o.key for o in OPTIONS if o.applies == "sampler = metropolis")
VCM_KEYS = tuple(o.key for o in OPTIONS if o.applies == "integrator = vcm")
#: the defaults of the options that have one (integrator and sampler aside)
DEFAULTS: dict[str, Any] = {o.key: o.default for o in OPTIONS
                            if o.default is not None and o.key not in ("integrator", "sampler")}
#: samplers by kind (LuxCoreBackend.facts); vcm's vertex merging is biased but consistent
SAMPLER_KIND = {"random": "independent", "sobol": "qmc", "metropolis": "markov_chain"}
CONSISTENT_BIASED = {"path": False, "bdpt": False, "vcm": True, "lighttracer": False}


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check(key: str, value: Any, why: str = "") -> Any:
    return _BY_KEY[key].check(value, "luxcore", why)


def settings(algorithm: dict[str, Any]) -> dict[str, Any]:
    """The full, validated LuxCore settings of an ``[[algorithm]]`` table, defaults filled in.

    Only keys that apply to the chosen integrator and sampler appear; this dict is what every
    :class:`RenderResult` carries in ``extra`` (and the runner records in the manifest).
    Raises :class:`OptionError` naming the key.
    """
    integrator = _check("integrator", algorithm.get("integrator", "path"))
    sampler = _check("sampler", algorithm.get("sampler", "random"))
    if integrator == "vcm" and sampler == "metropolis":
        raise OptionError("integrator", "integrator = 'vcm' with sampler = 'metropolis' is refused for the luxcore "
                          "renderer: LuxCore's BIDIRVMCPU renders 24-40 % too bright with it; allowed samplers for "
                          "vcm: random, sobol")
    out: dict[str, Any] = {"engine": ENGINES[integrator], "integrator": integrator, "sampler": sampler}
    for key in METROPOLIS_KEYS:
        if key in algorithm and sampler != "metropolis":
            raise OptionError(key, f"{key} applies to sampler = 'metropolis' only (this algorithm has sampler = "
                                   f"{sampler!r}); remove it or use the metropolis sampler")
    for key in VCM_KEYS:
        if key in algorithm and integrator != "vcm":
            raise OptionError(key, f"{key} applies to integrator = 'vcm' only (this algorithm has integrator = "
                                   f"{integrator!r}); remove it or use vcm")
    if "rr_depth" in algorithm and integrator != "path":
        raise OptionError("rr_depth", f"rr_depth applies to integrator = 'path' only: for {integrator!r} LuxCore's "
                          "Russian roulette is biased, so lterror switches it off; remove rr_depth")

    depth = algorithm.get("max_depth")
    if depth is not None:
        _check("max_depth", depth, "LuxCore cannot render emitters-only paths: its depth 1 is direct lighting, "
               "like max_depth = 2")
    if depth == -1 and integrator != "path":
        raise OptionError("max_depth", f"max_depth = {depth!r} is not allowed for the luxcore renderer ({integrator} "
                          "runs without Russian roulette, so its paths need a finite depth); allowed values: an "
                          "integer >= 2")
    out["max_depth"] = depth
    spp = algorithm.get("spp")
    if spp is not None:
        _check("spp", spp)

    if integrator == "path":
        out["rr_depth"] = _check("rr_depth", algorithm.get("rr_depth", DEFAULTS["rr_depth"]))

    if sampler == "metropolis":
        if spp is not None and spp < METROPOLIS_MIN_SPP:
            raise OptionError("spp", f"spp = {spp!r} is not allowed for the luxcore renderer (LuxCore's metropolis "
                              f"sampler is mis-normalised below {METROPOLIS_MIN_SPP} spp: 0.88 of the reference at "
                              f"2 spp); allowed values: an integer >= {METROPOLIS_MIN_SPP}")
        p = {k: algorithm.get(k, DEFAULTS[k]) for k in METROPOLIS_KEYS}
        for key in ("large_step_rate", "max_consecutive_reject", "image_mutation_rate", "burnin_samples",
                    "burnin_in_seconds"):
            _check(key, p[key])
        if p["burnin_samples"] < METROPOLIS_COOLDOWN_SAMPLES and p["large_step_rate"] != 0.5:
            raise OptionError("burnin_samples", f"burnin_samples = {p['burnin_samples']!r} is not allowed for the "
                              f"luxcore renderer (large_step_rate = {p['large_step_rate']} cannot take effect: "
                              "LuxCore's metropolis sampler uses 0.5 during a cooldown of about 1 M samples "
                              "whatever was asked; only large_step_rate = 0.5 may run without a burn-in); allowed "
                              f"values: an integer >= {METROPOLIS_COOLDOWN_SAMPLES}")
        _check("cooldown_check", p["cooldown_check"])
        _check("burnin_max_samples", p["burnin_max_samples"])
        if p["burnin_max_samples"] < p["burnin_samples"]:
            raise OptionError("burnin_max_samples", f"burnin_max_samples = {p['burnin_max_samples']!r} is not "
                              "allowed for the luxcore renderer; allowed values: an integer >= burnin_samples "
                              f"({p['burnin_samples']})")
        if p["large_step_rate"] == 0.5 or p["burnin_samples"] == 0:
            # 0.5 is the cooldown's own rate: a twin at 0.5 never diverges, nothing to check
            p["cooldown_check"] = False
        out.update(p)

    if integrator == "vcm":
        p = {k: algorithm.get(k, DEFAULTS[k]) for k in VCM_KEYS}
        for key in VCM_KEYS:
            _check(key, p[key])
        out.update(p)
    return out


def _luxcore_depth(max_depth: int | None, scene_depth: int) -> int:
    d = scene_depth if max_depth is None else max_depth
    return UNLIMITED_DEPTH if d == -1 else int(d)


#: the most threads per run whose streams :func:`map_seed` keeps apart for every run seed of a
#: study (``[0, 2**31)``, lterror.runner.seeds) within LuxCore's 32-bit engine seed
MAX_THREADS = 2


def _check_threads(s: dict[str, Any], threads: int) -> None:
    if threads > MAX_THREADS:
        # checked with the study, not when a run's seed first overflows: about half of a study's
        # seeds do at 4 threads (44 of 100 measured), so half its runs would fail mid-study
        raise OptionError(None, f"threads = {threads}: LuxCore seeds a run's threads with seed, seed + 1, ... in a "
                         "32-bit engine seed, which keeps the streams of a study's run seeds (up to 2**31) apart "
                         f"for at most {MAX_THREADS} threads per run; set threads = 1 or 2 (the workers fill the "
                         "cores)")
    if threads > 1 and s.get("cooldown_check"):
        raise OptionError(None, f"threads = {threads} with the metropolis cooldown check: the check compares the run's "
                         "chain with a same-seed twin, which only reproduces with one thread per run; set "
                         "threads = 1 (workers fill the cores) or cooldown_check = false")


def map_seed(seed: int, threads: int) -> int:
    """LuxCore's ``renderengine.seed`` for run seed ``seed``: ``1 + seed * threads``.

    LuxCore clamps the seed to >= 1 and seeds thread ``i`` with ``seed + i``, so this keeps the
    random streams of distinct run seeds disjoint.

    Raises
    ------
    RenderError
        The mapped seed does not fit LuxCore's unsigned 32-bit seed.
    """
    if not (_is_int(seed) and seed >= 0):
        raise RenderError(f"seed = {seed!r}: need an integer >= 0")
    mapped = 1 + seed * threads
    if mapped + threads - 1 > SEED_SPACE:
        raise RenderError(f"seed = {seed} with {threads} threads does not fit LuxCore's 32-bit seed; use seeds "
                          f"below {(SEED_SPACE - threads + 1) // threads}")
    return mapped
