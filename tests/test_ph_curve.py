"""PH quintic engine: Hermite interpolation and exact geometry against oracles."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    bezier_derivs,
    generic_curvature,
    generic_torsion,
    quad_energy,
    quad_length,
    random_rotation_3d,
    rotation_2d,
)
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.optimize import minimize_scalar

import phjax as P

N_EX = int(os.environ.get("PHJAX_EXAMPLES", "200"))
coord = st.floats(-50, 50)
angle = st.floats(-np.pi, np.pi)
gain = st.floats(0.2, 2.5)


@st.composite
def planar_data(draw):
    p0 = np.array([draw(coord), draw(coord)])
    p1 = np.array([draw(coord), draw(coord)])
    chord = np.linalg.norm(p1 - p0)
    assume(chord > 1.0)
    th0, th1 = draw(angle), draw(angle)
    d0 = draw(gain) * chord * np.array([np.cos(th0), np.sin(th0)])
    d1 = draw(gain) * chord * np.array([np.cos(th1), np.sin(th1)])
    return p0, d0, p1, d1


@st.composite
def spatial_data(draw):
    p0 = np.array([draw(coord) for _ in range(3)])
    p1 = np.array([draw(coord) for _ in range(3)])
    chord = np.linalg.norm(p1 - p0)
    assume(chord > 1.0)
    u0 = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    u1 = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    assume(np.linalg.norm(u0) > 0.1 and np.linalg.norm(u1) > 0.1)
    d0 = draw(gain) * chord * u0 / np.linalg.norm(u0)
    d1 = draw(gain) * chord * u1 / np.linalg.norm(u1)
    delta = (draw(angle), draw(angle))
    return p0, d0, p1, d1, delta


TS = np.linspace(0.0, 1.0, 41)


def _curves_planar(data):
    p0, d0, p1, d1 = data
    return P.planar_hermite(p0, d0, p1, d1)


# ---------------------------------------------------------------- identities


@settings(deadline=None, max_examples=N_EX)
@given(data=planar_data())
def test_planar_ph_identity_and_hermite_ends(data):
    p0, d0, p1, d1 = data
    curves = P.planar_hermite(p0, d0, p1, d1)
    assert curves.control_points.shape == (4, 6, 2)
    scale = np.linalg.norm(d0) + np.linalg.norm(d1) + np.linalg.norm(p1 - p0)
    for c in range(4):
        cp = np.asarray(curves.control_points[c])
        dr = bezier_derivs(cp, TS, 1)  # generic derivative from control points
        sig = np.asarray(P.speed(curves[c], TS))
        np.testing.assert_allclose(np.sum(dr**2, -1), sig**2, rtol=1e-12,
                                   atol=1e-12 * scale**2)
        np.testing.assert_allclose(cp[0], p0, atol=1e-12 * scale)
        np.testing.assert_allclose(cp[5], p1, atol=1e-12 * scale)
        np.testing.assert_allclose(dr[0], d0, atol=1e-12 * scale)
        np.testing.assert_allclose(dr[-1], d1, atol=1e-12 * scale)
    # arc length depends only on s2 (SPEC_PH §4.2)
    lengths = np.asarray(P.arc_length(curves))
    np.testing.assert_allclose(lengths[0], lengths[1], rtol=1e-12)
    np.testing.assert_allclose(lengths[2], lengths[3], rtol=1e-12)


@settings(deadline=None, max_examples=N_EX)
@given(data=spatial_data())
def test_spatial_ph_identity_and_hermite_ends(data):
    p0, d0, p1, d1, delta = data
    c = P.spatial_hermite(p0, d0, p1, d1, angles=delta)
    cp = np.asarray(c.control_points)
    scale = np.linalg.norm(d0) + np.linalg.norm(d1) + np.linalg.norm(p1 - p0)
    dr = bezier_derivs(cp, TS, 1)
    sig = np.asarray(P.speed(c, TS))
    np.testing.assert_allclose(np.sum(dr**2, -1), sig**2, rtol=1e-12,
                               atol=1e-12 * scale**2)
    np.testing.assert_allclose(cp[0], p0, atol=1e-12 * scale)
    np.testing.assert_allclose(cp[5], p1, atol=1e-12 * scale)
    np.testing.assert_allclose(dr[0], d0, atol=1e-12 * scale)
    np.testing.assert_allclose(dr[-1], d1, atol=1e-12 * scale)
    # the hodograph from the preimage equals the control-point derivative
    np.testing.assert_allclose(P.hodograph(c, TS), dr, atol=1e-12 * scale)
    # the arc length depends only on Δ2 (SPEC_PH §5.3)
    c2 = P.spatial_hermite(p0, d0, p1, d1, angles=(delta[0] + 1.0, delta[1]))
    np.testing.assert_allclose(P.arc_length(c2), P.arc_length(c), rtol=1e-12)


# ---------------------------------------------------------------- arc length


@settings(deadline=None, max_examples=N_EX)
@given(data=spatial_data())
def test_arc_length_matches_quadrature_and_inverts(data):
    p0, d0, p1, d1, delta = data
    c = P.spatial_hermite(p0, d0, p1, d1, angles=delta)
    cp = np.asarray(c.control_points)
    want = quad_length(cp)
    got = float(P.arc_length(c))
    np.testing.assert_allclose(got, want, rtol=1e-10)
    t = np.linspace(0, 1, 9)
    s = np.asarray(P.arc_length(c, t))
    tb = np.asarray(P.param_at_arc_length(c, s))
    # s(t(s*)) = s*
    np.testing.assert_allclose(np.asarray(P.arc_length(c, tb)), s, atol=1e-13 * got)
    pts, tu = P.sample_uniform(c, 33, return_params=True)
    steps = np.diff(np.asarray(P.arc_length(c, tu)))
    np.testing.assert_allclose(steps, got / 32, atol=1e-12 * got)
    np.testing.assert_allclose(pts[-1], p1, atol=1e-12 * got)


def test_param_at_arc_length_per_curve_and_clipping():
    c = P.planar_hermite(jnp.zeros((3, 2)), jnp.array([[1.0, 0.0]] * 3),
                         jnp.array([[1.0, 1.0], [2.0, 0.5], [0.5, 2.0]]),
                         jnp.array([[0.0, 1.0]] * 3))
    c = P.select_min_energy(c)
    total = np.asarray(P.arc_length(c))
    s = np.stack([np.array([-1.0, 0.5 * L, 2 * L]) for L in total])
    t = np.asarray(P.param_at_arc_length(c, s))
    np.testing.assert_allclose(t[:, 0], 0.0)
    np.testing.assert_allclose(t[:, 2], 1.0)
    np.testing.assert_allclose(np.asarray(P.arc_length(c, t))[:, 1], 0.5 * total,
                               rtol=1e-13)


# ---------------------------------------------------------------- curvature


@settings(deadline=None, max_examples=N_EX)
@given(data=planar_data())
def test_planar_curvature_matches_generic_and_exact_max(data):
    curves = _curves_planar(data)
    c = P.select_min_energy(curves)
    cp = np.asarray(c.control_points)
    k = np.asarray(P.curvature(c, TS))
    want = generic_curvature(cp, TS)
    chord = np.linalg.norm(cp[5] - cp[0])
    np.testing.assert_allclose(k, want, rtol=1e-9,
                               atol=1e-12 * (np.abs(want).max() + 1 / chord))
    _check_exact_max(c, lambda t: np.abs(generic_curvature(cp, t)), P.max_curvature)


def _check_exact_max(c, f, fmax, rtol=1e-9):
    chord = float(np.linalg.norm(c.control_points[5] - c.control_points[0]))
    atol = 1e-12 / chord
    dense = np.linspace(0, 1, 4001)
    vals = f(dense)
    i = int(np.argmax(vals))
    lo, hi = dense[max(i - 1, 0)], dense[min(i + 1, len(dense) - 1)]
    ref = minimize_scalar(lambda t: -f(np.array([t]))[0], bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-12})
    best = max(vals[i], -ref.fun)
    got, tpar = fmax(c, return_param=True)
    got = float(got)
    assert got >= vals.max() * (1 - 1e-10) - atol
    np.testing.assert_allclose(got, best, rtol=rtol, atol=atol)
    np.testing.assert_allclose(f(np.array([float(tpar)]))[0], got, rtol=rtol, atol=atol)


_LINE = (np.zeros(3), np.array([2.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0]),
         np.array([2.0, 0.0, 0.0]), (0.0, 0.0))


@settings(deadline=None, max_examples=N_EX)
@given(data=spatial_data())
# straight lines (hypothesis found both): curvature is rounding noise there
@example(data=_LINE)
@example(data=tuple(x[[2, 1, 0]] if isinstance(x, np.ndarray) else x for x in _LINE))
def test_spatial_curvature_torsion_match_generic_and_exact_max(data):
    p0, d0, p1, d1, delta = data
    c = P.spatial_hermite(p0, d0, p1, d1, angles=delta)
    cp = np.asarray(c.control_points)
    k = np.asarray(P.curvature(c, TS))
    want = generic_curvature(cp, TS)
    np.testing.assert_allclose(k, want, rtol=1e-8, atol=1e-12 * want.max())
    tau = np.asarray(P.torsion(c, TS))
    with np.errstate(invalid="ignore", divide="ignore"):  # κ = 0 exactly: 0/0
        want_t = generic_torsion(cp, TS)
    assert np.all(np.isfinite(tau))
    # torsion is undefined at inflections (κ = 0) and on straight stretches
    # (κ at rounding level against the chord's 1/m scale)
    floor = 1e-8 / np.linalg.norm(p1 - p0)
    ok = (want > 1e-4 * want.max()) & (want > floor)
    np.testing.assert_allclose(tau[ok], want_t[ok], rtol=1e-7,
                               atol=1e-9 * np.abs(want_t[ok]).max(initial=0.0))
    _check_exact_max(c, lambda t: generic_curvature(cp, t), P.max_curvature)
    # torsion maxima: only where the curve is far from an inflection
    kmin = generic_curvature(cp, np.linspace(0, 1, 2001)).min()
    if kmin > 1e-3 * want.max() and kmin > floor:
        # near-inflection torsion peaks are ill-conditioned for the generic
        # oracle itself (cancellation in r' x r''), hence 1e-8 here
        _check_exact_max(c, lambda t: np.abs(generic_torsion(cp, t)), P.max_torsion,
                         rtol=1e-8)


def test_torsion_of_a_level_path_is_zero_where_it_starts_straight():
    """A planar PH quintic lifted to a constant height, with an inflection at
    t = 0 (``w1`` parallel to ``w0``), written as control points and recovered
    as a spatial PH curve (what the exports read): its torsion is 0 (the curve
    is planar), also at t = 0, where the torsion formula is rounding over
    rounding (it gave 10.5 1/m there), in float64 and float32; the gradient
    there is finite."""
    from phjax.export._preimage import preimage_from_control_points
    from phjax.geometry import PHQuintic
    from phjax.geometry._curve import control_points_from_preimage

    pre = jnp.array([[1.0, 0.0], [1.2, 0.0], [1.0, 0.6]])
    cp2 = np.asarray(control_points_from_preimage(jnp.zeros(2), pre))
    cp3 = np.concatenate([cp2, np.full((6, 1), 5.0)], -1)
    t = np.linspace(0.0, 1.0, 201)
    k = generic_curvature(cp3, t)
    assert k[0] < 1e-12 and k[1:].min() > 1e-3  # straight only at the start
    for dtype, tol in ((jnp.float64, 1e-12), (jnp.float32, 1e-3)):
        c = PHQuintic(jnp.asarray(cp3, dtype),
                      jnp.asarray(preimage_from_control_points(cp3), dtype))
        tau = np.asarray(P.torsion(c, jnp.asarray(t, dtype)))
        assert tau.dtype == dtype and np.abs(tau).max() <= tol, np.abs(tau).max()
    c = PHQuintic(jnp.asarray(cp3), jnp.asarray(preimage_from_control_points(cp3)))
    g = jax.grad(lambda cp: P.torsion(PHQuintic(cp, c.preimage), jnp.zeros(1))[0])(
        c.control_points)
    assert np.isfinite(np.asarray(g)).all()


# ---------------------------------------------------------------- energy


@settings(deadline=None, max_examples=N_EX)
@given(data=planar_data())
def test_bending_energy_matches_quadrature_all_branches(data):
    curves = _curves_planar(data)
    p0, _, p1, _ = data
    energies = np.asarray(P.bending_energy(curves))
    chord = np.linalg.norm(p1 - p0)
    for c in range(4):
        cp = np.asarray(curves.control_points[c])
        want, err = quad_energy(cp)
        # fair curves are checked at 1e-10. Near-cusp (rejected) branches,
        # E * chord > 1e6, are ill-conditioned for every method: the speed sigma
        # nearly vanishes and is itself computed with a large relative error;
        # they are checked at 1e-7 (and within the oracle's own error estimate).
        rel = 1e-10 if want * chord < 1e6 else 1e-7
        sp = np.linalg.norm(bezier_derivs(cp, np.linspace(0.0, 1.0, 4001), 1), axis=-1)
        if err > 0.1 * want or sp.min() < 1e-6 * sp.max():
            # an (almost) exact cusp: the energy is (nearly) infinite and the
            # oracle itself does not converge, so only finiteness is checked
            assert np.isfinite(energies[c]) and energies[c] >= 0
            continue
        tol = max(rel * want, 10 * err, 1e-13 / chord)
        assert abs(energies[c] - want) <= tol, (c, want, err)


@settings(deadline=None, max_examples=N_EX)
@given(data=spatial_data())
def test_spatial_bending_energy_matches_quadrature(data):
    p0, d0, p1, d1, delta = data
    c = P.spatial_hermite(p0, d0, p1, d1, angles=delta)
    want, err = quad_energy(np.asarray(c.control_points))
    tol = max(1e-10 * want, 10 * err, 1e-13 / np.linalg.norm(p1 - p0))
    assert abs(float(P.bending_energy(c)) - want) <= tol


# ---------------------------------------------------------------- selection


@settings(deadline=None, max_examples=N_EX)
@given(data=planar_data(), rot=angle, shift=st.tuples(coord, coord))
def test_planar_min_energy_selection_is_rigid_motion_invariant(data, rot, shift):
    p0, d0, p1, d1 = data
    R = rotation_2d(rot)
    b = np.asarray(shift)
    c, i = P.select_min_energy(P.planar_hermite(p0, d0, p1, d1), return_index=True)
    c2 = P.select_min_energy(P.planar_hermite(R @ p0 + b, R @ d0, R @ p1 + b, R @ d1))
    e = np.asarray(P.bending_energy(P.planar_hermite(p0, d0, p1, d1)))
    np.testing.assert_allclose(float(P.bending_energy(c2)), e[int(i)], rtol=1e-9,
                               atol=1e-12)
    # the same curve, up to the motion, unless two branches tie (symmetric data)
    second = np.sort(e)[1]
    if second > e.min() * (1 + 1e-6) + 1e-12:
        scale = np.abs(c.control_points).max() + np.abs(b).max()
        np.testing.assert_allclose(np.asarray(c.control_points) @ R.T + b,
                                   c2.control_points, atol=1e-10 * scale)
    # minimum energy indeed: no candidate beats the selection
    assert e[int(i)] <= e.min() * (1 + 1e-9)


@settings(deadline=None, max_examples=N_EX)
@given(p0=st.tuples(coord, coord), th=angle, chord=st.floats(1.0, 60.0),
       g0=st.floats(0.3, 1.6), g1=st.floats(0.3, 1.6), rot=angle)
def test_collinear_data_select_the_uniform_straight_interpolant(p0, th, chord, g0,
                                                                g1, rot):
    """Collinear data (both tangents along the chord): all four interpolants are
    the straight segment, of energy 0 up to rounding. The selection must not
    be decided by rounding: it is the candidate whose parametric speed
    ``|w|²`` varies least (an independent NumPy quadrature of
    ``∫|w'|²/L²``), the same in the planner's branch ranking and after a rigid
    motion."""
    from phjax.planning._chain import min_energy_branch

    h = np.array([np.cos(th), np.sin(th)])
    p0 = np.asarray(p0)
    p1, d0, d1 = p0 + chord * h, g0 * chord * h, g1 * chord * h
    cands = P.planar_hermite(p0, d0, p1, d1)
    c, i = P.select_min_energy(cands, return_index=True)
    t = np.linspace(0.0, 1.0, 2001)
    w = np.asarray(cands.preimage)  # (4, 3, 2)
    wt = ((1 - t) ** 2)[:, None, None] * w[:, 0] + (2 * t * (1 - t))[:, None, None] * w[
        :, 1] + (t**2)[:, None, None] * w[:, 2]
    dw = (2 * (1 - t))[:, None, None] * (w[:, 1] - w[:, 0]) + (2 * t)[:, None, None] * (
        w[:, 2] - w[:, 1])
    sig = np.sum(wt * wt, -1)  # (T, 4)
    length = np.trapezoid(sig, t, axis=0)
    spread = np.trapezoid(np.sum(dw * dw, -1), t, axis=0) / length**2
    order = np.argsort(spread)
    assume(spread[order[1]] > spread[order[0]] * (1 + 1e-6))
    assert int(i) == order[0]
    assert int(min_energy_branch(p0, d0, p1, d1)) == order[0]
    R = rotation_2d(rot)
    _, i2 = P.select_min_energy(P.planar_hermite(R @ p0, R @ d0, R @ p1, R @ d1),
                                return_index=True)
    assert int(i2) == int(i)


def test_spatial_collinear_data_select_a_stable_straight_interpolant():
    """Collinear spatial data: a whole valley of the free angles gives straight
    members (energy 0 up to rounding). The selection must follow the geometry,
    not the rounding: 1e-12 changes of the data keep the curve (before the
    ranking tie-break they moved control points by up to 5.8 m), and the
    curve is straight."""
    rng = np.random.default_rng(5)
    for _ in range(6):
        h = rng.standard_normal(3)
        h /= np.linalg.norm(h)
        p0, length = rng.uniform(-20, 20, 3), rng.uniform(5, 50)
        g0, g1 = rng.uniform(0.3, 1.6, 2)
        p1, d0, d1 = p0 + length * h, g0 * length * h, g1 * length * h
        c = np.asarray(P.spatial_hermite(p0, d0, p1, d1).control_points)
        off = (c - p0) - ((c - p0) @ h)[:, None] * h  # distance from the line
        assert np.abs(off).max() <= 1e-9 * length
        for _ in range(3):
            q0 = p0 + 1e-12 * length * rng.standard_normal(3)
            c2 = np.asarray(P.spatial_hermite(q0, d0, p1, d1).control_points)
            np.testing.assert_allclose(c2, c, atol=1e-7 * length)


@settings(deadline=None, max_examples=N_EX)
@given(data=spatial_data(), seed=st.integers(0, 2**31))
def test_spatial_min_energy_is_rotation_invariant_and_minimal(data, seed):
    p0, d0, p1, d1, delta = data
    R = random_rotation_3d(np.random.default_rng(seed))
    b = np.array([3.0, -7.0, 11.0])
    c = P.spatial_hermite(p0, d0, p1, d1)
    c2 = P.spatial_hermite(R @ p0 + b, R @ d0, R @ p1 + b, R @ d1)
    e, e2 = float(P.bending_energy(c)), float(P.bending_energy(c2))
    np.testing.assert_allclose(e2, e, rtol=1e-9)
    # the selected curve is the same up to the motion, unless the data have a
    # symmetry that makes two members equally optimal (then both are optimal)
    scale = np.linalg.norm(p1 - p0) + np.abs(b).max()
    diff = np.abs(np.asarray(c.control_points) @ R.T + b - c2.control_points).max()
    if diff > 1e-5 * scale:
        back = P.PHQuintic.from_preimage(p0, c2.preimage)  # energy is intrinsic
        assert np.isfinite(float(P.bending_energy(back)))
        np.testing.assert_allclose(P.hodograph(c2, jnp.array([0.0, 1.0])),
                                   np.stack([R @ d0, R @ d1]), atol=1e-9 * scale)
    # the thesis' fixed choice and the random member never beat the optimum
    for ang in ((0.0, 0.0), delta):
        other = float(P.bending_energy(P.spatial_hermite(p0, d0, p1, d1, angles=ang)))
        assert e <= other * (1 + 1e-9)


def test_rotation_index_criterion_and_thesis_table():
    # a quarter turn: a fair interpolant has rotation index ~1/4
    c4 = P.planar_hermite(jnp.array([0.0, 0.0]), jnp.array([10.0, 0.0]),
                          jnp.array([10.0, 10.0]), jnp.array([0.0, 10.0]))
    c = P.select_min_energy(c4, criterion="rotation_index")
    np.testing.assert_allclose(float(P.rotation_index(c)), 0.25, rtol=1e-12)
    r = np.asarray(P.rotation_index(c4))
    # oracle: integrate |kappa| sigma numerically on each branch
    for j in range(4):
        cp = np.asarray(c4.control_points[j])
        tt = np.linspace(0, 1, 200001)
        f = np.abs(generic_curvature(cp, tt)) * np.linalg.norm(
            bezier_derivs(cp, tt, 1), axis=-1)
        np.testing.assert_allclose(r[j], np.trapezoid(f, tt) / (2 * np.pi), rtol=1e-6)


# ---------------------------------------------------------------- shape


def test_classify_shape_c_s_and_double_inflection():
    # C: quarter turn; S: lane change; SS from a sampled family (found by search)
    c_curve = P.select_min_energy(P.planar_hermite(
        jnp.zeros(2), jnp.array([10.0, 0.0]), jnp.array([10.0, 10.0]),
        jnp.array([0.0, 10.0])))
    s_curve = P.select_min_energy(P.planar_hermite(
        jnp.zeros(2), jnp.array([10.0, 0.0]), jnp.array([10.0, 3.0]),
        jnp.array([10.0, 0.0])))
    info = P.classify_shape(c_curve)
    assert int(info.kind) == 0 and not bool(info.inflection_mask.any())
    info = P.classify_shape(s_curve)
    assert int(info.kind) == 1
    np.testing.assert_allclose(float(info.inflections[0]), 0.5, atol=1e-12)
    rng = np.random.default_rng(0)
    n = 4000
    p0 = np.zeros((n, 2))
    p1 = rng.uniform(-10, 10, (n, 2))
    th = rng.uniform(-np.pi, np.pi, (n, 2))
    mag = rng.uniform(1, 30, (n, 2))
    d0 = mag[:, :1] * np.stack([np.cos(th[:, 0]), np.sin(th[:, 0])], -1)
    d1 = mag[:, 1:] * np.stack([np.cos(th[:, 1]), np.sin(th[:, 1])], -1)
    ok = np.linalg.norm(p1, axis=-1) > 0.5
    curves = P.planar_hermite(p0[ok], d0[ok], p1[ok], d1[ok])
    info = P.classify_shape(curves)
    kinds = np.asarray(info.kind).ravel()
    assert {0, 1, 2} <= set(kinds.tolist())
    # oracle: count sign changes of the signed curvature on a dense grid
    cps = np.asarray(curves.control_points).reshape(-1, 6, 2)
    infl = np.asarray(info.inflections).reshape(-1, 2)
    mask = np.asarray(info.inflection_mask).reshape(-1, 2)
    tt = np.linspace(1e-4, 1 - 1e-4, 3001)
    checked = 0
    for j in np.flatnonzero(kinds == 2)[:30].tolist() + list(range(60)):
        k = generic_curvature(cps[j], tt)
        changes = np.sum(np.sign(k[1:]) != np.sign(k[:-1]))
        assert changes == kinds[j]
        for r in infl[j][mask[j]]:
            np.testing.assert_allclose(generic_curvature(cps[j], np.array([r]))[0], 0.0,
                                       atol=1e-8 * np.abs(k).max())
        checked += 1
    assert checked >= 60


def test_classify_shape_rejects_spatial():
    c = P.spatial_hermite(jnp.zeros(3), jnp.ones(3), jnp.ones(3) * 2, jnp.ones(3),
                          angles=(0.0, 0.0))
    with pytest.raises(ValueError, match=r"`curve` must be planar \(dim 2\)"):
        P.classify_shape(c)


# ---------------------------------------------------------------- gradients


def _spatial_fixture():
    return (jnp.array([0.0, 0.0, 0.0]), jnp.array([0.9, -5.0, 2.0]),
            jnp.array([51.0, 18.0, 50.0]), jnp.array([3.0, -9.0, -18.0]))


def test_gradients_of_length_and_energy_match_finite_differences():
    p0, d0, p1, d1 = _spatial_fixture()

    def length(d0, p1, a):
        return P.arc_length(P.spatial_hermite(p0, d0, p1, d1, angles=(a, 0.7 * a)))

    def energy(d0, p1, a):
        return P.bending_energy(P.spatial_hermite(p0, d0, p1, d1, angles=(a, 0.7 * a)))

    for f in (length, energy):
        check_grads(f, (d0, p1, jnp.asarray(0.4)), order=1, modes=["rev", "fwd"],
                    atol=1e-5, rtol=1e-5)

    def planar_energy(d0, p1):
        c = P.planar_hermite(jnp.zeros(2), d0, p1, jnp.array([0.0, 10.0]))
        return jnp.sum(P.bending_energy(c, nodes=64) + P.arc_length(c))

    check_grads(planar_energy, (jnp.array([10.0, 1.0]), jnp.array([10.0, 10.0])),
                order=1, modes=["rev", "fwd"], atol=1e-5, rtol=1e-5)


def test_gradient_of_arc_length_inversion_implicit_function():
    c0 = _spatial_fixture()

    def pos_at_half(p1):
        c = P.spatial_hermite(c0[0], c0[1], p1, c0[3], angles=(0.0, 0.0))
        t = P.param_at_arc_length(c, 0.5 * P.arc_length(c)[None])
        return P.evaluate(c, t)[0]

    check_grads(pos_at_half, (c0[2],), order=1, modes=["rev", "fwd"], atol=1e-5,
                rtol=1e-5)


@pytest.mark.parametrize(
    "d0",
    [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 1e-9, 0.0], [-1.0, 0.0, -1e-12],
     [2.0, 0.0, 1e-13]],
)
def test_tangents_along_x_are_finite_and_exact(d0):
    d0 = jnp.asarray(d0) * 20.0
    p0, p1 = jnp.zeros(3), jnp.array([10.0, 20.0, 5.0])
    d1 = jnp.array([-20.0, 0.0, 0.0])

    def f(d0, d1, a):
        c = P.spatial_hermite(p0, d0, p1, d1, angles=(a, a))
        return P.bending_energy(c, nodes=64) + P.arc_length(c) + jnp.sum(
            c.control_points)

    c = P.spatial_hermite(p0, d0, p1, d1, angles=(0.3, 0.3))
    np.testing.assert_allclose(P.hodograph(c, jnp.array([0.0, 1.0])),
                               np.stack([d0, d1]), atol=1e-12)
    g = jax.grad(f, argnums=(0, 1, 2))(d0, d1, 0.3)
    assert all(np.isfinite(np.asarray(x)).all() for x in g)


def _straight_planar(d):
    c = P.select_min_energy(P.planar_hermite(jnp.zeros(2), d, jnp.array([3.0, 0.0]), d))
    t = jnp.linspace(0, 1, 5)
    return jnp.sum(P.curvature(c, t)) + P.bending_energy(c) + P.arc_length(c)


def _straight_spatial(d3):
    c = P.spatial_hermite(jnp.zeros(3), d3, jnp.array([3.0, 0.0, 0.0]), d3,
                          angles=(0.0, 0.0))
    t = jnp.linspace(0, 1, 5)
    return (jnp.sum(P.curvature(c, t)) + jnp.sum(P.torsion(c, t))
            + P.bending_energy(c) + P.arc_length(c))


def test_nearly_straight_and_straight_curves_are_finite():
    vg2 = jax.jit(jax.value_and_grad(_straight_planar))
    vg3 = jax.jit(jax.value_and_grad(_straight_spatial))
    for eps in (0.0, 1e-12, 1e-6):
        v, g = vg2(jnp.array([3.0, eps]))
        assert np.isfinite(float(v)) and np.isfinite(np.asarray(g)).all()
        v, g = vg3(jnp.array([3.0, eps, 0.0]))
        assert np.isfinite(float(v)) and np.isfinite(np.asarray(g)).all()
        c3 = P.spatial_hermite(jnp.zeros(3), jnp.array([3.0, eps, 0.0]),
                               jnp.array([3.0, 0.0, 0.0]), jnp.array([3.0, eps, 0.0]),
                               angles=(0.0, 0.0))
        assert np.isfinite(float(P.max_curvature(c3)))
        assert np.isfinite(float(P.max_torsion(c3)))
    # exactly straight: zero curvature, torsion and energy, length = chord
    c = P.select_min_energy(P.planar_hermite(jnp.zeros(2), jnp.array([3.0, 0.0]),
                                             jnp.array([3.0, 0.0]),
                                             jnp.array([3.0, 0.0])))
    assert float(P.max_curvature(c)) == 0.0 and float(P.bending_energy(c)) == 0.0
    np.testing.assert_allclose(float(P.arc_length(c)), 3.0, rtol=1e-15)


# ---------------------------------------------------------------- transforms


def test_jit_equals_eager_and_vmap_equals_loop():
    rng = np.random.default_rng(5)
    p0, d0, p1, d1 = (jnp.asarray(rng.normal(size=(6, 3)) * 10) for _ in range(4))
    t = jnp.linspace(0, 1, 11)

    def pipeline(p0, d0, p1, d1):
        c = P.spatial_hermite(p0, d0, p1, d1, angles=(0.2, -0.4))
        return (P.evaluate(c, t), P.curvature(c, t), P.torsion(c, t),
                P.arc_length(c), P.bending_energy(c), P.max_curvature(c),
                P.max_torsion(c), P.sample_uniform(c, 9))

    eager = pipeline(p0, d0, p1, d1)
    jitted = jax.jit(pipeline)(p0, d0, p1, d1)
    looped = [pipeline(p0[i], d0[i], p1[i], d1[i]) for i in range(6)]
    vmapped = jax.vmap(pipeline)(p0, d0, p1, d1)
    for a, b, v in zip(eager, jitted, vmapped, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(v, a, rtol=1e-12, atol=1e-12)
    for i in range(6):
        for a, b in zip(looped[i], eager, strict=True):
            np.testing.assert_allclose(a, b[i], rtol=1e-12, atol=1e-12)


def test_min_energy_spatial_batches_like_a_loop():
    rng = np.random.default_rng(9)
    p0, d0, p1, d1 = (rng.normal(size=(4, 3)) * 10 for _ in range(4))
    batch = P.spatial_hermite(p0, d0, p1, d1)
    eb = np.asarray(P.bending_energy(batch))
    for i in range(4):
        one = P.spatial_hermite(p0[i], d0[i], p1[i], d1[i])
        # energies agree to round-off; the minimiser itself is only determined to
        # ~1e-6 in flat valleys (ill-conditioned Hessian), so points agree less
        np.testing.assert_allclose(float(P.bending_energy(one)), eb[i], rtol=1e-10)
        np.testing.assert_allclose(one.control_points, batch.control_points[i],
                                   atol=1e-5 * np.abs(batch.control_points).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_float32_keeps_dtype_and_accuracy(dim):
    rng = np.random.default_rng(3)
    p0, d0, p1, d1 = (rng.normal(size=(20, dim)).astype(np.float32) * 10
                      for _ in range(4))
    if dim == 2:
        c32 = P.select_min_energy(P.planar_hermite(p0, d0, p1, d1))
        c64 = P.select_min_energy(P.planar_hermite(*(x.astype(np.float64)
                                                     for x in (p0, d0, p1, d1))))
    else:
        c32 = P.spatial_hermite(p0, d0, p1, d1, angles=(0.1, 0.2))
        c64 = P.spatial_hermite(*(x.astype(np.float64) for x in (p0, d0, p1, d1)),
                                angles=(0.1, 0.2))
    t32 = jnp.linspace(0, 1, 7, dtype=jnp.float32)
    outs = [P.evaluate(c32, t32), P.arc_length(c32), P.curvature(c32, t32),
            P.bending_energy(c32), P.max_curvature(c32), P.sample_uniform(c32, 5),
            P.param_at_arc_length(c32, P.arc_length(c32)[:, None] * 0.5)]
    assert all(o.dtype == jnp.float32 for o in outs)
    # documented float32 tolerances: ~1e-5 relative on lengths and points
    np.testing.assert_allclose(outs[1], P.arc_length(c64), rtol=2e-5)
    np.testing.assert_allclose(outs[0], P.evaluate(c64, t32.astype(np.float64)),
                               rtol=2e-5, atol=2e-4)
    np.testing.assert_allclose(outs[3], P.bending_energy(c64), rtol=1e-3)


def test_no_recompilation_for_new_values():
    traces = {"n": 0}

    @jax.jit
    def f(p0, d0, p1, d1, t):
        traces["n"] += 1
        c = P.select_min_energy(P.planar_hermite(p0, d0, p1, d1))
        return P.evaluate(c, t), P.max_curvature(c), P.bending_energy(c)

    rng = np.random.default_rng(0)
    for _ in range(4):
        args = [jnp.asarray(rng.normal(size=(5, 2)) + 3.0) for _ in range(4)]
        f(*args, jnp.asarray(rng.uniform(size=7)))
    assert traces["n"] == 1
    # the public entry points themselves are cached jit boundaries
    c = P.spatial_hermite(jnp.zeros(3), jnp.ones(3), jnp.full(3, 2.0), jnp.ones(3))
    before = P.geometry._select.min_energy_angles._cache_size()
    for k in range(3):
        P.spatial_hermite(jnp.zeros(3), jnp.ones(3) + k, jnp.full(3, 2.0 + k),
                          jnp.ones(3))
        P.evaluate(c, jnp.linspace(0, 1, 4) * (k + 1) / 3)
    assert P.geometry._select.min_energy_angles._cache_size() == before


def test_ph_cubic_existence():
    # a PH cubic exists for data built from a PH cubic, not for generic poses
    rng = np.random.default_rng(2)
    for dim in (2, 3):
        for _ in range(5):
            k = 2 if dim == 2 else 4
            pre = rng.normal(size=(2, k))
            cub = P.PHCubic.from_preimage(np.zeros(dim), pre)
            cp = np.asarray(cub.control_points)
            d0, d1 = 3 * (cp[1] - cp[0]), 3 * (cp[3] - cp[2])
            r = P.ph_cubic_hermite(cp[0], d0, cp[3], d1)
            assert bool(r.exists), float(r.residual)
            np.testing.assert_allclose(r.cubic.control_points[3], cp[3], atol=1e-8)
            np.testing.assert_allclose(3 * (r.cubic.control_points[1] - cp[0]), d0,
                                       atol=1e-10)
            r = P.ph_cubic_hermite(cp[0], d0, cp[3] + 0.5, d1)
            assert not bool(r.exists)
