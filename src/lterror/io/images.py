"""Reading and writing linear HDR images.

Supported inputs: OpenEXR (half or float, scanline or tiled, RGB, RGBA with alpha ignored, or a
single ``Y`` channel) through the official ``OpenEXR`` bindings, PFM, Radiance ``.hdr`` (RGBE) and
``.npy``. Every reader returns a ``float32`` array of shape ``(H, W, C)`` with ``C`` = 1 or 3, rows
top to bottom (``.npy`` files of float64 stay float64). 8-bit formats are refused: they hold tone-mapped, quantised values, whose error is
not the renderer's.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from lterror.errors import InputError
from lterror.io.atomic import atomic_path

EXR_SUFFIXES = (".exr",)
HDR_SUFFIXES = (".hdr", ".rgbe", ".pic")
SUPPORTED_SUFFIXES = EXR_SUFFIXES + (".pfm", ".npy") + HDR_SUFFIXES
EIGHT_BIT_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".webp", ".ppm", ".pgm", ".tga")
_EIGHT_BIT_MAGIC = {b"\x89PNG": "PNG", b"\xff\xd8\xff": "JPEG", b"GIF8": "GIF", b"BM": "BMP"}


def is_image_path(path: str | os.PathLike) -> bool:
    """True when ``path`` has the suffix of a format :func:`read_image` reads."""
    return Path(path).suffix.lower() in SUPPORTED_SUFFIXES


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Decode a linear HDR image.

    Parameters
    ----------
    path : path-like
        An ``.exr``, ``.pfm``, ``.hdr`` or ``.npy`` file.

    Returns
    -------
    numpy.ndarray
        ``float32`` (``float64`` for a float64 ``.npy``), shape ``(H, W, C)`` with ``C`` = 3 (RGB) or 1
        (luminance), first row on top.

    Raises
    ------
    InputError
        The file is missing, truncated, corrupt, 8-bit, or has no usable channels; the message
        names the file.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in EIGHT_BIT_SUFFIXES:
        raise InputError(_eight_bit_message(p, suffix.lstrip(".").upper()))
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not an image file; give the image's path")
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    if suffix in EXR_SUFFIXES:
        img = _read_exr(p)
    elif suffix == ".pfm":
        img = _read_pfm(p)
    elif suffix in HDR_SUFFIXES:
        img = _read_hdr(p)
    elif suffix == ".npy":
        img = _read_npy(p)
    else:
        with open(p, "rb") as fh:
            head = fh.read(4)
        for magic, kind in _EIGHT_BIT_MAGIC.items():
            if head.startswith(magic):
                raise InputError(_eight_bit_message(p, kind))
        raise InputError(
            f"{p}: unsupported image format {suffix or '(no suffix)'}; "
            f"use one of {', '.join(SUPPORTED_SUFFIXES)}"
        )
    if img.ndim != 3 or img.shape[2] not in (1, 3):
        raise InputError(f"{p}: expected an image with 1 or 3 channels, got shape {img.shape}")
    return img


def _eight_bit_message(p: Path, kind: str) -> str:
    return (
        f"{p}: {kind} is an 8-bit, tone-mapped format and cannot be analysed (its error is the "
        "tone mapper's and the quantiser's, not the renderer's); write the renderer's linear output "
        "as EXR, PFM, HDR or NPY instead"
    )


def open_exr(p: Path, *, separate_channels: bool):
    """``OpenEXR.File(p)``, or :class:`InputError` naming the file where the bindings read its
    header but none of its pixel data: for a file cut short there they raise nothing, print a
    warning of their own and return a file of no parts, whose ``channels()`` then fails with
    "Invalid part index". Other failures raise as the bindings raise them."""
    import OpenEXR

    f = OpenEXR.File(str(p), separate_channels=separate_channels)
    if not f.parts:
        raise InputError(f"{p}: OpenEXR read the header but not the pixel data ({p.stat().st_size} bytes); "
                         "the file is truncated or corrupt, render it again")
    return f


def _read_exr(p: Path) -> np.ndarray:
    try:
        channels = open_exr(p, separate_channels=False).channels()
    except InputError:
        raise
    except Exception as exc:  # the bindings raise RuntimeError for truncated or corrupt files
        raise InputError(f"{p}: cannot decode OpenEXR file ({exc}); the file is truncated or corrupt, "
                         "render it again") from None
    if "RGB" in channels or "RGBA" in channels:
        data = channels["RGB"].pixels if "RGB" in channels else channels["RGBA"].pixels[..., :3]
    elif "Y" in channels:
        data = channels["Y"].pixels[..., None]
    else:
        names = ", ".join(sorted(channels)) or "none"
        raise InputError(f"{p}: no R, G, B or Y channels in the default layer (found: {names}); "
                         "write the beauty pass as R, G, B (or Y)")
    if data.dtype not in (np.float16, np.float32):
        raise InputError(f"{p}: channel type {data.dtype} is not a float; lterror needs linear "
                         "half or float pixels")
    return np.ascontiguousarray(data, dtype=np.float32)


def _read_pfm(p: Path) -> np.ndarray:
    raw = p.read_bytes()
    m = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw)
    if not m:
        raise InputError(f"{p}: not a PFM file (bad header); expected 'PF' or 'Pf', size and scale")
    color = m.group(1) == b"PF"
    w, h, scale = int(m.group(2)), int(m.group(3)), float(m.group(4))
    c = 3 if color else 1
    n = w * h * c
    body = raw[m.end():]
    if len(body) < 4 * n:
        raise InputError(f"{p}: truncated PFM file ({len(body)} of {4 * n} pixel bytes); render it again")
    dtype = "<f4" if scale < 0 else ">f4"
    img = np.frombuffer(body, dtype=dtype, count=n).reshape(h, w, c)
    return np.ascontiguousarray(img[::-1], dtype=np.float32)  # PFM rows go bottom to top


def _read_npy(p: Path) -> np.ndarray:
    try:
        arr = np.load(p, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{p}: cannot read .npy file ({exc})") from None
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputError(f"{p}: .npy array has dtype {arr.dtype}; lterror needs linear float data "
                         "(integer arrays are usually 8-bit tone-mapped images)")
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[..., :3]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3):
        raise InputError(f"{p}: .npy array of shape {arr.shape}; expected (H, W), (H, W, 1), (H, W, 3) or (H, W, 4)")
    # float64 keeps its precision all the way to the descriptor; half and float32 become float32
    return np.ascontiguousarray(arr, dtype=np.float64 if arr.dtype == np.float64 else np.float32)


def _read_hdr(p: Path) -> np.ndarray:
    raw = p.read_bytes()
    if not (raw.startswith(b"#?RADIANCE") or raw.startswith(b"#?RGBE")):
        raise InputError(f"{p}: not a Radiance HDR file (missing '#?RADIANCE' signature)")
    end = raw.find(b"\n\n")
    if end < 0:
        raise InputError(f"{p}: truncated Radiance HDR header")
    header = raw[:end].decode("ascii", "replace")
    fmt = re.search(r"FORMAT=(\S+)", header)
    if fmt and fmt.group(1) != "32-bit_rle_rgbe":
        raise InputError(f"{p}: Radiance format {fmt.group(1)} is not supported; use 32-bit_rle_rgbe")
    nl = raw.find(b"\n", end + 2)
    res = raw[end + 2:nl].decode("ascii", "replace").split() if nl > 0 else []
    if len(res) != 4 or res[0] != "-Y" or res[2] != "+X":
        raise InputError(f"{p}: unsupported Radiance resolution line {' '.join(res)!r}; expected '-Y H +X W'")
    h, w = int(res[1]), int(res[3])
    data = np.frombuffer(raw, dtype=np.uint8, offset=nl + 1)
    rgbe = _decode_rgbe_scanlines(data, h, w, p)
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e == 0, 0.0, np.ldexp(1.0, e - 136)).astype(np.float64)
    return (rgbe[..., :3].astype(np.float64) * scale[..., None]).astype(np.float32)


def _decode_rgbe_scanlines(data: np.ndarray, h: int, w: int, p: Path) -> np.ndarray:
    out = np.empty((h, w, 4), dtype=np.uint8)
    pos = 0
    truncated = InputError(f"{p}: truncated Radiance HDR pixel data; write the file again")
    rle = 8 <= w < 32768 and data.size >= 4 and data[0] == 2 and data[1] == 2 and not data[2] & 0x80
    if not rle:
        if data.size < h * w * 4:
            raise truncated
        return data[: h * w * 4].reshape(h, w, 4).copy()
    for y in range(h):
        if pos + 4 > data.size:
            raise truncated
        if data[pos] != 2 or data[pos + 1] != 2 or (int(data[pos + 2]) << 8 | int(data[pos + 3])) != w:
            raise InputError(f"{p}: corrupt run-length encoded scanline {y}")
        pos += 4
        for c in range(4):
            x = 0
            row = out[y, :, c]
            while x < w:
                if pos >= data.size:
                    raise truncated
                count = int(data[pos])
                pos += 1
                if count > 128:
                    count -= 128
                    if pos >= data.size or x + count > w:
                        raise InputError(f"{p}: corrupt run-length encoded scanline {y}")
                    row[x:x + count] = data[pos]
                    pos += 1
                else:
                    if count == 0 or x + count > w or pos + count > data.size:
                        raise InputError(f"{p}: corrupt run-length encoded scanline {y}")
                    row[x:x + count] = data[pos:pos + count]
                    pos += count
                x += count
    return out


#: OpenEXR compressions write_exr offers (all lossless)
EXR_COMPRESSIONS = ("zip", "none")


def write_exr(path: str | os.PathLike, image: np.ndarray, *, half: bool = False, tiled: bool = False,
              compression: str = "zip") -> None:
    """Write a linear image as an OpenEXR file, atomically.

    Parameters
    ----------
    path : path-like
        Target ``.exr`` path. The data goes to a temporary name (not ending in ``.exr``) in the same
        folder first and is renamed into place once complete.
    image : numpy.ndarray
        ``(H, W)``, ``(H, W, 1)`` (written as ``Y``), ``(H, W, 3)`` or ``(H, W, 4)``.
    half : bool, optional
        Store 16-bit half floats instead of 32-bit floats.
    tiled : bool, optional
        Write a tiled file (32x32 tiles) instead of scanlines.
    compression : {"zip", "none"}, optional
        Lossless compression. Monte Carlo noise barely compresses (ZIP saves about 2 % on a
        short run) while ZIP costs about 2 ms per 128x128 image to write and more to read, so the
        study runner writes its runs uncompressed.
    """
    import OpenEXR

    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4):
        raise ValueError(f"write_exr: expected (H, W[, 1|3|4]) pixels, got shape {img.shape}")
    img = np.ascontiguousarray(img, dtype=np.float16 if half else np.float32)
    key = {1: "Y", 3: "RGB", 4: "RGBA"}[img.shape[2]]
    pixels = img[..., 0] if key == "Y" else img
    if compression not in EXR_COMPRESSIONS:
        raise ValueError(f"write_exr: compression={compression!r}; allowed: {', '.join(EXR_COMPRESSIONS)}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION if compression == "zip" else OpenEXR.NO_COMPRESSION,
              "type": OpenEXR.tiledimage if tiled else OpenEXR.scanlineimage}
    if tiled:
        td = OpenEXR.TileDescription()
        td.xSize = td.ySize = 32
        header["tiles"] = td
    with atomic_path(path) as tmp:
        OpenEXR.File(header, {key: np.ascontiguousarray(pixels)}).write(str(tmp))
