"""lterror.io.arrays.write_npz: the same .npz as np.savez, read back by np.load."""

import io

import numpy as np
import pytest

from lterror.io.arrays import write_npz


def _arrays():
    rng = np.random.default_rng(7)
    return {
        "plane": rng.standard_normal((33, 17)),
        "fortran": np.asfortranarray(rng.standard_normal((5, 9))),
        "strided": rng.standard_normal((8, 8))[::2, 1::3],
        "float32": rng.standard_normal((4, 3, 3)).astype(np.float32),
        "ints": np.arange(11, dtype=np.int32),
        "scalar": np.float64(np.nan),
        "count": np.int64(400),
        "token": np.array("0123456789abcdef"),
        "empty": np.zeros((0, 4)),
        "flags": np.array([True, False, True]),
    }


def test_write_npz_reads_back_as_np_savez_wrote_it(tmp_path):
    arrays = _arrays()
    ours, theirs = tmp_path / "ours.npz", tmp_path / "theirs.npz"
    with open(ours, "wb") as fh:
        write_npz(fh, arrays)
    np.savez(theirs, **arrays)
    with np.load(ours) as a, np.load(theirs) as b:
        assert a.files == b.files == list(arrays)
        for name in arrays:
            assert a[name].dtype == b[name].dtype, name
            assert a[name].shape == b[name].shape, name
            assert a[name].flags.f_contiguous == b[name].flags.f_contiguous, name
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    # byte for byte the same members (the zip's own timestamps aside)
    import zipfile

    with zipfile.ZipFile(ours) as za, zipfile.ZipFile(theirs) as zb:
        for name in za.namelist():
            assert za.read(name) == zb.read(name), name


def test_write_npz_refuses_object_arrays():
    with pytest.raises(ValueError, match="object array"):
        write_npz(io.BytesIO(), {"bad": np.array([object()], dtype=object)})


def test_write_npz_header_2_0_for_a_long_header():
    # a structured dtype with many fields needs more than format 1.0's 65535-byte header
    dtype = np.dtype([(f"field_{i:05d}_" + "x" * 40, "<f8") for i in range(1500)])
    value = np.zeros(2, dtype=dtype)
    buf = io.BytesIO()
    write_npz(buf, {"wide": value})
    buf.seek(0)
    with np.load(buf, max_header_size=200_000) as z:
        assert z["wide"].dtype == dtype
