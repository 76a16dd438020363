"""Input and output: images (EXR, PFM, HDR, NPY), run sets with their metadata, atomic writes."""

from lterror.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text
from lterror.io.images import read_image, write_exr

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "read_image", "write_exr"]
