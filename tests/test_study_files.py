"""A study whose scene is a renderer's own scene file: generation with the file's own settings."""

from __future__ import annotations

from pathlib import Path

from lterror.io import read_image
from lterror.manifest import Manifest
from lterror.runner import generate

# Mitsuba 3 scene with its own 24x16 film; the study gives no resolution, so this size is kept
SCENE_XML = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="16"/></film>
  </sensor>
  <shape type="sphere"><bsdf type="diffuse"/></shape>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
</scene>
"""

STUDY = """
name = "own film"
seed = 3
runs = 3
[[scene]]
name = "sphere"
file = "x.xml"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
max_depth = 3
spp = 2
"""


def test_file_scene_without_resolution_keeps_the_files_size(tmp_path: Path):
    (tmp_path / "x.xml").write_text(SCENE_XML)
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY)
    summary = generate(toml, out=tmp_path / "out", workers=1, progress=False)
    assert summary.ok and summary.done == 3, summary.format()
    m = Manifest(tmp_path / "out")
    rows = m.runs(algorithm="pt")
    m.close()
    assert len(rows) == 3 and len({r["seed"] for r in rows}) == 3
    for r in rows:
        assert r["status"] == "done"
        assert (r["extra"]["width"], r["extra"]["height"]) == (24, 16)  # the size really rendered
        img = read_image(tmp_path / "out" / r["path"])
        assert img.shape == (16, 24, 3) and img.mean() > 0.05
