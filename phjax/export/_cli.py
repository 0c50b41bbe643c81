"""The ``phjax export`` verb.

``phjax export RESULT --format csv|plan|wpl|geojson --home LAT,LON,ALT --out DIR
[--spacing M] [--dt S] [--speed MPS] [--altitude M] [--takeoff]
[--firmware px4|ardupilot|generic] [--force]``

``RESULT`` is a ``result.json`` (``phjax plan``) or a ``report.json`` (``phjax
mission``): both hold the vehicle records under ``vehicles``. Exit 0 on success,
2 on bad input (one line on stderr, see :mod:`phjax._io`).
"""

from __future__ import annotations

import argparse
import math

from .._io import CLIError, prepare_out_dir

__all__ = ["add_export_parser", "parse_home", "run_export"]


def parse_home(text: str) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (degrees, degrees, metres) -> floats; CLIError if bad."""
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise CLIError(
            "--home",
            "",
            f"must be LAT,LON,ALT (degrees, degrees, metres), got {text!r}",
        )
    if not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 360):
        raise CLIError(
            "--home",
            "",
            f"latitude must lie in [-90, 90] and longitude in [-180, 360], "
            f"got {text!r}",
        )
    return vals


def run_export(args: argparse.Namespace) -> int:
    """Run ``phjax export`` for parsed ``args``; returns the exit status."""
    import jax

    jax.config.update("jax_enable_x64", True)  # CLI only: the float64 reference
    from ._formats import export_paths, output_names
    from ._paths import load_paths

    home = parse_home(args.home) if args.home is not None else None
    if home is None and args.format != "csv":
        raise CLIError("--home", "", f"is required for --format {args.format}")
    for opt in ("spacing", "dt", "speed"):
        v = getattr(args, opt)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise CLIError(f"--{opt}", "", f"must be a positive number, got {v:g}")
    if not math.isfinite(args.altitude):
        raise CLIError("--altitude", "", f"must be finite, got {args.altitude:g}")
    paths = load_paths(args.result, speed=args.speed)
    if args.format in ("csv", "plan"):
        missing = [p.name for p in paths if p.speed is None]
        if missing:
            raise CLIError(
                args.result,
                "vehicles[].speed",
                f"missing for {', '.join(missing)}; pass --speed MPS",
            )
    out = prepare_out_dir(args.out, output_names(paths, args.format), force=args.force)
    files = export_paths(
        paths,
        args.format,
        out,
        home=home,
        dt=args.dt,
        spacing=args.spacing,
        altitude=args.altitude,
        takeoff=args.takeoff,
        firmware=args.firmware,
    )
    for p in paths:
        t = ""
        if p.speed:
            t = f", {p.duration:.2f} s at {p.speed:g} m/s"
            later = [f"{v:g}" for _, v in (p.profile or ())[1:]]
            if later:
                t += f" (then {', '.join(later)})"
        print(f"  {p.name}: {p.length:.3f} m{t}")
    print(f"wrote {len(files)} {args.format} file(s) to {out}")
    return 0


def add_export_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``export`` sub-command to an ``argparse`` sub-parser collection."""
    p = subparsers.add_parser(
        "export",
        help="export planned paths: timed CSV, QGC .plan, WPL 110, GeoJSON",
        description="Export the paths of a result.json / report.json. Local x, y, z "
        "are east, north, up at --home (WGS-84). Exit 0 ok, 2 bad input.",
    )
    p.add_argument(
        "result", help="result.json (phjax plan) or report.json (phjax mission)"
    )
    p.add_argument("--format", required=True, choices=("csv", "plan", "wpl", "geojson"))
    p.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        help="home: latitude°, longitude°, altitude m (needed except for csv)",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (created)"
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=5.0,
        metavar="M",
        help="waypoint spacing along the path [m] (default 5)",
    )
    p.add_argument(
        "--dt",
        type=float,
        default=0.1,
        metavar="S",
        help="CSV time step [s] (default 0.1)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="MPS",
        help="airspeed for vehicles whose record has no speed",
    )
    p.add_argument(
        "--altitude",
        type=float,
        default=0.0,
        metavar="M",
        help="height above home added to every point (plan, wpl, geojson)",
    )
    p.add_argument(
        "--takeoff",
        action="store_true",
        help="start missions with NAV_TAKEOFF to the first waypoint's altitude",
    )
    p.add_argument(
        "--firmware",
        choices=("px4", "ardupilot", "generic"),
        default="px4",
        help="firmwareType in the .plan (default px4)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=run_export)
    return p
