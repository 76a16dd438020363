"""The analysis kernel as a driver-agnostic interface (issue 13): the caches, the partial states
with the bias groups and curve bins merged in any order, and a chunked analysis driven by hand
through pickles (as a process or Dask driver would) that gives the threaded analysis' numbers."""

from __future__ import annotations

import pickle
import sys

import numpy as np
import pytest

import lterror
from lterror.analysis.cache import FileCache, MemoryCache, open_cache
from lterror.analysis.driver import _plan
from lterror.analysis.inputs import as_runs
from lterror.analysis.kernel import Partial, decode_chunk, error_chunk
from lterror.ensemble import ErrorAccumulator, ErrorContext, plane
from lterror.spectrum import radial_operator

from descriptor_checks import assert_equal_descriptors


@pytest.mark.parametrize("relative", [False, True])
def test_groups_and_curve_bins_merge_in_any_order(relative):
    """With the bias groups and the curve bins (whose squares are kept as one number per run and
    moved between shifts at a merge), merged parts give the one-accumulator numbers."""
    rng = np.random.default_rng(4)
    s = 16
    ref = rng.uniform(1, 2, (s, s))
    ctx = ErrorContext(ref, relative, radial_operator(s))
    # a bias of 50 noise sigmas: the shifts of the parts differ by much more than the noise
    planes = [ref + 5.0 + rng.normal(0, 0.1, (s, s)) for _ in range(37)]
    spp = [1 + i % 3 for i in range(37)]
    whole = ErrorAccumulator(ctx, groups=10, curves=True)
    for i, p in enumerate(planes):
        whole.add(i, p, spp[i])
    parts = [ErrorAccumulator(ctx, groups=10, curves=True) for _ in range(3)]
    for i, p in enumerate(planes):
        parts[(i * 7) % 3].add(i, p, spp[i])
    merged = parts[1].merge(parts[2]).merge(parts[0])
    a, b = whole.finalize(0.7), merged.finalize(0.7)
    for key in ("mse", "variance_combined", "bias2"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-11)
    np.testing.assert_allclose(b.bias2_ci95, a.bias2_ci95, rtol=1e-9)
    for key in ("mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive", "covariance", "sdpp"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-9,
                                   atol=1e-13 * np.abs(getattr(a, key)).max())
    # the proxy curve against a plain two-pass computation of V_hat_k over the first k runs
    y = np.stack(planes)
    w2 = 1.0 / (ref + 0.001) ** 2 if relative else 1.0
    for k, v in zip(a.mse_vs_n_k.astype(int), a.mse_vs_n_proxy):
        spread = ((y[:k] - y[:k].mean(axis=0)) ** 2).sum(axis=0) * w2
        assert v == pytest.approx(spread.mean() / (k * (k - 1)), rel=1e-10)


@pytest.mark.parametrize("memory", [True, False])
def test_caches_store_slots_exactly(tmp_path, memory):
    rng = np.random.default_rng(1)
    cache = open_cache(5, (2, 8, 6), directory=None if memory else tmp_path, memory=memory)
    assert isinstance(cache, MemoryCache if memory else FileCache)
    assert cache.nbytes == 5 * 2 * 8 * 6 * 8
    assert ("in memory" in cache.where) == memory
    planes = {i: [rng.standard_normal((8, 6)), rng.standard_normal((8, 6))] for i in (4, 0, 2)}
    for i, p in planes.items():
        cache.write(i, p)
    for i, p in planes.items():
        np.testing.assert_array_equal(cache.read(i), np.stack(p))
    if memory:
        with pytest.raises(TypeError, match="FileCache"):
            pickle.dumps(cache)
    else:
        copy = pickle.loads(pickle.dumps(cache))
        copy.write(1, [np.ones((8, 6)), np.zeros((8, 6))])
        copy.close()  # a copy does not remove the owner's file
        np.testing.assert_array_equal(cache.read(1)[0], 1.0)
    cache.close()
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("with_kernel", [True, False], ids=["kernel", "python"])
def test_memory_cache_gives_back_each_chunk_once_all_its_slots_are_released(monkeypatch, with_kernel):
    """Pass 2 releases each run's slot once its errors are in; a chunk goes back to the system
    (reads as zeros through the mapping) only when every slot overlapping it was released, and the
    other slots keep their planes. Without the compiled kernel the pages are touched with ctypes'
    memset and released with the mapping's madvise."""
    import lterror.analysis.cache as cache_module
    from lterror import native

    if with_kernel and native.kernel is None:
        pytest.skip("lterror._kernel is not built")
    if not with_kernel:
        monkeypatch.setattr(native, "kernel", None)
    monkeypatch.setattr(cache_module, "CHUNK_BYTES", 4 * 4096)  # 4 pages; a slot of 3 x 512 pixels spans 3
    cache = MemoryCache(11, (3, 16, 32))
    slot_bytes = 3 * 16 * 32 * 8
    raw = np.frombuffer(cache._map, dtype=np.uint8)
    for i in range(11):
        cache.write(i, [np.full((16, 32), i + 1.0)] * 3)
    order = list(np.random.default_rng(3).permutation(11))
    kept = order.pop()
    released = set()
    for i in order:
        cache.release(int(i))
        cache.release(int(i))  # twice: no effect
        released.add(int(i))
        for c in range(len(cache._left)):
            lo, hi = c * cache_module.CHUNK_BYTES, min((c + 1) * cache_module.CHUNK_BYTES, cache.nbytes)
            owners = set(range(lo // slot_bytes, (hi - 1) // slot_bytes + 1))
            if owners <= released:
                assert not raw[lo:hi].any(), f"chunk {c} of released slots {sorted(owners)} is still there"
        for j in set(range(11)) - released:
            np.testing.assert_array_equal(cache.read(j), j + 1.0)
    assert cache.released(int(order[0])) and not cache.released(int(kept))
    with pytest.raises(ValueError, match="released"):
        cache.read(int(order[0]))
    del raw
    cache.close()


def test_open_cache_takes_a_file_for_a_folder_or_when_memory_is_short(tmp_path, monkeypatch):
    with open_cache(3, (1, 4, 4), directory=tmp_path) as cache:
        assert isinstance(cache, FileCache) and str(tmp_path) in cache.where
    monkeypatch.setattr("lterror.analysis.cache.available_memory", lambda: 1000)
    with open_cache(3, (1, 4, 4)) as cache:  # 384 bytes > a quarter of 1000
        assert isinstance(cache, FileCache)
    with open_cache(1, (1, 4, 4)) as cache:  # 128 bytes
        assert isinstance(cache, MemoryCache)


def test_chunks_through_pickles_give_the_threaded_numbers(tmp_path):
    """A driver that sends the plan, the chunks and a file cache through pickle (as processes or
    Dask would) and merges the partial states in another order gives the numbers of analyze()."""
    rng = np.random.default_rng(3)
    runs = rng.uniform(0.5, 1.5, (1, 32, 32, 3)) + 0.2 * rng.standard_normal((12, 32, 32, 3))
    want = lterror.analyze(list(runs), spp=4, seconds=1, workers=2, channels="rgb")
    run_list = as_runs(list(runs), reference=None, spp=4, seconds=1)
    plan = pickle.loads(pickle.dumps(_plan(run_list, region="center", channels="rgb", relative=False,
                                           with_reference=False)))
    cache = open_cache(12, (4, 32, 32), directory=tmp_path, memory=False)
    chunks = [[0, 5, 7], [1, 2, 3, 4], [6, 8, 9, 10, 11]]
    parts = [pickle.loads(pickle.dumps(decode_chunk(plan, c, cache=pickle.loads(pickle.dumps(cache)))))
             for c in chunks]
    total = parts[2].merge(parts[0]).merge(parts[1])
    assert sorted(total.sums) == list(range(12))
    mean = total.mean.mean()
    np.testing.assert_allclose(mean, want.mean_image, rtol=1e-14)
    contexts = plan.contexts({ch: plane(plan.region.crop(mean), ch) for ch in plan.planes})
    errors = Partial()
    for c in reversed(chunks):
        errors.merge(pickle.loads(pickle.dumps(error_chunk(plan, c, contexts=contexts, cache=cache))))
    cache.close()
    res = errors.errors["Y"].finalize(1 / 4)
    assert res.mse == pytest.approx(want.mse, rel=1e-12)
    np.testing.assert_allclose(res.mse_per_run, want.mse_per_run, rtol=1e-12)
    np.testing.assert_allclose(res.covariance, want.covariance, rtol=1e-9, atol=1e-12 * np.abs(want.covariance).max())
    assert errors.errors["G"].finalize(1 / 4).mse == pytest.approx(want.channels["G"].mse, rel=1e-12)


def _slow_down_first_chunk(monkeypatch, seconds: float):
    """Make the thread of pass 1's chunk holding run 0 sleep ``seconds`` before each decode it does
    itself; returns that thread (a list, filled when the pass starts) and which thread decoded
    each run."""
    import threading
    import time

    from lterror.analysis import kernel

    slow, decoded_by = [], {}
    chunk, planes = kernel.decode_chunk, kernel._planes

    def decode_chunk(plan, indices, **kw):
        if 0 in indices:
            slow.append(threading.current_thread())
        return chunk(plan, indices, **kw)

    def slow_planes(plan, run, index):
        decoded_by[index] = threading.current_thread()
        if threading.current_thread() in slow:
            time.sleep(seconds)
        return planes(plan, run, index)

    monkeypatch.setattr(kernel, "decode_chunk", decode_chunk)
    monkeypatch.setattr(kernel, "_planes", slow_planes)
    return slow, decoded_by


@pytest.mark.parametrize("with_reference", [True, False], ids=["reference", "refless"])
def test_a_slow_thread_gets_help_with_decoding_and_the_numbers_do_not_change(monkeypatch, with_reference):
    """Pass 1 on threads (ThreadDriver.decode): the thread of the chunk holding run 0 is slowed
    down; the other, done with its own runs, decodes that chunk's next runs, and the descriptor is
    the same to the bit as with the decoding unshared (each chunk adds its runs in its own order)."""
    rng = np.random.default_rng(8)
    truth = rng.uniform(0.5, 1.5, (32, 32, 3))
    runs = list(truth + 0.2 * rng.standard_normal((16, 32, 32, 3)))
    options = dict(spp=4, seconds=1, workers=2, channels="rgb", reference=truth if with_reference else None)
    plain = lterror.analyze(runs, **options)  # 16 runs: no thread is left behind long enough for help
    # 50 ms per run: the other thread's 8 runs take milliseconds, so it helps on a loaded machine too
    slow, decoded_by = _slow_down_first_chunk(monkeypatch, 0.05)
    helped = lterror.analyze(runs, **options)
    helpers = {i for i in range(0, 16, 2) if decoded_by[i] is not slow[0]}  # the slow thread's runs
    assert helpers, "the idle thread decoded none of the slow thread's runs"
    assert_equal_descriptors(plain, helped, rtol=0.0)  # to the bit


def test_an_error_in_a_run_another_thread_decoded_is_raised_for_that_run(monkeypatch, tmp_path):
    """A damaged file among the runs a helper decodes ends the analysis with the message that
    names it, as when its own thread decodes it."""
    from lterror.analysis import kernel
    from lterror.errors import InputError
    from lterror.example import ExampleModel, write_example

    write_example(tmp_path, runs=12, spp=4, seed=2, model=ExampleModel(width=24, height=24))
    runs = sorted((tmp_path / "runs").glob("*.exr"))
    runs[10].write_bytes(runs[10].read_bytes()[:200])  # the slow thread's last run
    slow, decoded_by = _slow_down_first_chunk(monkeypatch, 0.05)
    monkeypatch.setattr(kernel.SharedDecoding, "AHEAD", 100)  # the helper takes all the slow chunk's runs at once
    with pytest.raises(InputError, match=runs[10].name):
        lterror.analyze(tmp_path / "runs", workers=2)
    assert decoded_by[10] is not slow[0]


def test_a_helper_keeps_at_most_AHEAD_decoded_runs_waiting(monkeypatch):
    """However slow a chunk's own thread is, a helper decodes at most SharedDecoding.AHEAD of its
    runs before that thread has taken them: memory does not grow with the number of runs."""
    from lterror.analysis import kernel

    rng = np.random.default_rng(9)
    runs = list(rng.uniform(0.5, 1.5, (1, 16, 16, 3)) + 0.1 * rng.standard_normal((40, 16, 16, 3)))
    waiting, most = [0], [0]

    class Counted(kernel.Future):
        def __init__(self):
            super().__init__()
            waiting[0] += 1
            most[0] = max(most[0], waiting[0])

        def result(self, timeout=None):
            waiting[0] -= 1
            return super().result(timeout)

    _slow_down_first_chunk(monkeypatch, 0.01)
    monkeypatch.setattr(kernel, "Future", Counted)
    monkeypatch.setattr(kernel.SharedDecoding, "AHEAD", 2)
    lterror.analyze(runs, spp=4, seconds=1, workers=2)
    assert most[0] == 2 and waiting[0] == 0


def test_mean_image_is_made_once_and_again_after_more_runs():
    from lterror.ensemble import MeanAccumulator

    rng = np.random.default_rng(3)
    runs = [[rng.random((6, 5), dtype=np.float32) for _ in range(3)] for _ in range(5)]
    acc = MeanAccumulator((6, 5, 3), planar=True)
    acc.add_batch(runs[:3])
    first = acc.mean()
    assert acc.mean() is first  # the driver and the descriptor share one
    expected = np.stack([np.mean([r[c] for r in runs[:3]], axis=0, dtype=np.float64) for c in range(3)], axis=-1)
    np.testing.assert_allclose(first, expected, rtol=1e-15)
    assert first.flags.c_contiguous and first.shape == (6, 5, 3)
    acc.add_batch(runs[3:])
    later = acc.mean()
    assert later is not first
    np.testing.assert_allclose(later, np.stack([np.mean([r[c] for r in runs], axis=0, dtype=np.float64)
                                                for c in range(3)], axis=-1), rtol=1e-15)
    # a pickled accumulator (a Dask partial) carries the sums, not the cached mean
    assert "_mean" not in pickle.loads(pickle.dumps(acc)).__dict__


_HEAP_PROBE = """
import resource, sys
import numpy as np
from lterror.analysis.kernel import keep_freed_heap
if sys.argv[1] == "keep":
    keep_freed_heap()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for batch in range(30):  # a batch of four decoded runs' planes (three 1 MB planes each), then freed
    if batch == 10:
        start = faults()
    planes = [np.ones(1 << 17) for _ in range(12)]
    del planes
print((faults() - start) / 20)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc parameters")
def test_freed_planes_are_reused_not_faulted_in_again():
    """After keep_freed_heap(), a batch of freed 1 MB planes is reused by the next batch; without
    it glibc gives them back and every batch faults 12 MB of fresh pages (3072 faults) again."""
    import subprocess

    def faults_per_batch(mode):
        out = subprocess.run([sys.executable, "-c", _HEAP_PROBE, mode], capture_output=True, text=True, check=True)
        return float(out.stdout.strip())

    plain = faults_per_batch("plain")
    if plain < 1000:
        pytest.skip(f"this C library keeps freed memory by itself ({plain:.0f} faults per batch)")
    assert faults_per_batch("keep") < 100


_RELEASE_PROBE = """
import numpy as np
from lterror.analysis.kernel import keep_freed_heap, release_freed_heap
def resident_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20
keep_freed_heap()
planes = [np.ones(1 << 17) for _ in range(48)]  # 48 MB, under the 64 MB trim threshold: kept
before = resident_mb()
del planes
kept = resident_mb()
release_freed_heap()
print(before - kept, before - resident_mb())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_freed_memory_is_given_back_when_asked():
    """Freed planes stay in the process under keep_freed_heap() and go back to the kernel with
    release_freed_heap() (what the analysis does between the passes and the descriptor)."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", _RELEASE_PROBE], capture_output=True, text=True, check=True)
    kept_drop, released_drop = map(float, out.stdout.split())
    assert kept_drop < 8, out.stdout
    assert released_drop > 40, out.stdout


def test_a_released_batch_is_made_again_with_the_same_numbers():
    """After release_batch() the next run starts a new batch: the same numbers, to rounding."""
    rng = np.random.default_rng(3)
    s = 16
    ref = rng.uniform(1, 2, (s, s))
    ctx = ErrorContext(ref, False, radial_operator(s))
    planes = [ref + rng.normal(0, 0.1, (s, s)) for _ in range(11)]
    whole, released = ErrorAccumulator(ctx, groups=10, curves=True), ErrorAccumulator(ctx, groups=10, curves=True)
    for i, p in enumerate(planes):
        whole.add(i, p, 2.0)
        released.add(i, p, 2.0)
        if i in (2, 7):
            released.release_batch()
            assert "_pending" not in released.__dict__
    a, b = whole.finalize(0.5), released.finalize(0.5)
    assert a.mse == b.mse  # per run; the per-pixel sums differ by the batches' rounding only
    assert b.variance_combined == pytest.approx(a.variance_combined, rel=1e-12)
    np.testing.assert_allclose(b.sdpp, a.sdpp, rtol=1e-13)
    np.testing.assert_allclose(b.bias_image, a.bias_image, rtol=1e-13)


def _without_streamed_curves(monkeypatch):
    """The threads keep their curve bins to the end and merge them (as Dask's chunks do)."""
    from lterror.analysis import kernel

    monkeypatch.setattr(kernel.ThreadDriver, "_streamed", staticmethod(lambda *a, **k: (None, None)))


@pytest.mark.parametrize("workers", [1, 2, 3])
@pytest.mark.parametrize("with_reference", [True, False], ids=["reference", "refless"])
@pytest.mark.parametrize("bad", [(5, 7), (0, 7)], ids=["inside", "run0"])
def test_curves_made_during_the_pass_equal_the_kept_bins(monkeypatch, workers, with_reference, bad):
    """The threads hand each MSE-versus-N bin to one CurveSums when they are done with it (with
    the shifts of run 0 shared); the descriptor equals the one made from the bins kept to the end
    and merged, to 1e-12 of each array's largest value, with non-finite runs dropped inside a bin
    (run 5) and as the last run of one (run 7, bin 4 holds runs 6 and 7), RGB and relative. With
    run 0 non-finite, a reference's pass keeps its bins (no shared shift) and pass 2 shares the
    first kept run's."""
    rng = np.random.default_rng(21)
    truth = rng.uniform(0.5, 1.5, (16, 16, 3))
    runs = list(truth + 0.3 * rng.standard_normal((40, 16, 16, 3)))
    runs[bad[0]][2, 3, 1] = np.nan
    runs[bad[1]][0, 0, 0] = np.inf
    options = dict(spp=4, seconds=1, workers=workers, channels="rgb", relative=True, drop_nonfinite_runs=True,
                   reference=truth if with_reference else None)
    streamed = lterror.analyze(runs, **options)
    _without_streamed_curves(monkeypatch)
    kept = lterror.analyze(runs, **options)
    assert [r["path"] for r in streamed.dropped_runs] == [r["path"] for r in kept.dropped_runs] and len(kept.dropped_runs) == 2
    assert len(streamed.mse_vs_n_k) > 5
    assert_equal_descriptors(streamed, kept)


def test_a_thread_holds_one_curve_bin_between_batches(monkeypatch):
    """With the curves made during the pass, a thread's accumulator keeps at most the bin it is
    filling after each batch (not 2 log2(N) bins to the end), and every bin reaches the curves."""
    from lterror.ensemble import ErrorAccumulator

    held, flush = [], ErrorAccumulator.flush

    def counted(self):
        flush(self)
        if self.curve_sink is not None:
            held.append(len(self.bin_sum_d))

    monkeypatch.setattr(ErrorAccumulator, "flush", counted)
    rng = np.random.default_rng(5)
    truth = rng.uniform(0.5, 1.5, (8, 8, 3))
    runs = list(truth + 0.2 * rng.standard_normal((64, 8, 8, 3)))
    d = lterror.analyze(runs, spp=4, seconds=1, workers=2, reference=truth)
    assert held and max(held) <= 1 and held[-1] == 0
    assert d.mse_vs_n_k[-1] == 64 and len(d.mse_vs_n_k) == 11  # 2, 3, 4, 6, 8, 11, 16, 23, 32, 45, 64


def test_curve_sums_refuse_to_give_curves_before_every_bin_is_in():
    from lterror.ensemble import CurveSums

    # runs 0, 1 are bin 0, run 2 bin 1, run 3 bin 2, run 4 bin 3 (the grid 2, 3, 4, 6)
    sums = CurveSums([[0, 2, 4], [1, 3]], np.zeros((2, 2)))
    sums.hand_over(1, 0, np.ones((2, 2)), 1.0, 1)  # run 1; run 0, also of bin 0, is not in yet
    with pytest.raises(RuntimeError, match="not handed over"):
        sums.curves()
    for chunk, b in ((0, 0), (0, 3), (1, 2), (0, 1)):  # bins 3 and 2 wait for bin 1
        sums.hand_over(chunk, b, np.ones((2, 2)), 1.0, 1)
    curves = sums.curves()
    assert curves["mse_vs_n_k"].tolist() == [2.0, 3.0, 4.0, 5.0]
    assert sums.count == 5 and sums.q == 5.0 and (sums.sum_d == 5.0).all()
