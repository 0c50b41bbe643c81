"""Eager input validation: exact messages naming argument, expectation, value, index."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phjax as P

Z = np.zeros((3, 2))
D = np.ones((3, 2))


def _nan_at(a, idx):
    a = a.copy()
    a[idx] = np.nan
    return a


CASES = [
    (lambda: P.planar_hermite(Z, _nan_at(D, (1, 0)), D + 1, D),
     "`d0` must be finite, got nan at batch index [1], component [0]"),
    (lambda: P.planar_hermite(Z, D, Z, D),
     "`p0` and `p1` must be distinct points, both are [0.0, 0.0] at batch index [0]"),
    (lambda: P.planar_hermite(Z, np.array([[1.0, 0], [1, 1], [0, 0]]), D + 1, D),
     "`d0` must be a non-zero end derivative (non-zero length), got [0.0, 0.0] "
     "at batch index [2]"),
    (lambda: P.planar_hermite(Z[:, :1], D, D, D),
     "`p0` must have shape (..., 2), got (3, 1)"),
    (lambda: P.spatial_hermite(np.zeros(2), np.ones(3), np.ones(3) * 2, np.ones(3)),
     "`p0` must have shape (..., 3), got (2,)"),
    (lambda: P.spatial_hermite(np.zeros(3), np.ones(3), np.ones(3) * 2,
                               np.array([1.0, np.inf, 0.0])),
     "`d1` must be finite, got inf at component [1]"),
    (lambda: P.planar_hermite(Z, D, np.ones((2, 2)), D),
     "`p0`, `d0`, `p1`, `d1` must have broadcastable batch shapes, "
     "got [(3, 2), (3, 2), (2, 2), (3, 2)]"),
    (lambda: P.spatial_hermite(np.zeros(3), np.ones(3), np.ones(3) * 2, np.ones(3),
                               angles=(0.0,)),
     "`angles` must be a pair (Δ1, Δ2), got (0.0,)"),
    (lambda: P.spatial_hermite(np.zeros(3), np.ones(3), np.ones(3) * 2, np.ones(3),
                               angles=(np.nan, 0.0)),
     "`angles[0]` must be finite, got nan"),
    (lambda: P.direction_from_angles(0.1, magnitude=-1.0),
     "`magnitude` must be positive, got -1.0"),
    (lambda: P.direction_from_angles(0.1, convention="polar"),
     "`convention` must be 'heading_climb' or 'thesis', got 'polar'"),
]


@pytest.mark.parametrize("call,message", CASES)
def test_hermite_validation_messages(call, message):
    with pytest.raises(ValueError, match=re.escape(message) + "$"):
        call()


def _curve():
    return P.select_min_energy(P.planar_hermite(Z, D, D + 1, D))


CURVE_CASES = [
    (lambda c: P.evaluate(c, 0.5), "`t` must be an array of shape (M,), got a scalar 0.5"),
    (lambda c: P.evaluate(c, np.array([0.1, np.inf])),
     "`t` must be finite, got inf at batch index [1]"),
    (lambda c: P.evaluate(c, np.array([0.1]), derivative=7),
     "`derivative` must be an int in [0, 5], got 7"),
    (lambda c: P.sample_uniform(c, 1), "`num` must be an int >= 2, got 1"),
    (lambda c: P.bending_energy(c, nodes=0), "`nodes` must be None or an int >= 1, got 0"),
    (lambda c: P.select_min_energy(c[0]),
     "`curves` must have a leading candidate axis, got batch shape ()"),
    (lambda c: P.select_min_energy(c, criterion="length"),
     "`criterion` must be 'energy' or 'rotation_index', got 'length'"),
    (lambda c: P.arc_length(P.PHQuintic(c.control_points.at[1, 2, 0].set(jnp.nan),
                                         c.preimage)),
     "`curve.control_points` must be finite, got nan at batch index [1], "
     "component [2, 0]"),
    (lambda c: P.param_at_arc_length(c, np.array([np.nan])),
     "`s` must be finite, got nan at batch index [0]"),
]


@pytest.mark.parametrize("call,message", CURVE_CASES)
def test_curve_validation_messages(call, message):
    with pytest.raises(ValueError, match=re.escape(message) + "$"):
        call(_curve())


def test_type_and_structure_errors():
    with pytest.raises(TypeError, match=r"^`curve` must be a PHQuintic, got str$"):
        P.evaluate("x", np.array([0.1]))
    with pytest.raises(ValueError, match=re.escape(
            "PHQuintic needs (dim, k) in {(2, 2), (3, 4)}, got (3, 2)")):
        P.PHQuintic(jnp.zeros((6, 3)), jnp.zeros((3, 2)))


def test_no_value_checks_inside_jit_and_no_silent_nan():
    # under jit the inputs are tracers: no eager checks, but degenerate data
    # still give finite numbers (a zero derivative gives a finite curve)
    f = jax.jit(lambda d0: P.bending_energy(
        P.select_min_energy(P.planar_hermite(jnp.zeros(2), d0, jnp.ones(2), d0))))
    assert np.isfinite(float(f(jnp.zeros(2))))
    assert np.isfinite(np.asarray(jax.grad(f)(jnp.zeros(2)))).all()
