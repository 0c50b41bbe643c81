"""Thesis check for chapters 2–3: the Hermite interpolants of Table 2.1 and 3.1.

For the Table 2.1 data (headings, |d| = chord) the four planar PH quintic
interpolants and the minimum-bending-energy choice; for the Table 3.1 data the
spatial minimum-energy member of the two-parameter family beside the thesis'
fixed choice (Δ1, Δ2) = (0, 0). Prints length, bending energy, max |κ| and
max |τ| and writes the thesis-style figures (fig 2.3, 2.4, 3.1–3.3) and a JSON
table to ``experiments/out/ch2_ch3/``.

Thesis' own figure for comparison (SPEC_PH §5.4): UAV1 of Table 3.1 has bending
energy 2.950 with the thesis' angles and 2.453 at the minimum.

Usage: ``python experiments/ch2_ch3_interpolants.py``
"""

from __future__ import annotations

import argparse
import os

import jax

OUT = os.path.join(os.path.dirname(__file__), "out", "ch2_ch3")


def run(quick: bool = False) -> dict:
    from phjax import demo

    del quick  # three vehicles: the full run is already quick
    return demo.thesis_interpolants()


def plot(results: dict, outdir: str = OUT) -> list[str]:
    from phjax import demo

    return demo.plot(results, outdir)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from phjax import demo

    results = run(args.quick)
    print(demo.format_tables(results))
    paths = plot(results, args.out)
    print(f"wrote {len(paths)} files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
