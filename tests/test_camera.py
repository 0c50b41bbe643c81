"""Camera model, FOV predicates and swarm coverage (SPEC §1, test vector T1/T2)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_helpers import look_at_frame, unit

from phjax.perception import (
    PinholeCamera,
    bearing_covariance,
    camera_pose_from_frame,
    comm_range_ok,
    comm_range_penalty,
    coverage_count,
    coverage_penalty,
    coverage_probability,
    field_of_view,
    ground_footprint,
    in_cone,
    in_field_of_view,
    intrinsics,
    intrinsics_from_sensor,
    pixel_to_bearing,
    project,
    seen_by_any,
    seen_by_at_least,
    separation_ok,
    separation_penalty,
)

CAM = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
C0 = np.array([0.0, 0.0, 100.0])
XA = 100.0 / np.tan(np.deg2rad(30.0))


def r_t1(dtype=np.float64):
    return camera_pose_from_frame(np.eye(3, dtype=dtype), dtype(np.deg2rad(30.0)))


def half_ulp(x, digits):
    np.testing.assert_array_less(np.abs(x), 0.5 * 10.0**-digits + 1e-12)


# ---------------------------------------------------------------- T1 worked example
def test_t1_rotation_printed_precision():
    want = [[0, -0.5, 0.866025], [-1, 0, 0], [0, -0.866025, -0.5]]
    half_ulp(np.asarray(r_t1()) - want, 6)
    assert np.linalg.det(np.asarray(r_t1())) == pytest.approx(1.0, abs=1e-15)


def test_t1_projections_printed_precision():
    pts = np.array([[XA, 0, 0], [XA, -20, 0], [250, 0, 0], [120, 30, 0]])
    uv, depth, valid = project(CAM, r_t1(), C0, pts)
    half_ulp(np.asarray(uv) - [[640, 360], [740, 360], [640, 215.923],
                               [445.097, 532.830]], 3)
    half_ulp(np.asarray(depth)[[0, 3]] - [200.0, 153.923], 3)
    assert np.asarray(valid).all()
    assert XA == pytest.approx(173.2050808, abs=5e-8)


def test_t1_back_projection_and_ground_hit():
    d = np.asarray(pixel_to_bearing(CAM, r_t1(), np.array([900.0, 500.0])))
    half_ulp(d - [0.763435, -0.249355, -0.595809], 6)
    hit = C0 + (-C0[2] / d[2]) * d
    half_ulp(hit - [128.134, -41.852, 0.0], 3)


def test_t1_ground_footprint():
    corners, ok = ground_footprint(CAM, r_t1(), C0)
    want = [[555.7, 340.0], [555.7, -340.0], [84.5, -78.8], [84.5, 78.8]]
    half_ulp(np.asarray(corners)[:, :2] - want, 1)
    np.testing.assert_allclose(np.asarray(corners)[:, 2], 0.0, atol=1e-9)
    assert np.asarray(ok).all()


def test_footprint_clips_above_horizon():
    cam = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720, max_range=400.0)
    R = camera_pose_from_frame(np.eye(3), np.deg2rad(5.0))  # top corners see the sky
    corners, ok = ground_footprint(cam, R, C0)
    assert not np.asarray(ok)[:2].any() and np.asarray(ok)[2:].all()
    np.testing.assert_allclose(np.linalg.norm(np.asarray(corners)[:2] - C0, axis=-1), 400)


def test_intrinsics_from_sensor_and_fov():
    K = intrinsics_from_sensor(8.0, 0.004, 0.005, 640.0, 360.0)
    np.testing.assert_allclose(np.asarray(K), [[2000, 0, 640], [0, 1600, 360], [0, 0, 1]])
    ax, ay = field_of_view(CAM)
    assert float(ax) == pytest.approx(np.arctan(0.64))
    assert float(ay) == pytest.approx(np.arctan(0.36))


# ------------------------------------------------------------------- T2 round trip
@settings(deadline=None, max_examples=60)
@given(u=st.floats(0, 1280), v=st.floats(0, 720), roll=st.floats(-3, 3),
       tilt=st.floats(-1.2, 1.2), skew=st.floats(-5, 5),
       dtype=st.sampled_from([np.float32, np.float64]))
def test_t2_pixel_bearing_project_round_trip(u, v, roll, tilt, skew, dtype):
    cam = PinholeCamera.create(dtype(900.0), dtype(1100.0), dtype(630.0), dtype(350.0),
                               1280, 720, skew=dtype(skew))
    F = look_at_frame(np.array([1.0, 2.0, 3.0]), np.array([50.0, -20.0, 0.0]), roll)
    R = camera_pose_from_frame(F.astype(dtype), dtype(tilt))
    c = np.array([1.0, 2.0, 3.0], dtype)
    uv = np.array([u, v], dtype)
    d = pixel_to_bearing(cam, R, uv)
    assert d.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d, float)), 1.0, atol=1e-6)
    uv2, depth, ok = project(cam, R, c, c + 57.0 * d)
    assert uv2.dtype == dtype and bool(ok)
    np.testing.assert_allclose(np.asarray(uv2), uv, atol=1e-9 if dtype == np.float64
                               else 1e-3 * 100)  # f32: 1e-3 px per 1e-5 rel. pixels
    if dtype == np.float32:
        np.testing.assert_allclose(np.asarray(uv2), uv, rtol=2e-6, atol=2e-3)


def test_pose_is_rotation_and_axes():
    F = look_at_frame(np.zeros(3), np.array([3.0, 4.0, -1.0]), 0.3)
    R = np.asarray(camera_pose_from_frame(F, 0.2))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)
    t, u, w = F.T
    np.testing.assert_allclose(R[:, 2], np.cos(0.2) * t - np.sin(0.2) * w, atol=1e-14)
    np.testing.assert_allclose(R[:, 0], -u, atol=1e-14)
    yaw = np.array([[np.cos(0.4), -np.sin(0.4), 0], [np.sin(0.4), np.cos(0.4), 0],
                    [0, 0, 1]])
    Rm = np.asarray(camera_pose_from_frame(F, 0.2, mount=yaw))
    np.testing.assert_allclose(Rm.T @ Rm, np.eye(3), atol=1e-14)
    assert not np.allclose(Rm, R)


# --------------------------------------------------------------- bearing covariance
def test_bearing_covariance_matches_jacobian_and_closed_forms():
    R = r_t1()
    uv = np.array([900.0, 500.0])
    jac = jax.jit(jax.jacfwd(lambda p: pixel_to_bearing(CAM, R, p)))(uv)
    cov = np.asarray(bearing_covariance(CAM, R, uv, pixel_sigma=2.0))
    np.testing.assert_allclose(cov, 4.0 * np.asarray(jac @ jac.T), atol=1e-18)
    # principal point: sigma_b = sigma_px / f in every tangent direction
    c0 = np.asarray(bearing_covariance(CAM, R, np.array([640.0, 360.0]), pixel_sigma=1.0))
    ev = np.linalg.eigvalsh(c0)
    np.testing.assert_allclose(ev, [0.0, 1e-6, 1e-6], atol=1e-18)
    # off axis along u: radial cos²α/f, tangential cos α/f
    alpha = np.arctan(0.5)
    ev = np.sort(np.linalg.eigvalsh(np.asarray(
        bearing_covariance(CAM, R, np.array([1140.0, 360.0])))))
    np.testing.assert_allclose(np.sqrt(ev[1:]), [np.cos(alpha) ** 2 / 1000,
                                                 np.cos(alpha) / 1000], rtol=1e-12)


def test_bearing_covariance_attitude_term():
    R = np.asarray(r_t1())
    uv = np.array([700.0, 300.0])
    Satt = np.diag([1e-6, 4e-6, 9e-6])
    d = np.array(pixel_to_bearing(CAM, R, uv))

    from scipy.spatial.transform import Rotation

    h = 1e-6
    G = np.stack([(Rotation.from_rotvec(h * e).apply(d)
                   - Rotation.from_rotvec(-h * e).apply(d)) / (2 * h)
                  for e in np.eye(3)], -1)
    full = np.asarray(bearing_covariance(CAM, R, uv, pixel_sigma=0.0, attitude_cov=Satt))
    np.testing.assert_allclose(full, G @ Satt @ G.T, rtol=1e-8, atol=1e-18)


# ---------------------------------------------------------------------- FOV tests
def test_hard_fov_frustum_and_range():
    cam = PinholeCamera.create(1000.0, 1000.0, 640.0, 360.0, 1280, 720, max_range=250.0)
    R = r_t1()
    pts = np.array([[XA, 0, 0], [XA, 200, 0], [-50, 0, 0], [400, 0, 0], [120, 30, 0]])
    got = np.asarray(in_field_of_view(cam, R, C0, pts))
    np.testing.assert_array_equal(got, [True, False, False, False, True])
    got = np.asarray(in_field_of_view(CAM, R, C0, pts))
    np.testing.assert_array_equal(got, [True, False, False, True, True])


def test_soft_fov_agrees_and_is_smooth_behind_camera():
    R = r_t1()
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform([-300, -300, -50], [600, 300, 50], (400, 3)),
                          [[XA, 0, 0], [-100.0, 0, 100.0], C0]])
    hard = np.asarray(in_field_of_view(CAM, R, C0, pts))
    p = np.asarray(in_field_of_view(CAM, R, C0, pts, soft=True, tau=0.02))
    uv, depth, _ = project(CAM, R, C0, pts)
    uvn = np.asarray(uv) / [1280, 720]
    margin = np.min(np.concatenate([uvn, 1 - uvn], -1), -1)
    depth = np.asarray(depth)
    clear = ((np.abs(margin) > 0.1) | (depth < -1)) & (np.abs(depth) > 1)
    assert np.all((p > 0.5) == hard)  # same decision everywhere sampled
    far_out = ((margin < -0.2) | (depth < -1)) & (np.abs(depth) > 1)
    assert np.all(p[clear & hard] > 0.9) and np.all(p[far_out] < 1e-3)
    assert far_out.sum() > 100 and (clear & hard).sum() > 20
    assert p[-2] < 1e-6  # behind the camera
    g = jax.jit(jax.vmap(jax.grad(
        lambda x: in_field_of_view(CAM, R, C0, x, soft=True))))(pts)
    assert np.isfinite(np.asarray(g)).all()
    assert np.abs(np.asarray(g)[-3]).max() > 0  # informative inside


def test_cone():
    R = r_t1()
    pts = np.array([[XA, 0, 0], [XA, -120, 0], C0])
    np.testing.assert_array_equal(np.asarray(in_cone(CAM, R, C0, pts)),
                                  [True, False, False])
    assert bool(in_cone(CAM, R, C0, pts[1], half_angle=0.7))


# ---------------------------------------------------------------- swarm coverage
def test_coverage_probability_matches_enumeration():
    p = np.array([0.9, 0.2, 0.55, 0.7])
    mask = np.array([1, 1, 0, 1], bool)
    for k in (1, 2, 3):
        want = 0.0
        for bits in itertools.product([0, 1], repeat=4):
            b = np.array(bits)
            if (b & ~mask).any():
                continue
            pr = np.prod(np.where(b[mask], p[mask], 1 - p[mask]))
            want += pr * (b.sum() >= k)
        got = float(coverage_probability(p, k, mask=mask))
        assert got == pytest.approx(want, abs=1e-15)
    assert float(seen_by_any(p, mask=mask)) == pytest.approx(
        float(coverage_probability(p, 1, mask=mask)), abs=1e-15)
    assert float(coverage_count(p, mask=mask)) == pytest.approx(1.8)
    assert bool(seen_by_at_least(p > 0.5, 2, mask=mask))
    assert not bool(seen_by_at_least(p > 0.5, 3, mask=mask))
    assert bool(seen_by_any(np.array([False, True]), mask=np.array([True, True])))
    g = jax.jit(jax.grad(lambda q: coverage_probability(q, 2) + coverage_penalty(q, 2)))(p)
    assert np.isfinite(np.asarray(g)).all()


def test_swarm_penalties_and_predicates():
    c = np.array([[0.0, 0, 100], [30.0, 0, 100], [30.0, 0, 100], [500.0, 0, 100]])
    mask = np.array([1, 1, 1, 0], bool)
    assert bool(comm_range_ok(c, comm_range=100.0, mask=mask))
    assert not bool(comm_range_ok(c, comm_range=100.0))
    assert not bool(separation_ok(c, safety_radius=5.0, mask=mask))  # coincident pair
    assert bool(separation_ok(c[:2], safety_radius=5.0))
    f = lambda x: comm_range_penalty(x, comm_range=100.0, mask=mask) + \
        separation_penalty(x, safety_radius=5.0, mask=mask)  # noqa: E731
    g = np.asarray(jax.jit(jax.grad(f))(c))
    assert np.isfinite(g).all()
    assert np.all(g[3] == 0)  # masked UAV gets no gradient
    want = 3 * np.log1p(np.exp(-100.0)) * 0 + np.log1p(np.exp((10 - 30) / 1.0)) * 2 + \
        np.log1p(np.exp(10.0))
    got = float(separation_penalty(c, safety_radius=5.0, mask=mask))
    assert got == pytest.approx(want, rel=1e-12)


# ------------------------------------------------ batching, jit, dtype, retracing
def test_project_batched_jit_vmap_and_float32():
    rng = np.random.default_rng(1)
    pts = rng.uniform([50, -100, -10], [400, 100, 10], (5, 7, 3))
    R = r_t1()
    eager = project(CAM, R, C0, pts)
    jitted = jax.jit(project)(CAM, R, C0, pts)
    looped = [project(CAM, R, C0, p) for p in pts]
    for a, b in zip(eager, jitted, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(eager[0]), np.stack([np.asarray(x[0])
                                                               for x in looped]))
    cams = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), CAM)
    vm = jax.vmap(project, in_axes=(0, None, None, None))(cams, R, C0, pts[0])
    np.testing.assert_allclose(np.asarray(vm[0][1]), np.asarray(eager[0][0]), rtol=1e-14)
    cam32 = jax.tree_util.tree_map(lambda x: x.astype(np.float32), CAM)
    uv32, d32, _ = project(cam32, r_t1(np.float32), C0.astype(np.float32),
                           pts.astype(np.float32))
    assert uv32.dtype == np.float32 and d32.dtype == np.float32
    np.testing.assert_allclose(np.asarray(uv32), np.asarray(eager[0]), atol=2e-3)


def test_no_retrace_for_new_values():
    traces = []

    @jax.jit
    def f(cam, c, x):
        traces.append(1)
        return in_field_of_view(cam, r_t1(), c, x, soft=True)

    f(CAM, C0, np.array([XA, 0, 0]))
    cam2 = PinholeCamera.create(800.0, 900.0, 600.0, 300.0, 1200, 700, z_min=2.0,
                                max_range=300.0)
    f(cam2, C0 + 1, np.array([XA, 5, 0]))
    assert len(traces) == 1


# ------------------------------------------------------------------ bad input
def test_validation_messages():
    with pytest.raises(ValueError, match=r"`fx` must be positive, got -5.0"):
        intrinsics(-5.0, 1000.0, 640.0, 360.0)
    with pytest.raises(ValueError, match=r"`pixel_size_y` must be positive"):
        intrinsics_from_sensor(8.0, 0.004, 0.0, 640.0, 360.0)
    with pytest.raises(ValueError, match=r"`focal_length` must be positive"):
        intrinsics_from_sensor(-1.0, 0.004, 0.004, 640.0, 360.0)
    bad = np.eye(3)
    bad[0, 0] = 1.1
    with pytest.raises(ValueError, match=r"`frame` must be a rotation matrix .*max\|RᵀR"):
        camera_pose_from_frame(bad, 0.1)
    with pytest.raises(ValueError, match=r"det = -1 at batch index \[1\]"):
        camera_pose_from_frame(np.stack([np.eye(3), -np.eye(3)]), 0.1)
    with pytest.raises(ValueError, match=r"`mount` must be a rotation"):
        camera_pose_from_frame(np.eye(3), 0.1, mount=2 * np.eye(3))
    with pytest.raises(ValueError, match=r"`uv` must be finite, got nan at component \[1\]"):
        pixel_to_bearing(CAM, r_t1(), np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match=r"`points` must have shape \(\.\.\., 3\)"):
        project(CAM, r_t1(), C0, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"`center` must be finite"):
        project(CAM, r_t1(), np.array([0, np.inf, 0]), np.zeros(3))
    with pytest.raises(ValueError, match=r"`K` must have shape"):
        PinholeCamera(K=jnp.eye(2), width=1.0, height=1.0, z_min=1.0, max_range=1.0)
    with pytest.raises(ValueError, match=r"`k` must be a positive integer"):
        coverage_probability(np.ones(2), 0)
    # tracers skip value checks: no error under jit even with a bad rotation
    jax.jit(lambda F: camera_pose_from_frame(F, 0.1))(bad)


def test_unit_helper_sane():  # guards the helper used by other tests
    np.testing.assert_allclose(np.linalg.norm(unit(np.array([3.0, 4.0, 0.0]))), 1.0)
