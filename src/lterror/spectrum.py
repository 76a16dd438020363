"""Error power spectra and their radial averages (METHOD.md section 3, items 9 and 10).

The radial average of a power spectrum is a fixed linear map of it, so it is precomputed once per
image size as a sparse matrix and applied to every run's spectrum with one sparse product. The map
acts directly on the half spectrum that :func:`numpy.fft.rfft2` returns (the same pocketfft as
:func:`scipy.fft.rfft2`, bit for bit, but it writes into a given buffer and costs no import): the spectrum of a real
image is symmetric, ``P[-ky, -kx] = P[ky, kx]``, so every sample of the full (shifted) spectrum is
folded onto the half-spectrum entry that holds the same value. No ``fftshift`` and no per-image
interpolation is needed.
"""

from __future__ import annotations

import contextlib
import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lterror import native

# scipy.sparse is imported where an operator is built: `lterror --help` and the report need none


@dataclass(frozen=True, eq=False)
class SpectrumOperator:
    """The radial-average operator for one analysis-region size.

    Attributes
    ----------
    height, width : int
        Size of the error images the operator applies to.
    csr : tuple of numpy.ndarray
        The operator ``A`` as CSR arrays ``(indptr, indices, data)`` (int64, int64, float64) of a
        ``(bins, height * (width // 2 + 1))`` matrix that maps the flattened half power spectrum
        ``|rfft2(E)|**2`` to the radial average (:attr:`matrix` is the same as a
        ``scipy.sparse.csr_matrix``, built on first use: the analysis needs no scipy.sparse).
    frequency : numpy.ndarray
        Centre of each bin in cycles per pixel.
    mode : str
        ``"radial"`` (the authors' bilinear sampling on circles, square images) or ``"annular"``
        (mean over annuli, any size).
    """

    height: int
    width: int
    csr: tuple
    frequency: np.ndarray
    mode: str

    @property
    def bins(self) -> int:
        return len(self.csr[0]) - 1

    @functools.cached_property
    def matrix(self) -> "scipy.sparse.csr_matrix":
        import scipy.sparse

        indptr, indices, data = self.csr
        return scipy.sparse.csr_matrix((data, indices, indptr), shape=(self.bins, self.height * (self.width // 2 + 1)))

    def radial_powers(self, spectra, scales, *, sum_power: np.ndarray | None = None) -> np.ndarray:
        """:meth:`radial_power` of ``K`` half spectra at once (a sequence of complex128 arrays, or a
        ``(K, height, width // 2 + 1)`` array), ``scales`` one per spectrum: ``(K, bins)``. With the
        kernel the matrix and ``sum_power`` are read once for all ``K`` (the analysis passes a
        batch of runs)."""
        kernel = native.kernel
        if kernel is None:
            return np.stack([self.radial_power(f, scale=c, sum_power=sum_power) for f, c in zip(spectra, scales)])
        colptr, rows, data = self.csc
        out = np.empty((len(spectra), self.bins))
        kernel.radial_power([f.view(np.float64) for f in spectra], [float(c) for c in scales], colptr, rows, data,
                            out, sum_power)
        return out

    @functools.cached_property
    def csc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The matrix by columns: ``colptr`` (int32, one more than the half spectrum's entries),
        ``rows`` (int32 bins) and ``data`` (float64), each column's entries in increasing bin order
        (what the fused radial average reads: one pass over the spectrum)."""
        indptr, indices, data = self.csr
        m = self.height * (self.width // 2 + 1)
        rows = np.repeat(np.arange(self.bins, dtype=np.int32), np.diff(indptr))
        order = np.argsort(indices, kind="stable")  # by column, bins increasing within one
        colptr = np.zeros(m + 1, dtype=np.int64)
        np.cumsum(np.bincount(indices, minlength=m), out=colptr[1:])
        if colptr[-1] > np.iinfo(np.int32).max:
            raise ValueError(f"SpectrumOperator.csc: {colptr[-1]} entries do not fit int32 indices")
        return colptr.astype(np.int32), rows[order], np.ascontiguousarray(data[order])

    def power_spectrum(self, error: np.ndarray, *, workers: int = 1) -> np.ndarray:
        """Half power spectrum ``|rfft2(error)|**2`` (unnormalised), float64, flattened
        (``workers > 1``: scipy's threaded FFT, the same numbers)."""
        f = _rfft2(error, workers=workers)
        return (f.real * f.real + f.imag * f.imag).ravel()

    def radial_average(self, error: np.ndarray, *, workers: int = 1, out: np.ndarray | None = None,
                       power: np.ndarray | None = None, scale: float = 1.0) -> np.ndarray:
        """The radially averaged power spectrum ``a[r]`` of one error image, times ``scale``.

        ``out`` (complex128, ``(height, width // 2 + 1)``) and ``power`` (float64, as many
        entries) are optional buffers for the half spectrum and its power (the analysis reuses
        one of each per thread: fresh arrays per run cost page faults). The real and imaginary
        parts are squared in place and added by two strided reads (cheaper than a product over
        the interleaved values, with twice the matrix entries).
        """
        f = _rfft2(error, workers=workers, out=out)
        return self.radial_power(f, scale=scale, power=power)

    def radial_power(self, spectrum: np.ndarray, *, scale: float = 1.0, sum_power: np.ndarray | None = None,
                     power: np.ndarray | None = None) -> np.ndarray:
        """``scale * A |F|**2`` for a half spectrum ``F`` (complex128, C-contiguous, as ``rfft2``
        gives; overwritten on the numpy path) and this operator's matrix ``A``; with ``sum_power``
        (float64, ``F``'s shape) also ``sum_power += scale |F|**2``.

        ``power`` is an optional float64 buffer of ``F``'s shape for ``|F|**2`` (numpy path). With
        :mod:`lterror.native`'s kernel this is one pass over ``F`` through the matrix's columns
        (:attr:`csc`), without temporaries; else numpy: the real and imaginary parts squared in place and
        added by two strided reads, then one sparse product.
        """
        if native.kernel is not None:
            return self.radial_powers(spectrum[None], [scale], sum_power=sum_power)[0]
        v = spectrum.view(np.float64).ravel()
        np.square(v, out=v)
        p = np.add(v[0::2], v[1::2], out=None if power is None else power.reshape(-1))
        a = self.matrix @ p
        if scale != 1.0:
            a *= scale
        if sum_power is not None:
            sum_power += (p * scale if scale != 1.0 else p).reshape(sum_power.shape)
        return a

def _csr_arrays(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A scipy CSR matrix's arrays in the types the fused radial average reads."""
    return (np.ascontiguousarray(m.indptr, dtype=np.int64), np.ascontiguousarray(m.indices, dtype=np.int64),
            np.ascontiguousarray(m.data, dtype=np.float64))


def _rfft2(x: np.ndarray, *, workers: int = 1, out: np.ndarray | None = None) -> np.ndarray:
    """``rfft2`` of a real float64 image: numpy's (into ``out``), or scipy's with ``workers > 1``."""
    if workers > 1:
        import scipy.fft

        f = scipy.fft.rfft2(x, workers=workers)
        if out is None:
            return np.ascontiguousarray(f)
        out[...] = f
        return out
    if out is None or not _FFT_OUT:
        f = np.fft.rfft2(x)
        if out is None:
            return np.ascontiguousarray(f)  # numpy 1.26 may return a strided array
        out[...] = f
        return out
    return np.fft.rfft2(x, out=out)


#: numpy's FFT writes into a given buffer from numpy 2.0 on (numpy 1.26 is what bpy 4.5 pins)
_FFT_OUT = np.lib.NumpyVersion(np.__version__) >= "2.0.0"


def _fold_to_half(rows: np.ndarray, cols: np.ndarray, height: int, width: int) -> np.ndarray:
    """Flat index in the rfft2 half spectrum of the unshifted full-spectrum entries (rows, cols)."""
    half = width // 2 + 1
    mirror = cols >= half
    r = np.where(mirror, (-rows) % height, rows)
    c = np.where(mirror, (-cols) % width, cols)
    return r * half + c


#: bump when an operator's definition changes, so that stale disk caches are not used
_CACHE_VERSION = 1


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "lterror"


def _cached_matrix(key: str, build) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fixed operator's CSR arrays from the disk cache (no scipy import), built (a scipy matrix)
    and stored atomically on first use."""
    path = _cache_dir() / f"{key}-v{_CACHE_VERSION}.npz"
    with contextlib.suppress(OSError, ValueError, KeyError):
        with np.load(path, allow_pickle=False) as z:
            indptr, indices, data = (np.ascontiguousarray(z[k], dtype=t) for k, t in
                                     (("indptr", np.int64), ("indices", np.int64), ("data", np.float64)))
            if len(indptr) == int(z["shape"][0]) + 1 and indptr[-1] == len(indices) == len(data):
                return indptr, indices, data
    m = build()
    with contextlib.suppress(OSError):  # a read-only home only costs the rebuild next time
        import io

        from lterror.io.atomic import atomic_write_bytes

        buf = io.BytesIO()
        np.savez(buf, data=m.data, indices=m.indices, indptr=m.indptr, shape=np.array(m.shape))
        atomic_write_bytes(path, buf.getvalue())
    return _csr_arrays(m)


@functools.lru_cache(maxsize=8)
def radial_operator(size: int) -> SpectrumOperator:
    """The authors' radial average for a square ``size`` x ``size`` region (METHOD.md 3.10).

    For radius ``r = 0 .. size/2 - 1`` and ``4 size`` angles ``phi_k = 2 pi k / (4 size)``, the
    shifted spectrum (DC at ``(size/2, size/2)``) is sampled at column ``size/2 + r cos phi_k``, row
    ``size/2 + r sin phi_k`` with bilinear interpolation and periodic wrap-around, and averaged over
    ``k``. Bin ``r`` lies at ``r / size`` cycles per pixel.
    """
    s = int(size)
    if s < 2 or s % 2:
        raise ValueError(f"radial_operator: size must be even and >= 2, got {size}")
    m = _cached_matrix(f"radial-{s}", lambda: _build_radial(s))
    return SpectrumOperator(s, s, m, np.arange(s // 2) / s, "radial")


def _build_radial(s: int) -> "scipy.sparse.csr_matrix":
    import scipy.sparse

    n_angles = 4 * s
    r = np.arange(s // 2, dtype=np.float64)[:, None]
    phi = 2.0 * np.pi * np.arange(n_angles, dtype=np.float64)[None, :] / n_angles
    x = s / 2 + r * np.cos(phi)
    y = s / 2 + r * np.sin(phi)
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    bins = np.broadcast_to(np.arange(s // 2)[:, None], x.shape)
    entries = []
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)),
                      (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        # shifted index -> unshifted frequency: subtract the DC position, wrap periodically
        rows = (y0 + dy - s // 2) % s
        cols = (x0 + dx - s // 2) % s
        entries.append((bins.ravel(), _fold_to_half(rows, cols, s, s).ravel(), w.ravel()))
    b, c, w = (np.concatenate(parts) for parts in zip(*entries))
    m = scipy.sparse.coo_matrix((w / n_angles, (b, c)), shape=(s // 2, s * (s // 2 + 1))).tocsr()
    m.sum_duplicates()
    return m


@functools.lru_cache(maxsize=8)
def annular_operator(height: int, width: int) -> SpectrumOperator:
    """Annular bins for an arbitrary ``height`` x ``width`` region (``region="full"``).

    Each entry ``(ky, kx)`` of the full spectrum lies at the radial frequency
    ``rho = sqrt((ky/height)**2 + (kx/width)**2)`` cycles per pixel, with ``ky``, ``kx`` the signed
    frequency indices. With ``L = min(height, width)``, bin ``b = 0 .. L//2 - 1`` holds the entries
    with ``round(rho * L) == b``, i.e. ``rho`` within half a bin width ``1/L`` of ``b / L``; its value
    is the mean power over those entries. For a square region the bins are at the same frequencies
    ``r / s`` as the authors' radial average, whose bilinear samples they replace by exact grid
    averages. Entries beyond ``(L//2 - 1/2) / L`` (the corners) are not used.
    """
    import scipy.sparse

    h, w = int(height), int(width)
    if h < 2 or w < 2:
        raise ValueError(f"annular_operator: region must be at least 2x2, got {h}x{w}")
    big = min(h, w)
    n_bins = big // 2
    ky = np.fft.fftfreq(h) * h
    kx = np.fft.fftfreq(w) * w
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    rho = np.hypot(ky[rows] / h, kx[cols] / w)
    b = np.rint(rho * big).astype(np.int64)
    keep = b < n_bins
    b, rows, cols = b[keep], rows[keep], cols[keep]
    counts = np.bincount(b, minlength=n_bins).astype(np.float64)
    if np.any(counts == 0):  # cannot happen with bin width 1/min(h, w); guard the invariant
        raise AssertionError("annular_operator: empty frequency bin")
    idx = _fold_to_half(rows, cols, h, w)
    m = scipy.sparse.coo_matrix((1.0 / counts[b], (b, idx)), shape=(n_bins, h * (w // 2 + 1))).tocsr()
    m.sum_duplicates()
    return SpectrumOperator(h, w, _csr_arrays(m), np.arange(n_bins) / big, "annular")


def full_plane(half: np.ndarray, height: int, width: int) -> np.ndarray:
    """The full power spectrum, fftshifted (DC at ``(height//2, width//2)``), from the ``rfft2`` half
    plane (``height x (width//2 + 1)``, flattened or not) by the symmetry of a real image's spectrum,
    ``P[-ky, -kx] = P[ky, kx]`` (indices modulo the size)."""
    h, w = int(height), int(width)
    half = np.asarray(half, dtype=np.float64).reshape(h, w // 2 + 1)
    full = np.empty((h, w))
    full[:, : w // 2 + 1] = half
    cols = np.arange(w // 2 + 1, w)
    full[:, cols] = half[(-np.arange(h)) % h][:, (-cols) % w]
    return np.fft.fftshift(full)


#: the smallest tile of the local ESE: 4 frequency bins, one below and two above 1/4 cycle per pixel
MIN_TILE = 8


@dataclass(frozen=True)
class TileSpectra:
    """Radial averages of the power spectra of ``tiles x tiles`` tiles of an error image (local ESE).

    The region is cut into tiles of ``tile_height = height // tiles`` by ``tile_width = width //
    tiles`` pixels (rows and columns beyond whole tiles are left out); each tile's power spectrum
    ``|rfft2|**2`` is averaged radially by :func:`radial_operator` of its size for square tiles of
    even size, otherwise by :func:`annular_operator`. All tiles go through one batched FFT.
    """

    tiles: int
    tile_height: int
    tile_width: int
    operator: SpectrumOperator

    @classmethod
    def of(cls, height: int, width: int, tiles: int) -> "TileSpectra":
        k = int(tiles)
        th, tw = int(height) // max(k, 1), int(width) // max(k, 1)
        if k < 1 or th < MIN_TILE or tw < MIN_TILE:
            raise ValueError(f"{k} x {k} tiles of a {height}x{width} region are smaller than "
                             f"{MIN_TILE}x{MIN_TILE} pixels")
        op = radial_operator(th) if th == tw and th % 2 == 0 else annular_operator(th, tw)
        return cls(k, th, tw, op)

    @property
    def frequency(self) -> np.ndarray:
        return self.operator.frequency

    def radial_averages(self, error: np.ndarray) -> np.ndarray:
        """``tiles x tiles x bins``: each tile's radially averaged power spectrum."""
        k, th, tw = self.tiles, self.tile_height, self.tile_width
        # the tiles as axes 1 and 3 of a 4-d view: one FFT call over them, no copy by hand
        f = np.fft.rfftn(np.asarray(error)[: k * th, : k * tw].reshape(k, th, k, tw), axes=(1, 3))
        f = np.ascontiguousarray(f)  # numpy 1.26 returns it strided (no copy on numpy 2)
        v = f.view(np.float64)
        np.square(v, out=v)
        power = (v[..., 0::2] + v[..., 1::2]).transpose(0, 2, 1, 3).reshape(k * k, -1)
        return (self.operator.matrix @ power.T).T.reshape(k, k, -1)
