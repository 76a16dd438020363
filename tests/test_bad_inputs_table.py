"""Hostile and careless inputs through the real command line, as a table (issue 10).

Every row is one command in a sandbox folder that holds a small example ensemble, a descriptor, a
study made with the command renderer and files of "the user's own". For each row the command must
exit with status 2 (1 for a usage error click reports), print exactly one error line that names the
file or option and contains the row's words, print no traceback, and, comparing a listing of the
sandbox before and after (every file's bytes), change nothing outside the row's output folder and lose
nothing inside it. The rows are the probes of docs/reliability.md; the per-item tests beside them
(tests/test_analysis_reliability.py, tests/test_generate_reliability.py, tests/report/) check the
behaviour in depth.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from lterror.example import ExampleModel, write_example
from lterror.io.images import read_image, write_exr

LTERROR = str(Path(sys.executable).with_name("lterror"))

# A command-line "renderer": a noisy grey image from its seed, written as EXR by lterror's own writer.
RENDERER = """\
import sys
import numpy as np
from lterror.io.images import write_exr
seed, spp, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rng = np.random.default_rng(seed)
write_exr(out, (0.5 + rng.standard_normal((8, 8, 3)) / np.sqrt(spp)).astype(np.float32))
"""


def _study_text(**algorithm) -> str:
    table = {"name": "pt", "renderer": "command", "spp": 2,
             "command": [sys.executable, "render.py", "{seed}", "{spp}", "{out}"], **algorithm}
    lines = [f"{k} = {json.dumps(v) if not isinstance(v, float) or np.isfinite(v) else v}"
             for k, v in table.items()]
    return ('name = "s"\nseed = 1\nruns = 3\nresolution = [8, 8]\n[[scene]]\nname = "sc"\nfile = "scene.txt"\n'
            "[[algorithm]]\n" + "\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """The sandbox every row starts from (copied per row)."""
    root = tmp_path_factory.mktemp("hostile")
    write_example(root / "ex", runs=4, spp=4, seed=5, model=ExampleModel(width=16, height=16))
    (root / "render.py").write_text(RENDERER)
    (root / "scene.txt").write_text("a scene file\n")
    (root / "study.toml").write_text(_study_text())
    (root / "precious.txt").write_text("the user's own file\n")
    (root / "paper" / "figures").mkdir(parents=True)
    (root / "paper" / "figures" / "fig1.pdf").write_text("the user's figure\n")
    (root / "paper" / "index.html").write_text("<p>the user's page</p>\n")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    for args in (["generate", "study.toml", "--out", "st", "--no-progress"],
                 ["analyze", "ex/runs", "--reference", "ex/reference.exr", "--name", "pt", "--out", "desc"]):
        proc = subprocess.run([LTERROR, *args], cwd=root, capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
    return root


@dataclass
class Row:
    name: str
    args: list[str]
    words: tuple[str, ...]
    setup: Callable[[Path], None] | None = None
    out: str | None = None  # the one place the command may write (relative to the sandbox)
    code: int = 2


def _edit_json(rel: str, **changes):
    def edit(root: Path):
        p = root / rel
        meta = json.loads(p.read_text())
        for k, v in changes.items():
            if v is None:
                meta.pop(k, None)
            else:
                meta[k] = v
        p.write_text(json.dumps(meta))
    return edit


def _truncate(rel: str, size: int):
    def cut(root: Path):
        with open(root / rel, "r+b") as fh:
            fh.truncate(size)
    return cut


def _nan_reference(root: Path):
    ref = read_image(root / "ex" / "reference.exr")
    ref[1, 1] = np.nan
    write_exr(root / "nanref.exr", ref)


def _first_run(root: Path) -> Path:
    return sorted((root / "ex" / "runs").glob("*.exr"))[0]


def _link_run(root: Path):
    (root / "ex" / "runs" / "zz-link.exr").symlink_to(_first_run(root).name)


def _copy_run(root: Path):
    """A copy of run 0 listed in the manifest as a run of its own (own seed)."""
    shutil.copy(_first_run(root), root / "ex" / "runs" / "zz-copy.exr")
    manifest = root / "ex" / "runs" / "manifest.csv"
    first = manifest.read_text().splitlines()[1].split(",")
    with open(manifest, "a") as fh:
        fh.write(f"zz-copy.exr,{first[1]},{first[2]},999\n")


def _repeat_seed(root: Path):
    p = root / "ex" / "runs" / "manifest.csv"
    lines = p.read_text().splitlines()
    lines[2] = ",".join(lines[2].split(",")[:3] + [lines[1].split(",")[3]])
    p.write_text("\n".join(lines) + "\n")


def _manifest_header(header: str):
    def write(root: Path):
        p = root / "ex" / "runs" / "manifest.csv"
        lines = p.read_text().splitlines()
        p.write_text("\n".join([header, *lines[1:]]) + "\n")
    return write


def _drop_manifest_row(root: Path):
    p = root / "ex" / "runs" / "manifest.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:1] + lines[2:]) + "\n")


def _descriptor_twice(root: Path):
    """The descriptor saved again under another name: one ensemble, two "algorithms"."""
    shutil.copy(root / "desc" / "pt.npz", root / "desc" / "again.npz")
    meta = json.loads((root / "desc" / "pt.json").read_text())
    meta["name"] = "pt again"
    (root / "desc" / "again.json").write_text(json.dumps(meta))


def _study(**algorithm):
    def write(root: Path):
        text = _study_text(**algorithm)
        (root / "bad.toml").write_text(text)
    return write


def _lock_symlink(root: Path):
    (root / "st" / ".lterror.lock").unlink(missing_ok=True)
    (root / "st" / ".lterror.lock").symlink_to(root / "precious.txt")


def _user_json(root: Path):
    (root / "desc" / "notes.json").write_text('{"mine": true}')


ROWS = [
    # the same run twice
    Row("one file twice", ["analyze", "ex/runs/00000_seed500000.exr", "ex/runs/00000_seed500000.exr"],
        ("00000_seed500000.exr", "given twice")),
    Row("one folder twice", ["analyze", "ex/runs", "ex/runs"], ("given twice",)),
    Row("a symlink to a run", ["analyze", "ex/runs"], ("zz-link.exr", "the same file"), setup=_link_run),
    Row("a copy of a run", ["analyze", "ex/runs"], ("zz-copy.exr", "same image"), setup=_copy_run),
    Row("manifest.csv without a path column", ["analyze", "ex/runs"],
        ("manifest.csv", "not a run manifest", "'file,spp,seconds,seed'", "path,spp,seconds"),
        setup=_manifest_header("file,spp,seconds,seed")),
    Row("a run left out of manifest.csv", ["analyze", "ex/runs"],
        ("00000_seed500000.exr", "manifest.csv has no row for it", "--spp/--seconds"), setup=_drop_manifest_row),
    Row("one ensemble under two names", ["compare", "desc"], ("share 4 runs", "independent ensembles"),
        setup=_descriptor_twice),
    Row("one seed twice in manifest.csv", ["analyze", "ex/runs"], ("seed 500000", "not independent"),
        setup=_repeat_seed),
    # references and output folders
    Row("a NaN reference", ["analyze", "ex/runs", "--reference", "nanref.exr", "--out", "o"],
        ("nanref.exr", "NaN or Inf"), setup=_nan_reference, out="o"),
    Row("a reference that is a folder", ["analyze", "ex/runs", "--reference", "ex"], ("ex", "is a folder")),
    Row("--out an existing file", ["analyze", "ex/runs", "--out", "precious.txt"],
        ("precious.txt", "is a file")),
    Row("--cache-dir missing", ["analyze", "ex/runs", "--cache-dir", "nowhere"], ("nowhere", "does not exist")),
    Row("--out over a file of the user's", ["analyze", "ex/runs", "--name", "notes", "--out", "desc"],
        ("notes.json", "not an lterror descriptor"), setup=_user_json, out="desc"),
    Row("--out over another ensemble's descriptor", ["analyze", "ex/runs", "--name", "PT", "--out", "desc"],
        ("pt.json", "would overwrite it"), out="desc"),
    # damaged or edited descriptors
    Row("a truncated NPZ", ["plot", "ese", "desc/pt.json", "--out", "f.png"], ("pt.npz", "truncated or corrupt"),
        setup=_truncate("desc/pt.npz", 300)),
    Row("a zero-byte NPZ", ["report", "desc", "--out", "rep"], ("pt.npz",), setup=_truncate("desc/pt.npz", 0),
        out="rep"),
    Row("a JSON without mse_ci95", ["report", "desc", "--out", "rep"], ("pt.json", "mse_ci95"),
        setup=_edit_json("desc/pt.json", mse_ci95=None), out="rep"),
    Row("format_version 999", ["report", "desc", "--out", "rep"], ("pt.json", "newer than"),
        setup=_edit_json("desc/pt.json", format_version=999), out="rep"),
    Row("NaN mse in the JSON", ["report", "desc", "--out", "rep"], ("pt.json", "not a finite number"),
        setup=_edit_json("desc/pt.json", mse=float("nan")), out="rep"),
    # the report never deletes or overwrites what it did not write
    Row("report into a folder of the user's", ["report", "desc", "--out", "paper"], ("paper", "--force"),
        out="paper"),
    # example
    Row("example --seed -1", ["example", "e", "--seed", "-1"], ("--seed",), out="e"),
    Row("example over the user's folder", ["example", "paper", "--runs", "2"], ("paper", "not an lterror example"),
        out="paper"),
    # studies read up front
    Row("target_seconds = inf", ["generate", "bad.toml", "--out", "g"], ("target_seconds",),
        setup=_study(spp=None, target_seconds=float("inf")), out="g"),
    Row("timeout = inf", ["generate", "bad.toml", "--out", "g"], ("timeout",), setup=_study(timeout=float("inf")),
        out="g"),
    Row("cwd that does not exist", ["generate", "bad.toml", "--out", "g"], ("cwd", "/nonexistent"),
        setup=_study(cwd="/nonexistent"), out="g"),
    Row("cwd = 5", ["generate", "bad.toml", "--out", "g"], ("cwd",), setup=_study(cwd=5), out="g"),
    Row("a lock file that is a symlink", ["generate", "study.toml", "--out", "st", "--no-progress"],
        (".lterror.lock",), setup=_lock_symlink, out="st"),
]


def _listing(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            out[rel] = "link:" + os.readlink(p)
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _clean_study(text: str) -> str:
    # a row's study table is written from a dict: drop keys set to None (spp replaced by a target)
    return "\n".join(ln for ln in text.splitlines() if not ln.endswith("= null")) + "\n"


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_hostile_input(row, template, tmp_path):
    root = Path(shutil.copytree(template, tmp_path / "sandbox", symlinks=True))
    if row.setup is not None:
        row.setup(root)
        if (root / "bad.toml").exists():
            (root / "bad.toml").write_text(_clean_study((root / "bad.toml").read_text()))
    before = _listing(root)
    proc = subprocess.run([LTERROR, *row.args], cwd=root, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    said = proc.stdout + proc.stderr
    assert proc.returncode == row.code, said
    assert "Traceback" not in said, said
    errors = [ln for ln in said.splitlines() if ln.startswith(("lterror: error:", "Error:"))]
    assert len(errors) == 1, said
    for w in row.words:
        assert w in said, f"{w!r} not in {said!r}"
    after = _listing(root)
    inside = (lambda rel: row.out is not None and (rel == row.out or rel.startswith(row.out + "/")))
    changed = sorted(rel for rel in set(before) | set(after)
                     if before.get(rel) != after.get(rel) and not inside(rel))
    assert not changed, f"touched outside the output: {changed}"
    lost = sorted(rel for rel in before if inside(rel) and before[rel] != after.get(rel))
    assert not lost, f"lost or changed inside the output: {lost}"


# -- what already held when the hostile user tried it, kept so -----------------------------------

def _sandbox(template: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(template, tmp_path / "sandbox", symlinks=True))


@pytest.mark.slow
def test_held_command_templates_never_reach_a_shell(template, tmp_path):
    root = _sandbox(template, tmp_path)
    hostile = ["$(touch pwned1)", "`touch pwned2`", "; touch pwned3", "| touch pwned4", "&& touch pwned5"]
    text = _study_text(command=[sys.executable, "render.py", "{seed}", "{spp}", "{out}", *hostile])
    (root / "shell.toml").write_text(text)
    proc = subprocess.run([LTERROR, "generate", "shell.toml", "--out", "sh", "--no-progress"], cwd=root,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert not list(root.rglob("pwned*")) and not list(Path("/tmp").glob("pwned*"))


@pytest.mark.slow
def test_held_hostile_names_stay_inside_the_study(template, tmp_path):
    root = _sandbox(template, tmp_path)
    text = _study_text(name="../../../escape").replace('name = "sc"', 'name = "/etc/../.."')
    text += text[text.index("[[algorithm]]"):].replace('"../../../escape"', '"CON"')
    (root / "names.toml").write_text(text)
    before = set(_listing(root))
    proc = subprocess.run([LTERROR, "generate", "names.toml", "--out", "n", "--no-progress"], cwd=root,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    new = set(_listing(root)) - before
    assert new and all(rel.startswith("n/") for rel in new), sorted(new)
    assert {Path(rel).parent.as_posix() for rel in new if rel.endswith(".exr")} == {"n/runs/etc/escape",
                                                                                    "n/runs/etc/con_"}


@pytest.mark.slow
def test_held_a_second_generate_on_one_study_is_refused(template, tmp_path):
    root = _sandbox(template, tmp_path)
    (root / "slow.py").write_text("import time, runpy, sys\ntime.sleep(2)\nrunpy.run_path('render.py', run_name='__main__')\n")
    (root / "slow.toml").write_text(_study_text(command=[sys.executable, "slow.py", "{seed}", "{spp}", "{out}"]))
    first = subprocess.Popen([LTERROR, "generate", "slow.toml", "--out", "busy", "--no-progress"], cwd=root,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        lock = root / "busy" / ".lterror.lock"
        for _ in range(200):  # the first one holds the lock once it has written its pid there
            if lock.is_file() and lock.read_text().strip() == str(first.pid):
                break
            first.poll()
            assert first.returncode is None, "the first generate ended before the test could start"
            import time

            time.sleep(0.05)
        second = subprocess.run([LTERROR, "generate", "slow.toml", "--out", "busy", "--no-progress"], cwd=root,
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert f"another `lterror generate` (pid {first.pid})" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        first.kill()
        first.wait()
