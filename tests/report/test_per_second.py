"""The report says where "per second" does not hold (METHOD.md section 4): quasi-Monte Carlo and
Markov chain samplers, biased (consistent) integrators, as the backends' facts say. The study's
analysis records them in each descriptor (from the manifest's runs, or derived from old runs'
settings or the study file); the report reads only the descriptors."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import lterror
from lterror.analysis import analyze_study
from lterror.manifest import Manifest
from lterror.report import report
from lterror.render import get_backend
from lterror.report.html import per_second_reasons

MARK = '<sup class="caveat-mark"'


@pytest.mark.parametrize("renderer,table,words", [
    ("mitsuba", {}, []),
    ("mitsuba", {"integrator": "ptracer"}, []),
    ("luxcore", {"integrator": "bdpt"}, []),
    ("mitsuba", {"sampler": "ldsampler"}, ["ldsampler sampler (stratified or quasi-Monte Carlo"]),
    ("mitsuba", {"sampler": "stratified"}, ["stratified sampler"]),
    ("mitsuba", {"sampler": "multijitter"}, ["multijitter sampler"]),
    ("mitsuba", {"sampler": "orthogonal"}, ["orthogonal sampler"]),
    ("luxcore", {"sampler": "sobol"}, ["sobol sampler"]),
    ("luxcore", {"integrator": "bdpt", "sampler": "metropolis"}, ["Markov chain"]),
    ("luxcore", {"integrator": "vcm"}, ["vcm integrator is biased"]),
    ("luxcore", {"integrator": "vcm", "sampler": "sobol"}, ["sobol sampler", "vcm integrator is biased"]),
    ("command", {"command": ["r"]}, []),  # unknown facts: no note
    ("command", {"command": ["r"], "sampler": "halton", "sampler_kind": "qmc"}, ["halton sampler"]),
    ("command", {"command": ["r"], "integrator": "sppm", "consistent_biased": True}, ["sppm integrator is biased"]),
])
def test_reasons_from_the_backends_facts(renderer, table, words):
    facts = get_backend(renderer).facts(table)
    assert set(facts) == {"integrator", "sampler", "sampler_kind", "consistent_biased"}
    reasons = per_second_reasons([facts])
    assert len(reasons) == len(words)
    for reason, word in zip(reasons, words):
        assert word in reason


def test_reasons_read_facts_never_names():
    """A sampler called "sobol" that a backend says draws independent samples gets no note; one
    of any name that is a Markov chain does."""
    assert per_second_reasons([{"integrator": "vcm", "sampler": "sobol", "sampler_kind": "independent",
                                "consistent_biased": False}]) == []
    (reason,) = per_second_reasons([{"integrator": "x", "sampler": "walk", "sampler_kind": "markov_chain"}])
    assert "walk sampler (a Markov chain)" in reason


def test_runs_record_the_facts_in_their_extra(report_data, tmp_path):
    """New manifests: the facts in a run's extra are what the report reads, whatever the study
    table says."""
    study = _study(report_data, tmp_path / "s", text='name = "x"\n[[algorithm]]\nname = "pt"\nrenderer = '
                   '"luxcore"\nintegrator = "vcm"\n',
                   extras={"pt": {"integrator": "pt", "sampler": "s", "sampler_kind": "independent",
                                  "consistent_biased": False},
                           "mlt": {"integrator": "pt", "sampler": "chain", "sampler_kind": "markov_chain",
                                   "consistent_biased": False}})
    notes = _notes(report(study).read_text())
    assert len(notes) == 1 and "chain sampler (a Markov chain)" in notes[0]


def _study(report_data, root: Path, *, text: str, extras: dict) -> Path:
    """A study directory holding the fixture's two ensembles, runs recorded with ``extras``."""
    root.mkdir(parents=True)
    scene = report_data["pt"].scene
    with Manifest(root, create=True) as m:
        pairs = [{"scene": scene, "algorithm": report_data[k].name, "renderer": "example", "spp": 4,
                  "folder": str(Path(report_data[k].runs[0]["path"]).parent)} for k in ("pt", "mlt")]
        m.set_study(text=text, identity={"test": 1}, runs=24, source=None, pairs=pairs)
        for key in ("pt", "mlt"):
            d = report_data[key]
            for i, r in enumerate(d.runs):
                m.record_run(scene=scene, algorithm=d.name, idx=i, seed=r["seed"], path=r["path"], status="done",
                             spp=int(r["spp"]), seconds=r["seconds"], renderer="luxcore",
                             renderer_version=lterror.__version__, threads=1, extra=extras[key])
    analyze_study(root)  # the facts go into the descriptors; the report reads nothing else
    return root


def _notes(html: str) -> list[str]:
    return [part.split("</p>")[0] for part in html.split('<p class="note warning per-second">')[1:]]


@pytest.mark.slow
def test_metropolis_runs_recorded_in_the_manifest(report_data, tmp_path):
    study = _study(report_data, tmp_path / "s", text='name = "x"\n',
                   extras={"pt": {"integrator": "path", "sampler": "random"},
                           "mlt": {"integrator": "bdpt", "sampler": "metropolis", "burnin_spp": 1}})
    html = report(study).read_text()
    notes = _notes(html)
    assert len(notes) == 1
    assert notes[0].startswith("&dagger; Per second does not hold for mlt &lt;script&gt;")  # escaped name
    assert "metropolis sampler (a Markov chain)" in notes[0] and "own budget (4 spp" in notes[0]
    table = html.split('<table class="comparison">')[1].split("</table>")[0]
    rows = table.split("<tr")[2:]
    assert sum(MARK in r for r in rows) == 1 and all((MARK in r) == ("mlt &lt;" in r) for r in rows)


@pytest.mark.slow
def test_settings_from_the_study_file_when_runs_record_none(report_data, tmp_path):
    mlt = report_data["mlt"].name
    text = f"""name = "lux"
[[algorithm]]
name = "pt"
renderer = "luxcore"
integrator = "vcm"
[[algorithm]]
name = {mlt!r}
renderer = "luxcore"
sampler = "sobol"
"""
    study = _study(report_data, tmp_path / "s", text=text, extras={"pt": {}, "mlt": {}})
    notes = _notes(report(study).read_text())
    assert len(notes) == 2
    assert any("for pt:" in n and "vcm integrator is biased" in n for n in notes)
    assert any("for mlt &lt;" in n and "sobol sampler" in n and "vcm" not in n for n in notes)
    # independent Monte Carlo everywhere: no note (the general caveat at the top remains)
    plain = _study(report_data, tmp_path / "plain", text='name = "x"\n[[algorithm]]\nname = "pt"\n'
                   'renderer = "luxcore"\n', extras={"pt": {}, "mlt": {"sampler": "random"}})
    html = report(plain).read_text()
    assert _notes(html) == [] and MARK not in html and "quasi-Monte Carlo samplers" in html


@pytest.mark.slow
def test_real_mitsuba_study_with_a_low_discrepancy_sampler(tiny_study_copy, tmp_path):
    study = tiny_study_copy
    analyze_study(study)
    notes = _notes(report(study).read_text())
    assert len(notes) == 1 and "for pt &lt;i&gt;ld&lt;/i&gt;:" in notes[0] and "ldsampler sampler" in notes[0]
    # a folder of the descriptors alone finds the study through the descriptors' source
    folder = tmp_path / "copy"
    shutil.copytree(study / "descriptors", folder)
    notes = _notes(report(folder).read_text())
    assert len(notes) == 1 and "for pt &lt;i&gt;ld&lt;/i&gt;:" in notes[0]
