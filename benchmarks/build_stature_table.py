"""Rebuild ``retarget/body/data/stature_percentiles.csv`` from the public ANSUR II CSV files.

    python benchmarks/build_stature_table.py "ANSUR II FEMALE Public.csv" "ANSUR II MALE Public.csv"

Each file's sex is read from its ``Gender`` column (every row of a file must agree) and
its ``stature`` column (millimetres) gives the table's column for that sex: the sample
size, mean, standard deviation (n - 1), minimum, maximum and the percentiles 1..99.
Percentiles are unweighted and use numpy's default definition ("linear", Hyndman & Fan
type 7), which reproduces the published ANSUR II figures (Gordon et al. 2014): women
P5/P50/P95 = 1525/1626/1740 mm, men 1648/1755/1870 mm.  The script checks those six
values and refuses to write a table that does not reproduce them.  Provenance and
terms: ``retarget/body/data/STATURE-SOURCES.md``.  Standard library and numpy only.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "retarget" / "body" / "data" / "stature_percentiles.csv"
#: published check values (mm): P5, P50, P95
PUBLISHED = {"female": (1525.0, 1626.0, 1740.0), "male": (1648.0, 1755.0, 1870.0)}
PERCENTILES = tuple(range(1, 100))


def read_statures(path: Path) -> tuple[str, np.ndarray]:
    """The sex (``female``/``male``) and the statures (mm) of one ANSUR II file."""
    # the public files are Windows-1252 (a few birth places have accents)
    with open(path, encoding="cp1252", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "stature" not in rows[0] or "Gender" not in rows[0]:
        raise SystemExit(f"{path}: no stature/Gender columns (not an ANSUR II public file)")
    sexes = {r["Gender"].strip().lower() for r in rows}
    if len(sexes) != 1 or not sexes <= {"female", "male"}:
        raise SystemExit(f"{path}: Gender column must be one of Female/Male for every row, got {sorted(sexes)}")
    try:
        stature = np.array([float(r["stature"]) for r in rows])
    except ValueError as e:
        raise SystemExit(f"{path}: stature is not a number ({e})") from e
    return sexes.pop(), stature


def toe_fraction(path: Path) -> float:
    """Mean over the subjects of (foot length - ball-of-foot length) / stature: the toe
    length (ball of the foot to the tip of the longest toe) as a fraction of stature,
    ``retarget.body._anthropometry.TOE_FRACTION``."""
    with open(path, encoding="cp1252", newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        return float(np.mean([(float(r["footlength"]) - float(r["balloffootlength"])) / float(r["stature"])
                              for r in rows]))
    except (KeyError, ValueError) as e:
        raise SystemExit(f"{path}: no usable footlength/balloffootlength/stature ({e})") from e


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv", nargs=2, type=Path, help="the two ANSUR II public CSV files")
    ap.add_argument("-o", "--output", type=Path, default=OUT)
    args = ap.parse_args(argv)
    columns: dict[str, dict[str, float]] = {}
    for path in args.csv:
        sex, s = read_statures(path)
        if sex in columns:
            raise SystemExit(f"{path}: a second {sex} file")
        col = {"n": float(s.size), "mean": float(s.mean()), "sd": float(s.std(ddof=1)),
               "min": float(s.min()), "max": float(s.max())}
        for p, v in zip(PERCENTILES, np.percentile(s, PERCENTILES)):
            col[f"p{p}"] = float(v)
        got = tuple(round(col[f"p{p}"], 0) for p in (5, 50, 95))
        if got != PUBLISHED[sex]:
            raise SystemExit(f"{path}: P5/P50/P95 = {got} mm, not the published {PUBLISHED[sex]}")
        columns[sex] = col
        print(f"{sex} toe length / stature (TOE_FRACTION): {toe_fraction(path):.4f}")
    if set(columns) != {"female", "male"}:
        raise SystemExit("give one female and one male file")
    with open(args.output, "w", encoding="utf-8", newline="") as f:
        f.write("# ANSUR II (2012) stature by sex, mm: n, mean, sd (n-1), min, max, percentiles 1-99\n")
        f.write("# (unweighted, numpy 'linear'); rebuilt by benchmarks/build_stature_table.py; see STATURE-SOURCES.md\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["statistic", "female", "male"])
        for key in columns["female"]:
            w.writerow([key, *(f"{columns[s][key]:.2f}".rstrip("0").rstrip(".") for s in ("female", "male"))])
    print(f"wrote {args.output}: " + ", ".join(
        f"{s} P5/P50/P95 {columns[s]['p5']:.1f}/{columns[s]['p50']:.1f}/{columns[s]['p95']:.1f} mm"
        for s in ("female", "male")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
