"""The fused passes (lterror._kernel, issue 13) against the numpy code they replace: the same
numbers to float rounding, for every path the analysis takes (luminance from float32 and float64
planes, regions inside the frame, absolute and relative errors, bias groups, curve bins and tiles,
the mean image, the radial average), and clear errors for inputs they cannot take."""

from __future__ import annotations

import os

import numpy as np
import pytest

import lterror
from lterror import native
from lterror.ensemble import (LUMINANCE_WEIGHTS, ErrorAccumulator, ErrorContext, MeanAccumulator,
                              weighted_plane_into)
from lterror.spectrum import TileSpectra, _rfft2, annular_operator, radial_operator

kernel = native.kernel
needs_kernel = pytest.mark.skipif(kernel is None, reason="lterror._kernel is not built (or LTERROR_NO_KERNEL)")


def test_the_fused_kernel_is_built():
    """CI and `make setup` build it: without it the analysis silently runs the numpy passes,
    about 1.3 times slower (docs/analysis.md)."""
    if os.environ.get("LTERROR_NO_KERNEL", "") not in ("", "0"):
        pytest.skip("LTERROR_NO_KERNEL asks for the numpy passes")
    assert kernel is not None, native.describe() + "; run `make setup` (it needs gcc and the Python headers)"


@pytest.fixture
def numpy_only(monkeypatch):
    """Run the body with the numpy passes."""
    def use(flag: bool):
        monkeypatch.setattr(native, "kernel", None if flag else kernel)
    return use


def _runs(rng, n, shape, dtype, bias=0.0):
    ref = rng.uniform(0.5, 2.0, (*shape, 3))
    return ref, [(ref + bias + rng.normal(0, 0.2, ref.shape)).astype(dtype) for _ in range(n)]


def _accumulate(ref_y, runs, *, relative, groups, curves, tiles, origin, region):
    op = radial_operator(region[0]) if region[0] == region[1] else annular_operator(*region)
    top, left = origin
    ctx = ErrorContext(np.ascontiguousarray(ref_y[top:top + region[0], left:left + region[1]]), relative, op)
    acc = ErrorAccumulator(ctx, groups=groups, curves=curves, tiles=tiles)
    totals = []
    for i, img in enumerate(runs):
        planes = [np.ascontiguousarray(img[..., c]) for c in range(3)]
        totals.append(acc.add_planes(i, planes, LUMINANCE_WEIGHTS, 1 + i % 3, origin=origin, frame_sum=True))
    return acc.finalize(0.5), totals


@needs_kernel
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("relative", [False, True])
@pytest.mark.parametrize("where", ["full", "inside"])
def test_the_fused_accumulator_gives_the_numpy_numbers(numpy_only, dtype, relative, where):
    rng = np.random.default_rng(7)
    shape = (24, 20) if where == "full" else (40, 44)
    origin, region = ((0, 0), (24, 20)) if where == "full" else ((5, 9), (16, 16))
    ref, runs = _runs(rng, 23, shape, dtype, bias=0.3)  # 23 runs: three batches, the last one short
    ref_y = ref @ LUMINANCE_WEIGHTS
    tiles = TileSpectra.of(*region, 2)
    kw = dict(relative=relative, groups=10, curves=True, tiles=tiles, origin=origin, region=region)
    fused, fused_totals = _accumulate(ref_y, runs, **kw)
    numpy_only(True)
    plain, plain_totals = _accumulate(ref_y, runs, **kw)
    np.testing.assert_allclose(fused_totals, plain_totals, rtol=1e-13)
    for key in ("mse", "mse_variance", "variance_combined", "bias2"):
        assert getattr(fused, key) == pytest.approx(getattr(plain, key), rel=1e-11, abs=1e-14), key
    for key in ("mse_per_run", "sdpp", "covariance", "ese_mean", "ese_bands", "spectra", "mse_vs_n_proxy",
                "mse_vs_n_naive", "moment4", "spectrum_2d", "tile_ese", "bias_image", "bias_se"):
        a, b = getattr(fused, key), getattr(plain, key)
        scale = np.max(np.abs(b))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=key)


@needs_kernel
def test_a_run_with_a_nan_pixel_is_not_added(numpy_only):
    rng = np.random.default_rng(1)
    ref, runs = _runs(rng, 3, (8, 8), np.float32)
    runs[1][2, 3, 0] = np.nan
    for flag in (False, True):
        numpy_only(flag)
        ctx = ErrorContext(ref @ LUMINANCE_WEIGHTS, False, radial_operator(8))
        acc = ErrorAccumulator(ctx, groups=10, curves=True)
        totals = [acc.add_planes(i, [np.ascontiguousarray(r[..., c]) for c in range(3)], LUMINANCE_WEIGHTS, 1,
                                 frame_sum=True) for i, r in enumerate(runs)]
        assert np.isnan(totals[1]) and np.isfinite(totals[0]) and np.isfinite(totals[2])
        assert sorted(acc.run_mse) == [0, 2] and acc.finalize(1.0).n == 2


@needs_kernel
@pytest.mark.parametrize("op", [radial_operator(32), annular_operator(24, 30)], ids=["radial", "annular"])
def test_the_fused_radial_average_gives_the_sparse_product(op, numpy_only):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(op.height, op.width))
    spectrum = _rfft2(x)
    sums = [np.full(spectrum.shape, 2.0), np.full(spectrum.shape, 2.0)]
    fused = op.radial_power(spectrum.copy(), scale=3.0, sum_power=sums[0])
    numpy_only(True)
    plain = op.radial_power(spectrum.copy(), scale=3.0, sum_power=sums[1])
    np.testing.assert_allclose(fused, plain, rtol=1e-13)
    np.testing.assert_allclose(sums[0], sums[1], rtol=1e-15)
    np.testing.assert_allclose(plain, 3.0 * (op.matrix @ np.abs(spectrum.ravel()) ** 2), rtol=1e-12)
    numpy_only(False)  # a batch of spectra at once: each row its own radial average, one sum of powers
    batch = np.stack([_rfft2(rng.normal(size=(op.height, op.width))) for _ in range(5)])
    total = np.zeros(spectrum.shape)
    rows = op.radial_powers(batch.copy(), [1.0, 2.0, 3.0, 4.0, 5.0], sum_power=total)
    for k in range(5):
        power = np.abs(batch[k].ravel()) ** 2
        np.testing.assert_allclose(rows[k], (k + 1) * (op.matrix @ power), rtol=1e-12)
    np.testing.assert_allclose(total.ravel(), sum((k + 1) * np.abs(batch[k].ravel()) ** 2 for k in range(5)),
                               rtol=1e-13)


@needs_kernel
def test_the_mean_of_planes_and_the_weighted_plane(numpy_only):
    rng = np.random.default_rng(5)
    runs = [[rng.random((12, 10)).astype(t) for t in (np.float32, np.float64, np.float32)] for _ in range(11)]
    totals = []
    ys = []
    for flag in (False, True):
        numpy_only(flag)
        mean = MeanAccumulator((12, 10, 3), planar=True)
        mean.add_batch(runs[:8])
        mean.add_batch(runs[8:])
        totals.append(mean.mean())
        out = np.empty((4, 5))
        s = weighted_plane_into(runs[0], LUMINANCE_WEIGHTS, out, origin=(3, 2), frame_sum=True)
        ys.append((out.copy(), s))
    np.testing.assert_array_equal(totals[0], totals[1])  # the same additions in the same order
    np.testing.assert_allclose(ys[0][0], ys[1][0], rtol=1e-15)
    assert ys[0][1] == pytest.approx(ys[1][1], rel=1e-14)


@needs_kernel
def test_the_kernel_refuses_what_it_cannot_take():
    plane = np.zeros((4, 4), np.float32)
    out = np.empty((4, 4))
    with pytest.raises(TypeError, match="float64 or float32"):
        kernel.luminance_errors([plane.astype(np.int32)], [1.0], 4, 4, 0, 0, None, None, None, False, out, None, True)
    with pytest.raises(TypeError, match="C-contiguous"):
        kernel.luminance_errors([np.zeros((4, 8), np.float32)[:, ::2]], [1.0], 4, 4, 0, 0, None, None, None, False,
                                out, None, True)
    with pytest.raises(ValueError, match="does not fit"):
        kernel.luminance_errors([plane], [1.0], 4, 4, 2, 0, None, None, None, False, out, None, True)
    with pytest.raises(ValueError, match="expected 16"):
        kernel.luminance_errors([plane], [1.0], 4, 4, 0, 0, np.zeros(9), None, None, False, out, None, True)
    with pytest.raises(ValueError, match="one weight per plane"):
        kernel.luminance_errors([plane, plane], [1.0], 4, 4, 0, 0, None, None, None, False, out, None, True)
    with pytest.raises(ValueError, match="same 1 to 4 planes"):
        kernel.add_planes(np.zeros((2, 4, 4)), [[plane, plane], [plane]])
    op = radial_operator(4)
    colptr, rows, data = op.csc
    bad = rows.copy()
    bad[0] = 99
    with pytest.raises(ValueError, match="out of range"):
        kernel.radial_power([np.zeros((4, 3), complex).view(np.float64)], [1.0], colptr, bad, data, np.empty(2), None)
    with pytest.raises(ValueError, match="K x bins"):
        kernel.radial_power([np.zeros((4, 3), complex).view(np.float64)] * 2, [1.0, 1.0], colptr, rows, data,
                            np.empty(3), None)


@needs_kernel
def test_touch_pages_writes_one_zero_byte_per_step():
    buf = np.full(10000, 7, np.uint8)
    kernel.touch_pages(buf, 4096)
    np.testing.assert_array_equal(np.flatnonzero(buf == 0), [0, 4096, 8192])
    assert np.count_nonzero(buf == 7) == 10000 - 3
    with pytest.raises(ValueError, match="at least 1"):
        kernel.touch_pages(buf, 0)
    buf.flags.writeable = False
    with pytest.raises((ValueError, BufferError), match="read-only"):
        kernel.touch_pages(buf, 4096)


@needs_kernel
def test_populate_pages_makes_pages_resident_and_keeps_their_bytes():
    import mmap

    def resident_pages():
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1])

    pages = 4096  # 16 MB: far more than anything else the test allocates meanwhile
    mapping = mmap.mmap(-1, pages * mmap.PAGESIZE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    data = np.frombuffer(mapping, np.uint8)
    data[:10] = 3  # the first page resident and written; the rest fresh
    before = resident_pages()
    assert kernel.populate_pages(data[5:]) is True  # Linux 5.14 on (CI); elsewhere False
    assert resident_pages() - before >= 0.9 * (pages - 1)
    assert np.all(data[:10] == 3) and not data[10:].any()
    data.flags.writeable = False
    with pytest.raises((ValueError, BufferError), match="read-only"):
        kernel.populate_pages(data)
    del data
    mapping.close()


@needs_kernel
def test_release_pages_gives_back_only_the_whole_pages_inside():
    import mmap

    mapping = mmap.mmap(-1, 8 * mmap.PAGESIZE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    data = np.frombuffer(mapping, np.uint8)
    data[:] = 5
    page = mmap.PAGESIZE
    assert kernel.release_pages(data[100:3 * page + 50]) is True  # Linux (CI); elsewhere False
    zero = np.flatnonzero(data == 0)
    assert zero[0] == page and zero[-1] == 3 * page - 1 and zero.size == 2 * page  # pages 1 and 2
    assert np.all(data[:page] == 5) and np.all(data[3 * page:] == 5)
    data[page] = 9  # the released pages can be written again
    assert data[page] == 9
    del data, zero
    mapping.close()


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    from lterror.example import ExampleModel, write_example

    root = tmp_path_factory.mktemp("native")
    write_example(root, runs=12, spp=4, seed=5, model=ExampleModel(width=40, height=36, outlier_rate=0.5))
    return root


@needs_kernel
def test_analyze_gives_the_same_descriptor_either_way(example, numpy_only):
    """A whole analysis of EXR runs (a centred region inside the frame), with and without a
    reference."""
    folder = example
    for reference in (folder / "reference.exr", None):
        fused = lterror.analyze(folder / "runs", reference=reference)
        numpy_only(True)
        plain = lterror.analyze(folder / "runs", reference=reference)
        numpy_only(False)
        assert fused.mse == pytest.approx(plain.mse, rel=1e-12)
        for key in ("mse_per_run", "sdpp", "covariance", "ese_mean", "mean_image", "error_moment4"):
            a, b = np.asarray(getattr(fused, key)), np.asarray(getattr(plain, key))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)), err_msg=key)
