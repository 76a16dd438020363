"""Mitsuba 3 backend: built-in scenes through ``mi.load_dict``, or a Mitsuba XML scene file.

Variant
    ``llvm_ad_rgb`` (2-3x faster than ``scalar_rgb`` on a CPU) needs libLLVM 17 or newer. Dr.Jit
    loads libLLVM when ``drjit`` is imported and, with LLVM 15 (Debian 12), the process aborts at
    the first render (``LLVM ERROR: Cannot select ... fminimum``), which cannot be caught. So the
    library is checked *before* ``drjit`` is imported (:func:`configure_llvm`): the one named by
    ``DRJIT_LIBLLVM_PATH`` if set, else the newest system libLLVM >= 17, which is then pinned
    through ``DRJIT_LIBLLVM_PATH``. Without one, the backend falls back to ``scalar_rgb`` with a
    one-line notice on stderr.
Pixel filter
    ``box`` by default: Mitsuba's default Gaussian filter spreads each sample over neighbouring
    pixels, which correlates their errors and shows up as a fall-off at high frequencies in the
    error spectrum, although the algorithm's error is white.
Output
    Images are returned as numpy arrays, never written through Mitsuba (after
    ``dr.set_thread_count(1)`` Mitsuba's own EXR writer deadlocks); the study runner writes them
    with :func:`lterror.io.write_exr`.

Modules: :mod:`.variants` (importing Mitsuba after the libLLVM check of :mod:`lterror.render.llvm`,
the variant), :mod:`.translate` (neutral scene -> ``load_dict``), :mod:`.xmlfile` (XML/PLY export,
a scene file with the study's settings), :mod:`.options` (the declared keys and the facts),
:mod:`.backend` (:class:`MitsubaBackend`). None imports Mitsuba at import time.
"""

from lterror.render.llvm import LLVM_MIN_MAJOR, LLVMStatus, configure_llvm, find_llvm, llvm_library_version
from lterror.render.mitsuba.backend import SEED_LIMIT, MitsubaBackend
from lterror.render.mitsuba.options import INDEPENDENT_SAMPLERS, OPTIONS
from lterror.render.mitsuba.translate import (INTEGRATORS, PIXEL_FILTERS, SAMPLERS, bsdf_spec, integrator_spec,
                                              mitsuba_dict, sampler_spec)
from lterror.render.mitsuba.variants import VARIANTS, _mitsuba, select_variant
from lterror.render.mitsuba.xmlfile import write_mitsuba_xml, write_ply

__all__ = ["INDEPENDENT_SAMPLERS", "INTEGRATORS", "LLVM_MIN_MAJOR", "LLVMStatus", "MitsubaBackend", "OPTIONS",
           "PIXEL_FILTERS", "SAMPLERS", "SEED_LIMIT", "VARIANTS", "bsdf_spec", "configure_llvm", "find_llvm",
           "integrator_spec", "llvm_library_version", "mitsuba_dict", "sampler_spec", "select_variant",
           "write_mitsuba_xml", "write_ply", "_mitsuba"]
