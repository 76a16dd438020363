"""The analysis region (METHOD.md section 3.3): one type for the analysis, the descriptor and the report."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from lterror.errors import InputError

__all__ = ["REGION_MODES", "Region"]

#: ``"center"``: the authors' centred power-of-two square; ``"full"``: the whole frame
REGION_MODES = ("center", "full")


@dataclass(frozen=True)
class Region:
    """Where in the frame the error is analysed: ``mode``, first row ``top``, first column
    ``left``, ``height`` and ``width`` in pixels. Stored in a descriptor as a dict of these keys."""

    mode: str
    top: int
    left: int
    height: int
    width: int

    @classmethod
    def of(cls, height: int, width: int, mode: str = "center") -> "Region":
        """The region of an ``height`` x ``width`` image.

        ``"center"``: the centred square of side ``s = 2**floor(log2(min(H, W)))``, rows
        ``H//2 - s/2 .. H//2 + s/2 - 1`` and likewise columns. ``"full"``: the whole frame.
        """
        if min(height, width) < 2:
            raise InputError(f"image of {height}x{width} pixels is smaller than 2x2: nothing to analyse")
        if mode == "full":
            return cls("full", 0, 0, int(height), int(width))
        if mode != "center":
            raise InputError(f"region = {mode!r} is not known; allowed values: {', '.join(REGION_MODES)}")
        s = 2 ** int(math.floor(math.log2(min(height, width))))
        return cls("center", height // 2 - s // 2, width // 2 - s // 2, s, s)

    @classmethod
    def of_descriptor(cls, desc) -> "Region":
        """A descriptor's region; one written without it covers its SDpp image from the corner."""
        region = getattr(desc, "region", None) or {}
        try:
            return cls(str(region.get("mode", "center")), int(region["top"]), int(region["left"]),
                       int(region["height"]), int(region["width"]))
        except (KeyError, TypeError, ValueError):
            h, w = np.asarray(desc.sdpp).shape[:2]
            return cls("full", 0, 0, int(h), int(w))

    @property
    def rows(self) -> slice:
        return slice(self.top, self.top + self.height)

    @property
    def cols(self) -> slice:
        return slice(self.left, self.left + self.width)

    @property
    def size(self) -> tuple[int, int]:
        """(height, width)."""
        return self.height, self.width

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The region of an image (rows, columns, any trailing channels): a view."""
        return image[self.rows, self.cols]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
