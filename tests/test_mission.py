"""The integrated mission: `[mission]` validation, altitude bands and the
independent certificate of flown paths (against closed forms)."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import phjax as P
from phjax.mission import certify_mission, parse_mission
from phjax.mission._run import altitude_bands
from phjax.planning._scenario import ScenarioError


def _mission(**mission):
    d = P.load_scenario("mission").to_dict()
    d["mission"] = {**d["mission"], **mission}
    return d


def _load(d):
    return P.Scenario.from_dict(d, source="m.toml")


def test_builtin_mission_parses():
    cfg = parse_mission(P.load_scenario("mission"))
    assert cfg.altitudes == (40.0, 50.0, 60.0)
    assert cfg.trackers == 2 and cfg.track_at_s == 12.0
    assert cfg.avoid_method == "gradient" and cfg.track_method == "gradient"
    assert "mission" in P.list_builtin_scenarios()


@pytest.mark.parametrize(
    "change, field, words",
    [
        (dict(altitudes_m=[40.0, 50.0]), "mission.altitudes_m", "(3 numbers), got 2"),
        (dict(altitudes_m=[40.0, -5.0, 60.0]), "mission.altitudes_m[1]", "positive"),
        (dict(trackers=4), "mission.trackers", "at most 3"),
        (dict(trackers=0), "mission.trackers", "at least 1"),
        (dict(avoid_method="fast"), "mission.avoid_method", "curvature, thesis"),
        (dict(track_method="orbitz"), "mission.track_method", "thesis, orbit"),
        (dict(track_at_s=-1.0), "mission.track_at_s", ">= 0"),
        (dict(wobble=1), "mission.wobble", "unknown key"),
    ],
)
def test_bad_mission_fields_name_the_field(change, field, words):
    with pytest.raises(ScenarioError) as e:
        parse_mission(_load(_mission(**change)))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("mission: ") and field in msg
    assert words in msg


def test_target_and_track_time_go_together():
    d = _mission()
    d.pop("target")
    with pytest.raises(ScenarioError, match="mission.track_at_s needs"):
        parse_mission(_load(d))
    d = _mission()
    d["mission"].pop("track_at_s")
    with pytest.raises(ScenarioError, match="mission.track_at_s: missing"):
        parse_mission(_load(d))
    d = _mission()
    d["target"]["speed"] = 20.0
    with pytest.raises(ScenarioError, match="target.speed"):
        parse_mission(_load(d))
    d = _mission()
    d["dimension"] = 3
    for v in d["vehicles"]:
        for w in ("start", "goal"):
            v[w]["position"] = v[w]["position"] + [40.0]
            v[w]["direction"] = v[w]["direction"] + [0.0]
    for o in d["obstacles"]:
        o["min"], o["max"] = o["min"] + [0.0], o["max"] + [80.0]
    d.pop("popups")
    d["defaults"]["max_torsion"] = 0.1
    with pytest.raises(ScenarioError, match="dimension: a mission is planar"):
        parse_mission(_load(d))


def test_bad_tracking_section_is_reported_before_solving():
    from phjax.mission._run import _validate

    d = _mission()
    d["tracking"]["duration_s"] = -3.0
    s = _load(d)
    with pytest.raises(ScenarioError, match="tracking.duration_s") as e:
        _validate(s, parse_mission(s))
    assert str(e.value).startswith("mission: ")


@pytest.mark.parametrize(
    "alts, bands",
    [
        ((40.0, 50.0, 60.0), ((0,), (1,), (2,))),
        ((40.0, 42.0, 60.0), ((0, 1), (2,))),  # 2 m apart < 2 + 2: one band
        ((40.0, 43.9, 47.8), ((0, 1, 2),)),  # chained
        ((50.0, 50.0, 50.0), ((0, 1, 2),)),
        ((40.0, 60.0, 41.0), ((0, 2), (1,))),
    ],
)
def test_altitude_bands(alts, bands):
    s = P.load_scenario("mission")
    cfg = parse_mission(_load(_mission(altitudes_m=list(alts))))
    assert altitude_bands(s, cfg) == bands


# ------------------------------------------------------------------ certificate


def _line(p0, p1, n=1):
    """A straight planar chain of ``n`` PH quintics from p0 to p1 (exact)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    cps = []
    for k in range(n):
        a = p0 + (p1 - p0) * k / n
        b = p0 + (p1 - p0) * (k + 1) / n
        cps.append(a + np.linspace(0.0, 1.0, 6)[:, None] * (b - a))
    cp = np.stack(cps)
    pre = P.preimage_from_control_points(cp)
    return P.PHQuintic(jnp.asarray(cp), jnp.asarray(pre))


def _scenario(alts, obstacles=(), popups=()):
    d = {
        "name": "c", "dimension": 2,
        "defaults": {"max_curvature": 0.1, "safety_radius": 2.0, "speed": 10.0},
        "vehicles": [
            {"name": "A", "start": {"position": [0, 0], "heading_deg": 0},
             "goal": {"position": [100, 0], "heading_deg": 0}},
            {"name": "B", "start": {"position": [0, 6], "heading_deg": 0},
             "goal": {"position": [100, 6], "heading_deg": 0}},
        ],
        "obstacles": list(obstacles),
        "popups": list(popups),
        "mission": {"altitudes_m": list(alts)},
        "options": {"equal_length": False},
    }
    s = P.Scenario.from_dict(d, source="c")
    return s, parse_mission(s)


def test_certificate_against_closed_forms():
    box = {"kind": "box", "min": [40.0, -10.0], "max": [60.0, -5.0]}
    pop = {"kind": "circle", "center": [70.0, 9.0], "radius": 2.5}
    s, cfg = _scenario([40.0, 45.0], [box], [pop])
    paths = (_line([0, 0], [100, 0], 3), _line([0, 3], [50, 3], 2))
    c = certify_mission(s, cfg, paths)
    h = 10.0 * c["sample_dt_s"] / 2
    np.testing.assert_allclose(c["lengths"], [100.0, 50.0], rtol=1e-12)
    np.testing.assert_allclose(c["arrival_times"], [10.0, 5.0], rtol=1e-12)
    assert max(c["max_curvature"]) < 1e-9
    assert np.max(c["joins"]) < 1e-9
    # clearance: A is 5 m from the box and 6.5 m from the pop-up circle; B
    # (y = 3, x <= 50) is 8 m from the box and hypot(20, 6) - 2.5 from the pop-up
    np.testing.assert_allclose(c["clearance"], [5.0 - h, 8.0 - h], atol=1e-9)
    np.testing.assert_allclose(c["popup_clearance"], [6.5 - h - 2.0], atol=1e-9)
    # separation: side by side 3 m apart in the plane, 5 m in height
    np.testing.assert_allclose(c["min_planar_separation"], 3.0, atol=1e-9)
    np.testing.assert_allclose(c["min_separation"], math.hypot(3.0, 5.0) - 10.0 * 0.01,
                               atol=1e-9)
    assert c["feasible"] and c["margins"]["separation"] > 0
    json.dumps(c)  # JSON-able


def test_certificate_catches_violations():
    box = {"kind": "box", "min": [40.0, -1.0], "max": [60.0, 1.0]}
    s, cfg = _scenario([40.0, 42.0], [box])
    kink, rest = _line([0, 0], [50, 10]), _line([50, 10], [100, 0])
    a = P.PHQuintic(jnp.concatenate([kink.control_points, rest.control_points]),
                    jnp.concatenate([kink.preimage, rest.preimage]))
    b = _line([0, 3], [100, 3], 1)
    c = certify_mission(s, cfg, (a, b))
    m = c["margins"]
    assert m["join_tangent"] < 0  # the corner of A at (50, 10)
    assert m["join_position"] > 0 and m["curvature"] > 0
    # oracle: both fly straight pieces at 10 m/s; dense closed-form positions
    t = np.linspace(0.0, 10.0, 200001)
    l1 = math.hypot(50, 10)
    u1, u2 = np.array([50, 10]) / l1, np.array([50, -10]) / l1
    s_ = 10.0 * t[:, None]
    pa = np.where(s_ <= l1, s_ * u1, np.array([50, 10]) + (s_ - l1) * u2)
    pb = np.array([0.0, 3.0]) + s_ * np.array([1.0, 0.0])
    d = np.hypot(np.linalg.norm(pa - pb, axis=-1), 2.0).min()
    slack = 20.0 * c["sample_dt_s"] / 2
    assert d - 4 - slack / 100 - 1e-9 <= m["separation"] <= d - 4 + 1e-9
    assert m["separation"] < 0  # A crosses B's lane 2 m below it
    # B runs 2 m above the box: exactly the safety radius; the refined bound
    # is short by a hundredth of the coarse sampling slack only
    np.testing.assert_allclose(m["clearance"], -10.0 * c["sample_dt_s"] / 2 / 100,
                               atol=1e-9)
    assert not c["feasible"]


def test_certificate_counts_a_popup_from_when_it_appears():
    """A flies y = 0 at 10 m/s through the spot x = 30 of a pop-up (circle r 2
    at (30, 0)) at t = 3 s: a breach when it appears at 2 s; when it appears
    at 4 s only the path from x = 40 counts (distance 8 m, closed form); and
    one appearing after both arrivals never counts."""
    pieces = (_line([0, 0], [100, 0], 2), _line([0, 6], [100, 6], 2))
    dist = {}
    for at in (2.0, 4.0, 50.0):
        pop = {"kind": "circle", "center": [30.0, 0.0], "radius": 2.0,
               "appears_at_s": at}
        s, cfg = _scenario([40.0, 45.0], popups=[pop])
        c = certify_mission(s, cfg, pieces)
        dist[at] = c["popup_clearance"][0]
    assert dist[2.0] < -3.9  # inside it (distance -2 less Rs 2)
    h = 10.0 * c["sample_dt_s"] / 2
    # from x = 40 on: 8 m from its rim (A); B passes it at hypot(0, 6) - 2 = 4 m
    # before 4 s (not counted), then at least hypot(10, 6) - 2 after
    np.testing.assert_allclose(dist[4.0], min(8.0, math.hypot(10.0, 6.0) - 2.0)
                               - 2.0 - h, atol=1e-6)
    assert dist[50.0] == math.inf


def test_atomic_outputs_get_the_umask_mode(tmp_path):
    """Written files are readable like any other (mkstemp's 0600 is not kept)."""
    import os

    from phjax import _io

    old = os.umask(0o022)
    try:
        p = _io.atomic_write_text(tmp_path / "report.md", "x")
    finally:
        os.umask(old)
    assert os.stat(p).st_mode & 0o777 == 0o644


def test_failures_name_each_failing_stage():
    """An infeasible mission says why: the band, replan, tracking, resumed leg
    or flown-path margin that failed (nothing when all hold)."""
    from types import SimpleNamespace as NS

    from phjax.mission._run import _failures

    veh = [NS(name=n) for n in ("A", "B", "C")]
    good = NS(feasible=True, violations=(), reason="")
    bad_plan = NS(feasible=False, violations=("clearance: B margin -0.006",))
    tracking = NS(metrics={"feasible": True})
    cert = {"margins": {"curvature": 0.01, "clearance": 0.2}}
    assert _failures([good, good], [[0, 1], [2]], veh, [], tracking, (1, 2),
                     [good, good], cert) == ()
    out = _failures(
        [good, bad_plan], [[0], [1, 2]], veh,
        [{"vehicle": "A", "time_s": 3.0, "feasible": False, "reason": "boxed in"}],
        NS(metrics={"feasible": False}), (1, 2),
        [good, NS(feasible=False, reason="clearance")],
        {"margins": {"curvature": 0.01, "clearance": -0.03}})
    assert out == (
        "offline plan of band 1 (B, C) not certified: clearance: B margin -0.006",
        "replan of A at 3.0 s not certified: boxed in",
        "tracking paths not certified",
        "resumed leg of C not certified: clearance",
        "flown paths: clearance margin -0.03 < 0",
    )


@pytest.mark.skipif(not __import__("os").environ.get("PHJAX_SLOW_TESTS"),
                    reason="end-to-end mission (~4 min of compiles on 2 cores): "
                    "set PHJAX_SLOW_TESTS=1")
def test_cli_mission_end_to_end(tmp_path):
    """`phjax mission` writes the report, figures and GIF; the report's paths
    load back through the exporter and its certificate agrees with them."""
    from phjax.cli import main

    rc = main(["mission", "--out", str(tmp_path)])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rc == (0 if rep["feasible"] else 1)
    assert rep["feasible"] == (rep["failures"] == [])
    for name in ("report.md", "mission.png", "curvature.png", "separation.png",
                 "tracking.png", "mission.gif"):
        assert (tmp_path / name).stat().st_size > 0
    paths = P.load_paths(str(tmp_path / "report.json"))
    lengths = [p.length for p in paths]
    np.testing.assert_allclose(lengths, [v["length"] for v in rep["vehicles"]],
                               rtol=1e-9)
    assert {e["kind"] for e in rep["events"]} >= {"planned", "detected",
                                                  "tracking-started", "resumed",
                                                  "arrived"}


@pytest.mark.xdist_group("avoidance")  # the Table 6.1 replan and flight programs
def test_resumed_leg_sees_a_popup_whose_estimate_was_too_small():
    """A located pop-up's estimate from a partial view (a corner of the box)
    is smaller than the obstacle: the resumed leg is planned around that
    estimate and would pass through the obstacle; flown with the cameras on,
    its own views grow the description and the replan clears the true box
    (dense NumPy check of the flown chain)."""
    from helpers import bezier_derivs

    from phjax.mission._config import MissionConfig
    from phjax.mission._run import _resume

    sc = P.builtin_scenario("avoid-table-6-1")  # UAV1 (14, 6) -> (17, 40), 60 deg
    box_lo, box_hi = np.array([10.0, 17.0]), np.array([20.0, 27.0])
    u = np.array([math.cos(math.radians(60.0)), math.sin(math.radians(60.0))])
    p1 = np.array([14.0, 6.0])
    lead = P.select_min_energy(P.planar_hermite(
        jnp.asarray(p1 - 2.0 * u), jnp.asarray(2.0 * u), jnp.asarray(p1),
        jnp.asarray(2.0 * u)))  # straight flight into the start pose
    seen = [{"kind": "detected", "time_s": 0.5, "obstacle": 0,
             "lo": [10.0, 17.0], "hi": [13.0, 20.0]}]

    def clearance(cps):
        t = np.linspace(0.0, 1.0, 4001)
        pts = np.concatenate([bezier_derivs(np.asarray(c), t, 0) for c in cps])
        gap = np.maximum(np.maximum(box_lo - pts, pts - box_hi), 0.0)
        return float(np.linalg.norm(gap, axis=1).min())

    res, flight, legs = _resume(sc, MissionConfig(altitudes=(40.0,)), seen, [0],
                                [lead], 1.0, 0)
    assert res[0].feasible, res[0].reason
    planned = np.asarray(res[0].curves.control_points)[res[0].segment_mask]
    assert clearance(planned) < 1.0  # around the estimate only: too close
    assert flight is not None and flight.feasible
    kinds = [(e["kind"], e.get("obstacle")) for e in flight.events]
    assert ("detected", 0) in kinds and ("replanned", 0) in kinds
    flown = np.asarray(flight.flown[0].control_points)
    assert clearance(flown) >= 1.0 - 1e-9  # Rs = 1 m from the true box
    np.testing.assert_allclose(flown[-1][-1], [17.0, 40.0], atol=1e-9)
    assert len(legs) == 1 and len(legs[0]) == flown.shape[0]
