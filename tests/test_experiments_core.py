"""Smoke tests: the core thesis check, the demo CLI and the core benchmark run."""

import json
import os

import numpy as np
import pytest

import phjax as P
from phjax import demo

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the thesis check and the demo compute the same interpolants: one worker, one
#: compile
_DEMO = pytest.mark.xdist_group("demo")


@_DEMO
def test_thesis_interpolants_reproduce_spec_numbers(tmp_path):
    res = demo.thesis_interpolants()
    sp = res["table_3_1"]
    # SPEC_PH §5.4: thesis scenario UAV1, E = 2.950 with (0, 0) vs minimum 2.453
    np.testing.assert_allclose(sp["thesis_angles_0_0"]["bending_energy"][0], 2.950,
                               atol=5e-4)
    np.testing.assert_allclose(sp["min_energy"]["bending_energy"][0], 2.453, atol=5e-4)
    assert all(a <= b + 1e-12 for a, b in zip(sp["min_energy"]["bending_energy"],
                                               sp["thesis_angles_0_0"]["bending_energy"],
                                               strict=True))
    pl = res["table_2_1"]
    e = np.asarray(pl["branches"]["bending_energy"])  # (4, 3)
    np.testing.assert_allclose(pl["min_energy"]["bending_energy"], e.min(axis=0))
    paths = demo.plot(res, str(tmp_path))
    assert all(os.path.getsize(p) > 0 for p in paths)
    with open(tmp_path / "interpolants.json") as f:
        assert set(json.load(f)) == {"table_2_1", "table_3_1"}


@_DEMO
def test_demo_cli(tmp_path, capsys):
    from phjax.cli import main

    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Table 2.1" in out and "Table 3.1" in out
    assert (tmp_path / "fig2_3_planar_branches.png").exists()
