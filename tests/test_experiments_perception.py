"""Smoke tests: the chapter-5 experiment and the perception benchmark, quick mode."""

import importlib.util
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1] / "experiments"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ch5_perception_quick(tmp_path):
    ch5 = _load("ch5_perception")
    res = ch5.run(quick=True)
    s = res["summary"]
    assert s["noise_free_max_err_m"] < 1e-8  # round-off only
    assert s["steps_both_visible"] > 50
    assert 0.8 < s["ls_rmse_m"] / s["ls_pred_rmse_m"] < 1.25
    assert s["kf_rmse_m"] < s["ls_rmse_m"]  # filtering helps
    assert 0.85 < s["mc_ratio_min"] <= s["mc_ratio_max"] < 1.15  # 500 trials only
    paths = ch5.plot(res, tmp_path)
    assert all(p.exists() and p.stat().st_size > 0 for p in paths)
    table = json.loads((tmp_path / "table.json").read_text())
    assert len(table["rows"]) == len(res["monte_carlo"]["rows"])


def test_bench_perception_quick(capsys):
    bench = _load("bench_perception")
    assert bench.main(["--quick"]) == 0
    line = capsys.readouterr().out.strip().splitlines()
    assert len(line) == 1
    out = json.loads(line[0])
    for key in ("tri2_ns_per_estimate", "tri4_ns_per_estimate", "kf_us_per_step_per_seq",
                "kf_filterpy_us_per_step", "tri2_compile_s", "kf_compile_s"):
        assert np.isfinite(out[key]) and out[key] > 0
    assert out["tri2_max_diff_vs_numpy_m"] < 1e-8
    assert out["kf_max_diff_vs_numpy"] < 1e-8
