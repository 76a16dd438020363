"""Arrays to disk: an uncompressed ``.npz`` written without copies.

``np.savez`` writes each array into its zip entry through ``tobytes`` in 16 MB pieces, a copy of
every array into fresh memory before the copy into the file (0.05-0.08 s for a 64 MB descriptor
here, of which the zip's CRC-32 is 0.01 s). :func:`write_npz` hands the arrays' own buffers to the
zip entries, so the only copy is the kernel's into the file. The file is an ordinary ``.npz``
(stored, zip64 where needed, ``.npy`` format 1.0 or 2.0 per member): ``np.load`` reads it.
"""

from __future__ import annotations

import zipfile
from typing import BinaryIO, Mapping

import numpy as np


def write_npz(fh: BinaryIO, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` to the open binary file ``fh`` as an uncompressed ``.npz``, as
    ``np.savez(fh, **arrays)`` does (same member names ``NAME.npy``, same headers), without its
    intermediate copies. Object arrays are refused (``ValueError``): a descriptor holds none."""
    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            array = np.asanyarray(value)
            if array.dtype.hasobject:
                raise ValueError(f"write_npz: {name} is an object array; only plain arrays are written")
            if not (array.flags.c_contiguous or array.flags.f_contiguous):
                array = np.ascontiguousarray(array)
            header = np.lib.format.header_data_from_array_1_0(array)
            with zf.open(f"{name}.npy", mode="w", force_zip64=True) as member:
                # format 2.0 only where 1.0's 16-bit header length does not suffice, as numpy does
                try:
                    np.lib.format.write_array_header_1_0(member, header)
                except ValueError:
                    np.lib.format.write_array_header_2_0(member, header)
                if array.size:
                    # an F-ordered array's buffer is its memory order, which its header says
                    order = "F" if array.flags.f_contiguous and not array.flags.c_contiguous else "C"
                    member.write(memoryview(array.reshape(-1, order=order).view(np.uint8)))
