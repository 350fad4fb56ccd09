"""rotations.wrap_angle: the (-pi, pi] convention of the logs, exact inside, as the controller's scalar wrap outside."""

from __future__ import annotations

import math

import numpy as np

from amv_codegen.laws.ops import wrap_to_pi as _wrap
from amv_codegen.laws.rotations import wrap_angle


def test_inside_is_exact_and_boundaries():
    a = np.array([1e-20, -3e-17, 0.5, -3.0, 3.1415])
    np.testing.assert_array_equal(wrap_angle(a), a)
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.pi) == math.pi
    assert isinstance(wrap_angle(0.25), float) and wrap_angle(0.25) == 0.25
    assert math.isnan(wrap_angle(float("nan")))


def test_outside_matches_the_controller_wrap():
    rng = np.random.default_rng(7)
    a = rng.uniform(-40.0, 40.0, size=2000)
    a[::7] = rng.uniform(-3.0, 3.0, size=a[::7].size)  # mixed arrays take the elementwise path
    w = wrap_angle(a)
    assert np.all((w > -math.pi) & (w <= math.pi))
    outside = np.abs(a) >= math.pi
    np.testing.assert_array_equal(w[outside], [_wrap(x) for x in a[outside]])
    np.testing.assert_array_equal(w[~outside], a[~outside])
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-13)
