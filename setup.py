"""The compiled part of lterror; everything else is declared in pyproject.toml.

``lterror._kernel`` holds the analysis's fused per-run passes (src/lterror/_kernel.c). It uses
only the Python C API and the buffer protocol (no numpy headers to build against). It is optional:
without a C compiler lterror installs anyway and runs the numpy code the kernel is tested against,
about 1.3 times slower (docs/analysis.md); ``tests/test_native.py`` fails where it was not built.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "lterror._kernel", ["src/lterror/_kernel.c"],
    # -ffp-contract=off: no fused multiply-adds, so the AVX2 and baseline builds (target_clones in
    # the source) do the same IEEE operations
    extra_compile_args=["-O3", "-fopenmp-simd", "-ffp-contract=off"], optional=True)])
