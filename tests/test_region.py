"""The one analysis-region type (METHOD.md section 3.3)."""

from __future__ import annotations

import numpy as np
import pytest

import lterror
from lterror.errors import InputError
from lterror.region import Region
from lterror.report._runs import region_slice
from lterror.report.plots import region_size


@pytest.mark.parametrize("h, w, want", [(64, 64, (0, 0, 64)), (48, 80, (8, 24, 32)), (100, 3, (49, 0, 2)),
                                        (2, 2, (0, 0, 2))])
def test_centred_power_of_two_square(h, w, want):
    r = Region.of(h, w)
    assert (r.top, r.left, r.height) == want and r.width == r.height
    image = np.arange(h * w).reshape(h, w)
    assert r.crop(image).shape == (r.height, r.width) and r.crop(image)[0, 0] == image[r.top, r.left]


def test_full_region_and_refusals():
    assert Region.of(30, 50, "full").as_dict() == {"mode": "full", "top": 0, "left": 0, "height": 30, "width": 50}
    with pytest.raises(InputError, match="smaller than 2x2"):
        Region.of(1, 5)
    with pytest.raises(InputError, match="allowed values: center, full"):
        Region.of(8, 8, "middle")


def test_the_descriptor_and_the_report_use_the_same_region():
    rng = np.random.default_rng(1)
    d = lterror.analyze(list(rng.random((3, 48, 80))), spp=1, seconds=1)
    r = Region.of(48, 80)
    assert d.region == r.as_dict() and Region.of_descriptor(d) == r
    assert region_slice(d, (48, 80)) == (r.rows, r.cols) and region_size(d) == (32, 32)
