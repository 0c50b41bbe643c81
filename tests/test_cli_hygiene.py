"""CLI conventions for every verb: one-line errors and exit 2, --debug tracebacks,
atomic outputs, --force; the scenarios / experiments / bench verbs (discovery
and argument handling only: no real experiment, no planner solve)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from phjax import _io
from phjax._cli_tools import (
    builtin_scenario_files,
    discover_benchmarks,
    discover_experiments,
    experiment_commands,
    experiments_dir,
    flatten_json,
)
from phjax.cli import main
from phjax.planning import list_builtin_scenarios

ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------- _io helpers


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "a.json"
    _io.atomic_write_text(target, "old")
    with pytest.raises(RuntimeError, match="boom"):
        with _io.atomic_path(target) as tmp:
            assert Path(tmp).parent == tmp_path and tmp.endswith(".json")
            Path(tmp).write_text("half")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]  # no temp left
    _io.atomic_write_text(target, "new")
    assert target.read_text() == "new"


def test_save_figure_is_atomic(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.add_subplot().plot([0, 1])
    path = _io.save_figure(fig, tmp_path / "f.png", dpi=20)
    assert Path(path).read_bytes()[:4] == b"\x89PNG"
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]


def test_prepare_out_dir(tmp_path):
    out = tmp_path / "o"
    assert _io.prepare_out_dir(out, ["a", "b"]) == str(out)
    (out / "b").write_text("x")
    with pytest.raises(
        _io.CLIError, match=r": already holds b; use --force to overwrite$"
    ):
        _io.prepare_out_dir(out, ["a", "b"])
    _io.prepare_out_dir(out, ["a", "b"], force=True)
    _io.prepare_out_dir(out, ["c"])  # other files in the folder are fine
    with pytest.raises(_io.CLIError, match="exists and is not a folder"):
        _io.prepare_out_dir(out / "b", [])


def test_run_verb_one_line_and_debug(capsys):
    def boom(_):
        raise RuntimeError("kaput\nsecond line")

    assert _io.run_verb("x", boom, None) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(
        "phjax x: error: internal error: RuntimeError: kaput second line"
    )
    assert _io.run_verb("x", boom, None, debug=True) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: kaput" in err

    def user(_):
        raise _io.CLIError("f.toml", "vehicles[0].speed", "must be positive")

    assert _io.run_verb("x", user, None) == 2
    assert (
        capsys.readouterr().err
        == "phjax x: error: f.toml: vehicles[0].speed: must be positive\n"
    )


# ------------------------------------------------------------------ the verbs


def test_demo_refuses_existing_output(tmp_path, capsys):
    (tmp_path / "interpolants.json").write_text("{}")
    assert main(["demo", "--out", str(tmp_path)]) == 2  # before any computation
    err = capsys.readouterr().err
    assert err == (
        f"phjax demo: error: {tmp_path}: already holds interpolants.json; "
        "use --force to overwrite\n"
    )
    assert (tmp_path / "interpolants.json").read_text() == "{}"


def test_plan_refuses_existing_output_before_planning(tmp_path, capsys):
    (tmp_path / "result.json").write_text("{}")
    assert main(["plan", "thesis-2d", "--out", str(tmp_path), "--no-figures"]) == 2
    assert capsys.readouterr().err == (
        f"phjax plan: error: {tmp_path}: already holds result.json; "
        "use --force to overwrite\n"
    )
    assert (
        main(["plan", "thesis-2d", "--out", str(tmp_path / "n"), "--seed", "-1"]) == 2
    )
    assert (
        capsys.readouterr().err
        == "phjax plan: error: --seed must lie in [0, 2**31), got -1\n"
    )
    assert not (tmp_path / "n").exists()  # bad input creates nothing


def test_track_refuses_existing_output_before_tracking(tmp_path, capsys):
    (tmp_path / "errors.png").write_bytes(b"png")
    argv = ["track", "tracking-known", "--out", str(tmp_path)]
    assert main(argv) == 2  # before the loop is compiled or run
    assert capsys.readouterr().err == (
        f"phjax track: error: {tmp_path}: already holds errors.png; "
        "use --force to overwrite\n"
    )
    assert (tmp_path / "errors.png").read_bytes() == b"png"
    # bad input creates nothing
    assert main([*argv[:2], "--out", str(tmp_path / "n"), "--runs", "0"]) == 2
    assert not (tmp_path / "n").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--seed", "-5"], "--seed must lie in [0, 2**31), got -5"),
        (["--speed-range", "1.2", "0.9"],
         "--speed-range: must be LO HI with 0 < LO <= 1 <= HI, got 1.2 0.9"),
    ],
    ids=["seed", "speed-range"],
)
def test_avoid_bad_flags_exit_2_and_create_nothing(tmp_path, capsys, flags, message):
    out = tmp_path / "o"
    assert main(["avoid", "avoid-table-6-1", "--out", str(out), *flags]) == 2
    assert capsys.readouterr().err == f"phjax avoid: error: {message}\n"
    assert not out.exists()


def test_plan_bad_scenario_and_debug(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ndimension = 4\n')
    assert main(["plan", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == f"phjax plan: error: {bad}: vehicles: missing required key\n"
    assert main(["--debug", "plan", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ScenarioError" in err


def test_export_error_subprocess_one_line(tmp_path):
    missing = tmp_path / "nope.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "phjax.cli",
            "export",
            str(missing),
            "--format",
            "csv",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == (
        f"phjax export: error: {missing}: cannot read: No such file or directory\n"
    )


def test_export_bad_json_and_options(tmp_path, capsys):
    src = tmp_path / "r.json"
    src.write_text("{not json")
    assert main(["export", str(src), "--format", "csv", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith(
        f"phjax export: error: {src}: invalid JSON: "
    )
    for opt, val, msg in (
        ("--home", "1,2", "must be LAT,LON,ALT"),
        ("--dt", "0", "--dt: must be a positive number, got 0"),
        ("--spacing", "-3", "--spacing: must be a positive number"),
    ):
        args = [
            "export",
            str(src),
            "--format",
            "geojson",
            "--out",
            str(tmp_path),
            "--home",
            "1,2,3",
            opt,
            val,
        ]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1


# ------------------------------------------------------------------ scenarios


def test_scenarios_list_and_show(capsys):
    files = builtin_scenario_files()
    assert tuple(files) == list_builtin_scenarios()
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == list(files)
    for name, path in files.items():
        first = path.read_text().splitlines()[0]
        assert first.startswith("# ") and len(first) > 10, name  # the convention
        line = next(ln for ln in lines if ln.split()[0] == name)
        assert line.endswith(first[2:].strip())
    assert main(["scenarios", "show", "thesis-2d"]) == 0
    assert capsys.readouterr().out == files["thesis-2d"].read_text()
    assert main(["scenarios", "show", "thesis_3d"]) == 0  # underscores accepted
    capsys.readouterr()
    assert main(["scenarios", "show", "nope"]) == 2
    assert capsys.readouterr().err.startswith(
        "phjax scenarios: error: nope: unknown built-in scenario (available: "
    )
    assert main(["scenarios", "show"]) == 2
    assert main(["scenarios", "frobnicate"]) == 2


# ---------------------------------------------------- experiments and bench


@pytest.fixture
def fake_experiments(tmp_path):
    d = tmp_path / "experiments"
    d.mkdir()
    (d / "ch9_fake.py").write_text(
        "import argparse, pathlib\n"
        "ap = argparse.ArgumentParser(); ap.add_argument('--out'); "
        "ap.add_argument('--quick', action='store_true')\n"
        "a = ap.parse_args(); p = pathlib.Path(a.out); p.mkdir(parents=True)\n"
        "(p / 'done.txt').write_text(str(a.quick))\n"
    )
    (d / "ch2_ch9_both.py").write_text(
        "import argparse\nap = argparse.ArgumentParser()\n"
        "ap.add_argument('--outdir'); ap.add_argument('--quick', action='store_true')\n"
        "ap.parse_args()\n"
    )
    (d / "ch3_broken.py").write_text("raise SystemExit(3)\n")
    (d / "helper.py").write_text("")
    (d / "bench_fake.py").write_text(
        "import json\nprint('warming up')\n"
        "print(json.dumps({'device': 'cpu', 'rate': {'f64': 1234.5678}, "
        "'n': [1, 2]}))\n"
    )
    (d / "bench_nojson.py").write_text("print('nothing')\n")
    return d


def test_experiment_discovery(fake_experiments):
    found = discover_experiments(fake_experiments)
    assert [(p.name, ch) for p, ch in found] == [
        ("ch2_ch9_both.py", (2, 9)),
        ("ch3_broken.py", (3,)),
        ("ch9_fake.py", (9,)),
    ]
    assert [p.name for p, _ in discover_experiments(fake_experiments, 9)] == [
        "ch2_ch9_both.py",
        "ch9_fake.py",
    ]
    cmds = experiment_commands(fake_experiments, "OUT", 9, quick=True)
    assert [c[1][2:] for c in cmds] == [
        ["--outdir", os.path.join("OUT", "ch2_ch9_both"), "--quick"],
        ["--out", os.path.join("OUT", "ch9_fake"), "--quick"],
    ]
    assert [p.name for p in discover_benchmarks(fake_experiments)] == [
        "bench_fake.py",
        "bench_nojson.py",
    ]


def test_real_experiments_folder_is_discovered():
    folder = experiments_dir()
    names = [p.name for p, _ in discover_experiments(folder)]
    assert {
        "ch2_swarm.py",
        "ch3_swarm.py",
        "ch4_frames.py",
        "ch5_perception.py",
    } <= set(names)
    for _, argv, _ in experiment_commands(folder, "o"):
        assert "--out" in argv or "--outdir" in argv  # every script takes a folder
    assert "bench_core.py" in [p.name for p in discover_benchmarks(folder)]


def test_experiments_verb(fake_experiments, tmp_path, capsys):
    out = tmp_path / "out"
    base = [
        "experiments",
        "--experiments-dir",
        str(fake_experiments),
        "--out",
        str(out),
    ]
    assert main(base + ["--chapter", "9", "--list"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 2 and not out.exists()
    assert main(base + ["--chapter", "9", "--quick"]) == 0
    assert (out / "ch9_fake" / "done.txt").read_text() == "True"
    capsys.readouterr()
    assert main(base + ["--chapter", "9"]) == 2  # its output folder exists now
    assert "already holds ch9_fake; use --force" in capsys.readouterr().err
    assert main(base + ["--chapter", "3"]) == 1  # a failing script
    assert "1 failed: ch3_broken.py" in capsys.readouterr().err
    assert main(base + ["--chapter", "7"]) == 2
    assert "no ch<N>_*.py scripts for chapter 7" in capsys.readouterr().err
    assert (
        main(["experiments", "--experiments-dir", str(tmp_path / "no"), "--out", "x"])
        == 2
    )


def test_bench_verb_table(fake_experiments, capsys):
    base = ["bench", "--experiments-dir", str(fake_experiments)]
    assert main(base + ["--only", "fake"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["bench", "metric", "value"]
    rows = [ln.split() for ln in out[2:]]
    assert ["bench_fake", "rate.f64", "1235"] in rows
    assert ["bench_fake", "device", "cpu"] in rows
    assert main(base) == 1
    assert "bench_nojson.py (no JSON line)" in capsys.readouterr().err
    assert flatten_json({"a": {"b": 0.5}, "c": list(range(9))}) == [
        ("a.b", "0.5"),
        ("c", "[9 values]"),
    ]
