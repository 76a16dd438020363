"""The paper's experiments (METHOD.md section 5), each a set of studies and the checks of its findings.

Algorithm claims compare algorithms *within one renderer* (LuxCore ``path`` against LuxCore
``path`` + ``metropolis``), so that a renderer's speed is not mistaken for an algorithm's; Mitsuba
3's path tracer appears beside them as a cross-check. Every experiment states its sizes per mode
(:data:`MODES`) and an estimate of its time on 2 cores; ``quick`` runs only the robust findings at
sizes that fit the test suite.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from lterror.reproduce import checks
from lterror.reproduce.checks import Finding


@dataclass(frozen=True)
class Mode:
    """The sizes of one mode of ``lterror reproduce``."""

    name: str
    size: int            #: image side in pixels
    runs: int            #: runs per algorithm
    budget: str          #: the per-run budget line of an equal-time algorithm (TOML)
    pt_spp: int          #: spp of the fixed-budget studies (samplers, MSE versus N)
    rate_runs: int       #: runs per rate of the large-step sweep (0: not run)
    rate_spp: int        #: spp per run of the large-step sweep
    ladder_spp: int      #: spp of vcm's short budget T (16 T is the long one)
    reference_spp: int   #: spp of each of the 8 runs of a rendered reference
    integrand_ns: tuple[int, ...]
    experiments: tuple[str, ...]


MODES = {
    "quick": Mode("quick", size=64, runs=12, budget="spp = 8", pt_spp=8, rate_runs=0, rate_spp=4, ladder_spp=4,
                  reference_spp=64, integrand_ns=(100, 1000),
                  experiments=("pt_vs_pssmlt", "smaller_n", "mse_vs_n", "samplers")),
    "default": Mode("default", size=128, runs=40, budget="target_seconds = 1.0", pt_spp=16, rate_runs=50,
                    rate_spp=14, ladder_spp=8, reference_spp=1024, integrand_ns=(100, 1000, 10000),
                    experiments=("pt_vs_pssmlt", "large_steps", "smaller_n", "chains", "biased_consistent",
                                 "mse_vs_n", "samplers", "paper_scenes")),
    "full": Mode("full", size=512, runs=4000, budget="target_seconds = 10.0", pt_spp=64, rate_runs=1000,
                 rate_spp=64, ladder_spp=32, reference_spp=65536, integrand_ns=(100, 1000, 10000),
                 experiments=("pt_vs_pssmlt", "large_steps", "smaller_n", "chains", "biased_consistent",
                              "mse_vs_n", "samplers", "paper_scenes")),
}

#: the scenes of the PT-versus-PSSMLT experiment per mode
PT_VS_PSSMLT_SCENES = {"quick": ("caustic",), "default": ("caustic", "torus", "ajar"),
                       "full": ("caustic", "torus", "ajar")}


def study_text(name: str, *, seed: int, runs: int, size: int, scenes: list[dict[str, Any]],
               algorithms: list[dict[str, Any]]) -> str:
    """A study file (TOML) from plain tables; a key whose value is a string starting with ``=`` is
    written as raw TOML after the ``=`` (e.g. the budget line ``target_seconds = 1.0``)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = [f"# lterror reproduce: {name}", f"name = {value(name)}", f"seed = {seed}", f"runs = {runs}",
             f"resolution = [{size}, {size}]"]
    for table, items in (("scene", scenes), ("algorithm", algorithms)):
        for item in items:
            lines += ["", f"[[{table}]]"]
            for k, v in item.items():
                lines.append(v[1:].strip() if isinstance(v, str) and v.startswith("=") else f"{k} = {value(v)}")
    return "\n".join(lines) + "\n"


def _lux_pt(mode: Mode, depth: int, budget: str | None = None) -> dict:
    return {"name": "lux pt", "renderer": "luxcore", "integrator": "path", "sampler": "random",
            "max_depth": depth, "budget": "=" + (budget or mode.budget)}


def _lux_pssmlt(mode: Mode, depth: int, budget: str | None = None) -> dict:
    # rate 0.5 is the one LuxCore's cooldown uses too, so no burn-in is needed (docs/luxcore.md)
    return {"name": "lux pssmlt", "renderer": "luxcore", "integrator": "path", "sampler": "metropolis",
            "large_step_rate": 0.5, "burnin_samples": 0, "max_depth": depth, "budget": "=" + (budget or mode.budget)}


def _mitsuba_pt(mode: Mode, depth: int, budget: str | None = None, *, sampler: str = "independent",
                name: str = "mitsuba pt") -> dict:
    return {"name": name, "renderer": "mitsuba", "integrator": "path", "sampler": sampler, "max_depth": depth,
            "budget": "=" + (budget or mode.budget)}


@dataclass(frozen=True)
class Experiment:
    """One experiment: its name, what the paper shows, an estimate of its minutes per mode on 2
    cores, and ``run(ctx)``, which renders (or resumes) its studies through ``ctx`` and returns
    its findings."""

    name: str
    title: str
    paper: str
    minutes: dict[str, float]
    run: Callable[[Any], list[Finding]]


def _pt_vs_pssmlt(ctx) -> list[Finding]:
    mode, out = ctx.mode, []
    for scene in PT_VS_PSSMLT_SCENES[mode.name]:
        ds = ctx.study(f"pt-vs-pssmlt-{scene}", study_text(
            f"PT versus PSSMLT on {scene}", seed=2019, runs=mode.runs, size=mode.size, scenes=[{"name": scene}],
            algorithms=[_lux_pt(mode, 8), _lux_pssmlt(mode, 8), _mitsuba_pt(mode, 8)]), tiles=4)
        pt, mlt, mi = ds["lux pt"], ds["lux pssmlt"], ds["mitsuba pt"]
        out += [ctx.soft(checks.is_flat("pt_vs_pssmlt", scene, pt)), ctx.soft(checks.is_flat("pt_vs_pssmlt", scene, mi))]
        # the two renderers' path tracers must agree (a check); PSSMLT may not at this budget (its
        # disagreement is then the finding, and its error is not compared)
        out.append(checks.means_agree("pt_vs_pssmlt", scene, mi, pt))
        gate = checks.means_agree("pt_vs_pssmlt", scene, mlt, pt, disagreement_is_finding=True)
        out.append(gate)
        compared = [(checks.more_low_frequency, f"{scene}: {mlt.name}'s low/high ratio over {pt.name}'s",
                     f">= {checks.MLT_LOW_FREQUENCY_GAIN:g}")]
        if scene == "caustic":
            compared.append((checks.wider_tail, f"{scene}: {mlt.name}'s 90-100 % band over its mean, over "
                             f"{pt.name}'s", "> 1"))
        for check, what, threshold in compared:
            out.append(ctx.soft(check("pt_vs_pssmlt", scene, mlt, pt)) if gate.verdict == checks.PASS else
                       checks.not_checked("pt_vs_pssmlt", what, threshold, "the mean images disagree at this budget"))
        out.append(checks.wins_somewhere("pt_vs_pssmlt", scene, mlt, pt) if gate.verdict == checks.PASS else
                   checks.not_checked("pt_vs_pssmlt", f"{scene}: share of the image where {mlt.name} wins at equal "
                                      "time (winner map)", "reported (FDR 5 %)", "the mean images disagree"))
        ctx.keep(f"pt_vs_pssmlt:{scene}", ds)
    return out


def _paper_scenes(ctx) -> list[Finding]:
    """The paper's bottle and bathroom (issue 18's built-ins): LuxCore PT against PSSMLT."""
    mode, out = ctx.mode, []
    for scene in ("bottle", "bathroom"):
        ds = ctx.study(f"paper-scenes-{scene}", study_text(
            f"PT versus PSSMLT on {scene}", seed=2020, runs=mode.runs, size=mode.size, scenes=[{"name": scene}],
            algorithms=[_lux_pt(mode, 12), _lux_pssmlt(mode, 12)]))
        pt, mlt = ds["lux pt"], ds["lux pssmlt"]
        out.append(ctx.soft(checks.is_flat("paper_scenes", scene, pt)))
        gate = checks.means_agree("paper_scenes", scene, mlt, pt, disagreement_is_finding=True)
        out.append(gate)
        if gate.verdict == checks.PASS:
            low = checks.more_low_frequency("paper_scenes", scene, mlt, pt)
            out += [dataclasses.replace(low, threshold="reported", verdict=checks.MEASURED),
                    checks.wins_somewhere("paper_scenes", scene, mlt, pt)]
        else:
            out.append(checks.not_checked("paper_scenes", f"{scene}: {mlt.name} against {pt.name}", "reported",
                                          "the mean images disagree at this budget: the disagreement is the finding"))
    return out


def _large_steps(ctx) -> list[Finding]:
    mode = ctx.mode
    rates = (0.5, 0.05, 0.0)
    algorithms = []
    for rate in rates:
        a = {"name": f"pssmlt {rate:g}", "renderer": "luxcore", "integrator": "path", "sampler": "metropolis",
             "large_step_rate": rate, "max_depth": 10, "spp": mode.rate_spp}
        if rate == 0.5:
            a["burnin_samples"] = 0  # the cooldown's own rate: in effect from the first sample
        algorithms.append(a)
    ds = ctx.study("large-steps-caustic", study_text(
        "PSSMLT large-step rates on caustic", seed=4, runs=mode.rate_runs, size=mode.size,
        scenes=[{"name": "caustic"}], algorithms=algorithms))
    return checks.large_steps_ordered("large_steps", {r: ds[f"pssmlt {r:g}"] for r in rates})


def _smaller_n(ctx) -> list[Finding]:
    mode = ctx.mode
    runs = max(mode.runs * 2, 20)
    # against a rendered reference, so that the first runs' errors do not depend on the later ones
    # (reference-less, each subset would be measured against its own mean)
    ref = {"name": "torus", "reference": {"algorithm": "lux pt", "spp": mode.reference_spp, "runs": 8}}
    ds = ctx.study("smaller-n-torus", study_text(
        "Smaller N on torus", seed=7, runs=runs, size=mode.size, scenes=[ref],
        algorithms=[_lux_pt(mode, 8, f"spp = {mode.pt_spp}")]))
    full = ds["lux pt"]
    sizes = sorted({n for n in (10, 40, runs) if n <= runs})
    subsets = {n: (full if n == runs else ctx.subset(full, n)) for n in sizes}
    out = checks.stable_at_small_n("smaller_n", subsets[10], full)
    out += checks.tails_settle("smaller_n", list(subsets.values()))
    return out


def _chains(ctx) -> list[Finding]:
    """Veach-door-like: on ``ajar`` the light enters through a gap; PSSMLT's chains break up."""
    ds = ctx.kept("pt_vs_pssmlt:ajar")
    if ds is None:
        return [checks.not_checked("chains", "ajar: PSSMLT's chains against PT", "reported",
                                   "needs the pt_vs_pssmlt experiment's ajar study")]
    pt, mlt = ds["lux pt"], ds["lux pssmlt"]
    out = [checks.more_low_frequency("chains", "ajar", mlt, pt),
           checks.wider_tail("chains", "ajar", mlt, pt)]
    out = [checks.Finding(f.experiment, f.finding, f.measured, f.interval, "reported", checks.MEASURED, f.note)
           for f in out]
    return out + [checks.blotchiest_tile("chains", "ajar", mlt, pt)]


def _biased_consistent(ctx) -> list[Finding]:
    mode = ctx.mode
    # a budget ladder T, 4T, 16T: each rung fresh runs of that length (not a continuation)
    vcm = {"name": "vcm", "renderer": "luxcore", "integrator": "vcm", "max_depth": 8, "spp": mode.ladder_spp,
           "budgets": [1, 4, 16]}
    ref = {"name": "ajar", "reference": {"algorithm": "lux pt", "spp": mode.reference_spp, "runs": 8}}
    ds = ctx.study("biased-consistent-ajar", study_text(
        "VCM at T, 4T and 16T on ajar", seed=16, runs=max(10, mode.runs // 2), size=mode.size, scenes=[ref],
        algorithms=[_lux_pt(mode, 8, f"spp = {mode.ladder_spp}"), vcm]))
    rungs = sorted((d for d in ds.values() if d.rung is not None), key=lambda d: d.rung["multiple"])
    out = checks.convergence_ratio("biased_consistent", "ajar", rungs[0], rungs[-1], factor=16.0)
    return out + checks.ladder_rates("biased_consistent", "ajar", rungs)


def _mse_vs_n(ctx) -> list[Finding]:
    from lterror.report.mse_vs_n import integrand_curves

    mode = ctx.mode
    curves = integrand_curves(runs=max(mode.integrand_ns), samples=10000, seed=1)
    ctx.figure("mse_vs_n", "integrand", curves)
    out = checks.integrand_proxy("mse_vs_n", curves, mode.integrand_ns)
    ref = {"name": "caustic", "reference": {"algorithm": "mitsuba pt", "spp": mode.reference_spp, "runs": 8}}
    ds = ctx.study("mse-vs-n-caustic", study_text(
        "MSE versus N on caustic, with a reference", seed=10, runs=mode.runs, size=mode.size, scenes=[ref],
        algorithms=[_mitsuba_pt(mode, 8, f"spp = {mode.pt_spp}")]))
    d = ds["mitsuba pt"]
    naive, proxy = d.mse_vs_n_naive[-1], d.mse_vs_n_proxy[-1]
    out.append(checks.Finding("mse_vs_n", f"caustic: naive MSE of the mean of {d.n} runs over the proxy",
                              float(naive / proxy), None, "reported (about 1 plus the reference's share)",
                              checks.MEASURED, f"bias2 = {d.bias2:.3g}"))
    return out


def _samplers(ctx) -> list[Finding]:
    mode = ctx.mode
    budget = f"spp = {mode.pt_spp}"
    out = []
    # against a rendered reference: a low-discrepancy sampler's runs may share structure across
    # seeds, which the mean of the runs would hide (reference-less error is relative to that mean)
    ref = {"name": "cornell", "reference": {"algorithm": "independent", "spp": mode.reference_spp, "runs": 8}}
    for folder, sampler in (("samplers-cornell", "ldsampler"), ("samplers-orthogonal-cornell", "orthogonal")):
        title = "Samplers at equal spp on cornell" + ("" if sampler == "ldsampler" else f" ({sampler})")
        ds = ctx.study(folder, study_text(
            title, seed=3 if sampler == "ldsampler" else 5, runs=mode.runs, size=mode.size, scenes=[ref],
            algorithms=[_mitsuba_pt(mode, 6, budget, name="independent"),
                        _mitsuba_pt(mode, 6, budget, sampler=sampler, name=sampler)]))
        indep, other = ds["independent"], ds[sampler]
        if sampler == "ldsampler":
            out.append(ctx.soft(checks.is_flat("samplers", "cornell", indep)))
        out += [ctx.soft(checks.is_flat("samplers", "cornell", other)),
                checks.lower_total_error("samplers", "cornell", other, indep)]
    return out


EXPERIMENTS = {e.name: e for e in (
    Experiment("pt_vs_pssmlt", "PT versus PSSMLT at equal time",
               "PT's error is white (a flat ESE); MLT's has more power at low frequencies and a wider upper tail",
               {"quick": 0.5, "default": 8, "full": 2000}, _pt_vs_pssmlt),
    Experiment("large_steps", "PSSMLT's large-mutation probability 0 %, 5 %, 50 % on caustic",
               "the fewer large mutations, the more the chains get stuck and the wider the upper tail",
               {"quick": 0, "default": 20, "full": 3000}, _large_steps),
    Experiment("smaller_n", "Smaller N of short renderings on torus",
               "the ESE and the estimates stay stable down to small N; the tails become noisy first",
               {"quick": 0.3, "default": 1, "full": 60}, _smaller_n),
    Experiment("chains", "Breaking up of MLT chains on ajar (the Veach door)",
               "MLT chains break up where light enters through a narrow gap; SDpp and ESE show it",
               {"quick": 0, "default": 0.1, "full": 1}, _chains),
    Experiment("biased_consistent", "Biased but consistent: vertex merging at T and 16T on ajar",
               "where the time-normalised 16T ensemble mean lies above the T one, that range converges slower "
               "than 1/T", {"quick": 0, "default": 45, "full": 6000}, _biased_consistent),
    Experiment("mse_vs_n", "MSE versus N",
               "the proxy follows sigma^2/N while the naive MSE of one run wanders",
               {"quick": 0.3, "default": 2, "full": 120}, _mse_vs_n),
    Experiment("paper_scenes", "The paper's bottle and bathroom: PT against PSSMLT",
               "MLT's local exploration pays where light arrives after several bounces or through nested "
               "dielectrics", {"quick": 0, "default": 6, "full": 1500}, _paper_scenes),
    Experiment("samplers", "Samplers at equal spp: independent against ldsampler and orthogonal",
               "a low-discrepancy sampler lowers the error at all frequencies; both are white",
               {"quick": 0.3, "default": 1, "full": 60}, _samplers),
)}
