"""Exports: geodesy, preimage recovery, timed CSV, QGC .plan, WPL 110, GeoJSON.

Oracles are independent of phjax's PH machinery: NumPy Bernstein evaluation and
Gauss-Legendre arc length of the control polygon's quintic, bisection for the
arc-length inverse, Heikkinen's closed-form ECEF -> geodetic, published WGS-84
constants, pymavlink's waypoint loader.
"""

import csv
import io
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phjax import PHQuintic, planar_hermite, spatial_hermite
from phjax.cli import main
from phjax.export import (
    WGS84_A,
    WGS84_B,
    ExportError,
    ecef_to_enu,
    ecef_to_geodetic,
    enu_to_ecef,
    enu_to_geodetic,
    export_paths,
    geodetic_to_ecef,
    geodetic_to_enu,
    load_paths,
    preimage_from_control_points,
    timed_trajectories,
    waypoints,
)

HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
HOME_R = np.array([math.radians(HOME[0]), math.radians(HOME[1]), HOME[2]])

# ------------------------------------------------------------------ oracles

_GL_X, _GL_W = np.polynomial.legendre.leggauss(40)
_BINOM5 = np.array([1, 5, 10, 10, 5, 1], dtype=float)
_BINOM4 = np.array([1, 4, 6, 4, 1], dtype=float)


def bez(cp, t):
    """NumPy quintic Bernstein evaluation, cp (6, d), t (m,) -> (m, d)."""
    t = np.asarray(t)[:, None]
    k = np.arange(6)
    basis = _BINOM5 * t**k * (1 - t) ** (5 - k)
    return basis @ cp


def bez_d(cp, t):
    t = np.asarray(t)[:, None]
    k = np.arange(5)
    basis = _BINOM4 * t**k * (1 - t) ** (4 - k)
    return basis @ (5 * np.diff(cp, axis=0))


def quad_length(cp, t1=1.0):
    """Gauss-Legendre arc length from 0 to t1 (exact for PH: |r'| a quartic)."""
    t = 0.5 * t1 * (_GL_X + 1)
    return 0.5 * t1 * np.sum(_GL_W * np.linalg.norm(bez_d(cp, t), axis=-1))


def point_at(segments, s):
    """Position and unit tangent at chain arc length s (bisection on quadrature)."""
    for cp in segments:
        L = quad_length(cp)
        if s <= L + 1e-12 or cp is segments[-1]:
            lo, hi = 0.0, 1.0
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if quad_length(cp, mid) < s else (lo, mid)
            t = 0.5 * (lo + hi)
            d = bez_d(cp, [t])[0]
            return bez(cp, [t])[0], d / np.linalg.norm(d)
        s -= L
    raise AssertionError


def heikkinen(xyz):
    """Heikkinen's (1982) closed-form ECEF -> geodetic (Zhu 1994 form)."""
    a, b = WGS84_A, WGS84_B
    e2 = 1 - b**2 / a**2
    ep2 = a**2 / b**2 - 1
    x, y, z = xyz.T
    r = np.hypot(x, y)
    F = 54 * b**2 * z**2
    G = r**2 + (1 - e2) * z**2 - e2 * (a**2 - b**2)
    c = e2**2 * F * r**2 / G**3
    s = np.cbrt(1 + c + np.sqrt(c**2 + 2 * c))
    P = F / (3 * (s + 1 / s + 1) ** 2 * G**2)
    Q = np.sqrt(1 + 2 * e2**2 * P)
    r0 = -P * e2 * r / (1 + Q) + np.sqrt(
        0.5 * a**2 * (1 + 1 / Q) - P * (1 - e2) * z**2 / (Q * (1 + Q)) - 0.5 * P * r**2
    )
    U = np.sqrt((r - e2 * r0) ** 2 + z**2)
    V = np.sqrt((r - e2 * r0) ** 2 + (1 - e2) * z**2)
    z0 = b**2 * z / (a * V)
    h = U * (1 - b**2 / (a * V))
    lat = np.arctan((z + ep2 * z0) / r)
    return np.stack([lat, np.arctan2(y, x), h], axis=-1)


# ----------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def result2d():
    """Hand-made result.json: A = straight 10 m + a PH quintic from a hand
    preimage; B = straight, no speed."""
    c1 = np.linspace([0.0, 0.0], [10.0, 0.0], 6)
    pre = np.array([[1.4, 0.0], [1.2, 0.5], [1.0, -0.3]])
    c2 = np.asarray(PHQuintic.from_preimage(c1[-1], pre).control_points)
    return {
        "scenario": "fixture",
        "dimension": 2,
        "vehicles": [
            {
                "name": "A",
                "speed": 10.0,
                "segments": [
                    {"control_points": c1.tolist()},
                    {"control_points": c2.tolist()},
                ],
            },
            {"name": "B 2", "segments": [{"control_points": (c1 + [0, 5]).tolist()}]},
        ],
    }


@pytest.fixture(scope="module")
def result3d():
    pre = 4 * np.array(
        [[0.3, 1.1, 0.2, -0.4], [0.5, 0.9, -0.3, 0.2], [-0.2, 1.2, 0.4, 0.1]]
    )
    cp = np.asarray(
        PHQuintic.from_preimage(np.array([5.0, -3.0, 50.0]), pre).control_points
    )
    return {
        "vehicles": [
            {"name": "S", "speed": 15.0, "segments": [{"control_points": cp.tolist()}]}
        ]
    }


def segments(result, i):
    return [np.asarray(s["control_points"]) for s in result["vehicles"][i]["segments"]]


# ------------------------------------------------------------------ geodesy


def test_ecef_known_points():
    assert np.allclose(
        geodetic_to_ecef(np.array([0.0, 0.0, 0.0])), [WGS84_A, 0, 0], atol=1e-9
    )
    pole = geodetic_to_ecef(np.array([np.pi / 2, 0.3, 0.0]))
    assert np.allclose(pole, [0, 0, 6356752.314245], atol=1e-6)  # NIMA TR8350.2 b
    east = geodetic_to_ecef(np.array([0.0, np.pi / 2, 100.0]))
    assert np.allclose(east, [0, WGS84_A + 100, 0], atol=1e-8)
    # a published value: TR8350.2 eq (4-14) with N at 45°: x = z/(1-e²)·... check
    # the meridian-ellipse identity (x/(N+h))² + (z/(N(1-e²)+h))² = cos² + sin² = 1
    lat = np.radians(45.0)
    x, _, z = geodetic_to_ecef(np.array([lat, 0.0, 0.0]))
    assert np.isclose((x / WGS84_A) ** 2 + (z / WGS84_B) ** 2, 1.0, atol=1e-15)


def test_ecef_to_geodetic_matches_heikkinen():
    rng = np.random.default_rng(1)
    lla = np.column_stack(
        [
            rng.uniform(-np.pi / 2, np.pi / 2, 200),
            rng.uniform(-np.pi, np.pi, 200),
            rng.uniform(-5e3, 5e4, 200),
        ]
    )
    xyz = geodetic_to_ecef(lla)
    got = ecef_to_geodetic(xyz)
    want = heikkinen(xyz)
    np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-13)
    np.testing.assert_allclose(got[:, 2], want[:, 2], atol=1e-6)
    np.testing.assert_allclose(got, lla, atol=1e-7)  # and the round trip


def test_enu_round_trip_within_micrometre_over_10_km():
    rng = np.random.default_rng(2)
    enu = rng.uniform(-10e3, 10e3, (500, 3)) * [1, 1, 0.1]
    for home in (HOME_R, np.array([np.radians(-89.9), 2.0, 0.0]), np.zeros(3)):
        back = geodetic_to_enu(enu_to_geodetic(enu, home), home)
        assert np.max(np.abs(back - enu)) < 1e-6
        assert np.max(np.abs(ecef_to_enu(enu_to_ecef(enu, home), home) - enu)) < 1e-7
    # not flat earth: 10 km east on the tangent plane is ~7.8 m above the ellipsoid
    up = enu_to_geodetic(np.array([10e3, 0.0, 0.0]), HOME_R)[2] - HOME[2]
    assert 7.7 < up < 7.9
    # north 1 km is 1 km of meridian arc at height h: (M + h) dlat,
    # M = a(1-e²)/(1-e² sin²φ)^1.5 the meridian radius of curvature
    e2 = 1 - (WGS84_B / WGS84_A) ** 2
    m = WGS84_A * (1 - e2) / (1 - e2 * math.sin(HOME_R[0]) ** 2) ** 1.5 + HOME[2]
    dlat = enu_to_geodetic(np.array([0.0, 1000.0, 0.0]), HOME_R)[0] - HOME_R[0]
    assert abs(dlat * m - 1000.0) < 1e-3


def test_geodesy_jax_jit_dtype_and_gradient():
    enu = np.array([[1200.0, -340.0, 55.0], [-8000.0, 9000.0, 10.0]])
    f = jax.jit(enu_to_geodetic)
    got = f(jnp.asarray(enu), jnp.asarray(HOME_R))
    np.testing.assert_allclose(got, enu_to_geodetic(enu, HOME_R), rtol=0, atol=1e-8)
    assert got.dtype == jnp.float64
    g32 = f(  # jitted: one compile, not op-by-op
        jnp.asarray(enu, jnp.float32), jnp.asarray(HOME_R, jnp.float32)
    )
    assert g32.dtype == jnp.float32
    # d(height)/d(up) = cos(angle between the normals) ~ 1; finite, vs finite difference
    jac_fn = jax.jit(jax.jacfwd(lambda e: enu_to_geodetic(e, jnp.asarray(HOME_R))))
    jac = jac_fn(jnp.asarray(enu[0]))
    h = 1e-3
    fd = (
        enu_to_geodetic(enu[0] + [0, 0, h], HOME_R)
        - enu_to_geodetic(enu[0] - [0, 0, h], HOME_R)
    ) / (2 * h)
    np.testing.assert_allclose(np.asarray(jac)[:, 2], fd, rtol=1e-6, atol=1e-12)
    with pytest.raises(
        ValueError, match=r"`enu` must have shape \(\.\.\., 3\), got \(2,\)"
    ):
        enu_to_geodetic(np.zeros(2), HOME_R)


# ---------------------------------------------------------------- preimages


def test_preimage_recovery_planar_and_spatial():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(4, 20, 2)) * 10
    c = planar_hermite(p[0], p[1], p[2], p[3])  # (4, 20)
    cp = np.asarray(c.control_points)
    pre = preimage_from_control_points(cp)
    rebuilt = PHQuintic.from_preimage(jnp.asarray(cp[..., 0, :]), jnp.asarray(pre))
    np.testing.assert_allclose(rebuilt.control_points, cp, atol=1e-9)
    q = rng.normal(size=(4, 10, 3)) * 10
    ang = rng.uniform(0, 2 * np.pi, (2, 10))
    cs = spatial_hermite(q[0], q[1], q[2], q[3], angles=(ang[0], ang[1]))
    cps = np.asarray(cs.control_points)
    pres = preimage_from_control_points(cps)
    rebuilt = PHQuintic.from_preimage(jnp.asarray(cps[:, 0]), jnp.asarray(pres))
    np.testing.assert_allclose(rebuilt.control_points, cps, atol=1e-9)
    # float32-written files far from the origin still load (round-off ~1e-7 |P|)
    far = (cps + [3000.0, -2000.0, 500.0]).astype(np.float32).astype(float)
    rebuilt = PHQuintic.from_preimage(
        jnp.asarray(far[:, 0]), jnp.asarray(preimage_from_control_points(far))
    )
    np.testing.assert_allclose(rebuilt.control_points, far, atol=3e-3)
    bad = cps.copy()
    bad[3, 2] += [0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"at index \[3\] is not a PH quintic"):
        preimage_from_control_points(bad)
    with pytest.raises(ValueError, match="zero start speed"):
        preimage_from_control_points(
            np.array([[0, 0], [0, 0], [1, 1], [2, 2], [3, 3], [4, 4.0]])
        )
    with pytest.raises(
        ValueError, match=r"shape \(\.\.\., 6, 2\) or \(\.\.\., 6, 3\), got \(5, 2\)"
    ):
        preimage_from_control_points(np.zeros((5, 2)))


# --------------------------------------------------------------------- CSV


def test_csv_positions_times_and_tangents(result2d, tmp_path):
    files = export_paths(load_paths(result2d, speed=12.0), "csv", tmp_path, dt=0.1)
    assert [f.split("/")[-1] for f in files] == ["A.csv", "B_2.csv"]
    rows = list(csv.DictReader(io.StringIO(Path(files[0]).read_text())))
    assert list(rows[0]) == [
        "t",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "heading",
        "climb",
        "curvature",
        "torsion",
    ]
    tab = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    segs = segments(result2d, 0)
    length = sum(quad_length(cp) for cp in segs)
    np.testing.assert_allclose(tab["t"][-1], length / 10.0, rtol=1e-10)  # file speed 10
    np.testing.assert_allclose(np.diff(tab["t"][:-1]), 0.1, atol=1e-9)
    assert 0 < tab["t"][-1] - tab["t"][-2] <= 0.1 + 1e-9
    for j in range(0, len(rows), 3):
        pos, tan = point_at(segs, 10.0 * tab["t"][j])
        got = np.array([tab["x"][j], tab["y"][j]])
        np.testing.assert_allclose(got, pos, atol=1e-8)
        np.testing.assert_allclose([tab["vx"][j], tab["vy"][j]], 10.0 * tan, atol=1e-7)
        assert math.isclose(
            tab["heading"][j], math.degrees(math.atan2(tan[1], tan[0])), abs_tol=1e-6
        )
    assert np.all(tab["z"] == 0) and np.all(tab["torsion"] == 0)
    assert np.all(tab["curvature"][tab["t"] < 0.95] == 0)  # the straight part
    # B has no speed in the file: --speed 12 applies
    last = list(csv.DictReader(io.StringIO(Path(files[1]).read_text())))[-1]
    assert math.isclose(float(last["t"]), 10.0 / 12.0, rel_tol=1e-12)


def test_trajectory_3d_climb_and_torsion(result3d):
    (tr,) = timed_trajectories(load_paths(result3d), dt=0.25)
    cp = segments(result3d, 0)
    for j in (0, 3, len(tr.t) - 1):
        pos, tan = point_at(cp, 15.0 * tr.t[j])
        np.testing.assert_allclose(tr.position[j], pos, atol=1e-8)
        assert math.isclose(tr.climb[j], math.asin(tan[2]), abs_tol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tr.velocity, axis=-1), 15.0, rtol=1e-12)
    assert np.any(tr.torsion != 0)


# ------------------------------------------------------ .plan, WPL, GeoJSON


def test_qgc_plan_structure_and_round_trip(result2d, tmp_path):
    paths = load_paths(result2d, speed=12.0)
    files = export_paths(
        paths, "plan", tmp_path, home=HOME, spacing=2.0, altitude=30.0, takeoff=True
    )
    doc = json.loads(Path(files[0]).read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert doc["groundStation"] == "QGroundControl"
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 12 and m["vehicleType"] == 1
    assert m["cruiseSpeed"] == 10.0 and "hoverSpeed" in m
    assert m["plannedHomePosition"] == list(HOME)
    items = m["items"]
    assert items[0]["command"] == 22 and all(it["command"] == 16 for it in items[1:])
    for j, it in enumerate(items):
        assert it["type"] == "SimpleItem" and it["frame"] == 3
        assert it["autoContinue"] is True and it["doJumpId"] == j + 1
        assert len(it["params"]) == 7
    segs = segments(result2d, 0)
    length = sum(quad_length(cp) for cp in segs)
    wps = items[1:]
    assert len(wps) == math.ceil(length / 2.0 - 1e-9) + 1
    lla = np.array(
        [
            [
                math.radians(w["params"][4]),
                math.radians(w["params"][5]),
                HOME[2] + w["params"][6],
            ]
            for w in wps
        ]
    )
    enu = geodetic_to_enu(lla, HOME_R)
    for j, s in enumerate([*np.arange(len(wps) - 1) * 2.0, length]):
        pos, _ = point_at(segs, s)
        np.testing.assert_allclose(enu[j], [pos[0], pos[1], 30.0], atol=2e-5)


def test_wpl_loads_with_pymavlink(result3d, tmp_path):
    mavwp = pytest.importorskip("pymavlink.mavwp")
    (path,) = export_paths(
        load_paths(result3d), "wpl", tmp_path, home=HOME, spacing=4.0
    )
    text = Path(path).read_text().splitlines()
    assert text[0] == "QGC WPL 110"
    assert all(len(line.split("\t")) == 12 for line in text[1:])
    loader = mavwp.MAVWPLoader()
    n = loader.load(path)
    assert n == len(text) - 1 == loader.count()
    home = loader.wp(0)
    assert (home.seq, home.current, home.frame, home.command) == (0, 1, 0, 16)
    assert np.allclose([home.x, home.y, home.z], HOME)
    ((_, lla),) = waypoints(load_paths(result3d), HOME, spacing=4.0)
    for i in range(1, n):
        w = loader.wp(i)
        assert (w.seq, w.frame, w.command, w.autocontinue) == (i, 3, 16, 1)
        np.testing.assert_allclose([w.x, w.y, w.z], lla[i - 1], atol=1e-9)
    cp = segments(result3d, 0)
    pos, _ = point_at(cp, 8.0)
    w = loader.wp(3)  # s = 8 m
    enu = geodetic_to_enu(
        np.array([math.radians(w.x), math.radians(w.y), HOME[2] + w.z]), HOME_R
    )
    np.testing.assert_allclose(enu, pos, atol=2e-5)


def test_speed_profile_times_csv_and_commands_speed_changes(tmp_path):
    """A 30 m straight line flown at 2 m/s for 10 m, then 4 m/s (a re-timed
    vehicle's ``speed_profile``): closed forms x(t) = 2t up to 5 s, then
    10 + 4 (t - 5), arriving at 10 s; the .plan and the .waypoints command the
    new airspeed (DO_CHANGE_SPEED, 178) before the first waypoint at or past
    10 m, and pymavlink loads it."""
    mavwp = pytest.importorskip("pymavlink.mavwp")
    rec = {"vehicles": [{
        "name": "R",
        "speed_profile": [{"from_m": 0, "speed": 2.0}, {"from_m": 10.0, "speed": 4.0}],
        "segments": [{"control_points": np.linspace([0.0, 0.0], [30.0, 0.0], 6)
                      .tolist()}]}]}
    (p,) = load_paths(rec)
    assert p.speed == 2.0 and p.duration == pytest.approx(10.0, rel=1e-12)
    (tr,) = timed_trajectories((p,), dt=0.5)
    t = tr.t
    want = np.where(t <= 5.0, 2.0 * t, 10.0 + 4.0 * (t - 5.0))
    assert t[-1] == pytest.approx(10.0, rel=1e-12)
    np.testing.assert_allclose(tr.position[:, 0], want, atol=1e-9)
    np.testing.assert_allclose(tr.velocity[:, 0], np.where(want < 10.0, 2.0, 4.0))
    (plan,) = export_paths((p,), "plan", tmp_path, home=HOME, spacing=4.0)
    items = json.loads(Path(plan).read_text())["mission"]["items"]
    cmds = [it["command"] for it in items]
    # waypoints at 0, 4, 8, 12, ... m: the change comes before the one at 12 m
    assert cmds[:3] == [16, 16, 16] and cmds[3] == 178 and cmds[4:].count(178) == 0
    assert items[3]["params"][:3] == [0.0, 4.0, -1.0] and items[3]["frame"] == 2
    (wpl,) = export_paths((p,), "wpl", tmp_path, home=HOME, spacing=4.0)
    loader = mavwp.MAVWPLoader()
    assert loader.load(wpl) == len(items) + 1
    w = loader.wp(4)  # home first
    assert (w.command, w.frame, w.param2) == (178, 2, 4.0)
    bad = json.loads(json.dumps(rec))
    bad["vehicles"][0]["speed_profile"][1]["from_m"] = 0.0
    with pytest.raises(ExportError, match=r"speed_profile\[1\].from_m: must exceed"):
        load_paths(bad)


def test_geojson_rfc7946_structure(result2d, result3d, tmp_path):
    paths = load_paths(result2d)
    (path,) = export_paths(paths, "geojson", tmp_path, home=HOME, spacing=1.0)
    assert path.endswith("paths.geojson")
    doc = json.loads(Path(path).read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 2
    allc = []
    for f, p in zip(doc["features"], paths, strict=True):
        assert f["type"] == "Feature" and f["geometry"]["type"] == "LineString"
        coords = np.array(f["geometry"]["coordinates"])
        assert coords.shape[1] == 3 and len(coords) >= 2
        # RFC 7946 §3.1.1: [longitude, latitude, altitude]
        assert np.all(np.abs(coords[:, 0] - HOME[1]) < 0.01)
        assert np.all(np.abs(coords[:, 1] - HOME[0]) < 0.01)
        assert set(f["properties"]) == {"name", "length_m", "duration_s", "speed_mps"}
        assert f["properties"]["name"] == p.name
        assert math.isclose(f["properties"]["length_m"], p.length)
        allc.append(coords)
    assert doc["features"][0]["properties"]["duration_s"] == pytest.approx(
        doc["features"][0]["properties"]["length_m"] / 10.0
    )
    assert doc["features"][1]["properties"]["speed_mps"] is None
    allc = np.concatenate(allc)
    bbox = doc["bbox"]
    assert len(bbox) == 6
    assert np.all(allc >= np.array(bbox[:3]) - 1e-12) and np.all(
        allc <= np.array(bbox[3:]) + 1e-12
    )


@pytest.mark.parametrize("lon0", [179.99995, -179.99995])
def test_geojson_cuts_paths_at_the_antimeridian(result2d, tmp_path, lon0):
    # both fixture vehicles fly about 10 m east from a home 3.8 m west of the
    # antimeridian at 47° N (1e-4 degree of longitude is 7.6 m there), or 3.8 m
    # east of it: each is a MultiLineString cut exactly there (RFC 7946
    # §3.1.9) and the bbox has west > east (§5.2), or a plain LineString
    home = (HOME[0], lon0, HOME[2])
    paths = load_paths(result2d)
    (path,) = export_paths(paths, "geojson", tmp_path, home=home, spacing=1.0)
    doc = json.loads(Path(path).read_text())
    crossing = lon0 > 0
    for f, (_, lla) in zip(doc["features"], waypoints(paths, home, spacing=1.0),
                           strict=True):
        g = f["geometry"]
        parts = ([np.array(q) for q in g["coordinates"]]
                 if g["type"] == "MultiLineString" else [np.array(g["coordinates"])])
        assert (len(parts) > 1) == crossing
        for q in parts:  # no part spans the meridian
            assert np.all(q[:, 0] >= 179.9) or np.all(q[:, 0] <= -179.9)
        for q, r in zip(parts[:-1], parts[1:], strict=True):
            assert abs(q[-1, 0]) == 180.0 and r[0, 0] == -q[-1, 0]
            np.testing.assert_array_equal(q[-1, 1:], r[0, 1:])
            # the cut lies on the path between its neighbours (ENU, home)
            local = np.asarray(geodetic_to_enu(
                np.radians([q[-1, 1], q[-1, 0]]).tolist() + [q[-1, 2] - HOME[2]],
                [math.radians(home[0]), math.radians(home[1]), 0.0]))
            nb = [np.asarray(geodetic_to_enu(
                np.radians([p[1], p[0]]).tolist() + [p[2] - HOME[2]],
                [math.radians(home[0]), math.radians(home[1]), 0.0]))
                for p in (q[-2], r[1])]
            chord = nb[1] - nb[0]
            off = np.cross(chord, local - nb[0]) / np.linalg.norm(chord)
            assert np.linalg.norm(off) < 1e-4
            assert 0.0 < np.dot(local - nb[0], chord) < np.dot(chord, chord)
        # the samples themselves, in order, with only the cuts added
        inner = np.concatenate([q[(k > 0):len(q) - (k < len(parts) - 1)]
                                for k, q in enumerate(parts)])
        np.testing.assert_array_equal(inner[:, :2], lla[:, [1, 0]])
    west, east = doc["bbox"][0], doc["bbox"][3]
    allc = [np.array(q) for f in doc["features"] for q in (
        f["geometry"]["coordinates"] if f["geometry"]["type"] == "MultiLineString"
        else [f["geometry"]["coordinates"]])]
    lon = np.concatenate([q[:, 0] for q in allc])
    if crossing:
        assert west > east
        assert west == lon[lon > 0].min() and east == lon[lon < 0].max()
    else:
        assert (west, east) == (lon.min(), lon.max())


# ----------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("vehicles"), "vehicles: must be a non-empty list"),
        (
            lambda d: d["vehicles"][0].pop("name"),
            r"vehicles\[0\].name: must be a non-empty string",
        ),
        (
            lambda d: d["vehicles"][1].update(name="A"),
            r"vehicles\[1\].name: duplicate name 'A'",
        ),
        (
            lambda d: d["vehicles"][0].update(speed=-1),
            r"vehicles\[0\].speed: must be a positive number, got -1",
        ),
        (
            lambda d: d["vehicles"][0]["segments"][1]["control_points"].pop(),
            r"vehicles\[0\].segments\[1\].control_points: must be numbers of shape "
            r"\(6, 2\), got \(5, 2\)",
        ),
        (
            lambda d: d["vehicles"][0]["segments"].reverse(),
            r"vehicles\[0\].segments\[1\]: does not start where segment 0 ends",
        ),
        (
            lambda d: d["vehicles"][1]["segments"][0]["control_points"][2].__setitem__(
                1, 3.0
            ),
            r"vehicles\[1\].segments: `control_points` at index \[0\] is not a PH "
            "quintic",
        ),
    ],
    ids=["no-vehicles", "no-name", "duplicate", "speed", "shape", "gap", "not-ph"],
)
def test_load_errors_name_the_field(result2d, mutate, message):
    d = json.loads(json.dumps(result2d))
    mutate(d)
    with pytest.raises(ExportError, match=r"^<dict>: " + message):
        load_paths(d)


def test_cli_export_refuses_existing_and_force(result2d, tmp_path, capsys):
    src = tmp_path / "result.json"
    src.write_text(json.dumps(result2d))
    out = tmp_path / "out"
    args = [
        "export",
        str(src),
        "--format",
        "wpl",
        "--home",
        "47.4,8.5,400",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["A.waypoints", "B_2.waypoints"]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert (
        err == f"phjax export: error: {out}: already holds A.waypoints, B_2.waypoints; "
        "use --force to overwrite\n"
    )
    assert main(args + ["--force"]) == 0
    capsys.readouterr()
    assert main(["export", str(src), "--format", "plan", "--out", str(out)]) == 2
    assert (
        capsys.readouterr().err
        == "phjax export: error: --home: is required for --format plan\n"
    )
    assert main(["export", str(src), "--format", "csv", "--out", str(out)]) == 2
    assert (
        "vehicles[].speed: missing for B 2; pass --speed MPS" in capsys.readouterr().err
    )
    assert (
        main(
            [
                "export",
                str(src),
                "--format",
                "wpl",
                "--home",
                "91,0,0",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "--home: latitude must lie in [-90, 90]" in capsys.readouterr().err


def test_float32_paths_and_no_retrace(result2d):
    from phjax.export import VehiclePath
    from phjax.export._paths import _chain_states_batched

    (p64,) = load_paths({"vehicles": result2d["vehicles"][:1]})
    (t64,) = timed_trajectories([p64], dt=0.1)
    size = _chain_states_batched._cache_size()
    timed_trajectories([p64], dt=0.11)  # same padded shapes: no new compile
    assert _chain_states_batched._cache_size() == size
    c32 = PHQuintic(
        jnp.asarray(p64.curves.control_points, jnp.float32),
        jnp.asarray(p64.curves.preimage, jnp.float32),
    )
    p32 = VehiclePath(p64.name, c32, p64.speed, p64.lengths)
    (t32,) = timed_trajectories([p32], dt=0.1)
    assert t32.position.dtype == np.float32
    np.testing.assert_allclose(t32.position, t64.position, atol=2e-5)
    np.testing.assert_allclose(t32.curvature, t64.curvature, atol=2e-4)


def test_planner_results_load_with_their_exact_lengths():
    """Real `phjax plan` outputs (thesis-2d, thesis-3d incl. a 3-segment chain):
    the recovered preimages give the planner's own exact lengths."""
    data = json.loads(
        (Path(__file__).parent / "data" / "planned_results.json").read_text()
    )
    for key in ("2d", "3d"):
        paths = load_paths(data[key])
        for p, rec in zip(paths, data[key]["vehicles"], strict=True):
            assert p.speed == rec["speed"] == 15.0
            assert math.isclose(p.length, rec["length"], rel_tol=1e-12)
            segs = [np.asarray(s["control_points"]) for s in rec["segments"]]
            np.testing.assert_allclose(p.curves.control_points, segs, atol=1e-9)
            assert math.isclose(
                p.length, sum(quad_length(c) for c in segs), rel_tol=1e-12
            )


def test_bench_export_quick_smoke():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "experiments" / "bench_export.py"
    spec = importlib.util.spec_from_file_location("bench_export", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.run(quick=True)
    assert out["round_trip_max_error_m_10km"] < 1e-6
    assert all(out[k] > 0 for k in out if k.endswith("_per_s"))
