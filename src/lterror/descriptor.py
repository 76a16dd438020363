"""The error descriptor and its interchange format (METHOD.md section 6).

A descriptor is saved as ``NAME.npz`` (arrays and scalars, readable with numpy alone) and
``NAME.json`` (scalars and metadata). Extensions add names; they never change the ones of the
specification.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import InputError
from lterror.io.arrays import write_npz
from lterror.io.atomic import atomic_path, atomic_write_text

#: arrays of the NPZ, in the order of METHOD.md section 6
ARRAY_KEYS = ("frequency", "ese_mean", "ese_bands", "sdpp", "covariance", "mse_per_run", "mean_image")
#: arrays lterror adds beside METHOD.md's (present when computed)
OPTIONAL_ARRAY_KEYS = ("ese_mean_ci95", "mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive", "run_errors",
                       "run_errors_index", "ese_runs", "error_moment4", "spectrum_2d", "tile_ese",
                       "tile_frequency", "bias_image", "bias_se", "ese_of_mean", "ese_of_mean_jackknife",
                       "mse_of_mean_jackknife", "run_group")
#: prefix of the NPZ names holding the accumulators' state, from which ``--add-to`` grows a
#: descriptor (:mod:`lterror.analysis.grow`)
STATE_PREFIX = "state_"
#: the NPZ entry that holds the token of the JSON that commits it (the JSON's "npz_token")
TOKEN_KEY = "commit_token"
#: scalars stored in both the NPZ and the JSON
SCALAR_KEYS = ("n", "mse", "mse_variance", "rmse", "rmse_std", "time_per_sample", "mean_spp",
               "expected_mse_combined", "bias2")
#: 2: the commit token, and the ``--add-to`` state's curve kept as one plane plus the points
#: before its last bin (an lterror that reads version 1 would grow such a state wrongly, so it
#: refuses it and says to upgrade); version 1 descriptors are read as before
FORMAT_VERSION = 2


def format_number(value: float) -> str:
    """``%.3g`` with ``+0`` removed from exponents, as the authors print labels (1.2e+05 -> 1.2e5)."""
    return ("%.3g" % value).replace("+0", "")


def make_label(name: str, *, rmse: float, rmse_std: float, mean_spp: float, time_per_sample: float) -> str:
    """The authors' legend label ``NAME (RMSE:%s, s:%s, t:%sx%ss)`` (METHOD.md 3.12)."""
    f = format_number
    return f"{name} (RMSE:{f(rmse)}, s:{f(rmse_std)}, t:{f(mean_spp)}x{f(time_per_sample)}s)"


@dataclass(frozen=True, kw_only=True, eq=False)
class Descriptor:
    """The error descriptor of one algorithm's ensemble of short runs.

    Immutable and keyword-only (``dataclasses.replace`` makes a changed copy); compared by
    identity, since its arrays have no single truth value.

    All error quantities are normalised to one second of rendering (METHOD.md 3.4): an unbiased
    algorithm run for ``T`` seconds has an expected MSE of about ``mse / T``. Arrays are float64.

    Attributes
    ----------
    name : str
        The algorithm's name as given (also inside :attr:`label`).
    n : int
        Number of runs N.
    mse, mse_variance : float
        ``mean_n m_n`` and the sample variance (N - 1) of the per-run MSEs ``m_n``.
    rmse, rmse_std : float
        ``sqrt(mse)`` and the sample standard deviation (N - 1) of ``sqrt(m_n)``.
    mse_ci95 : tuple of float
        95 % interval for ``mse`` (BCa bootstrap over runs, fixed seed).
    time_per_sample, mean_spp : float
        ``tau = mean_n t_n / spp_n`` and the mean budget.
    expected_mse_combined : float
        Proxy estimate of the expected MSE of the mean of the N runs, in image units (METHOD.md 4).
    bias2 : float or None
        Squared bias of the mean against the reference; None in reference-less mode.
    frequency, ese_mean, ese_bands : numpy.ndarray
        The error spectrum ensemble: bin positions in cycles per pixel, the mean radial power
        spectrum over all runs, and the six group means G1..G6 (NaN where a group is empty).
    sdpp, covariance : numpy.ndarray
        Per-pixel standard deviation and covariance images of the analysis region.
    mse_per_run : numpy.ndarray
        ``m_n`` in input order.
    mean_image : numpy.ndarray
        Mean of the runs, ``(H, W, C)``.
    reference, error, region, channel : metadata
        ``"mean"`` or the reference's path; ``"absolute"`` or ``"relative"``; the analysis region
        (``mode``, ``top``, ``left``, ``height``, ``width``); ``"Y"``, ``"R"``, ``"G"`` or ``"B"``.
    runs : list of dict
        The input runs in order, each with ``path``, ``spp``, ``seconds`` and ``seed`` (or None).
    dropped_runs : list of dict
        Runs excluded by ``drop_nonfinite_runs`` (``path`` and ``nonfinite_pixels``).
    scene, algorithm : str or None
        For descriptors of a study: the scene and algorithm they belong to.
    interval_method : str
        How ``mse_ci95`` was made (``"bootstrap-t"``: :func:`lterror.stats.mean_interval`).
    refless_factor, mse_corrected, mse_corrected_ci95 : float, float, tuple
        Without a reference, ``E[mse] = tau sigma^2 f`` with ``f = 1 - 2/N + mean(spp) mean(1/spp) / N``
        (METHOD.md section 4; ``(N - 1) / N`` for equal budgets): ``refless_factor`` is ``f`` (1 with
        a reference), ``mse_corrected = mse / f`` and its interval, which is what ensembles of
        different N or budgets are compared by.
    tail_index, tail_index_se, tail_k, heavy_tail
        Hill's tail index of the ``m_n`` on their ``tail_k`` largest values, its standard error, and
        whether it is below 2 (the variance of ``m_n`` may be infinite: no interval built from their
        spread can be trusted; :func:`lterror.stats.tail_index`). None below 6 runs.
    bias2_ci95, bias_significant
        With a reference: a 95 % interval of ``bias2`` (delete-a-group jackknife over ten groups of
        runs, Student t) and whether it excludes 0. None without a reference or below 3 runs.
    ese_mean_ci95 : numpy.ndarray or None
        ``2 x bins``: a 95 % bootstrap-t interval of the ESE mean per frequency (runs resampled).
    drop_nonfinite_runs : bool
        Whether runs with non-finite pixels were dropped (the figures are then conditional on
        finite runs).
    reference_noise_known, reference_noise_mse, reference_noise_bias2, bias2_corrected
        With a reference: whether its own noise is known (a reference rendered by lterror, the mean
        of M runs, whose per-pixel variance is recorded); if so its expected share of mse (per
        second) and of bias2, subtracted in ``mse_corrected`` (and its interval) and in
        ``bias2_corrected`` (and ``bias2_ci95``). A user's own reference file: False, noise unknown.
    mse_vs_n_k, mse_vs_n_proxy, mse_vs_n_naive : numpy.ndarray or None
        The MSE-versus-N curves of the Y descriptor, in input order, at k = 2, 3, 4, 6, 8, 11, 16,
        ... (a factor sqrt(2) apart) and N: the proxy V_hat_k of the first k runs and, with a
        reference, the MSE of their mean against it (``mse_vs_n_naive``; None without one). In
        image units. The report draws them without the runs.
    run_errors, run_errors_index : numpy.ndarray or None
        ``3 x region`` float32: the time-normalised error images E_n of the best, median and worst
        run by m_n, and those runs' indices (input order).
    ese_runs : numpy.ndarray or None
        ``N x bins``: each run's time-normalised radial average a_n (METHOD.md 3.10, the curves the
        bands and the ensemble mean average), in input order: a statistic of the spectrum over runs
        (a band's power, a low/high ratio) gets its bootstrap interval from the descriptor alone.
    error_moment4 : numpy.ndarray or None
        ``mean_n E_n^4`` per pixel of the region (with ``sdpp**2 = mean_n E_n^2``: the winner map's
        test, :func:`lterror.maps.winner_map`).
    spectrum_2d : numpy.ndarray or None
        The mean over runs of ``|FFT2(E_n)|^2``, fftshifted like METHOD.md 3.9, region-sized; the
        radial map of 3.10 applied to it gives ``ese_mean``. ``anisotropy`` (JSON): its power on the
        frequency axes against the diagonals per band (:func:`lterror.maps.anisotropy`).
    tile_ese, tile_frequency, tiles : numpy.ndarray, numpy.ndarray, int
        Local ESE: the region in ``tiles x tiles`` tiles, each tile's ensemble-mean radial spectrum
        (``tiles x tiles x bins``) at ``tile_frequency`` (:func:`lterror.maps.local_ese`); None and 0
        without tiles.
    bias_image, bias_se : numpy.ndarray or None
        With a reference: ``mean_n (Y_n - Y_ref)`` per pixel (relative: divided by ``Y_ref + 0.001``)
        and its standard error (:func:`lterror.maps.bias_map`).
    reference_sha256 : str or None
        The SHA-256 of the reference file's bytes (of the array's, for an array), which ``--add-to``
        compares.
    inputs : int or None
        The number of runs given, dropped ones included (the next run's index).
    run_errors_missing : list of str or None
        Where a grown descriptor's best, median or worst run could not be read again (its image in
        ``run_errors`` is then NaN), which ones.
    state : dict or None
        The accumulators' state (NPZ names ``state_*``), with a reference: what
        ``lterror analyze --add-to`` folds new runs into.
    study_facts : dict or None
        For a study's descriptor: what its runs' manifest rows say (``renderers``,
        ``renderer_versions``, ``facts``: the distinct algorithm facts the backend recorded
        (integrator, sampler, sampler_kind, consistent_biased), ``threads``, ``hosts``), so that the
        report needs nothing but the descriptor.
    ese_of_mean : numpy.ndarray or None
        ``bins``: the time-normalised radial power spectrum of the mean of the runs' errors,
        ``(Ybar - Y_ref) sqrt(tau mean_spp)`` (zero without a reference): with ``ese_runs`` what
        :func:`lterror.convergence` splits into variance and squared bias.
    ese_of_mean_jackknife, mse_of_mean_jackknife, run_group : numpy.ndarray or None
        With a reference: the spectrum (``groups x bins``) and the MSE (image units) of the mean
        error without each group of runs (run index mod 10), and each run's group: the
        delete-a-group jackknife of the variance/bias split.
    rung : dict or None
        For a rung of a budget ladder (``budgets`` in a study): ``ladder`` (the algorithm),
        ``multiple``, ``spp`` (mean rendered), ``target_seconds`` (or None) and ``seconds`` (the
        measured mean seconds per run, the T of the convergence fit).
    channels : dict
        With ``channels="rgb"``: the per-channel descriptors ``{"R": ..., "G": ..., "B": ...}``.
    """

    name: str
    n: int
    mse: float
    mse_variance: float
    rmse: float
    rmse_std: float
    time_per_sample: float
    mean_spp: float
    expected_mse_combined: float
    bias2: float | None
    mse_ci95: tuple[float, float]
    frequency: np.ndarray
    ese_mean: np.ndarray
    ese_bands: np.ndarray
    sdpp: np.ndarray
    covariance: np.ndarray
    mse_per_run: np.ndarray
    mean_image: np.ndarray
    reference: str = "mean"
    error: str = "absolute"
    region: dict = field(default_factory=dict)
    channel: str = "Y"
    runs: list = field(default_factory=list)
    dropped_runs: list = field(default_factory=list)
    scene: str | None = None
    algorithm: str | None = None
    source: str | None = None
    variance_combined: float | None = None
    # -- statistics added beside METHOD.md's names (issue 12) -----------------------------------
    interval_method: str = "bootstrap-t"
    refless_factor: float = 1.0
    mse_corrected: float | None = None
    mse_corrected_ci95: tuple[float, float] | None = None
    tail_index: float | None = None
    tail_index_se: float | None = None
    tail_k: int | None = None
    heavy_tail: bool = False
    bias2_ci95: tuple[float, float] | None = None
    bias_significant: bool | None = None
    ese_mean_ci95: np.ndarray | None = None
    drop_nonfinite_runs: bool = False
    reference_noise_known: bool | None = None
    reference_noise_mse: float | None = None
    reference_noise_bias2: float | None = None
    bias2_corrected: float | None = None
    mse_vs_n_k: np.ndarray | None = None
    mse_vs_n_proxy: np.ndarray | None = None
    mse_vs_n_naive: np.ndarray | None = None
    run_errors: np.ndarray | None = None
    run_errors_index: np.ndarray | None = None
    ese_runs: np.ndarray | None = None
    study_facts: dict | None = None
    # -- where in the image, and growing descriptors (issue 15) ------------------------------------
    error_moment4: np.ndarray | None = None
    spectrum_2d: np.ndarray | None = None
    tile_ese: np.ndarray | None = None
    tile_frequency: np.ndarray | None = None
    bias_image: np.ndarray | None = None
    bias_se: np.ndarray | None = None
    tiles: int = 0
    anisotropy: list | None = None
    reference_sha256: str | None = None
    inputs: int | None = None
    run_errors_missing: list | None = None
    state: dict | None = field(default=None, repr=False)
    ese_of_mean: np.ndarray | None = None
    ese_of_mean_jackknife: np.ndarray | None = None
    mse_of_mean_jackknife: np.ndarray | None = None
    run_group: np.ndarray | None = None
    rung: dict | None = None
    channels: dict = field(default_factory=dict, repr=False)

    @property
    def label(self) -> str:
        """The authors' legend label (METHOD.md 3.12)."""
        return make_label(self.name, rmse=self.rmse, rmse_std=self.rmse_std,
                          mean_spp=self.mean_spp, time_per_sample=self.time_per_sample)

    @property
    def file_stem(self) -> str:
        """File name of this descriptor without suffix, relative to the folder it is saved in.

        A study's descriptor lives at :func:`lterror.naming.pair_path` (``<scene slug>/<algorithm
        slug>``), the same rule as its runs' folder, so distinct pairs never share a file; a
        descriptor without a scene is ``<name slug>``. Channel descriptors add ``-R``, ``-G``,
        ``-B`` (upper case, which no slug contains).
        """
        from lterror.naming import pair_path, slugify

        base = pair_path(self.scene, self.algorithm or self.name) if self.scene else slugify(self.name)
        return base if self.channel == "Y" else f"{base}-{self.channel}"

    def labelled(self, *, scene: str | None, algorithm: str | None = None,
                 source: str | None = None) -> "Descriptor":
        """A copy that belongs to a study's (scene, algorithm): its file is then
        ``<scene>/<algorithm>`` (:attr:`file_stem`); the channel descriptors are labelled alike."""
        import dataclasses

        channels = {ch: sub.labelled(scene=scene, algorithm=algorithm, source=source)
                    for ch, sub in self.channels.items()}
        return dataclasses.replace(self, scene=scene, algorithm=algorithm, source=source, channels=channels)

    def comparability(self) -> dict[str, Any]:
        """What two descriptors must share for their numbers to be compared: the error kind, the
        reference mode (the mean of the runs, or a reference image), the channel and the region."""
        region = self.region or {}
        return {"error": self.error, "reference": "mean of the runs" if str(self.reference) == "mean"
                else "a reference image", "channel": self.channel or "Y",
                "region": (region.get("mode"), region.get("height"), region.get("width"))}

    def identity(self) -> dict[str, Any]:
        """What says which ensemble a descriptor file describes: a later save to the same file
        must describe the same one, or it is a collision, not an update."""
        return {"name": self.name, "scene": self.scene, "algorithm": self.algorithm, "channel": self.channel}

    def to_json_dict(self) -> dict[str, Any]:
        d = {k: _json_scalar(getattr(self, k)) for k in SCALAR_KEYS}
        d.update(
            format_version=FORMAT_VERSION,
            name=self.name,
            label=self.label,
            mse_ci95=[float(x) for x in self.mse_ci95],
            reference=self.reference,
            error=self.error,
            region=self.region,
            channel=self.channel,
            scene=self.scene,
            algorithm=self.algorithm,
            source=self.source,
            variance_combined=_json_scalar(self.variance_combined),
            frequency=[float(x) for x in self.frequency],
            ese_mean=[_json_scalar(x) for x in self.ese_mean],
            ese_bands=[[_json_scalar(x) for x in row] for row in self.ese_bands],
            runs=self.runs,
            dropped_runs=self.dropped_runs,
            interval_method=self.interval_method,
            refless_factor=_json_scalar(self.refless_factor),
            mse_corrected=_json_scalar(self.mse_corrected),
            mse_corrected_ci95=None if self.mse_corrected_ci95 is None else [float(x) for x in self.mse_corrected_ci95],
            tail_index=_json_scalar(self.tail_index),
            tail_index_se=_json_scalar(self.tail_index_se),
            tail_k=self.tail_k,
            heavy_tail=bool(self.heavy_tail),
            bias2_ci95=None if self.bias2_ci95 is None else [float(x) for x in self.bias2_ci95],
            bias_significant=self.bias_significant,
            drop_nonfinite_runs=bool(self.drop_nonfinite_runs),
            reference_noise_known=self.reference_noise_known,
            reference_noise_mse=_json_scalar(self.reference_noise_mse),
            reference_noise_bias2=_json_scalar(self.reference_noise_bias2),
            bias2_corrected=_json_scalar(self.bias2_corrected),
            study_facts=self.study_facts,
            tiles=int(self.tiles), anisotropy=self.anisotropy, reference_sha256=self.reference_sha256,
            inputs=self.inputs, run_errors_missing=self.run_errors_missing,
            rung=self.rung,
        )
        return d

    def save(self, out: str | os.PathLike, *, stem: str | None = None) -> Path:
        """Write ``OUT/STEM.npz``, then ``OUT/STEM.json`` (and the per-channel descriptors).

        Each file is written atomically. The JSON is the commit record: it holds a random token
        that the NPZ holds too, so a crash between the two renames leaves an NPZ that :func:`load`
        refuses and the next save replaces. A file there that describes another ensemble (or is not an lterror
        descriptor) is never overwritten: that is an :class:`~lterror.errors.InputError`.

        Returns the path of the JSON file.
        """
        out = Path(out)
        stem = stem or self.file_stem
        jpath, npath = out / f"{stem}.json", out / f"{stem}.npz"
        self._check_target(jpath, npath)
        arrays = {k: np.asarray(getattr(self, k)) for k in ARRAY_KEYS}
        arrays.update({k: np.asarray(getattr(self, k)) for k in OPTIONAL_ARRAY_KEYS if getattr(self, k) is not None})
        scalars = {k: np.float64(np.nan if getattr(self, k) is None else getattr(self, k))
                   for k in SCALAR_KEYS if k != "n"}
        arrays.update({STATE_PREFIX + k: np.asarray(v) for k, v in (self.state or {}).items()})
        # the commit record pairs the two files by a token in both (a hash of the ~100 MB NPZ cost
        # 0.1 s per save and per load; the zip's CRC-32s already catch a damaged file)
        token = secrets.token_hex(16)
        record = self.to_json_dict()
        record["npz_token"] = token
        try:
            text = json.dumps(record, indent=1, allow_nan=False) + "\n"
        except ValueError as exc:  # a non-finite value that should never have got this far
            raise InputError(f"{jpath}: the descriptor holds a non-finite value ({exc}); check the runs "
                             "and the reference for NaN or Inf pixels") from None
        try:
            with atomic_path(npath) as tmp, open(tmp, "wb") as fh:
                write_npz(fh, {"n": np.int64(self.n), **scalars, **arrays, TOKEN_KEY: np.array(token)})
            atomic_write_text(jpath, text)
        except OSError as exc:
            raise InputError(f"{exc.filename or jpath}: cannot write the descriptor ({exc.strerror or exc}); "
                             "choose a writable --out folder with free space") from None
        for ch, sub in self.channels.items():
            sub.save(out, stem=f"{stem}-{ch}")
        return jpath

    def _check_target(self, jpath: Path, npath: Path) -> None:
        """Refuse to overwrite a file that is not an earlier version of this same descriptor."""
        for parent in (jpath.parent, *jpath.parent.parents):
            if parent.exists():
                if not parent.is_dir():
                    raise InputError(f"{parent}: is a file, not a folder; give --out a folder for the "
                                     "descriptors")
                break
        if jpath.exists():
            try:
                old = json.loads(jpath.read_text(encoding="utf-8"))
                ok = isinstance(old, dict) and "format_version" in old
            except (OSError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"{jpath}: exists and is not an lterror descriptor; it is not overwritten. "
                                 "Choose another --out folder or move the file")
            old_id = {k: old.get(k) for k in self.identity()}
            if old_id.get("channel") is None:
                old_id["channel"] = "Y"
            if old_id != self.identity():
                raise InputError(
                    f"{jpath}: holds the descriptor of {_describe(old_id)}; writing {_describe(self.identity())} "
                    "there would overwrite it. Give the two ensembles names that differ in letters or digits "
                    "(--name), or write to another --out folder")
        elif npath.exists() and not _is_descriptor_npz(npath):
            raise InputError(f"{npath}: exists and is not an lterror descriptor; it is not overwritten. "
                             "Choose another --out folder or move the file")


def check_comparable(descriptors) -> None:
    """Refuse descriptors whose numbers cannot be compared (:meth:`Descriptor.comparability`).

    Raises
    ------
    InputError
        Naming both descriptors and what differs, e.g. relative against absolute error.
    """
    descriptors = list(descriptors)
    for d in descriptors[1:]:
        a, b = descriptors[0].comparability(), d.comparability()
        for key in a:
            if a[key] != b[key]:
                what = {"region": lambda r: f"region {r[0]} {r[1]}x{r[2]}"}.get(key, lambda v: f"{key} {v}")
                raise InputError(
                    f"{descriptors[0].name!r} ({what(a[key])}) and {d.name!r} ({what(b[key])}) cannot be compared: "
                    "analyse both the same way (the same --relative, --reference mode, channel and --region)")


def check_independent(descriptors) -> None:
    """Refuse descriptors made from some of the same runs: an equal-time comparison's intervals
    and verdicts assume one independent ensemble per algorithm.

    A run is known by its own error, ``spp_n mean_pixels E_n^2`` before the time normalisation
    (``mse_per_run / time_per_sample``), which does not depend on the other runs when there is a
    reference: two values equal to 1e-12 (relative) belong to the same image, as independent runs
    essentially never tie. Shared runs are found where a reference was used; without one (each
    run's error is measured against its own ensemble's mean) only ensembles of the very same
    runs, e.g. one written twice under two names.

    Raises
    ------
    InputError
        Naming both descriptors and how many runs they share (two or more).
    """
    descriptors = list(descriptors)
    keys = []
    for d in descriptors:
        m = np.asarray(d.mse_per_run, dtype=np.float64)
        tau = float(d.time_per_sample)
        v = m / tau if tau > 0 else m
        keys.append(np.sort(v[np.isfinite(v) & (v > 0)]))
    for i, a in enumerate(descriptors):
        for j in range(i + 1, len(descriptors)):
            shared = _shared_values(keys[i], keys[j])
            if shared >= 2:
                b = descriptors[j]
                raise InputError(
                    f"{a.name!r} ({int(a.n)} runs) and {b.name!r} ({int(b.n)} runs) share {shared} runs: their "
                    "comparison assumes independent ensembles, one per algorithm. Analyse each algorithm's own "
                    "runs (a descriptor saved twice under two names is one ensemble)")


def _shared_values(a: np.ndarray, b: np.ndarray, rel: float = 1e-12) -> int:
    """How many values of sorted ``a`` have one of sorted ``b`` within ``rel`` (relative)."""
    if not a.size or not b.size:
        return 0
    at = np.searchsorted(b, a)
    near = np.minimum(np.abs(b[np.clip(at, 0, b.size - 1)] - a), np.abs(b[np.clip(at - 1, 0, b.size - 1)] - a))
    return int(np.count_nonzero(near <= rel * np.abs(a)))


def _describe(identity: dict[str, Any]) -> str:
    what = repr(identity.get("name"))
    if identity.get("scene") is not None:
        what += f" (scene {identity['scene']!r}, algorithm {identity.get('algorithm')!r})"
    if identity.get("channel") not in (None, "Y"):
        what += f", channel {identity['channel']}"
    return what


def _is_descriptor_npz(path: Path) -> bool:
    """True for an NPZ with the arrays of METHOD.md section 6 (an orphan of an interrupted save)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return all(k in z.files for k in ARRAY_KEYS)
    except Exception:  # noqa: BLE001 - whatever is unreadable is not ours to overwrite
        return False


def _saved_as(base: Path) -> str | None:
    """Where a descriptor asked for by its name was saved under its file name (the name's slug,
    :attr:`Descriptor.file_stem`: ``--name 'PT 1'`` is saved as ``pt-1.json``), as a remedy; None
    if there is no such file beside it."""
    from lterror.naming import slugify

    stem = slugify(base.name)
    found = base.with_name(stem + ".json")
    if stem == base.name or not (found.is_file() and found.with_suffix(".npz").is_file()):
        return None
    return f"it was saved under its name's file name: use {found}"


def _json_scalar(x):
    if x is None:
        return None
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return None if not math.isfinite(x) else x


#: the JSON keys :func:`load` needs (older files may lack the added ones, never these)
REQUIRED_JSON_KEYS = ("format_version", "name", "mse_ci95")


def load(path: str | os.PathLike) -> Descriptor:
    """Read a descriptor saved by :meth:`Descriptor.save`, with the per-channel descriptors saved
    beside it (``NAME-R`` ...) in its ``channels``.

    Parameters
    ----------
    path : path-like
        ``NAME.json``, ``NAME.npz`` or ``NAME`` (both files must exist side by side).

    Raises
    ------
    InputError
        A file is missing, truncated or not a descriptor; the NPZ does not match its JSON (an
        interrupted save); the format is newer than this lterror; or a value is not finite where
        it must be. The message names the file and the remedy.
    """
    p = Path(path)
    base = p.with_suffix("") if p.suffix in (".json", ".npz") else p
    jpath, npath = base.with_name(base.name + ".json"), base.with_name(base.name + ".npz")
    again = "write it again with `lterror analyze`"
    for q in (jpath, npath):
        if not q.is_file():
            raise InputError(f"{q}: descriptor file missing; a descriptor is NAME.json plus NAME.npz "
                             f"as written by `lterror analyze --out`; {_saved_as(base) or again}")
    try:
        raw = npath.read_bytes()
        meta = json.loads(jpath.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{jpath}: cannot read the descriptor ({exc}); {again}") from None
    if not isinstance(meta, dict) or any(k not in meta for k in REQUIRED_JSON_KEYS):
        missing = [k for k in REQUIRED_JSON_KEYS if not isinstance(meta, dict) or k not in meta]
        raise InputError(f"{jpath}: not an lterror descriptor (no {', '.join(missing)}); {again}")
    version = meta["format_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{jpath}: format_version = {version!r} is not a version lterror wrote; {again}")
    if version > FORMAT_VERSION:
        raise InputError(f"{jpath}: written in descriptor format {version}, newer than this lterror's "
                         f"({FORMAT_VERSION}); upgrade lterror (pip install -U lterror) to read it")
    mismatch = InputError(f"{npath}: does not match {jpath.name} (the save was interrupted, or one of the two "
                          f"files was replaced); {again}")
    digest = meta.get("npz_sha256")  # the commit record of descriptors saved before the token
    if digest is not None and hashlib.sha256(raw).hexdigest() != digest:
        raise mismatch
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - zipfile, numpy and EOF errors of a damaged file
        raise InputError(f"{npath}: cannot read the descriptor's arrays ({type(exc).__name__}: {exc}); "
                         f"the file is truncated or corrupt; {again}") from None
    token = arrays.pop(TOKEN_KEY, None)
    if "npz_token" in meta and (token is None or str(token) != meta["npz_token"]):
        raise mismatch
    missing = [k for k in ARRAY_KEYS + SCALAR_KEYS if k not in arrays]
    if missing:
        raise InputError(f"{npath}: not an lterror descriptor (missing arrays {', '.join(missing)}); {again}")
    for key in SCALAR_KEYS:
        if key == "bias2":
            continue
        if isinstance(meta.get(key), float) and not math.isfinite(meta[key]):
            raise InputError(f"{jpath}: {key} = {meta[key]!r} is not a finite number; {again}")
        value = float(arrays[key])
        if not math.isfinite(value) or (key in ("mse", "time_per_sample", "mean_spp") and value < 0):
            raise InputError(f"{npath}: {key} = {value!r} is not a finite number; {again}")
        if key in meta and meta[key] is not None and meta[key] != _json_scalar(arrays[key]):
            raise InputError(f"{jpath}: {key} = {meta[key]!r} differs from the NPZ's {value!r} (the file was "
                             f"edited); {again}")
    ci = meta["mse_ci95"]
    if (not isinstance(ci, list) or len(ci) != 2
            or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in ci)):
        raise InputError(f"{jpath}: mse_ci95 = {ci!r} is not an interval of two finite numbers; {again}")
    bias2 = meta.get("bias2")
    channels = {}
    if meta.get("channel", "Y") == "Y":  # the per-channel descriptors save() writes beside it
        for ch in "RGB":
            sub = base.with_name(f"{base.name}-{ch}.json")
            if sub.is_file():
                channels[ch] = load(sub)
    return Descriptor(
        channels=channels,
        name=meta["name"], n=int(arrays["n"]), mse=float(arrays["mse"]),
        mse_variance=float(arrays["mse_variance"]), rmse=float(arrays["rmse"]),
        rmse_std=float(arrays["rmse_std"]), time_per_sample=float(arrays["time_per_sample"]),
        mean_spp=float(arrays["mean_spp"]), expected_mse_combined=float(arrays["expected_mse_combined"]),
        bias2=None if bias2 is None else float(bias2), mse_ci95=tuple(float(x) for x in ci),
        **{k: arrays[k] for k in ARRAY_KEYS},
        reference=meta.get("reference", "mean"), error=meta.get("error", "absolute"),
        region=meta.get("region", {}), channel=meta.get("channel", "Y"), runs=meta.get("runs", []),
        dropped_runs=meta.get("dropped_runs", []), scene=meta.get("scene"),
        algorithm=meta.get("algorithm"), source=_study_root(meta.get("source"), jpath),
        variance_combined=meta.get("variance_combined"),
        interval_method=meta.get("interval_method", "BCa"),
        refless_factor=float(meta.get("refless_factor") or 1.0),
        mse_corrected=meta.get("mse_corrected"),
        mse_corrected_ci95=_pair(meta.get("mse_corrected_ci95")),
        tail_index=meta.get("tail_index"), tail_index_se=meta.get("tail_index_se"), tail_k=meta.get("tail_k"),
        heavy_tail=bool(meta.get("heavy_tail", False)),
        bias2_ci95=_pair(meta.get("bias2_ci95")), bias_significant=meta.get("bias_significant"),
        ese_mean_ci95=arrays.get("ese_mean_ci95"),
        mse_vs_n_k=arrays.get("mse_vs_n_k"), mse_vs_n_proxy=arrays.get("mse_vs_n_proxy"),
        mse_vs_n_naive=arrays.get("mse_vs_n_naive") if bias2 is not None else None,
        run_errors=arrays.get("run_errors"), run_errors_index=arrays.get("run_errors_index"),
        ese_runs=arrays.get("ese_runs"),
        drop_nonfinite_runs=bool(meta.get("drop_nonfinite_runs", False)),
        reference_noise_known=meta.get("reference_noise_known"),
        reference_noise_mse=meta.get("reference_noise_mse"), reference_noise_bias2=meta.get("reference_noise_bias2"),
        bias2_corrected=meta.get("bias2_corrected"),
        study_facts=meta.get("study_facts"),
        **{k: arrays.get(k) for k in ("error_moment4", "spectrum_2d", "tile_ese", "tile_frequency", "bias_image",
                                      "bias_se")},
        tiles=int(meta.get("tiles") or 0), anisotropy=meta.get("anisotropy"),
        reference_sha256=meta.get("reference_sha256"), inputs=meta.get("inputs"),
        run_errors_missing=meta.get("run_errors_missing"),
        state={k[len(STATE_PREFIX):]: v for k, v in arrays.items() if k.startswith(STATE_PREFIX)} or None,
        ese_of_mean=arrays.get("ese_of_mean"), rung=meta.get("rung"),
        ese_of_mean_jackknife=arrays.get("ese_of_mean_jackknife"),
        mse_of_mean_jackknife=arrays.get("mse_of_mean_jackknife"), run_group=arrays.get("run_group"),
    )


def _study_root(source: str | None, path: Path) -> str | None:
    """The study a descriptor came from: as recorded, or, where that folder is gone (the study was
    moved or copied), the study the descriptor file now lies in."""
    if source is None or Path(source).is_dir():
        return source
    from lterror.studydir import StudyDir

    here = StudyDir.containing(path.parent)
    return source if here is None else str(here.root)


def _pair(value) -> tuple[float, float] | None:
    return None if value is None else (float(value[0]), float(value[1]))
