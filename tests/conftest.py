"""Shared fixtures. Golden cases come from ../shared/golden (see its README)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# -- time budgets -------------------------------------------------------------------------------
# The whole suite (`make test`) must stay under SUITE_BUDGET seconds on 2 cores; `make check`
# (-m "not slow") is meant to take about a minute. Every test file has a budget: DEFAULT_FILE_BUDGET
# seconds (setup + call + teardown of its tests), or its own module-level BUDGET_SECONDS. Files over
# their budget, and a suite over its own, are listed at the end of the run (not failed: a loaded
# machine is slower); a test that takes more than a few seconds is marked @pytest.mark.slow.
SUITE_BUDGET = 12 * 60
DEFAULT_FILE_BUDGET = 30.0
_file_seconds: dict[str, float] = {}
_file_budget: dict[str, float] = {}


def pytest_collection_modifyitems(session, config, items):
    for item in items:
        module = getattr(item, "module", None)
        if module is not None:
            _file_budget[item.location[0]] = float(getattr(module, "BUDGET_SECONDS", DEFAULT_FILE_BUDGET))


def pytest_runtest_logreport(report):
    path = report.nodeid.split("::", 1)[0]
    _file_seconds[path] = _file_seconds.get(path, 0.0) + float(report.duration or 0.0)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _file_seconds:
        return
    total = sum(_file_seconds.values())
    over = sorted(((t, f) for f, t in _file_seconds.items() if t > _file_budget.get(f, DEFAULT_FILE_BUDGET)),
                  reverse=True)
    tr = terminalreporter
    if over or total > SUITE_BUDGET:
        tr.write_sep("-", "test files over their time budget")
        for t, f in over:
            tr.write_line(f"{t:7.1f} s  {f} (budget {_file_budget.get(f, DEFAULT_FILE_BUDGET):g} s)")
        if total > SUITE_BUDGET:
            tr.write_line(f"{total:7.1f} s  the whole run (suite budget {SUITE_BUDGET} s)")

GOLDEN = ROOT.parent / "shared" / "golden"
ARTIFACTS = ROOT / "test-artifacts"


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    if not GOLDEN.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"golden cases missing at {GOLDEN}: CI must provide ../shared/golden")
        pytest.skip(f"golden cases not found at {GOLDEN} (../shared/golden beside the repo)")
    return GOLDEN


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


TINY_STUDY = """
name = "tiny <b>study</b>"
seed = 7
runs = 8
resolution = [32, 32]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
sampler = "independent"
max_depth = 4
spp = 4
[[algorithm]]
name = "pt <i>ld</i>"
renderer = "mitsuba"
integrator = "path"
sampler = "ldsampler"
max_depth = 4
spp = 4
"""


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory) -> Path:
    """The one real renderer study of the suite, made once per session: Mitsuba 3 on cornell
    32x32, path tracing with the independent and with the low-discrepancy sampler (a name with
    HTML in it), 4 spp, 8 runs each. Returns the study directory (manifest.sqlite, runs/, with
    study.toml beside it). Tests must not modify it: use ``tiny_study_copy`` to write into one."""
    from lterror.runner import generate

    root = tmp_path_factory.mktemp("tiny-study")
    toml = root / "study.toml"
    toml.write_text(TINY_STUDY)
    out = root / "study"
    summary = generate(toml, out=out, progress=False)
    assert summary.ok, summary.format()
    return out


@pytest.fixture
def tiny_study_copy(tiny_study, tmp_path) -> Path:
    """A private copy of ``tiny_study`` that a test may analyse and report into."""
    import shutil

    return Path(shutil.copytree(tiny_study, tmp_path / "study"))


class Mounts:
    """Real small file systems for fault tests: a tmpfs of a given size (a full disk) that can be
    remounted read-only (a read-only mount). Needs root, as CI and the developers' machines have;
    elsewhere the tests that use it are skipped."""

    def __init__(self):
        self.mounted: list[Path] = []

    def tmpfs(self, path: Path, *, size: str = "4m") -> Path:
        import subprocess

        path.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here (needs root): {proc.stderr.strip()}")
        self.mounted.append(path)
        return path

    def read_only(self, path: Path) -> Path:
        import subprocess

        subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
        return path

    def unmount_all(self) -> None:
        import subprocess

        for p in reversed(self.mounted):
            subprocess.run(["umount", "-l", str(p)], capture_output=True)


@pytest.fixture
def mounts():
    m = Mounts()
    yield m
    m.unmount_all()


@pytest.fixture
def readonly_dir(mounts, tmp_path) -> Path:
    """An empty folder on a read-only file system."""
    return mounts.read_only(mounts.tmpfs(tmp_path / "ro", size="1m"))
