"""The keys of a Cycles ``[[algorithm]]`` table, declared once, their checks (:func:`settings`),
the algorithm's facts, and the bounce count and sample window Cycles is given."""

from __future__ import annotations

from typing import Any

from lterror.render.base import Option, OptionError

#: lterror's sampler names -> Cycles' ``sampling_pattern`` (AUTOMATIC is blue noise in 4.5; the
#: other patterns need Blender's debug preferences)
SAMPLERS = {"blue_noise": "AUTOMATIC", "sobol": "TABULATED_SOBOL"}
DENOISERS = ("none", "oidn")
#: Cycles' largest bounce count (its UI limit), used for max_depth = -1
MAX_BOUNCES = 1024

OPTIONS: tuple[Option, ...] = (
    Option("integrator", "choice", "path", "Cycles' path tracer (the only integrator)", choices=("path",)),
    Option("sampler", "choice", "blue_noise", "Cycles' sampling pattern: blue_noise (AUTOMATIC) or sobol "
           "(TABULATED_SOBOL); both are quasi-Monte Carlo", choices=tuple(SAMPLERS)),
    Option("max_depth", "integer", None, "longest path, in Mitsuba's segments (Cycles' bounces + 2, every "
           "per-kind limit equal to the total)", minimum=2, also=(-1,), default_doc="the scene's"),
    Option("spp", "integer", None, "samples per pixel (or target_seconds)", minimum=1),
    Option("guiding", "boolean", False, "path guiding (Intel Open PGL) on surfaces"),
    Option("guiding_training_samples", "integer", 128, "samples that train the guiding field (0: all)", minimum=0,
           applies="guiding = true"),
    Option("light_tree", "boolean", True, "the light tree for choosing a light (Cycles' default)"),
    Option("denoise", "choice", "none", "OpenImageDenoise (albedo and normal passes, Cycles' defaults) on "
           "each run: biased", choices=DENOISERS),
    Option("caustics_reflective", "boolean", True, "false drops caustic paths off glossy surfaces: biased"),
    Option("caustics_refractive", "boolean", True, "false drops caustic paths through glass: biased"),
    Option("blur_glossy", "number", 0.0, "Cycles' Filter Glossy (its default 1 blurs glossy paths): biased when "
           "> 0", minimum=0),
    Option("persistent_data", "boolean", True, "keep Cycles' scene between runs (only the fixed cost changes)"),
)
_BY_KEY = {o.key: o for o in OPTIONS}


def _check(key: str, value: Any) -> Any:
    return _BY_KEY[key].check(value, "cycles")


def settings(algorithm: dict[str, Any]) -> dict[str, Any]:
    """The validated settings of an ``[[algorithm]]`` table, defaults filled in (what every run
    records in its ``extra``). Raises :class:`OptionError` naming the key."""
    out: dict[str, Any] = {}
    for o in OPTIONS:
        if o.key in ("spp",):
            continue
        value = algorithm.get(o.key, o.default)
        if value is not None:
            _check(o.key, value)
        out[o.key] = value
    if "spp" in algorithm:
        _check("spp", algorithm["spp"])
    if "guiding_training_samples" in algorithm and not out["guiding"]:
        raise OptionError("guiding_training_samples", "guiding_training_samples applies to guiding = true only "
                          "(this algorithm has guiding = false); remove it or set guiding = true")
    if not out["guiding"]:
        del out["guiding_training_samples"]
    return out


def facts(algorithm: dict[str, Any]) -> dict[str, Any]:
    """Cycles' samples come from blue-noise or Sobol point sets (``qmc``): there is no independent
    sampler. A denoised run is biased but consistent (its input converges); its integrator is named
    ``path+oidn`` so that the report's caveat says which one it means."""
    sampler = algorithm.get("sampler", "blue_noise")
    denoise = algorithm.get("denoise", "none")
    integrator = algorithm.get("integrator", "path")
    kind = "qmc" if sampler in SAMPLERS else None
    biased = {"none": False, "oidn": True}.get(denoise) if isinstance(denoise, str) else None
    if denoise == "oidn":
        integrator = f"{integrator}+oidn"
    return {"integrator": integrator, "sampler": sampler, "sampler_kind": kind, "consistent_biased": biased}


def bounces(max_depth: int) -> int:
    """Cycles' ``max_bounces`` for Mitsuba's ``max_depth`` (segments): ``max_depth - 2``.

    Cycles counts the scattering events after the first hit: 0 bounces is direct lighting
    (Mitsuba's 2), 1 adds one indirect bounce (Mitsuba's 3); established by agreement with Mitsuba
    at depths 2 and 3 (docs/cycles.md). Mitsuba's depth 1 (emitters only) has no Cycles setting.
    """
    if max_depth == -1:
        return MAX_BOUNCES
    if max_depth < 2:
        raise OptionError("max_depth", f"max_depth = {max_depth} is not allowed for the cycles renderer (Cycles "
                          "cannot render emitters alone: its 0 bounces are direct lighting, max_depth = 2); "
                          "allowed values: an integer >= 2 or -1 (unlimited)")
    return min(int(max_depth) - 2, MAX_BOUNCES)


def sample_window(spp: int) -> dict[str, Any]:
    """Cycles' sample settings for ``spp`` samples that all depend on the seed.

    Cycles' sample 0 ignores the seed (every seed's first sample goes through the pixel centre),
    which biases edge pixels and correlates the runs' errors; rendering samples 1..spp of spp + 1
    (a sample subset with offset 1) skips it.
    """
    return {"samples": int(spp) + 1, "use_sample_subset": True, "sample_offset": 1,
            "sample_subset_length": int(spp)}
