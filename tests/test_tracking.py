"""Tracking (thesis ch. 7): targets, the closed loop, G² extensions, tuning, input.

One tiny shape is shared by every closed-loop test (tracking-known, 2 UAVs,
16 acquisitions, 2 runs) so that the loop compiles once and its gradient once.
"""

import copy
import json
import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from phjax.planning import Obstacle, Scenario, ScenarioError, builtin_scenario
from phjax.tracking import (
    ChaseParams,
    TargetModel,
    parse_tracking,
    simulate_target,
    track_target,
    tracking_problem,
    tune_tracking,
)
from phjax.tracking._api import _from_raw, _to_raw, _value_and_grad, preset_params

pytestmark = pytest.mark.xdist_group("tracking")

STEPS, RUNS = 16, 2
SETTLE = STEPS - 1  # tune_tracking's settle index for this shape
KAPPA0 = (0.05, -0.08)  # start curvatures of the shared run (a curved hand-over)


@pytest.fixture(scope="module")
def scenario():
    # tracking-known with the UAVs starting 25 m (not 60 m) short of the
    # target, so that the near-nadir cameras see it within the short horizon
    d = builtin_scenario("tracking-known").to_dict()
    for v in d["vehicles"]:
        for end in ("start", "goal"):
            v[end]["position"][0] += 35.0
    return Scenario.from_dict(d)


@pytest.fixture(scope="module")
def noisy(scenario):
    return track_target(scenario, method="thesis", runs=RUNS, steps=STEPS,
                        key=jr.PRNGKey(1), start_curvature=KAPPA0)


def _with(scenario, **sections):
    d = scenario.to_dict()
    for sec, upd in sections.items():
        d[sec] = {**d.get(sec, {}), **upd}
    return Scenario.from_dict(d)


# ------------------------------------------------------------------ targets


def test_straight_and_turn_targets_match_closed_forms():
    m = TargetModel.create("straight", start=(1.0, 2.0), heading=0.5, speed=3.0)
    t, p, v = simulate_target(m, 5, 0.5, jr.PRNGKey(0))
    want = np.array([1.0, 2.0]) + 3.0 * np.asarray(t)[:, None] * [math.cos(0.5),
                                                                  math.sin(0.5)]
    np.testing.assert_allclose(p[:, :2], want, atol=1e-12)
    np.testing.assert_allclose(p[:, 2], 0.0)
    w = 0.2
    m = TargetModel.create("turn", heading=0.0, speed=2.0, turn_rate=w)
    t, p, _ = simulate_target(m, 6, 0.5, jr.PRNGKey(0))
    t = np.asarray(t)
    want = np.stack([np.sin(w * t), 1.0 - np.cos(w * t)], -1) * (2.0 / w)
    np.testing.assert_allclose(p[:, :2], want, atol=1e-12)


def test_known_domain_keeps_the_target_inside():
    dom = (-5.0, -5.0, 5.0, 5.0)
    m = TargetModel.create("random", speed=3.0, turn_rate=0.5, domain=dom)
    _, p, _ = jax.vmap(lambda k: simulate_target(m, 200, 0.5, k))(
        jr.split(jr.PRNGKey(3), 4))
    p = np.asarray(p)
    assert np.all(p[..., 0] >= dom[0]) and np.all(p[..., 0] <= dom[2])
    assert np.all(p[..., 1] >= dom[1]) and np.all(p[..., 1] <= dom[3])


def test_waypoint_route_is_driven_at_speed():
    m = TargetModel.create("waypoints", waypoints=[[0.0, 0.0], [10.0, 0.0],
                                                   [10.0, 10.0]], speed=2.0,
                           loop=False)
    t, p, v = simulate_target(m, 12, 1.0, jr.PRNGKey(0))
    np.testing.assert_allclose(p[3, :2], [6.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(p[7, :2], [10.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(p[11, :2], [10.0, 10.0], atol=1e-12)  # stopped
    np.testing.assert_allclose(v[11], 0.0)


# --------------------------------------------------------------- closed loop


def test_estimate_converges_noise_free(scenario):
    s = _with(scenario, cameras={"pixel_noise": 0.0, "gps_noise": 0.0},
              tracking={"init_sigma_m": 5.0})
    res = track_target(s, method="thesis", runs=RUNS, steps=STEPS, key=jr.PRNGKey(1))
    err = np.linalg.norm(res.estimate[..., :3] - res.truth[..., :3], axis=-1)
    fixed = res.fix == 2
    assert fixed.sum() >= STEPS  # both cameras see the target on the approach
    # exact fixes: the filter locks on to the truth from a prior metres off
    # (only its covariance floor remains) and keeps it between fixes
    assert np.all(err[fixed] < 1e-6)
    assert np.all(err[:, -1] < 0.5)


def _numpy_visible(res, cam, tilt):
    """Independent NumPy frustum check from positions, headings and truth."""
    vis = np.zeros(res.visible.shape, bool)
    K = np.asarray(cam.K)
    W, H = float(cam.width), float(cam.height)
    for r in range(res.visible.shape[0]):
        for k in range(res.visible.shape[1]):
            for i in range(res.visible.shape[2]):
                psi = res.headings[r, k, i]
                t = np.array([math.cos(psi), math.sin(psi), 0.0])
                u = np.array([-math.sin(psi), math.cos(psi), 0.0])
                w = np.array([0.0, 0.0, 1.0])
                opt = math.cos(tilt) * t - math.sin(tilt) * w  # optical axis
                wp = math.sin(tilt) * t + math.cos(tilt) * w
                R = np.stack([-u, -wp, opt], -1)  # camera axes in W
                x = R.T @ (res.truth[r, k, :3] - res.positions[r, k, i])
                if x[2] <= float(cam.z_min):
                    continue
                px = K @ (x / x[2])
                rng = np.linalg.norm(res.truth[r, k, :3] - res.positions[r, k, i])
                vis[r, k, i] = (0 <= px[0] <= W and 0 <= px[1] <= H
                                and rng <= float(cam.max_range))
    return vis


def test_coverage_flags_agree_with_numpy_projection(scenario, noisy):
    cfg = parse_tracking(scenario)
    want = _numpy_visible(noisy, cfg.cameras.camera(), math.radians(
        cfg.cameras.tilt_deg))
    np.testing.assert_array_equal(noisy.visible, want)
    assert noisy.visible.any()


def test_coverage_is_counted_from_each_runs_first_detection(noisy):
    n_vis = noisy.visible.sum(-1)  # (R, T) independent recount
    c1, c2, c1e, n = 0, 0, 0, 0
    firsts = []
    for row in n_vis:
        seen = np.flatnonzero(row >= 1)
        f = int(seen[0]) if seen.size else 0
        firsts.append(f)
        c1 += int(np.sum(row[f:] >= 1))
        c2 += int(np.sum(row[f:] >= 2))
        c1e += int(np.sum(row >= 1))
        n += row.size - f
    m = noisy.metrics
    assert m["coverage_one"] == pytest.approx(c1 / n, abs=1e-15)
    assert m["coverage_two"] == pytest.approx(c2 / n, abs=1e-15)
    assert m["coverage_one_episode"] == pytest.approx(c1e / n_vis.size, abs=1e-15)
    assert m["acquisition_time_s"] == pytest.approx(
        np.mean(firsts) * float(noisy.times[1]), abs=1e-12)
    assert m["coverage_one"] >= m["coverage_one_episode"]


def test_fixes_are_fused_with_the_known_ground_height():
    from phjax.tracking._loop import _on_ground

    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    Rz = A @ A.T + 0.1 * np.eye(3)
    z = rng.normal(size=3)
    g, var = 0.7, 1e-3
    # oracle: information-form fusion with the pseudo-measurement z3 = g
    e3 = np.array([0.0, 0.0, 1.0])
    info = np.linalg.inv(Rz) + np.outer(e3, e3) / var
    R_want = np.linalg.inv(info)
    z_want = R_want @ (np.linalg.solve(Rz, z) + e3 * g / var)
    z2, R2 = jax.jit(_on_ground)(jnp.asarray(z), jnp.asarray(Rz), g, var)
    np.testing.assert_allclose(np.asarray(z2), z_want, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(R2), R_want, rtol=1e-9, atol=1e-13)
    assert abs(float(z2[2]) - g) < 0.05  # pulled onto the ground


def test_failed_uav_contributes_no_measurements(scenario):
    s = _with(scenario, tracking={"failures": [{"vehicle": "UAV2", "time_s": 3.0}]})
    res = track_target(s, method="thesis", runs=RUNS, steps=STEPS, key=jr.PRNGKey(1))
    after = res.times >= 3.0
    assert res.visible[:, ~after, 1].any()  # it saw the target before failing
    assert not res.visible[:, after, 1].any()
    assert res.fix[:, after].max() <= 1  # one camera left: no triangulation
    assert not res.piece_mask[:, after, 1].any()
    assert "coverage_two_after_failure" in res.metrics
    assert res.metrics["coverage_two_after_failure"] == 0.0


def test_a_lost_target_is_searched_for_on_a_ring_about_its_estimate(scenario):
    """The target drives away (9 m/s, straight) from a cue 200 m ahead of the
    UAVs and is never seen: the estimate stays at the cue while its spread
    grows past what the cameras reach (22.5 m below the lowest UAV), and the
    UAVs no longer circle the cue (within 27 m of it before): they search on
    opposite sides of a ring about it, the spread less the reach (142 m at the
    end) in radius, at least 60 m out."""
    d = scenario.to_dict()
    for v, s in zip(d["vehicles"], [(100.0, 0.0, 40.0), (100.0, 40.0, 50.0)],
                    strict=True):
        v["start"]["position"] = list(s)
        v["goal"]["position"] = [s[0] + 50.0, s[1], s[2]]
    d["tracking"] = {**d["tracking"], "interval_s": 2.0}
    # straight: a turn at 0 deg/s in a domain it never reaches (the static
    # model flags of the noise-free run above: the same compiled loop)
    d["target"] = {"model": "turn", "start": [300.0, 20.0], "heading_deg": 0.0,
                   "speed": 9.0, "turn_rate_deg": 0.0,
                   "domain": [-2000.0, -2000.0, 2000.0, 2000.0]}
    res = track_target(Scenario.from_dict(d), runs=RUNS, steps=STEPS,
                       key=jr.PRNGKey(1))
    assert not res.visible.any()
    spread = np.sqrt(0.5 * (res.covariance[:, -1, 0, 0] + res.covariance[:, -1, 1, 1]))
    reach = 40.0 * 360.0 / 640.0  # 90 deg horizontal at 16:9
    ring = spread - reach
    assert np.all(ring > 100.0)
    rel = res.positions[:, -1, :, :2] - res.estimate[:, -1, None, :2]
    dist = np.linalg.norm(rel, axis=-1)
    assert np.all(dist >= 60.0) and np.all(dist <= ring[:, None] + 12.0 * 2.0)
    cos = np.sum(rel[:, 0] * rel[:, 1], -1) / (dist[:, 0] * dist[:, 1])
    assert np.all(cos <= np.cos(np.radians(120.0)))


def _end_curvatures(cp):
    d0 = 5 * (cp[:, 1] - cp[:, 0])
    dd0 = 20 * (cp[:, 2] - 2 * cp[:, 1] + cp[:, 0])
    d1 = 5 * (cp[:, 5] - cp[:, 4])
    dd1 = 20 * (cp[:, 5] - 2 * cp[:, 4] + cp[:, 3])
    k = lambda d, dd: (d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0]) / np.sum(  # noqa: E731
        d * d, -1) ** 1.5
    return k(d0, dd0), k(d1, dd1)


SPLIT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.random as jr
    import numpy as np
    from phjax.planning import Scenario, enable_compilation_cache
    from phjax.tracking import parse_tracking, run_episodes, track_target
    from phjax.tracking import tracking_problem
    from phjax.tracking._api import preset_params

    enable_compilation_cache()  # the test run's cache ($PHJAX_CACHE_DIR, conftest)
    assert len(jax.devices()) == 2, jax.devices()
    path, steps, runs, kappa0 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), \
        json.loads(sys.argv[4])
    with open(path + ".json") as f:
        s = Scenario.from_dict(json.load(f))
    res = track_target(s, method="thesis", runs=runs, steps=steps,
                       key=jr.PRNGKey(1), start_curvature=kappa0)
    cfg = parse_tracking(s)
    pb = tracking_problem(s, cfg, num_steps=steps, start_curvature=kappa0)
    params = preset_params("thesis", cfg)
    keys = jr.split(jr.PRNGKey(1), runs)
    full = run_episodes(pb, params, keys, method="thesis", record=True)
    one = run_episodes(pb, params, keys[:1], method="thesis", record=True)
    assert len(full["err2"].sharding.device_set) == 2, full["err2"].sharding
    for k in full:  # 1 run padded to 2 (the padding dropped): the same program
        assert one[k].shape[0] == 1, (k, one[k].shape)
        np.testing.assert_array_equal(np.asarray(one[k]), np.asarray(full[k])[:1],
                                      err_msg=k)
    np.savez(path + ".npz", estimate=res.estimate, positions=res.positions,
             visible=res.visible, fix=res.fix, pieces=res.pieces,
             err2=res.steps["err2"])
    print("OK")
    """
)


def test_runs_split_over_two_host_devices_equal_the_one_device_run(
        scenario, noisy, tmp_path):
    """The shared run again in a process with two host devices: its runs split
    one per device equal this process's one-device run to rounding, and one run
    (padded to two, the padding dropped) equals the first of them exactly."""
    path = str(tmp_path / "split")
    with open(path + ".json", "w") as f:
        json.dump(scenario.to_dict(), f)
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "")
                        + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", SPLIT, path, str(STEPS), str(RUNS),
         json.dumps(list(KAPPA0))],
        env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK" in proc.stdout
    two = np.load(path + ".npz")
    ref = dict(estimate=noisy.estimate, positions=noisy.positions,
               visible=noisy.visible, fix=noisy.fix, pieces=noisy.pieces,
               err2=noisy.steps["err2"])
    for k, v in ref.items():
        assert two[k].shape == v.shape, (k, two[k].shape, v.shape)
        if v.dtype.kind == "f":
            np.testing.assert_allclose(two[k], v, rtol=1e-9, atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(two[k], v, err_msg=k)
    assert noisy.visible.any()  # the cameras see the target: a real comparison


def test_flown_paths_are_g2_at_every_extension(noisy):
    # receding horizon: a new G² plan at every acquisition, so every joint
    # between consecutive flown pieces is a plan joint and must be exact
    for r in range(RUNS):
        for i in range(2):
            cp = noisy.pieces[r, :, i][noisy.piece_mask[r, :, i]]  # time order
            assert len(cp) >= STEPS
            np.testing.assert_allclose(cp[1:, 0], cp[:-1, 5], atol=1e-9)  # G0
            t0 = cp[1:, 1] - cp[1:, 0]
            t1 = cp[:-1, 5] - cp[:-1, 4]
            cosang = np.sum(t0 * t1, -1) / np.linalg.norm(t0, axis=-1) / \
                np.linalg.norm(t1, axis=-1)
            np.testing.assert_allclose(cosang, 1.0, atol=1e-9)  # G1
            k0, k1 = _end_curvatures(cp[..., :2])
            np.testing.assert_allclose(k0[1:], k1[:-1], atol=1e-9)  # G2
    assert noisy.metrics["curvature_jump"] <= 1e-9


def test_flown_paths_respect_the_curvature_bound(noisy):
    # exact certificate (polynomial roots) on every flown piece
    assert noisy.metrics["max_curvature"] <= 0.1
    assert noisy.metrics["curvature_margin"] >= 0.0
    assert noisy.metrics["feasible"]


def _np_positions_at_times(res, run, samples=400, per_step=20):
    """Each UAV's position ``(T·per_step, N, 3)`` at equal times, from the flown
    pieces alone: dense Bézier samples, arc length by chords, airspeed."""
    from helpers import bezier_derivs

    t = np.linspace(0.0, 1.0, samples)
    T, N = res.pieces.shape[1], res.pieces.shape[2]
    out = np.zeros((T * per_step, N, 3))
    for i in range(N):
        pts = np.concatenate([bezier_derivs(cp, t, 0) for cp in res.pieces[run, :, i][
            res.piece_mask[run, :, i]]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0),
                                                            axis=1))])
        want = np.arange(T * per_step) * (s[-1] / (T * per_step))
        out[:, i] = np.stack([np.interp(want, s, pts[:, d]) for d in range(3)], -1)
    return out


def _flown_xy(res, samples=200):
    """Dense planar points ``(M, 2)`` of each run's and UAV's flown pieces."""
    from helpers import bezier_derivs

    t = np.linspace(0.0, 1.0, samples)
    for r in range(res.pieces.shape[0]):
        for i in range(res.pieces.shape[2]):
            cp = res.pieces[r, :, i][res.piece_mask[r, :, i]]
            yield np.concatenate([bezier_derivs(c, t, 0) for c in cp])[:, :2]


@pytest.mark.parametrize("planar", [False, True])
def test_the_chase_keeps_clear_of_obstacles_at_its_altitude(scenario, planar):
    """A block over the target's start (16 m square, 35-55 m high: both UAVs'
    altitudes; or the same square as a planar footprint, as a mission passes
    it) would be overflown by the chase: every flown piece keeps Rs = 2 m
    from it (an independent dense check of the pieces), and a sphere that
    misses both altitudes is not in the way."""

    from phjax.tracking import obstacle_slices

    d = scenario.to_dict()
    box = {"kind": "box", "min": [-8.0, -8.0, 35.0], "max": [8.0, 8.0, 55.0]}
    d["obstacles"] = [] if planar else [box]
    foot = [Obstacle("box", min=(-8.0, -8.0), max=(8.0, 8.0))] if planar else ()
    res = track_target(Scenario.from_dict(d), method="thesis", runs=RUNS,
                       steps=STEPS, key=jr.PRNGKey(1), footprints=foot)
    least = min(np.linalg.norm(np.maximum(np.maximum(-8.0 - q, q - 8.0), 0.0),
                               axis=1).min() for q in _flown_xy(res))
    assert least >= 2.0 - 1e-6
    # the result's certified margin is a lower bound of the dense one
    m = res.metrics["obstacle_margin"]
    assert res.metrics["feasible"] and 0.0 <= m <= least - 2.0 + 1e-9
    assert least - 2.0 - m < 0.5
    # without the block the same chase overflies the square
    free = track_target(scenario, method="thesis", runs=RUNS, steps=STEPS,
                        key=jr.PRNGKey(1))
    inside = np.all(np.abs(free.positions[..., :2]) < 8.0, -1)
    assert inside.any()
    # a sphere's slice exists only at the altitudes it spans
    ball = Obstacle("sphere", center=(0.0, 0.0, 45.0), radius=6.0)
    disc, on, _, _ = obstacle_slices([ball], [40.0, 50.0, 60.0])
    np.testing.assert_allclose(disc[:, 0, 2], [np.sqrt(11.0)] * 2 + [0.0])
    np.testing.assert_array_equal(on[:, 0], [True, True, False])


def test_the_chase_turns_away_from_a_wall_between_it_and_the_target(scenario):
    """A 120 m wall (x in [0, 2]) across the UAVs' way to the target, 25 m
    ahead: the chase keeps a clear turning circle ahead, so it turns back in
    time and every flown piece keeps Rs = 2 m from the wall (dense check;
    the three-step screen alone let the fallback fly through it)."""

    wall = Obstacle("box", min=(0.0, -60.0), max=(2.0, 60.0))
    res = track_target(scenario, method="thesis", runs=RUNS, steps=STEPS,
                       key=jr.PRNGKey(1), footprints=[wall])
    assert max(q[:, 0].max() for q in _flown_xy(res)) <= -2.0 + 1e-6
    assert res.metrics["feasible"] and res.metrics["obstacle_margin"] >= 0.0


def test_a_popup_is_kept_clear_of_from_the_step_a_camera_sees_it(scenario):
    """The same block as a pop-up of a planar mission appearing at 0.5 s (the
    free chase overflies it): first seen at that acquisition by a level
    camera, and every flown piece keeps Rs = 2 m from it (dense check). A
    sphere over UAV1's start appearing at 5 s (long after UAV1 left) does not
    count in the flown paths' margin, and one that never appears is never
    seen."""

    from phjax.avoidance import Popup

    block = Obstacle("box", min=(-8.0, -8.0), max=(8.0, 8.0))
    start = tuple(scenario.vehicles[0].start.position)
    late = Obstacle("sphere", center=start, radius=3.0)
    never = Obstacle("sphere", center=(0.0, 40.0, 45.0), radius=3.0)
    # a 3D box that never appears either: the shapes of the located run below
    never_box = Popup(Obstacle("box", min=(60.0, 60.0, 35.0), max=(70.0, 70.0, 55.0)),
                      1e6)
    res = track_target(scenario, method="thesis", runs=RUNS, steps=STEPS,
                       key=jr.PRNGKey(1), popups=[Popup(block, 0.5), Popup(late, 5.0),
                                                  Popup(never, 1e6), never_box])
    first = {e["popup"]: e for e in res.popup_detections}
    assert first[0]["time_s"] == 0.5 and 2 not in first and 3 not in first
    assert 1 not in first or first[1]["time_s"] >= 5.0
    least = min(np.linalg.norm(np.maximum(np.maximum(-8.0 - q, q - 8.0), 0.0),
                               axis=1).min() for q in _flown_xy(res))
    assert least >= 2.0 - 1e-6
    m = res.metrics["obstacle_margin"]
    assert res.metrics["feasible"] and 0.0 <= m <= least - 2.0 + 1e-9
    assert res.to_dict()["popup_detections"][0]["popup"] == 0


def test_obstacle_margin_is_a_tight_lower_bound_near_the_safety_radius(scenario):
    """A straight 6 m piece 2.05 m beside a box (Rs = 2 m): the coarse bound
    (33 samples less half their spacing) falls below Rs, so the piece is
    resampled: the certified distance is within 6 mm below the closed form,
    and a piece beside a pop-up before it appears does not count."""
    from phjax.avoidance import Popup
    from phjax.tracking._api import _obstacle_clearance

    box = Obstacle("box", min=(0.0, 0.0), max=(10.0, 5.0))
    pb = tracking_problem(scenario, footprints=[box], num_steps=2, popups=[
        Popup(Obstacle("circle", center=(5.0, -3.05), radius=0.5), 5.0)])
    line = np.linspace([2.0, -2.05], [8.0, -2.05], 6)  # y = -2.05, x in [2, 8]
    cp = np.zeros((1, 2, 2, 2, 6, 2))
    cp[0, :, :, 0] = line
    mask = np.zeros((1, 2, 2, 2), bool)
    mask[0, :, :, 0] = True
    d = _obstacle_clearance(cp, mask, pb)
    assert np.all(d <= 2.05 + 1e-12) and np.all(d >= 2.05 - 0.006)


def _never_popups():
    """Three pop-ups that never appear: with them the located run below has the
    shapes of the pop-up run above (four pop-ups, a 3D box's samples, two
    spheres' and two boxes' slices) and uses its compiled loop; a pop-up that
    never appears changes nothing."""
    from phjax.avoidance import Popup

    return [Popup(Obstacle("box", min=(-8.0, 60.0), max=(8.0, 70.0)), 1e6),
            Popup(Obstacle("sphere", center=(0.0, 40.0, 45.0), radius=3.0), 1e6),
            Popup(Obstacle("sphere", center=(0.0, -40.0, 45.0), radius=3.0), 1e6)]


def test_a_popup_located_by_another_vehicle_is_known_from_then(scenario):
    """The 3D block (35-55 m high) as a pop-up no camera of the chase can see
    (its samples face nowhere), located by another vehicle at t = 0: the
    chase flies as the one that had it on its map, with no sighting."""
    from phjax.avoidance import Popup
    from phjax.tracking._loop import run_episodes

    d = scenario.to_dict()
    block = {"kind": "box", "min": [-8.0, -8.0, 35.0], "max": [8.0, 8.0, 55.0]}
    d["obstacles"] = [block]
    mapped = track_target(Scenario.from_dict(d), method="thesis", runs=RUNS,
                          steps=STEPS, key=jr.PRNGKey(1))
    ob = Obstacle("box", min=(-8.0, -8.0, 35.0), max=(8.0, 8.0, 55.0))
    pb = tracking_problem(scenario, num_steps=STEPS, popups=_never_popups(),
                          located=[Popup(ob, 0.0)])
    pb = pb.replace(pop_nrm=jnp.zeros_like(pb.pop_nrm))  # never facing a camera
    told = run_episodes(pb, preset_params("thesis", parse_tracking(scenario)),
                        jr.split(jr.PRNGKey(1), RUNS), method="thesis", record=True)
    assert not np.any(told["popup_seen"])
    np.testing.assert_allclose(np.asarray(told["position"]), mapped.positions,
                               atol=1e-9)


def test_uavs_at_one_altitude_keep_their_separation(scenario):
    """Two UAVs at the same altitude closing on the target: the choice keeps
    the sum of their safety radii at every instant (an independent dense check
    of the flown pieces at equal times), and the constraint was active (they
    came within the buffer)."""
    d = scenario.to_dict()
    for v in d["vehicles"]:
        for end in ("start", "goal"):
            v[end]["position"][2] = 40.0
    same = Scenario.from_dict(d)
    need = 2 * 2.0
    for method in ("thesis", "gradient"):
        res = track_target(same, method=method, runs=RUNS, steps=STEPS,
                           key=jr.PRNGKey(1), start_curvature=KAPPA0)
        m = res.metrics
        assert m["feasible"] and m["separation_margin"] >= 0.0
        # the distance, as in the planner's result; the margin is over 2 x 2 m
        np.testing.assert_allclose(m["min_separation"] - need, m["separation_margin"],
                                   atol=1e-9)
        dense = np.inf
        for r in range(RUNS):
            x = _np_positions_at_times(res, r)
            dist = np.linalg.norm(x[:, 0] - x[:, 1], axis=-1)
            assert dist.min() >= need - 1e-3, (method, r, dist.min())
            dense = min(dense, dist.min())
        # the acquisitions are among the dense check's times
        assert m["min_separation"] >= dense - 1e-3
        assert m["separation_margin"] <= 4.0  # the choice had to give way


def test_start_curvature_is_honoured_g2(scenario, noisy):
    starts = np.asarray([v.start.position for v in scenario.vehicles])
    heads = [math.atan2(v.start.direction[1], v.start.direction[0])
             for v in scenario.vehicles]
    for r in range(RUNS):
        for i in range(2):
            cp = noisy.pieces[r, :, i][noisy.piece_mask[r, :, i]]
            np.testing.assert_allclose(cp[0, 0], starts[i], atol=1e-9)  # G0
            t0 = cp[0, 1, :2] - cp[0, 0, :2]
            np.testing.assert_allclose(t0 / np.linalg.norm(t0),
                                       [math.cos(heads[i]), math.sin(heads[i])],
                                       atol=1e-9)  # G1
            k0, _ = _end_curvatures(cp[:1, :, :2])
            np.testing.assert_allclose(k0[0], KAPPA0[i], atol=1e-6)  # G2


def test_final_pose_is_the_end_of_the_flown_path(noisy):
    assert noisy.final_pose.shape == (RUNS, 2, 4)
    for r in range(RUNS):
        for i in range(2):
            cp = noisy.pieces[r, :, i][noisy.piece_mask[r, :, i]][-1, :, :2]
            x, y, psi, kappa = noisy.final_pose[r, i]
            np.testing.assert_allclose([x, y], cp[5], atol=1e-9)
            d = cp[5] - cp[4]
            np.testing.assert_allclose([math.cos(psi), math.sin(psi)],
                                       d / np.linalg.norm(d), atol=1e-9)
            _, k1 = _end_curvatures(cp[None])
            np.testing.assert_allclose(kappa, k1[0], rtol=1e-7, atol=1e-9)
    v = noisy.vehicles[0]
    np.testing.assert_allclose(v["final_pose"]["position"][:2],
                               v["segments"][-1]["control_points"][5][:2], atol=1e-9)


@pytest.mark.parametrize("value,message", [
    ([0.0], r"`start_curvature` must have shape \(2,\)"),
    ([0.0, float("nan")], r"`start_curvature\[1\]` \(UAV2\) must be finite"),
    ([0.2, 0.0], r"`start_curvature\[0\]` \(UAV1\) must satisfy \|kappa\|"),
    ("curved", r"`start_curvature` must be an array of 2 numbers"),
])
def test_bad_start_curvature_is_rejected_eagerly(scenario, value, message):
    with pytest.raises(ValueError, match=message):
        track_target(scenario, steps=STEPS, start_curvature=value)


# ------------------------------------------------------------------ tuning


@pytest.fixture(scope="module")
def tuning(scenario):
    cfg = parse_tracking(scenario)
    problem = tracking_problem(scenario, cfg, num_steps=STEPS)
    keys = jr.split(jr.PRNGKey(2), RUNS)
    base = preset_params("thesis", cfg)  # a fixed point, whatever preset ships
    return problem, keys, base


def test_tuning_gradient_is_finite_and_matches_finite_differences(tuning):
    """The forward-mode tuning gradient against central differences of the
    same compiled program along a random direction of the eight raw gains (the
    orbit's two have no effect on this chase; no other compile), choices free:
    the differences converge to the gradient at second order (the loop is
    smooth while the candidate choices stay put)."""
    problem, keys, base = tuning
    raw = _to_raw(base)
    v, g = _value_and_grad(raw, base, problem, keys, SETTLE)
    assert np.isfinite(float(v))
    leaves = jax.tree_util.tree_leaves(g)
    assert all(np.isfinite(np.asarray(x)).all() for x in leaves)
    u = dict(zip(raw, np.random.default_rng(0).standard_normal(len(raw)), strict=True))
    gu = sum(float(g[k]) * u[k] for k in raw)

    def central(h):
        vp, _ = _value_and_grad({k: raw[k] + h * u[k] for k in raw}, base, problem,
                                keys, SETTLE)
        vm, _ = _value_and_grad({k: raw[k] - h * u[k] for k in raw}, base, problem,
                                keys, SETTLE)
        return (float(vp) - float(vm)) / (2 * h)

    coarse, fine = abs(central(1e-4) - gu), abs(central(1e-5) - gu)
    assert abs(gu) > 1e-3  # a real slope, not two zeros agreeing
    assert fine <= 1e-4 * abs(gu)
    assert fine <= 0.05 * coarse + 1e-9 * abs(gu)  # O(h²): 100x per decade


def test_g2_extension_is_continuous_on_collinear_segment_data():
    """The rule's segment B ends along its start heading: all four planar
    interpolants are straight, of energy 0 up to rounding. The branch is the
    uniformly parametrised one (no stop of the preimage), the same under any
    tiny perturbation, so the extension is continuous there (before the
    ranking tie-break a 1e-12 change moved it by 16 m)."""
    from phjax.tracking._chase import g2_extension

    # an acquisition of a short thesis-rule run (tracking-known, UAV2, step 1):
    # the end lies 12 m along the intermediate heading
    psi = 0.0231407050013708
    args = [np.array([-19.00026649007244, -14.95986123510459]), psi,
            0.010077331778542989, np.array([1.7281246995382362, 0.5393332389412118]),
            psi, np.array([13.724911889543877, 0.8169969162858616]), psi,
            np.full(3, 30.0)]
    f = jax.jit(lambda *a: g2_extension(*a, iters=8))
    pre, starts, jumps = f(*args)
    np.testing.assert_allclose(jumps, 0.0, atol=1e-12)
    w = np.asarray(pre[1])  # segment B's preimage
    t = np.linspace(0.0, 1.0, 201)[:, None]
    wt = (1 - t) ** 2 * w[0] + 2 * t * (1 - t) * w[1] + t**2 * w[2]
    assert np.min(np.sum(wt * wt, -1)) > 0.1 * np.max(np.sum(wt * wt, -1))
    rng = np.random.default_rng(3)
    for _ in range(8):
        b = [np.asarray(a) + 1e-12 * rng.standard_normal(np.shape(a)) for a in args]
        pre2, starts2, _ = f(*b)
        np.testing.assert_allclose(pre2, pre, atol=1e-8)
        np.testing.assert_allclose(starts2, starts, atol=1e-8)


def test_tune_tracking_improves_its_objective(scenario):
    # from the thesis rule (its extension flies whenever it passes the screen,
    # so the gains being tuned act on the flown path)
    params, hist = tune_tracking(scenario, runs=RUNS, steps=STEPS,
                                 key=jr.PRNGKey(2), iterations=4, learning_rate=0.05,
                                 init=ChaseParams.create())
    assert isinstance(params, ChaseParams)
    assert hist.shape == (5,)
    assert hist[-1] < hist[0]


# ------------------------------------------------------------------ input


def _mut(scenario, section, value=None, drop=None):
    d = copy.deepcopy(scenario.to_dict())
    if drop:
        d[section].pop(drop)
    else:
        d.setdefault(section, {}).update(value)
    return Scenario.from_dict(d)


BAD = [
    ("target", {"model": "teleport"}, None, "target.model: expected one of"),
    ("target", {"speed": -1.0}, None, "target.speed: must be positive"),
    ("target", {"speed": 30.0}, None, "vehicles[0].speed: airspeed 12.0"),
    ("target", {"bogus": 1}, None, "target.bogus: unknown key"),
    ("target", {"start": [1.0]}, None, "target.start: expected 2 numbers"),
    ("target", {"domain": [0, 0, -1, 1]}, None, "target.domain: expected"),
    ("target", {"domain": [10, 10, 20, 20]}, None, "target.start: [0.0, 0.0] lies"),
    ("target", {"waypoints": [[0, 0], [1, 1]]}, None, "target.waypoints: only used"),
    ("target", {"switch_rate": 1.0}, None, "target.switch_rate: only used"),
    ("target", {"model": "waypoints"}, None, "target.waypoints: missing required"),
    ("target", None, "speed", "target.speed: missing required key"),
    ("tracking", {"duration_s": 0}, None, "tracking.duration_s: must be positive"),
    ("tracking", {"interval_s": 500.0}, None, "tracking.interval_s: must not exceed"),
    ("tracking", {"duration_s": 1e9}, None,  # 2e9 acquisitions: memory
     "tracking.duration_s: duration_s / interval_s must be at most 100000"),
    ("tracking", {"settle_s": 500.0}, None, "tracking.settle_s: must be less"),
    ("tracking", {"comm_range_m": "far"}, None, "tracking.comm_range_m: expected a"),
    ("tracking", {"seed": -1}, None, "tracking.seed: must be at least 0"),
    ("tracking", {"failures": [{"vehicle": "UAV9", "time_s": 1.0}]}, None,
     "tracking.failures[0].vehicle: unknown vehicle 'UAV9'"),
    ("tracking", {"failures": [{"vehicle": "UAV1", "time_s": -1.0}]}, None,
     "tracking.failures[0].time_s: must be >= 0"),
    ("tracking", {"failures": [{"vehicle": "UAV1"}]}, None,
     "tracking.failures[0].time_s: missing required key"),
    ("tracking", {"nope": 1}, None, "tracking.nope: unknown key"),
]


@pytest.mark.parametrize("section,value,drop,message", BAD)
def test_bad_entries_get_one_line_messages(scenario, section, value, drop, message):
    with pytest.raises(ScenarioError) as info:
        parse_tracking(_mut(scenario, section, value, drop))
    text = str(info.value)
    assert message in text, text
    assert "\n" not in text


def test_bad_camera_entry_and_missing_target(scenario):
    d = copy.deepcopy(scenario.to_dict())
    d["cameras"]["tilt_deg"] = 120.0
    with pytest.raises(ScenarioError, match=r"cameras.tilt_deg: must lie in"):
        Scenario.from_dict(d)
    d = copy.deepcopy(scenario.to_dict())
    del d["target"]
    with pytest.raises(ScenarioError, match=r"target: missing section"):
        parse_tracking(Scenario.from_dict(d))


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from phjax.cli import main

    assert main(["track", "no-such-scenario", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "phjax track: error:" in err
    assert main(["track", "thesis-2d", "--out", str(tmp_path)]) == 2
    capsys.readouterr()
    assert main(["track", "tracking-known", "--out", str(tmp_path),
                 "--devices", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--devices must be at least 1, got 0" in err


def test_chase_params_are_data_not_static():
    p = ChaseParams.create(lead_time=1.0)
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 13
    assert all(isinstance(x, jnp.ndarray) for x in leaves)
    raw = _to_raw(p)
    back = _from_raw(raw, p)
    np.testing.assert_allclose(float(back.mag_floor), float(p.mag_floor))


def test_preimage_end_curvatures_match_the_planner_formula():
    from phjax.geometry import PHQuintic
    from phjax.geometry._curve import control_points_from_preimage
    from phjax.planning._costs import end_curvature_vectors
    from phjax.tracking._chase import _end_curvatures

    pre = jr.normal(jr.PRNGKey(4), (5, 3, 2))
    curve = PHQuintic(control_points_from_preimage(jnp.zeros(2), pre), pre)
    k0, k1 = end_curvature_vectors(curve)
    g0, g1 = _end_curvatures(pre)
    np.testing.assert_allclose(g0, k0[:, 0], rtol=1e-10)
    np.testing.assert_allclose(g1, k1[:, 0], rtol=1e-10)


def test_ch7_experiment_quick(tmp_path):
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "experiments", "ch7_tracking.py")
    spec = importlib.util.spec_from_file_location("ch7_tracking", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.run(quick=True)
    assert set(res["table"]) == {f"tracking-known/{m}" for m in mod.METHODS}
    files = mod.plot(res, str(tmp_path))
    assert (tmp_path / "table.md").exists()
    assert all(os.path.exists(f) for f in files)
    # the variants script: the same shapes (two UAVs, 16 steps, 2 runs), one compile
    spec = importlib.util.spec_from_file_location(
        "tracking_variants",
        os.path.join(os.path.dirname(path), "tracking_variants.py"))
    var = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(var)
    fast = var.variant(var.VARIANTS["UAV 20 m/s, kmax 0.05"])
    assert [v.speed for v in fast.vehicles] == [20.0, 20.0]
    assert [v.max_curvature for v in fast.vehicles] == [0.05, 0.05]
    out = var.run(quick=True)
    assert len(out) == 2 and all(r["feasible"] for rows in out.values() for r in rows)
    assert "| UAV 20 m/s, kmax 0.05 | gradient |" in var.table(out)


def test_relaxing_fallback_and_arc_primitives_are_exactly_g2_and_bounded():
    from phjax.geometry import PHQuintic, max_curvature
    from phjax.geometry._curve import control_points_from_preimage
    from phjax.tracking._chase import (
        _end_curvatures,
        arc_plan,
        checked_max_curvature,
        relax_plan,
    )

    @jax.jit
    def bank(k0):  # fallback + two turn primitives from one pose, one compile
        p, psi = jnp.asarray([1.0, -2.0]), jnp.asarray(2.9)  # near the csqrt cut
        plans = [relax_plan(p, psi, k0, jnp.asarray(15.0))] + [
            arc_plan(p, psi, k0, jnp.asarray(c), 9.0, 18.0) for c in (-0.05, 0.08)]
        pre = jnp.stack([q for q, _ in plans])
        st = jnp.stack([q for _, q in plans])
        cp = jax.vmap(control_points_from_preimage)(st, pre)
        return pre, cp, _end_curvatures(pre), jax.vmap(jax.vmap(
            checked_max_curvature))(pre)

    for k0 in (0.0, 0.1, -0.07):
        pre, cp, (ka0, ka1), screen = bank(jnp.asarray(k0))
        np.testing.assert_allclose(ka0[:, 0], k0, atol=1e-12)  # G² at the start
        np.testing.assert_allclose(ka0[:, 1], ka1[:, 0], atol=1e-12)  # and joint
        np.testing.assert_allclose(cp[:, 1, 0], cp[:, 0, 5], atol=1e-12)
        exact = np.asarray(max_curvature(PHQuintic(cp, pre)))  # (3, 2)
        np.testing.assert_allclose(screen, exact, rtol=1e-6, atol=1e-12)
        # the fallback never exceeds the curvature it starts with
        assert exact[0].max() <= abs(k0) + 1e-12


def test_footprint_matches_a_numpy_frustum_scan_and_classifies_wide_turns(scenario):
    """The ground footprint's along-track length and across-track half-width
    (:func:`footprint`) against a 1 cm scan of ground points through an
    independent NumPy frustum check; the built-in UAVs chase (turning diameter
    20 m, footprints 45 / 57 m), a 20 m/s UAV with κmax 0.05 orbits."""
    from phjax.tracking._loop import footprint, wide_turning

    cfg = parse_tracking(scenario)
    cam = cfg.cameras.camera()
    tilt = math.radians(cfg.cameras.tilt_deg)
    pb = tracking_problem(scenario, cfg)
    Lf, W = (np.asarray(x) for x in jax.jit(footprint)(pb))
    K, Wpx, Hpx = np.asarray(cam.K), float(cam.width), float(cam.height)
    t, w = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    opt = math.cos(tilt) * t - math.sin(tilt) * w
    up = math.sin(tilt) * t + math.cos(tilt) * w
    R = np.stack([-np.array([0.0, 1.0, 0.0]), -up, opt], -1)  # camera axes in W

    def visible(pts, h):
        x = (pts - np.array([0.0, 0.0, h])) @ R
        px = x @ K.T
        u, v = px[:, 0] / x[:, 2], px[:, 1] / x[:, 2]
        return (x[:, 2] > 0) & (u >= 0) & (u <= Wpx) & (v >= 0) & (v <= Hpx)

    s = np.arange(-100.0, 100.0, 0.01)
    for i, h in enumerate(np.asarray(pb.altitude) - float(pb.ground_z)):
        along = s[visible(np.stack([s, 0 * s, 0 * s], -1), h)]
        np.testing.assert_allclose(Lf[i], along.max() - along.min(), atol=0.02)
        x_axis = h / math.tan(tilt)  # where the optical axis meets the ground
        across = s[visible(np.stack([0 * s + x_axis, s, 0 * s], -1), h)]
        np.testing.assert_allclose(W[i], across.max(), atol=0.02)
    assert not np.asarray(wide_turning(pb)).any()
    fast = _with(scenario, defaults={"speed": 20.0, "max_curvature": 0.05})
    assert np.asarray(wide_turning(tracking_problem(fast, parse_tracking(fast)))).all()
    assert preset_params("gradient", cfg).orbit_wide == 1.0
    assert preset_params("thesis", cfg).orbit_wide == 0.0


def test_choice_keeps_separation_and_range_and_the_first_uav_gives_way():
    """The separated choice on a hand-made bank (2 UAVs, 3 candidates held at
    fixed points; need 2 m apart, range 10 m, no buffer): the best-scored
    candidate meeting both, and when the second UAV has none, the first gives
    way in the second sweep; screened-out candidates never fly; replays win."""
    from types import SimpleNamespace

    from phjax.tracking._loop import SEPARATION_TIMES, _choose

    S = len(SEPARATION_TIMES)
    pb = SimpleNamespace(altitude=jnp.zeros(2), safety_radius=jnp.ones(2),
                         speed=jnp.zeros(2), dt=jnp.asarray(1.0),
                         comm_range=jnp.asarray(10.0))

    def bank(x0, x1):  # (N, K, S, 2) positions on the x axis
        x = jnp.asarray([x0, x1], float)
        return jnp.stack([x, jnp.zeros_like(x)], -1)[:, :, None].repeat(S, 2)

    alive, free = jnp.ones(2, bool), jnp.full(2, -1)
    score = jnp.asarray([[3.0, 1.0, 2.0], [3.0, 2.0, 5.0]])
    # UAV 1: too close (1 m), fine (3 m), out of range (50 m)
    k, ok = _choose(pb, score, bank([0.0, -5.0, 20.0], [1.0, 3.0, 50.0]), alive, free)
    assert k.tolist() == [0, 1] and ok.all()
    # UAV 1 has no candidate clear of UAV 0's best: UAV 0 takes its second
    # (its third is out of range), and UAV 1 then its best-scored
    k, ok = _choose(pb, score, bank([0.0, -5.0, 20.0], [1.0, 0.5, -0.5]), alive, free)
    assert k.tolist() == [1, 2] and ok.all()
    # screened out (-inf) never flies, even when it is the only separated one
    s2 = score.at[1, 1].set(-jnp.inf)
    k, ok = _choose(pb, s2, bank([0.0, 0.0, 0.0], [1.0, 3.0, 0.5]), alive, free)
    assert k[1] != 1 and not ok[1]
    assert k[1] == 0  # the least violating of the screened (1 m against 0.5 m)
    # a dead UAV constrains nobody; replays override the choice
    k, _ = _choose(pb, score, bank([0.0, -5.0, 20.0], [1.0, 3.0, 50.0]),
                   jnp.asarray([False, True]), free)
    assert k[1] == 2
    k, _ = _choose(pb, score, bank([0.0, -5.0, 20.0], [1.0, 3.0, 50.0]), alive,
                   jnp.asarray([2, -1]))
    assert k[0] == 2


def test_choice_turns_back_before_the_communication_range_binds():
    """Two UAVs at 1 m/s, Δt 1 s, range 10 m: of two separated, in-range
    candidates the better-scored one that keeps the range by little (0.6 m
    of the 4 m two intervals can open) loses to one that keeps it by more;
    with room to spare (or the range far away) the score alone decides."""
    from types import SimpleNamespace

    from phjax.tracking._loop import (
        COMM_LOOKAHEAD,
        COMM_WEIGHT,
        SEPARATION_BUFFER,
        SEPARATION_TIMES,
        _choose,
    )

    S = len(SEPARATION_TIMES)

    def problem(rc):
        return SimpleNamespace(altitude=jnp.zeros(2), safety_radius=jnp.ones(2),
                               speed=jnp.ones(2), dt=jnp.asarray(1.0),
                               comm_range=jnp.asarray(rc))

    def bank(x1):  # UAV 0 held at the origin, UAV 1's candidates on the x axis
        x = jnp.asarray([[0.0, 0.0], x1], float)
        return jnp.stack([x, jnp.zeros_like(x)], -1)[:, :, None].repeat(S, 2)

    alive, free = jnp.ones(2, bool), jnp.full(2, -1)
    reach = 10.0 - SEPARATION_BUFFER * 2.0
    ahead = COMM_LOOKAHEAD * 2.0
    assert reach - 9.0 < ahead < reach - 5.0  # 9 m binds, 5 m does not
    score = jnp.asarray([[1.0, 0.0], [1.0 + 0.5 * COMM_WEIGHT, 1.0]])
    k, ok = _choose(problem(10.0), score, bank([9.0, 5.0]), alive, free)
    assert k.tolist() == [0, 1] and ok.all()
    k, ok = _choose(problem(10.0), score, bank([3.0, 5.0]), alive, free)
    assert k.tolist() == [0, 0] and ok.all()
    k, ok = _choose(problem(400.0), score, bank([9.0, 5.0]), alive, free)
    assert k.tolist() == [0, 0] and ok.all()


def test_convergence_time_is_robust_to_a_single_noisy_step():
    """The convergence time is where the error's trailing-window RMS stays below
    the threshold for good (a brute-force loop as the oracle): one late noisy
    step does not move it to the end of the run, a lost track gives inf."""
    from phjax.tracking._api import convergence_times

    dt, thr, win = 0.5, 1.0, 2.0  # a window of 4 acquisitions
    t = np.arange(40) * dt
    settled = 8.0 * np.exp(-t / 2.0) + 0.3
    spike = settled.copy()
    spike[35] = 1.6  # one noisy step: the window's RMS stays below 1
    lost = settled.copy()
    lost[-6:] = 5.0
    err = np.stack([settled, spike, lost, np.full(40, 0.2)])

    def oracle(e):
        rms = [np.sqrt(np.mean(e[max(0, k - 3):k + 1] ** 2)) for k in range(40)]
        bad = [k for k in range(40) if rms[k] > thr]
        if not bad:
            return 0.0
        return np.inf if bad[-1] == 39 else (bad[-1] + 1) * dt

    got = convergence_times(err, dt, thr, win)
    np.testing.assert_array_equal(got, [oracle(e) for e in err])
    assert got[1] == got[0] <= 6.0 and got[2] == np.inf and got[3] == 0.0
    assert np.flatnonzero(spike > thr)[-1] == 35  # a per-step rule: 18 s
