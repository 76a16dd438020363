"""Reading a render back: Blender writes a 32-bit uncompressed EXR (``write_still``) into a folder
in RAM and lterror reads it with OpenEXR (about 1 ms at 64x64; linear, the view transform is not
applied to EXR files). ``Render Result.pixels`` is empty in background mode, and an image loaded
through ``bpy.data.images`` has its rows bottom-up and stays in Blender's memory until removed;
the file read here is top row first, as lterror's images are."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from lterror.errors import RenderError


def ram_folder() -> Path:
    """A new private folder in ``/dev/shm`` (RAM) when there is one, else in the temp folder."""
    shm = Path("/dev/shm")
    base = str(shm) if shm.is_dir() and _writable(shm) else None
    return Path(tempfile.mkdtemp(prefix="lterror-cycles-", dir=base))


def _writable(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def read_render(path: Path) -> np.ndarray:
    """The EXR Blender wrote, as float32 ``(H, W, 3)``, top row first; the file is removed."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            channels = f.channels()
            if "RGB" in channels:
                image = np.array(channels["RGB"].pixels, dtype=np.float32)
            else:
                image = np.dstack([np.asarray(channels[k].pixels, dtype=np.float32) for k in "RGB"])
    except Exception as exc:  # OpenEXR raises RuntimeError or KeyError for a bad or partial file
        raise RenderError(f"cannot read Cycles' output {path} ({type(exc).__name__}: {exc})") from None
    finally:
        path.unlink(missing_ok=True)
    return np.ascontiguousarray(image[..., :3])


def remove_folder(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
