"""Depth hole in-painting and normalisation (GG-CNN's recipes)."""

import numpy as np
import pytest

from jaxgrasp.data.depth import depth_holes, inpaint_depth, normalise_depth


def ramp(h=64, w=80):
    """A tilted plane 0.7..0.9 m: smooth, so in-painted values must land close to the truth."""
    y, x = np.mgrid[0:h, 0:w]
    return (0.7 + 0.002 * y + 0.001 * x).astype(np.float32)


def test_holes_are_nan_zero_and_negative():
    d = np.array([[1.0, np.nan, 0.0], [-1.0, np.inf, 0.5]], dtype=np.float32)
    np.testing.assert_array_equal(depth_holes(d), [[False, True, True], [True, True, False]])


@pytest.mark.parametrize("hole_value", [np.nan, 0.0, -1.0])
def test_inpaint_fills_holes_from_neighbours(hole_value):
    truth = ramp()
    holed = truth.copy()
    holed[20:24, 30:36] = hole_value  # interior hole
    holed[0, 0:5] = hole_value  # hole on the border: the 1-px padding must cope
    out = inpaint_depth(holed)
    assert out.dtype == np.float32 and out.shape == truth.shape
    assert not depth_holes(out).any()
    valid = ~depth_holes(holed)
    np.testing.assert_array_equal(out[valid], truth[valid])  # valid pixels untouched
    assert np.abs(out - truth).max() < 0.02  # holes filled near the plane


def test_inpaint_without_holes_is_identity_copy():
    d = ramp()
    out = inpaint_depth(d)
    np.testing.assert_array_equal(out, d)
    assert out is not d


def test_inpaint_all_holes_is_an_error():
    with pytest.raises(ValueError, match="no valid pixel"):
        inpaint_depth(np.zeros((8, 8), np.float32))


def test_normalise_depth():
    d = ramp().astype(np.float64)
    out = normalise_depth(d)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, d - d.mean(), atol=1e-6)
    far = np.full((4, 4), 1.0)
    far[0, 0] = 10.0  # 8.4375 above the mean, clipped to 1
    out = normalise_depth(far)
    assert out[0, 0] == 1.0 and out.min() >= -1.0 and np.isclose(out[1, 1], 1.0 - far.mean())
