"""Smoke test of experiments/ch4_frames.py (thesis figs 4.5–4.8), quick mode."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import numpy as np

_PATH = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "ch4_frames.py"


def _load():
    spec = importlib.util.spec_from_file_location("ch4_frames", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ch4_frames_quick(tmp_path, capsys):
    exp = _load()
    assert exp.main(["--quick", "--outdir", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert "inflection at t*" in lines[0]
    # exact inflection of the Δ1 = 0 member near mid-path, as in thesis fig 4.6
    assert abs(summary["inflection_t"] - 0.478263) < 1e-4
    assert summary["inflection_residual"] < 1e-10
    assert summary["flip_deg"] > 179.0  # Frenet normal reverses
    assert summary["rmf_turn_deg"] < 1e-3  # RMF does not
    # the thesis member (0, 0) with chord-length derivatives: fig 4.6's profile
    assert abs(summary["thesis_kappa_start"] - 1.286) < 1e-2
    assert 1.3 < summary["thesis_kappa_max"] < 1.5
    assert 0 < summary["thesis_kappa_min"] < 0.05
    assert summary["thesis_frenet_turn_deg"] > 90 > 5 > summary["thesis_rmf_turn_deg"]
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == [
        "fig4_5_path.png",
        "fig4_6_curvature.png",
        "fig4_7_frenet.png",
        "fig4_8_rmf.png",
        "frenet_vs_rmf_angle.png",
    ]
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)


def test_ch4_frames_run_arrays():
    res = _load().run(quick=True)
    m = res["t"].shape[0]
    assert res["points"].shape == (m, 3)
    assert res["frenet"].shape == res["rmf"].shape == (m, 3, 3)
    gram = np.einsum("mji,mjk->mik", res["rmf"], res["rmf"])
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
    # the Frenet normal jumps by pi relative to the RMF across the inflection
    ang = res["frenet_rmf_angle"]
    before = ang[res["t"] < res["inflection_t"] - 0.05]
    after = ang[res["t"] > res["inflection_t"] + 0.05]
    assert abs(abs(after.mean() - before.mean()) - np.pi) < 0.3
