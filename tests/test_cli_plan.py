"""``phjax plan``: exit codes 0/1/2, result.json contract, figures, messages.

The planner is compiled once for this file and tests/test_planner.py: the
feasible and the infeasible scenario share every shape (two vehicles, four
obstacles, 2D, one segment) and the solver settings with test_planner's
`planned` swarm, and the run is in its xdist group, so the in-process runs reuse
that compilation.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phjax.planning._cli import main

_FAR = "".join(  # four obstacles far away: the same shapes as INFEASIBLE
    f"""
[[obstacles]]
kind = "box"
min = [{1000.0 + 10 * i}, 1000.0]
max = [{1001.0 + 10 * i}, 1001.0]
"""
    for i in range(4)
)

FEASIBLE = """
name = "tiny"
dimension = 2
[defaults]
max_curvature = 0.2
safety_radius = 1.0
speed = 10.0
[[vehicles]]
name = "solo"
start = { position = [0.0, 0.0], heading_deg = 0.0 }
goal = { position = [30.0, 10.0], heading_deg = 30.0 }
[[vehicles]]
name = "wing"
start = { position = [0.0, 100.0], heading_deg = 0.0 }
goal = { position = [30.0, 110.0], heading_deg = 30.0 }
""" + _FAR + """
[options]
max_segments = 1
"""

# Turning radius 200 m, goal 5 m ahead facing back, inside a closed room 1000 m
# long and 12 m wide: no path with that curvature bound turns around in it, so
# every plan violates the curvature bound or the clearance from the walls. A
# second vehicle flies far outside the room (the shapes of FEASIBLE).
INFEASIBLE = """
name = "hopeless"
dimension = 2
[defaults]
max_curvature = 0.005
safety_radius = 1.0
speed = 10.0
[[vehicles]]
name = "solo"
start = { position = [0.0, 0.0], heading_deg = 0.0 }
goal = { position = [5.0, 0.0], heading_deg = 180.0 }
[[vehicles]]
name = "wing"
start = { position = [0.0, 3000.0], heading_deg = 0.0 }
goal = { position = [100.0, 3000.0], heading_deg = 0.0 }
[options]
max_segments = 1
[[obstacles]]
kind = "box"
min = [-600.0, 6.0]
max = [600.0, 50.0]
[[obstacles]]
kind = "box"
min = [-600.0, -50.0]
max = [600.0, -6.0]
[[obstacles]]
kind = "box"
min = [-600.0, -5.9]
max = [-500.0, 5.9]
[[obstacles]]
kind = "box"
min = [500.0, -5.9]
max = [600.0, 5.9]
"""

CONTRACT_TOP = {
    "scenario": str,
    "dimension": int,
    "method": str,
    "feasible": bool,
    "vehicles": list,
    "min_separation": (float, type(None)),
    "margins": dict,
    "timing_s": dict,
}
EXTRA_TOP = {"violations", "iterations", "escalation"}  # documented extensions
CONTRACT_VEHICLE = {
    "name",
    "segments",
    "length",
    "bending_energy",
    "max_curvature",
    "max_torsion",
    "min_clearance",
    "shape",
}
EXTRA_VEHICLE = {"curvature_jump", "speed"}  # documented extensions (speed: phjax plan)
MARGINS = {"curvature", "torsion", "clearance", "separation", "equal_length"}


def bezier(cp, t):
    """Bezier points and first two derivatives (independent NumPy oracle)."""
    cp = np.asarray(cp, float)
    n = len(cp) - 1

    def ev(c, t):
        deg = len(c) - 1
        b = np.stack(
            [math.comb(deg, k) * (1 - t) ** (deg - k) * t**k for k in range(deg + 1)],
            -1,
        )
        return b @ c

    d1 = n * np.diff(cp, axis=0)
    d2 = (n - 1) * np.diff(d1, axis=0)
    return ev(cp, t), ev(d1, t), ev(d2, t)


def check_contract(data):
    for key, typ in CONTRACT_TOP.items():
        assert key in data, key
        assert isinstance(data[key], typ), (key, type(data[key]))
    assert set(data) - set(CONTRACT_TOP) <= EXTRA_TOP
    assert set(data["margins"]) == MARGINS
    assert set(data["timing_s"]) == {"compile", "solve"}
    assert data["dimension"] in (2, 3)
    for v in data["vehicles"]:
        assert CONTRACT_VEHICLE <= set(v) <= CONTRACT_VEHICLE | EXTRA_VEHICLE
        assert v["curvature_jump"] is not None and v["curvature_jump"] >= 0
        assert v["shape"] in ("C", "S", "SS", None)
        assert v["segments"], "at least one segment"
        for seg in v["segments"]:
            assert set(seg) == {"control_points"}
            assert np.shape(seg["control_points"]) == (6, data["dimension"])


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.xdist_group("planned")  # tests/test_planner.py's compiled solver
def test_plan_exit_codes_result_and_figures(tmp_path, capsys):
    out = tmp_path / "ok"
    rc = main([str(write(tmp_path, "tiny.toml", FEASIBLE)), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "tiny: FEASIBLE" in printed
    data = json.loads((out / "result.json").read_text())
    check_contract(data)
    assert data["feasible"] is True and data["scenario"] == "tiny"
    assert data["method"] == "gradient"
    margins = data["margins"]
    assert margins["curvature"] > 0
    for key in ("torsion", "clearance", "separation", "equal_length"):
        # vacuous or slack here (2D, far obstacles, one vehicle): null or >= 0
        assert margins[key] is None or margins[key] >= -1e-6, key
    for name in ("paths.png", "separation.png", "curvature.png"):
        assert (out / name).stat().st_size > 1000
    # independent check of the written curves: endpoints, tangents, length, |kappa|
    assert [v["name"] for v in data["vehicles"]] == ["solo", "wing"]
    t = np.linspace(0, 1, 20001)
    for veh, y0 in zip(data["vehicles"], (0.0, 100.0), strict=True):
        length = 0.0
        kmax = 0.0
        for k, seg in enumerate(veh["segments"]):
            p, d1, d2 = bezier(seg["control_points"], t)
            if k == 0:
                np.testing.assert_allclose(p[0], [0.0, y0], atol=1e-9)
                np.testing.assert_allclose(
                    d1[0] / np.linalg.norm(d1[0]), [1, 0], atol=1e-9
                )
            sp = np.linalg.norm(d1, axis=-1)
            length += np.sum((sp[1:] + sp[:-1]) / 2 * np.diff(t))
            kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / sp**3
            kmax = max(kmax, kappa.max())
        np.testing.assert_allclose(p[-1], [30.0, y0 + 10.0], atol=1e-9)
        h = math.radians(30.0)
        np.testing.assert_allclose(
            d1[-1] / np.linalg.norm(d1[-1]), [math.cos(h), math.sin(h)], atol=1e-9
        )
        assert length == pytest.approx(veh["length"], rel=1e-8)
        assert kmax <= 0.2 + 1e-9
        assert veh["max_curvature"] == pytest.approx(kmax, rel=1e-4, abs=1e-6)

    # infeasible: exit 1, the result is still written, a margin is negative
    out2 = tmp_path / "bad"
    path = write(tmp_path, "hopeless.toml", INFEASIBLE)
    rc = main([str(path), "--out", str(out2), "--no-figures", "--seed", "3",
               "--time-limit", "0"])
    printed = capsys.readouterr().out
    assert rc == 1, printed
    assert "INFEASIBLE" in printed and "violated: " in printed
    data = json.loads((out2 / "result.json").read_text())
    check_contract(data)
    assert data["feasible"] is False
    m = data["margins"]
    assert min(m["curvature"], m["clearance"]) < 0
    veh = data["vehicles"][0]
    assert veh["max_curvature"] > 0.005 or veh["min_clearance"] < 1.0
    assert not (out2 / "paths.png").exists()


BAD_CASES = [
    (
        FEASIBLE.replace("max_curvature = 0.2", "max_curvature = -0.2"),
        "defaults.max_curvature: must be positive, got -0.2",
    ),
    (
        FEASIBLE.replace("heading_deg = 30.0", 'heading_deg = "30"'),
        "vehicles[0].goal.heading_deg: expected a number, got str '30'",
    ),
    (
        FEASIBLE + "colour = 1\n",
        "options.colour: unknown key (allowed: "
        "equal_length, enclosing_ball, max_segments, seed)",
    ),
    (
        FEASIBLE.replace("dimension = 2", "dimension = 3"),
        "vehicles[0].start.position: expected 3 numbers for a 3D scenario, got 2",
    ),
]


@pytest.mark.parametrize(
    ("text", "message"), BAD_CASES, ids=["negative", "type", "unknown", "dimension"]
)
def test_bad_scenario_exit_2_in_process(tmp_path, capsys, text, message):
    path = write(tmp_path, "bad.toml", text)
    rc = main([str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == f"phjax plan: error: {path}: {message}\n"
    assert not (tmp_path / "o" / "result.json").exists()


def test_bad_scenario_exit_2_subprocess_no_traceback(tmp_path):
    path = write(tmp_path, "broken.toml", 'name = "x"\ndimension = \n')
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "phjax.planning._cli",
            str(path),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"phjax plan: error: {path}: invalid TOML: ")
    assert proc.stdout == ""


def test_missing_file_and_unknown_builtin(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main([str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"phjax plan: error: {missing}: cannot read file: No such file or directory\n"
    )


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    path = write(tmp_path, "tiny.toml", FEASIBLE)
    assert main([str(path), "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"phjax plan: error: {blocker / 'sub'}: cannot create")
    assert err.count("\n") == 1


def test_argparse_usage_errors_exit_2(tmp_path):
    with pytest.raises(SystemExit) as info:
        main([str(tmp_path / "x.toml")])  # --out missing
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        main(["thesis-2d", "--out", str(tmp_path), "--method", "magic"])
    assert info.value.code == 2



def test_crowd_figures_keep_their_axes_and_name_the_closest_pairs():
    """Twelve vehicles (66 pairs) swapping across a circle: the legends list at
    most ten curves, the axes are not squeezed away by a legend (constrained
    layout would warn and collapse them), and the pairs named in the separation
    figure are circle neighbours, the closest pairs of the symmetric crossing
    (their distance at the crossing scales with sin(Δangle / 2))."""
    import io
    import warnings
    from types import SimpleNamespace

    import jax.numpy as jnp

    from phjax import PHQuintic, planar_hermite, select_min_energy
    from phjax.planning import Pose, Scenario, Vehicle
    from phjax.planning._cli_plots import (
        MAX_LEGEND_ENTRIES,
        plot_curvature,
        plot_paths,
        plot_separation,
    )
    from phjax.planning._scenario import ScenarioOptions

    n = 12
    a = 2 * np.pi * np.arange(n) / n
    start = 50.0 * np.stack([np.cos(a), np.sin(a)], -1)
    goal = -start + 3.0 * np.stack([-np.sin(a), np.cos(a)], -1)  # miss the centre
    tangent = (goal - start) / np.linalg.norm(goal - start, axis=-1, keepdims=True)
    d = 100.0 * tangent
    c = select_min_energy(planar_hermite(*map(jnp.asarray, (start, d, goal, d))))
    curves = PHQuintic(c.control_points[:, None], c.preimage[:, None])
    names = tuple(f"V{i}" for i in range(n))
    result = SimpleNamespace(names=names, curves=curves, feasible=True,
                             method="gradient", segment_mask=np.ones((n, 1), bool))
    heading = np.degrees(np.arctan2(tangent[:, 1], tangent[:, 0]))
    vehicles = tuple(
        Vehicle(nm, Pose.from_heading(tuple(p), h), Pose.from_heading(tuple(q), h),
                0.2, float("inf"), 1.5, 15.0)
        for nm, p, q, h in zip(names, start, goal, heading, strict=True)
    )
    scen = Scenario("crowd", 2, vehicles, (), ScenarioOptions(equal_length=False))
    for fn in (plot_paths, plot_separation, plot_curvature):
        ax = fn(result, scen)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            ax.figure.savefig(io.BytesIO(), format="png")  # runs the layout
        legend = ax.get_legend()
        labels = [] if legend is None else [t.get_text() for t in legend.texts]
        assert len(labels) <= MAX_LEGEND_ENTRIES, (fn.__name__, labels)
        box = ax.get_position()
        assert box.width > 0.5 and box.height > 0.5, (fn.__name__, box)
        if fn is plot_separation:
            named = [lab.split("–") for lab in labels if "–" in lab]
            assert len(named) == MAX_LEGEND_ENTRIES - 2  # + others, required
            gaps = {abs(int(i[1:]) - int(j[1:])) for i, j in named}
            assert gaps <= {1, n - 1}, named
            assert f"{n * (n - 1) // 2 - len(named)} other pairs" in labels
        if fn is plot_curvature:
            assert f"{n - MAX_LEGEND_ENTRIES + 1} other vehicles" in labels
    # the cap the other verbs' figures use (avoidance, mission)
    from matplotlib.figure import Figure

    from phjax._io import capped_legend

    ax = Figure().add_subplot()
    for i in range(15):
        ax.plot([0, 1], [i, i], label=f"V{i}")
    labels = [t.get_text() for t in capped_legend(ax).texts]
    assert labels == [f"V{i}" for i in range(9)] + ["+ 6 more"]
