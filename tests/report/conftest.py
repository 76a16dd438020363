"""Real descriptors for the report tests: example-model ensembles written as EXR and analysed.

One scene (its name contains ``<script>`` on purpose) with two algorithms of the same 64x64 size:
"pt" (white noise only) and an MLT-like one (low-frequency blotches and fireflies) whose name also
contains markup, both analysed against the true mean; plus a 32x32 descriptor for the region-size
refusal. The ensembles are small (N = 24 / 12) so the whole fixture takes about a second.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import lterror
from lterror.example import ExampleModel, write_example

SCENE = "box <script>alert('scene')</script>"
PT = "pt"
MLT = "mlt <script>alert(1)</script> & co"


def _ensemble(root: Path, folder: str, model: ExampleModel, *, runs: int, seed: int, name: str,
              scene: str | None, out: Path):
    rdir = write_example(root / folder, runs=runs, spp=4, seed=seed, model=model)
    d = lterror.analyze(rdir, reference=root / folder / "reference.exr", name=name)
    d = d.labelled(scene=scene) if scene else d
    d.save(out)
    return d


@pytest.fixture(scope="session")
def report_data(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("report-data")
    desc_dir = root / "descriptors"
    pt = _ensemble(root, "pt", ExampleModel(width=64, height=64, white=0.5, lowfreq=0.0), runs=24, seed=1,
                   name=PT, scene=SCENE, out=desc_dir)
    mlt = _ensemble(root, "mlt", ExampleModel(width=64, height=64, white=0.2, lowfreq=0.4, outlier_rate=1.0,
                                               outlier_amplitude=60.0, seconds_per_sample=0.08),
                    runs=24, seed=2, name=MLT, scene=SCENE, out=desc_dir)
    small = _ensemble(root, "small", ExampleModel(width=32, height=32), runs=12, seed=3, name="small",
                      scene=None, out=root / "other")
    return {"root": root, "descriptors_dir": desc_dir, "pt": pt, "mlt": mlt, "small": small}


@pytest.fixture(scope="session")
def study_dir(report_data) -> Path:
    """A study directory: the two ensembles recorded in a real study manifest, descriptors beside."""
    from lterror.manifest import Manifest

    root = report_data["root"] / "study"
    (root / "descriptors").mkdir(parents=True)
    pairs = []
    with Manifest(root, create=True) as m:
        for key in ("pt", "mlt"):
            d = report_data[key]
            pairs.append({"scene": SCENE, "algorithm": d.name, "folder": str(Path(d.runs[0]["path"]).parent),
                          "renderer": "example", "spp": 4})
        m.set_study(text='name = "report test"\n# synthetic example model\n', identity={"test": 1},
                    runs=24, source=None, pairs=pairs)
        for key in ("pt", "mlt"):
            d = report_data[key]
            for i, r in enumerate(d.runs):
                m.record_run(scene=SCENE, algorithm=d.name, idx=i, seed=r["seed"], path=r["path"],
                             status="done", spp=int(r["spp"]), seconds=r["seconds"], renderer="example-model",
                             renderer_version=lterror.__version__, threads=1)
    shutil.copytree(report_data["descriptors_dir"], root / "descriptors", dirs_exist_ok=True)
    # what the study's analysis records in each descriptor from the manifest (the report reads
    # descriptors only): the descriptors keep the fixture's reference, the facts are the study's
    import dataclasses

    from lterror.analysis.study import study_facts

    with Manifest(root) as m:
        study = {"text": m.study_text(), "created": m.study_value("created"), "updated": m.study_value("updated")}
        order = m.pairs()
        rows = {pair: m.runs(scene=pair[0], algorithm=pair[1]) for pair in order}
    for path in sorted((root / "descriptors").rglob("*.json")):
        d = lterror.load(path)
        if (d.scene, d.algorithm or d.name) not in rows:
            continue
        pair = (d.scene, d.algorithm or d.name)
        dataclasses.replace(d, study_facts=study_facts(rows[pair], order=order.index(pair), study=study)).save(
            path.parent, stem=path.stem)
    return root


@pytest.fixture(scope="session")
def refless_data(report_data) -> dict:
    """The fixture's two ensembles analysed again without a reference (the mean of the runs stands in
    for the truth), pt with all 24 runs and the MLT-like one with its first 12, so that their mse are
    low by different factors (23/24 and 11/12): descriptors in ``refless_data["folder"]``."""
    root = report_data["root"]
    folder = root / "refless"
    pt = lterror.analyze(root / "pt" / "runs", name=PT).labelled(scene=SCENE)
    mlt = lterror.analyze(sorted((root / "mlt" / "runs").glob("*.exr"))[:12], name=MLT).labelled(scene=SCENE)
    pt.save(folder)
    mlt.save(folder)
    return {"folder": folder, "pt": pt, "mlt": mlt}


@pytest.fixture(scope="session")
def few_runs(tmp_path_factory) -> dict[int, Path]:
    """Folders of one descriptor each, of N = 2 and N = 3 runs (16x16; the runs stay on disk)."""
    root = tmp_path_factory.mktemp("few-runs")
    for n in (2, 3):
        _ensemble(root, f"runs{n}", ExampleModel(width=16, height=16), runs=n, seed=n, name=f"n{n}", scene=None,
                  out=root / f"d{n}")
    return {n: root / f"d{n}" for n in (2, 3)}


@pytest.fixture
def small_folder(report_data, tmp_path) -> Path:
    """A private folder holding the fixture's small descriptor (32x32, N = 12): the quickest report."""
    return Path(shutil.copytree(report_data["root"] / "other", tmp_path / "small"))


@pytest.fixture
def quick_figures(monkeypatch):
    """The report's figures saved as a few placeholder bytes (drawing them takes most of a report's
    time): for tests of where the report writes, not of what it draws."""
    from lterror.io.atomic import atomic_write_bytes
    from lterror.report._style import FigureSaver, plt

    def save(self, fig, base, suffixes):
        plt.close(fig)
        paths = [Path(f"{base}{s}") for s in suffixes]
        for p in paths:
            atomic_write_bytes(p, f"placeholder {p.suffix}".encode())
        return paths

    monkeypatch.setattr(FigureSaver, "save", save)
