"""Image input, checked against an external implementation (OpenCV) where one exists."""

from __future__ import annotations

import numpy as np
import pytest

from lterror.errors import InputError
from lterror.io.images import read_image, write_exr

cv2 = pytest.importorskip("cv2")


@pytest.fixture
def rgb():
    return np.random.default_rng(3).uniform(0.0, 50.0, size=(13, 17, 3)).astype(np.float32)


@pytest.mark.parametrize("tiled", [False, True])
@pytest.mark.parametrize("half", [False, True])
@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip(tmp_path, rgb, tiled, half, channels):
    data = {1: rgb[..., :1], 3: rgb, 4: np.concatenate([rgb, np.ones_like(rgb[..., :1])], axis=2)}[channels]
    path = tmp_path / "x.exr"
    write_exr(path, data, half=half, tiled=tiled)
    img = read_image(path)
    expect = data[..., : min(channels, 3)].astype(np.float16 if half else np.float32).astype(np.float32)
    assert img.dtype == np.float32 and img.shape == (13, 17, 1 if channels == 1 else 3)
    np.testing.assert_array_equal(img, expect)
    assert not list(tmp_path.glob(".*partial")), "no temporary file is left behind"


def test_pfm_matches_opencv(tmp_path, rgb):
    path = tmp_path / "x.pfm"
    assert cv2.imwrite(str(path), rgb[..., ::-1])  # OpenCV stores BGR
    np.testing.assert_array_equal(read_image(path), rgb)
    gray = tmp_path / "g.pfm"
    assert cv2.imwrite(str(gray), rgb[..., 0])
    np.testing.assert_array_equal(read_image(gray)[..., 0], rgb[..., 0])


def test_radiance_hdr_matches_opencv(tmp_path, rgb):
    path = tmp_path / "x.hdr"
    assert cv2.imwrite(str(path), rgb[..., ::-1])  # run-length encoded RGBE
    ours = read_image(path)
    theirs = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[..., ::-1]
    np.testing.assert_allclose(ours, theirs, rtol=1e-6)
    # RGBE shares one exponent per pixel: 8 mantissa bits relative to the pixel's largest channel
    bound = rgb.max(axis=2, keepdims=True) * 2.0 ** -7
    assert np.all(np.abs(ours - rgb) <= bound)


def test_npy(tmp_path, rgb):
    np.save(tmp_path / "a.npy", rgb.astype(np.float64))
    np.testing.assert_array_equal(read_image(tmp_path / "a.npy"), rgb)
    np.save(tmp_path / "b.npy", (rgb * 4).astype(np.uint8))
    with pytest.raises(InputError, match="b.npy.*uint8"):
        read_image(tmp_path / "b.npy")


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_eight_bit_formats_are_refused_with_the_reason(tmp_path, rgb, suffix):
    path = tmp_path / f"run{suffix}"
    cv2.imwrite(str(path), rgb.astype(np.uint8))
    with pytest.raises(InputError, match=r"run\.(png|jpg).*8-bit.*tone-mapped"):
        read_image(path)


def test_misnamed_png_is_recognised(tmp_path, rgb):
    path = tmp_path / "run.img"
    cv2.imwrite(str(tmp_path / "t.png"), rgb.astype(np.uint8))
    path.write_bytes((tmp_path / "t.png").read_bytes())
    with pytest.raises(InputError, match="PNG is an 8-bit"):
        read_image(path)


def test_truncated_and_corrupt_files(tmp_path, rgb):
    write_exr(tmp_path / "ok.exr", rgb)
    data = (tmp_path / "ok.exr").read_bytes()
    (tmp_path / "trunc.exr").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.exr").write_bytes(b"not an exr at all" * 10)
    for name in ("trunc.exr", "junk.exr"):
        with pytest.raises(InputError, match=f"{name}.*(truncated|corrupt)"):
            read_image(tmp_path / name)
    cv2.imwrite(str(tmp_path / "ok.pfm"), rgb)
    (tmp_path / "trunc.pfm").write_bytes((tmp_path / "ok.pfm").read_bytes()[:200])
    with pytest.raises(InputError, match="trunc.pfm.*truncated"):
        read_image(tmp_path / "trunc.pfm")
    cv2.imwrite(str(tmp_path / "ok.hdr"), rgb)
    (tmp_path / "trunc.hdr").write_bytes((tmp_path / "ok.hdr").read_bytes()[:150])
    with pytest.raises(InputError, match="trunc.hdr.*(truncated|corrupt)"):
        read_image(tmp_path / "trunc.hdr")


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="nope.exr: no such file"):
        read_image(tmp_path / "nope.exr")
