"""A synthetic ensemble with known truth (``lterror example``).

**Synthetic**: no renderer is involved. Each "run" is a known mean image plus three kinds of
zero-mean error whose variance falls as ``1/spp``, as a Monte Carlo renderer's does:

- white noise, independent per pixel and channel, with standard deviation
  ``white * sqrt(Ybase(p)) / sqrt(spp)`` (brighter pixels are noisier, like photon noise);
- low-frequency blotches, identical in the three channels: ``sum_k a cos(2 pi f_k . x + phi_k)``
  over ``K = 8`` fixed spatial frequencies of at most 4 cycles per image, with phases ``phi_k``
  drawn per run, so every pixel has variance ``lowfreq**2 / spp`` (``K a**2 / 2``);
- outliers ("fireflies"): a Poisson number (mean ``outlier_rate``) of pixels per run receives
  ``outlier_amplitude / sqrt(spp)`` in all channels; the expected firefly energy is subtracted from
  every pixel so the run stays unbiased. Per-pixel variance ``amplitude**2 rate / (H W spp)``.

Since the luminance weights sum to 1, the per-pixel luminance variance of one run is
``(white**2 * Ybase * sum_c w_c**2 + lowfreq**2 + amplitude**2 * rate / (H W)) / spp``, available as
:meth:`ExampleModel.luminance_variance`; tests use it as ground truth. Render times are simulated as
``spp * seconds_per_sample`` with 5 % jitter.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from lterror.ensemble import LUMINANCE_WEIGHTS, luminance
from lterror.io.atomic import atomic_write_text
from lterror.io.images import write_exr
from lterror.io.runsets import Run, write_runset_manifest


@dataclass(frozen=True)
class ExampleModel:
    """The stochastic image model (see module docstring); all standard deviations are at 1 spp."""

    width: int = 128
    height: int = 128
    white: float = 0.5
    lowfreq: float = 0.2
    outlier_rate: float = 0.0
    outlier_amplitude: float = 200.0
    seconds_per_sample: float = 0.05
    model_seed: int = 7

    def mean_image(self) -> np.ndarray:
        """The true mean image, float64 ``(H, W, 3)``, all values positive."""
        return self._mean.copy()

    @cached_property
    def _mean(self) -> np.ndarray:
        # fixed per model and read by every sample(): built once (a quarter of sample's time at 512^2)
        mean = self._build_mean()
        mean.setflags(write=False)
        return mean

    @cached_property
    def _mean_luminance(self) -> np.ndarray:
        y = luminance(self._mean)
        y.setflags(write=False)
        return y

    def _build_mean(self) -> np.ndarray:
        y, x = np.mgrid[0:self.height, 0:self.width]
        u, v = (x + 0.5) / self.width, (y + 0.5) / self.height
        blob = np.exp(-((u - 0.35) ** 2 + (v - 0.4) ** 2) / 0.02)
        stripes = 0.5 + 0.5 * np.sin(2 * np.pi * 6 * (u + 0.3 * v))
        base = 0.1 + 0.8 * blob + 0.25 * stripes * (v > 0.6)
        tint = np.array([1.0, 0.85, 0.6])
        return base[..., None] * tint

    def _modes(self) -> np.ndarray:
        rng = np.random.default_rng(self.model_seed)
        fx = rng.integers(-4, 5, size=8)
        fy = rng.integers(1, 5, size=8)
        return np.stack([fx / self.width, fy / self.height], axis=1)

    def luminance_variance(self, spp: float = 1.0) -> np.ndarray:
        """Exact per-pixel variance of one run's luminance at ``spp``, ``(H, W)``."""
        ybase = self._mean_luminance
        white = self.white ** 2 * ybase * float(np.sum(LUMINANCE_WEIGHTS ** 2))
        fire = self.outlier_amplitude ** 2 * self.outlier_rate / (self.width * self.height)
        return (white + self.lowfreq ** 2 + fire) / spp

    def expected_mse(self, time_per_sample: float) -> float:
        """True per-second ``mse`` (with the true mean as reference) for a given ``tau``."""
        return float(time_per_sample * self.luminance_variance(1.0).mean())

    def sample(self, seed: int, spp: float = 4.0) -> np.ndarray:
        """One run, float32 ``(H, W, 3)``."""
        rng = np.random.default_rng(seed)
        mean = self._mean
        h, w = self.height, self.width
        scale = 1.0 / np.sqrt(spp)
        ybase = self._mean_luminance
        img = mean + (self.white * scale) * np.sqrt(ybase)[..., None] * rng.standard_normal((h, w, 3))
        if self.lowfreq:
            modes = self._modes()
            a = self.lowfreq * np.sqrt(2.0 / len(modes))
            y, x = np.mgrid[0:h, 0:w]
            phases = rng.uniform(0, 2 * np.pi, size=len(modes))
            field = sum(np.cos(2 * np.pi * (f[0] * x + f[1] * y) + p) for f, p in zip(modes, phases))
            img += (a * scale * field)[..., None]
        if self.outlier_rate:
            amp = self.outlier_amplitude * scale
            k = rng.poisson(self.outlier_rate)
            img -= amp * self.outlier_rate / (h * w)
            for _ in range(k):
                img[rng.integers(h), rng.integers(w)] += amp
        return img.astype(np.float32)

    def run_seconds(self, seed: int, spp: float) -> float:
        jitter = np.random.default_rng([seed, 1]).normal(0.0, 0.05)
        return float(spp * self.seconds_per_sample * (1.0 + np.clip(jitter, -0.2, 0.2)))


def _check_example_folder(out: Path) -> None:
    """Write only into a new or empty folder, or over an earlier example (its truth.json says so):
    the runs, reference and truth files would replace whatever else has those names."""
    from lterror.errors import InputError

    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; give a new or empty folder for the example")
    if not out.is_dir() or not any(out.iterdir()):
        return
    try:
        ours = json.loads((out / "truth.json").read_text()).get("synthetic") is True
    except (OSError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise InputError(f"{out}: this folder holds files that are not an lterror example; give a new or "
                         "empty folder (nothing in it is overwritten)")


def write_example(out: str | os.PathLike, *, runs: int = 64, spp: int = 4, seed: int = 1,
                  model: ExampleModel | None = None) -> Path:
    """Write a synthetic ensemble: ``OUT/runs/*.exr`` with ``OUT/runs/manifest.csv``, ``OUT/reference.exr``
    (the true mean) and ``OUT/truth.json`` (the model and its true per-second ``mse``).

    Returns the runs folder. Seeds are ``seed * 100000 + index``. ``OUT/reference.json`` records that
    the reference is exact (its noise is 0), so the analysis knows its noise.
    """
    model = model or ExampleModel()
    out = Path(out)
    _check_example_folder(out)
    rdir = out / "runs"
    rdir.mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(runs):
        s = seed * 100000 + i
        path = rdir / f"{i:05d}_seed{s}.exr"
        write_exr(path, model.sample(s, spp))
        records.append(Run(path, spp, model.run_seconds(s, spp), s))
    write_runset_manifest(rdir, records)
    write_exr(out / "reference.exr", model.mean_image())
    # the model's true mean: a reference whose noise is known to be 0 (see analysis.reference_noise)
    atomic_write_text(out / "reference.json", json.dumps({"format": "lterror-reference", "format_version": 1,
                                                          "exact": True, "mean": "reference.exr"}) + "\n")
    tau = float(np.mean([r.seconds / r.spp for r in records]))
    truth = {
        "synthetic": True,
        "model": asdict(model),
        "runs": runs,
        "spp": spp,
        "time_per_sample": tau,
        "expected_mse_per_second": model.expected_mse(tau),
        "expected_mse_combined": float(model.luminance_variance(spp).mean() / runs),
    }
    atomic_write_text(out / "truth.json", json.dumps(truth, indent=1) + "\n")
    return rdir
