"""The keys of a Mitsuba ``[[algorithm]]`` table, declared once (:class:`~lterror.render.base.Option`),
and what they say about the algorithm (its facts)."""

from __future__ import annotations

from typing import Any

from lterror.render.base import Option
from lterror.render.mitsuba.translate import INTEGRATORS, PIXEL_FILTERS, SAMPLERS
from lterror.render.mitsuba.variants import VARIANTS

OPTIONS: tuple[Option, ...] = (
    Option("integrator", "choice", "path", "the integrator plugin", choices=INTEGRATORS),
    Option("sampler", "choice", "independent", "the sampler plugin (all but independent round the "
           "budget up)", choices=SAMPLERS),
    Option("max_depth", "integer", None, "longest path, in segments", minimum=1, also=(-1,),
           default_doc="the scene's"),
    Option("spp", "integer", None, "samples per pixel (or target_seconds)", minimum=1),
    Option("variant", "choice", "auto", "Mitsuba variant (auto: llvm_ad_rgb when a libLLVM >= 17 is "
           "found, else scalar_rgb)", choices=VARIANTS),
    Option("pixel_filter", "choice", "box", "the film's reconstruction filter", choices=PIXEL_FILTERS),
    Option("rr_depth", "integer", None, "depth at which Russian roulette starts", minimum=1,
           default_doc="Mitsuba's (5)"),
)
_BY_KEY = {o.key: o for o in OPTIONS}


def check_options(**opts: Any) -> None:
    """Check the declared allowed values of these options (``key=value``)."""
    for key, value in opts.items():
        _BY_KEY[key].check(value, "mitsuba")


#: samplers that draw independent samples; the others are stratified or low-discrepancy point sets
INDEPENDENT_SAMPLERS = ("independent",)


def facts(algorithm: dict[str, Any]) -> dict[str, Any]:
    """:meth:`MitsubaBackend.facts`: path, volpath and ptracer are unbiased."""
    integrator = algorithm.get("integrator", _BY_KEY["integrator"].default)
    sampler = algorithm.get("sampler", _BY_KEY["sampler"].default)
    kind = None
    if sampler in SAMPLERS:
        kind = "independent" if sampler in INDEPENDENT_SAMPLERS else "qmc"
    return {"integrator": integrator, "sampler": sampler, "sampler_kind": kind,
            "consistent_biased": False if integrator in INTEGRATORS else None}
