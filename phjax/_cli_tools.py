"""The library verbs: ``phjax scenarios``, ``phjax experiments``, ``phjax bench``.

- ``phjax scenarios`` lists the built-in scenarios (``phjax/scenarios/*.toml``),
  one per line: the name, then the description, which by convention is the
  first line of the file, a comment ``# <description>``.
  ``phjax scenarios show NAME`` prints the file.
- ``phjax experiments [--chapter N] --out DIR`` runs the thesis reproductions,
  the scripts ``experiments/ch<N>_*.py`` (a script named ``ch2_ch3_x.py`` belongs
  to chapters 2 and 3), each as ``python SCRIPT --out DIR/<script>`` (or
  ``--outdir`` where the script spells it so), one after the other, with its
  output on the terminal. Exit 0 when all succeed, 1 when one failed.
- ``phjax bench`` runs ``experiments/bench_*.py``, each printing one JSON line,
  and prints one table ``bench | metric | value`` of their flattened numbers.

The ``experiments/`` folder is not part of the installed package: these two
verbs need a source checkout (``pip install -e .``), found next to the
``phjax`` package, or ``--experiments-dir``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

from ._io import CLIError, prepare_out_dir

__all__ = [
    "add_bench_parser",
    "add_experiments_parser",
    "add_scenarios_parser",
    "builtin_scenario_files",
    "discover_benchmarks",
    "discover_experiments",
    "flatten_json",
]

# ----------------------------------------------------------------- scenarios


def builtin_scenario_files() -> dict[str, Path]:
    """``{name: file}`` of the shipped scenarios, names sorted (``thesis-2d``)."""
    root = resources.files("phjax") / "scenarios"
    files = {
        p.name[: -len(".toml")].replace("_", "-"): Path(str(p))
        for p in root.iterdir()
        if p.name.endswith(".toml")
    }
    return dict(sorted(files.items()))


def scenario_description(path: Path) -> str:
    """The first line of ``path`` if it is a ``# comment``, else ``""``."""
    with open(path, encoding="utf-8") as f:
        first = f.readline().strip()
    return first[1:].strip() if first.startswith("#") else ""


def _run_scenarios(args) -> int:
    files = builtin_scenario_files()
    if args.action is None:
        if args.name is not None:
            raise CLIError(
                "scenarios", "", f"unknown action {args.name!r}; use 'show NAME'"
            )
        width = max(len(n) for n in files)
        for name, path in files.items():
            desc = scenario_description(path) or "(no description)"
            print(f"{name:<{width}}  {desc}")
        return 0
    if args.action != "show":
        raise CLIError(
            "scenarios", "", f"unknown action {args.action!r}; use 'show NAME'"
        )
    if args.name is None:
        raise CLIError(
            "scenarios show", "NAME", "missing; run 'phjax scenarios' for the list"
        )
    key = args.name.replace("_", "-")
    if key not in files:
        raise CLIError(
            args.name, "", f"unknown built-in scenario (available: {', '.join(files)})"
        )
    sys.stdout.write(files[key].read_text(encoding="utf-8"))
    return 0


def add_scenarios_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "scenarios",
        help="list the built-in scenarios; 'scenarios show NAME' prints one",
        description="Without arguments: one line per built-in scenario, name then "
        "description. 'phjax scenarios show NAME' prints the scenario file.",
    )
    p.add_argument("action", nargs="?", help="'show'")
    p.add_argument("name", nargs="?", help="scenario name, e.g. thesis-2d")
    p.set_defaults(func=_run_scenarios)
    return p


# ---------------------------------------------------------- experiments/bench


def experiments_dir(override=None) -> Path:
    """The ``experiments/`` folder of the source checkout (or ``override``)."""
    if override is not None:
        d = Path(override)
        if not d.is_dir():
            raise CLIError(str(d), "", "--experiments-dir is not a folder")
        return d
    d = Path(__file__).resolve().parent.parent / "experiments"
    if not d.is_dir():
        raise CLIError(
            str(d),
            "",
            "no experiments folder: these verbs need a source checkout "
            "(git clone + pip install -e .) or --experiments-dir DIR",
        )
    return d


_CH = re.compile(r"^((?:ch\d+_)+)\w*\.py$")


def discover_experiments(
    folder, chapter: int | None = None
) -> list[tuple[Path, tuple[int, ...]]]:
    """Scripts ``ch<N>_*.py`` in ``folder`` (sorted by first chapter, then name),
    with their chapters; only those of ``chapter`` if given."""
    found = []
    for p in Path(folder).iterdir():
        m = _CH.match(p.name)
        if not m or not p.is_file():
            continue
        chapters = tuple(int(c) for c in re.findall(r"ch(\d+)_", m.group(1)))
        if chapter is None or chapter in chapters:
            found.append((p, chapters))
    return sorted(found, key=lambda x: (x[1][0], x[0].name))


def discover_benchmarks(folder) -> list[Path]:
    """Scripts ``bench_*.py`` in ``folder``, sorted."""
    return sorted(p for p in Path(folder).glob("bench_*.py") if p.is_file())


def _out_flag(script: Path) -> str | None:
    """``--outdir`` or ``--out``, as the script's argparse spells it."""
    text = script.read_text(encoding="utf-8")
    for flag in ("--outdir", "--out"):
        if re.search(r"""add_argument\(\s*["']""" + flag + r"""["']""", text):
            return flag
    return None


def _env(folder: Path) -> dict:
    env = dict(os.environ)
    root = str(Path(folder).resolve().parent)
    env["PYTHONPATH"] = os.pathsep.join(
        [root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    )
    return env


def experiment_commands(
    folder, out, chapter=None, quick=False
) -> list[tuple[Path, list[str], str]]:
    """``(script, argv, output folder)`` for each experiment to run."""
    cmds = []
    for script, _ in discover_experiments(folder, chapter):
        dest = os.path.join(os.fspath(out), script.stem)
        argv = [sys.executable, str(script)]
        flag = _out_flag(script)
        if flag:
            argv += [flag, dest]
        if quick:
            argv.append("--quick")
        cmds.append((script, argv, dest))
    return cmds


def _run_experiments(args) -> int:
    if args.chapter is not None and args.chapter < 1:
        raise CLIError(
            "--chapter", "", f"must be a positive chapter number, got {args.chapter}"
        )
    folder = experiments_dir(args.experiments_dir)
    cmds = experiment_commands(folder, args.out, args.chapter, args.quick)
    if not cmds:
        which = f" for chapter {args.chapter}" if args.chapter is not None else ""
        raise CLIError(str(folder), "", f"no ch<N>_*.py scripts{which}")
    if args.list:
        for _, argv, _ in cmds:
            print(" ".join(argv))
        return 0
    prepare_out_dir(
        args.out, [os.path.basename(d) for _, _, d in cmds], force=args.force
    )
    failed = []
    for i, (script, argv, _) in enumerate(cmds):
        print(f"[{i + 1}/{len(cmds)}] {script.name}", flush=True)
        t0 = time.perf_counter()
        try:
            rc = subprocess.run(argv, env=_env(folder), timeout=args.timeout).returncode
        except subprocess.TimeoutExpired:
            rc = "timeout"
        dt = time.perf_counter() - t0
        print(
            f"[{i + 1}/{len(cmds)}] {script.name}: "
            f"{'ok' if rc == 0 else f'FAILED ({rc})'} in {dt:.1f} s",
            flush=True,
        )
        if rc != 0:
            failed.append(script.name)
    if failed:
        print(
            f"phjax experiments: {len(failed)} failed: {', '.join(failed)}",
            file=sys.stderr,
        )
        return 1
    print(f"all {len(cmds)} experiments ok; outputs in {args.out}")
    return 0


def flatten_json(obj, prefix: str = "") -> list[tuple[str, str]]:
    """``(dotted key, value text)`` rows of a JSON object (numbers to 4 digits,
    short lists inline, long ones by their length)."""
    rows = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            rows += flatten_json(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, list) and len(obj) > 6:
        rows.append((prefix, f"[{len(obj)} values]"))
    elif isinstance(obj, list):
        rows.append((prefix, "[" + ", ".join(_fmt(v) for v in obj) + "]"))
    else:
        rows.append((prefix, _fmt(obj)))
    return rows


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v)[:40]
    return str(v)


def _last_json(text: str):
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                return None
    return None


def format_table(rows: list[tuple[str, str, str]]) -> str:
    head = ("bench", "metric", "value")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(3)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += [
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows
    ]
    return "\n".join(lines)


def _run_bench(args) -> int:
    folder = experiments_dir(args.experiments_dir)
    scripts = discover_benchmarks(folder)
    if args.only:
        scripts = [s for s in scripts if args.only in s.stem]
    if not scripts:
        raise CLIError(
            str(folder),
            "",
            "no bench_*.py scripts" + (f" matching {args.only!r}" if args.only else ""),
        )
    if args.list:
        for s in scripts:
            print(
                " ".join([sys.executable, str(s)] + (["--quick"] if args.quick else []))
            )
        return 0
    rows, failed = [], []
    for i, s in enumerate(scripts):
        print(f"[{i + 1}/{len(scripts)}] {s.name}", file=sys.stderr, flush=True)
        argv = [sys.executable, str(s)] + (["--quick"] if args.quick else [])
        try:
            proc = subprocess.run(
                argv,
                env=_env(folder),
                capture_output=True,
                text=True,
                timeout=args.timeout,
            )
            data = _last_json(proc.stdout) if proc.returncode == 0 else None
        except subprocess.TimeoutExpired:
            proc, data = None, None
        if not isinstance(data, dict):
            why = (
                "timeout"
                if proc is None
                else (f"exit {proc.returncode}" if proc.returncode else "no JSON line")
            )
            failed.append(f"{s.name} ({why})")
            continue
        rows += [(s.stem, k, v) for k, v in flatten_json(data)]
    if rows:
        print(format_table(rows))
    if failed:
        print(f"phjax bench: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _common(p):
    p.add_argument("--quick", action="store_true", help="pass --quick (small sizes)")
    p.add_argument(
        "--list", action="store_true", help="print the commands, run nothing"
    )
    p.add_argument(
        "--experiments-dir",
        metavar="DIR",
        default=None,
        help="the experiments folder (default: next to the phjax package)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=3600.0,
        metavar="S",
        help="per-script time limit [s] (default 3600)",
    )


def add_experiments_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "experiments",
        help="run the thesis reproductions experiments/ch<N>_*.py",
        description="Run experiments/ch<N>_*.py into DIR/<script>/ (needs a source "
        "checkout). Exit 0 all ok, 1 a script failed, 2 bad input.",
    )
    p.add_argument(
        "--chapter",
        type=int,
        default=None,
        metavar="N",
        help="only the scripts of thesis chapter N",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (created)"
    )
    p.add_argument("--force", action="store_true", help="reuse existing output folders")
    _common(p)
    p.set_defaults(func=_run_experiments)
    return p


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "bench",
        help="run experiments/bench_*.py and print one table",
        description="Run the benchmarks experiments/bench_*.py (each prints one JSON "
        "line) and print one table (needs a source checkout). Exit 1 if one failed.",
    )
    p.add_argument(
        "--only",
        metavar="TEXT",
        default=None,
        help="only benchmarks whose name contains TEXT",
    )
    _common(p)
    p.set_defaults(func=_run_bench)
    return p
