"""The analysis on a real Dask cluster (distributed.LocalCluster, 2 worker processes) equals the local
one to 1e-12 of each array's (and scalar's) largest magnitude, in all four modes and --region full,
both ways of the reference-less second pass; the warning for runs from hosts of unequal speed."""

from __future__ import annotations

import shutil
import sqlite3

import pytest

from lterror.analysis import analyze, analyze_study
from lterror.example import ExampleModel, write_example

from descriptor_checks import assert_equal_descriptors

BUDGET_SECONDS = 45.0


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0") as cluster, \
            Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory):
    out = tmp_path_factory.mktemp("ensemble")
    # 40x24: not square, so "full" differs from "center"; 13 runs: chunks of unequal length
    runs = write_example(out, runs=13, spp=4, seed=3, model=ExampleModel(width=40, height=24))
    return runs, out / "reference.exr"


@pytest.mark.parametrize("with_reference", [True, False], ids=["reference", "refless"])
@pytest.mark.parametrize("relative", [False, True], ids=["absolute", "relative"])
def test_dask_analysis_equals_the_local_one(ensemble, client, with_reference, relative):
    runs, ref = ensemble
    options = dict(reference=ref if with_reference else None, relative=relative, channels="rgb")
    local = analyze(runs, **options)
    ways = [True] if with_reference else [True, False]  # keep each chunk on its worker, or decode again
    for keep in ways:
        assert_equal_descriptors(local, analyze(runs, client=client, keep_on_workers=keep, **options))


@pytest.mark.parametrize("with_reference", [True, False], ids=["reference", "refless"])
def test_dask_analysis_equals_the_local_one_full_region(ensemble, client, with_reference):
    runs, ref = ensemble
    options = dict(reference=ref if with_reference else None, region="full")
    local = analyze(runs, **options)
    assert local.region["mode"] == "full" and local.sdpp.shape == (24, 40)
    assert_equal_descriptors(local, analyze(runs, client=client, **options))


def test_a_bad_run_is_reported_from_the_worker_as_locally(ensemble, client, tmp_path):
    from lterror.errors import InputError

    runs, _ = ensemble
    copy = shutil.copytree(runs, tmp_path / "runs")
    bad = sorted(copy.glob("*.exr"))[5]
    bad.write_bytes(bad.read_bytes()[:300])  # cut off: its decoding fails on a worker
    with pytest.raises(InputError, match=bad.name):
        analyze(copy, client=client)


def test_runs_from_hosts_of_unequal_speed_are_warned_about(tmp_path):
    """A study rendered on two nodes whose time per sample differs by 20 %: analyze_study warns,
    naming the pair and the hosts; at 5 % it does not."""
    from lterror.errors import LterrorWarning
    from lterror.runner import generate

    toml = tmp_path / "s.toml"
    toml.write_text('name = "hosts"\nseed = 1\nruns = 4\nresolution = [16, 16]\n[[scene]]\nname = "cornell"\n'
                    '[[algorithm]]\nname = "pt"\nrenderer = "mitsuba"\nspp = 2\n')
    out = tmp_path / "out"
    assert generate(toml, out=out, workers=1, progress=False).ok
    for factor, warned in ((1.2, True), (1.05, False)):
        with sqlite3.connect(out / "manifest.sqlite") as db:  # what two nodes would have recorded
            db.execute("UPDATE runs SET seconds = 1.0, host = 'node-a' WHERE idx < 2")
            db.execute("UPDATE runs SET seconds = ?, host = 'node-b' WHERE idx >= 2", (factor,))
        with pytest.warns(LterrorWarning) if warned else _no_host_warning() as record:
            analyze_study(out)
        if warned:
            text = " ".join(str(w.message) for w in record)
            assert "cornell/pt" in text and "node-a" in text and "node-b" in text and "10%" in text


class _no_host_warning:
    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self.record = self._ctx.__enter__()
        warnings.simplefilter("always")
        return self.record

    def __exit__(self, *exc):
        self._ctx.__exit__(*exc)
        assert not [w for w in self.record if "hosts whose time per sample" in str(w.message)]
