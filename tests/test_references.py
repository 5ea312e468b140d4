"""Reference generators: analytic derivatives against finite differences."""

import math

import numpy as np
import pytest

from nhcontrol.blocks.references import (
    REF_SIGNALS,
    circle,
    flat_reference,
    get_path,
    lemniscate,
    path_from_callable,
    posture,
    reference_generator,
)

I = {name: k for k, name in enumerate(REF_SIGNALS)}


def d_dt(path, t, name, h=1e-4):
    return (path(t + h)[I[name]] - path(t - h)[I[name]]) / (2 * h)


@pytest.mark.parametrize("path", [circle(), lemniscate(), circle(2.0, 0.3), lemniscate(1.5, 0.2)])
def test_reference_derivatives_match_finite_differences(path):
    for t in np.linspace(1.0, 150.0, 37):
        ref = path(t)
        # (each pair: analytic value, finite difference of its integral)
        pairs = [(ref[I["omega_ref"]], np.unwrap([path(t - 1e-4)[2], path(t + 1e-4)[2]])),
                 (ref[I["domega_r"]], d_dt(path, t, "omega_ref")),
                 (ref[I["ddomega_r"]], d_dt(path, t, "domega_r")),
                 (ref[I["dxi22_r"]], d_dt(path, t, "xi22_r")),
                 (ref[I["omega_ref"]] * ref[I["xi21_r"]], d_dt(path, t, "eta_r")),
                 (ref[I["xi22_r"]], d_dt(path, t, "xi21_r"))]
        th = pairs[0][1]
        pairs[0] = (pairs[0][0], (th[1] - th[0]) / 2e-4)
        for analytic, numeric in pairs:
            assert analytic == pytest.approx(numeric, rel=1e-6, abs=1e-8)
        # the path really is the lemniscate/circle, and v is its speed
        assert ref[I["v_ref"]] == pytest.approx(
            math.hypot(d_dt(path, t, "x_ref"), d_dt(path, t, "y_ref")), rel=1e-7)


def test_circle_is_stationary_in_normal_form():
    """Radius 1 at 0.05 rad/s: ωr = 0.05, ηr = 1, ξ2,1r = 0, all derivatives zero."""
    for t in (0.0, 7.0, 100.0):
        ref = circle()(t)
        np.testing.assert_allclose(ref[[4, 5, 6, 7, 8, 9, 10]], [0.05, 1, 0, 0, 0, 0, 0],
                                   atol=1e-12)


def test_lemniscate_has_inflection_points_where_c1_fails():
    """ωr = 0 at t = 0 and t = π/0.04 (the crossing point): condition C1 cannot hold."""
    path = lemniscate()
    for t in (0.0, math.pi / 0.04):
        assert abs(path(t)[I["omega_ref"]]) < 1e-12
    assert np.ptp([path(t)[I["omega_ref"]] for t in np.linspace(1, 70, 50)]) > 0.05


def test_posture_and_custom_paths():
    assert np.all(posture()(3.0) == 0)
    custom = path_from_callable(lambda t: ([math.cos(0.05 * t), -0.05 * math.sin(0.05 * t),
                                            -0.0025 * math.cos(0.05 * t),
                                            1.25e-4 * math.sin(0.05 * t),
                                            6.25e-6 * math.cos(0.05 * t)],
                                           [math.sin(0.05 * t), 0.05 * math.cos(0.05 * t),
                                            -0.0025 * math.sin(0.05 * t),
                                            -1.25e-4 * math.cos(0.05 * t),
                                            6.25e-6 * math.sin(0.05 * t)]))
    np.testing.assert_allclose(custom(12.0), circle()(12.0), atol=1e-12)


def test_bad_references_raise():
    with pytest.raises(ValueError, match="unknown reference 'square'"):
        get_path("square")
    with pytest.raises(ValueError, match="radius"):
        circle(radius=-1)
    with pytest.raises(ValueError, match="zero speed"):
        flat_reference(np.zeros(5), np.zeros(5))


def test_reference_block_signals():
    block = reference_generator("lemniscate")
    assert block.output_labels == list(REF_SIGNALS)
    np.testing.assert_allclose(block.output(10.0, [], []), lemniscate()(10.0))
