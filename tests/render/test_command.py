"""The command-line backend against a real renderer CLI: the `mitsuba` command of the Mitsuba 3 wheel."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from lterror.errors import RenderError, StudyError
from lterror.manifest import Manifest
from lterror.render.command import CommandBackend, expand
from lterror.render.mitsuba import configure_llvm, llvm_library_version
from lterror.runner import generate

MITSUBA = str(Path(sys.executable).with_name("mitsuba"))

# Mitsuba 3 scene with the budget, seed and size as $-parameters the command line sets with -D
SCENE_XML = """<scene version="3.0.0">
  <default name="spp" value="4"/><default name="seed" value="0"/>
  <default name="width" value="32"/><default name="height" value="32"/>
  <integrator type="path"><integer name="max_depth" value="4"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/><integer name="seed" value="$seed"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
      <rfilter type="box"/><string name="pixel_format" value="rgb"/></film>
  </sensor>
  <shape type="sphere"><bsdf type="diffuse"/></shape>
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="90"/><translate value="0,2,1"/></transform>
    <emitter type="area"><rgb name="radiance" value="5"/></emitter></shape>
</scene>
"""

# No "-t {threads}": Mitsuba 3's CLI deadlocks writing the EXR with one thread (docs/generation.md).
TEMPLATE = [MITSUBA, "-D", "spp={spp}", "-D", "seed={seed}", "-D", "width={width}", "-D", "height={height}",
            "-o", "{out}", "{scene}"]


@pytest.fixture()
def scene_file(tmp_path) -> Path:
    p = tmp_path / "sphere.xml"
    p.write_text(SCENE_XML)
    return p


def test_expand_and_validate():
    assert expand("--seed={seed}", {"seed": 7}) == "--seed=7"
    assert expand("{{x}}-{spp}", {"spp": 2}) == "{x}-2"
    ok = {"command": TEMPLATE}
    CommandBackend.validate(ok)
    for cmd, msg in [(["x"], "must contain {out}"), ("mitsuba {out}", "list of strings"),
                     ([MITSUBA, "{out}", "{seed}", "{spp}", "{sed}"], r"unknown placeholder \{sed\}"),
                     ([MITSUBA, "{out}", "{spp}"], r"\{seed\}"),
                     (["no-such-renderer-xyz", "{out}", "{seed}", "{spp}"], "not an executable")]:
        with pytest.raises(StudyError, match=msg):
            CommandBackend.validate({"command": cmd})
    with pytest.raises(StudyError, match="output = 'png'.*exr, pfm"):
        CommandBackend.validate({"command": TEMPLATE, "output": "png"})


def test_cwd_and_program_are_checked_when_the_study_is_read(tmp_path):
    """A missing cwd used to be reported in every run as "no such program", cwd = 5 as a TypeError."""
    with pytest.raises(StudyError, match="cwd = '/nonexistent' is not an existing folder"):
        CommandBackend.validate({"command": TEMPLATE, "cwd": "/nonexistent"})
    with pytest.raises(StudyError, match="cwd = 5 must be the path of a folder"):
        CommandBackend.validate({"command": TEMPLATE, "cwd": 5})
    CommandBackend.validate({"command": TEMPLATE, "cwd": str(tmp_path)})
    script = tmp_path / "render.sh"
    script.write_text("#!/bin/sh\n")
    with pytest.raises(StudyError, match=r"command\[0\] = .*render.sh' is not executable.*chmod \+x"):
        CommandBackend.validate({"command": [str(script), "{seed}", "{spp}", "{out}"]})


def test_mitsuba_cli_renders_runs(scene_file):
    b = CommandBackend()
    b.prepare(scene_file, {"command": TEMPLATE, "timeout": 60}, resolution=(32, 24), threads=1)
    try:
        r1 = b.render(seed=5, spp=4)
        r2 = b.render(seed=5, spp=4)
        r3 = b.render(seed=6, spp=4)
    finally:
        b.close()
    assert r1.image.shape == (24, 32, 3) and r1.image.dtype == np.float32
    assert r1.image.mean() > 0.01  # the lit sphere
    assert r1.seconds > 0 and r1.cpu_seconds > 0 and r1.spp == 4
    assert np.array_equal(r1.image, r2.image)  # same seed, same image (Mitsuba's path tracer)
    assert not np.array_equal(r1.image, r3.image)


def test_broken_outputs_are_render_errors(scene_file, tmp_path):
    # mitsuba alone takes about 0.5 s to start: only the sleeping command gets the short timeout
    cases = [
        ([MITSUBA, "-D", "spp={spp}", "-D", "seed={seed}", "-o", "{out}", str(tmp_path / "missing.xml")],
         r"(?s)exited with status \d+.*missing\.xml", 30),
        (["/bin/sh", "-c", ": $1 $2", "sh", "{seed}", "{spp}", "{out}"], "wrote no image", 30),
        (["/bin/sh", "-c", "echo junk > \"$3\"", "sh", "{seed}", "{spp}", "{out}"], "unreadable image", 30),
        (["/bin/sh", "-c", "sleep 5", "sh", "{seed}", "{spp}", "{out}"], "longer than timeout", 0.5),
    ]
    for cmd, msg, timeout in cases:
        b = CommandBackend()
        b.prepare(scene_file, {"command": cmd, "timeout": timeout}, resolution=(32, 32), threads=1)
        with pytest.raises(RenderError, match=msg):
            b.render(seed=1, spp=1)
        b.close()


def test_command_study_records_failures(scene_file, tmp_path):
    toml = tmp_path / "study.toml"
    broken = [MITSUBA, "-D", "spp={spp}", "-D", "seed={seed}", "-o", "{out}", "no-such-scene.xml"]
    toml.write_text(f"""
name = "cli"
seed = 5
runs = 2
retries = 0
resolution = [32, 32]
[[scene]]
name = "sphere"
file = "{scene_file.name}"
[[algorithm]]
name = "mitsuba cli"
renderer = "command"
spp = 4
command = {TEMPLATE!r}
[[algorithm]]
name = "broken"
renderer = "command"
spp = 4
command = {broken!r}
""".replace("'", '"'))
    summary = generate(toml, out=tmp_path / "out", workers=2, progress=False)
    assert not summary.ok and summary.done == 2 and len(summary.failed) == 2
    m = Manifest(tmp_path / "out")
    done = m.runs(algorithm="mitsuba cli")
    assert len(done) == 2 and all((tmp_path / "out" / r["path"]).is_file() for r in done)
    assert all(r["renderer"] == "command" and r["seconds"] > 0 and r["cpu_seconds"] > 0 for r in done)
    failed = m.runs(algorithm="broken", status="failed")
    assert len(failed) == 2
    for r in failed:
        assert "exited with status" in r["error"] and "no-such-scene.xml" in r["error"]
        assert not (tmp_path / "out" / r["path"]).exists()
    assert "no-such-scene.xml" in summary.format()


# a real child program that records the DRJIT_LIBLLVM_PATH it was started with and writes an image
ENV_PROBE = """
import os, sys
import numpy as np
from lterror.io import write_exr
out, seed, spp, log = sys.argv[1:5]
with open(log, "w") as fh:
    fh.write(os.environ.get("DRJIT_LIBLLVM_PATH", "<unset>"))
write_exr(out, np.full((4, 4, 3), 0.5, np.float32))
"""


def _probe(tmp_path, monkeypatch, **algo) -> tuple[str, dict]:
    script, log = tmp_path / "probe.py", tmp_path / "env.txt"
    script.write_text(ENV_PROBE)
    (tmp_path / "s.xml").write_text("<scene/>")
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)  # what the child sees must come from lterror
    b = CommandBackend()
    b.prepare(tmp_path / "s.xml", {"command": [sys.executable, str(script), "{out}", "{seed}", "{spp}", str(log)],
                                   **algo}, resolution=None, threads=1)
    try:
        r = b.render(seed=1, spp=1)
    finally:
        b.close()
    return log.read_text(), r.extra


def test_child_gets_the_detected_libllvm(tmp_path, monkeypatch):
    status = configure_llvm()
    if not status.usable:
        pytest.skip(f"no usable libLLVM here ({status.reason}): nothing to pass on")
    seen, extra = _probe(tmp_path, monkeypatch)
    assert seen == status.path and llvm_library_version(seen) >= 17
    assert extra["drjit_libllvm_path"] == status.path
    # the study's env wins
    seen, extra = _probe(tmp_path, monkeypatch, env={"DRJIT_LIBLLVM_PATH": "/opt/llvm/libLLVM.so.20"})
    assert seen == "/opt/llvm/libLLVM.so.20" == extra["drjit_libllvm_path"]


LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
LLVM_TEMPLATE = [MITSUBA, "-m", "llvm_ad_rgb"] + TEMPLATE[1:]


@pytest.mark.skipif(not Path(LLVM15).exists(), reason="needs Debian 12's libLLVM-15 to reproduce the abort")
def test_mitsuba_cli_llvm_variant_with_old_and_detected_llvm(scene_file, monkeypatch):
    if not configure_llvm().usable:
        pytest.skip("no libLLVM >= 17 here")
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    # LLVM 15 forced through the study's env: the CLI aborts, the error names the remedy
    b = CommandBackend()
    b.prepare(scene_file, {"command": LLVM_TEMPLATE, "timeout": 60, "env": {"DRJIT_LIBLLVM_PATH": LLVM15}},
              resolution=(16, 16), threads=1)
    with pytest.raises(RenderError, match=r"after 'LLVM ERROR: Cannot select.*libLLVM-15.*libllvm19"):
        b.render(seed=1, spp=2)
    b.close()
    # without it the child gets the library lterror detected and renders with llvm_ad_rgb
    b = CommandBackend()
    b.prepare(scene_file, {"command": LLVM_TEMPLATE, "timeout": 60}, resolution=(16, 16), threads=1)
    try:
        r = b.render(seed=1, spp=2)
    finally:
        b.close()
    assert r.image.shape == (16, 16, 3) and r.image.mean() > 0.01
    assert llvm_library_version(r.extra["drjit_libllvm_path"]) >= 17
