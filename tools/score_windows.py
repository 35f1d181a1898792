#!/usr/bin/env python3
"""RMS error per contract angle over the real trial's windows, degrees.

    tools/score_windows.py TRUTH.csv ESTIMATE.csv

Both in the contract's angle CSV (interfaces.md §4); rows matched by time_s (3 decimals),
empty truth cells skipped. Windows (s): quiet standing 1.0-10.7, the walk's first 1.9 s
10.7-12.6, the rest of the walk 12.6-21.9, the final standing 22.5-25.0 and 23.5-25.0.
"""
import csv
import math
import sys

WINDOWS = [(1.0, 10.7), (10.72, 12.6), (12.6, 21.93), (22.5, 25.0), (23.5, 25.0)]


def load(path):
    with open(path) as f:
        rows = [r for r in csv.reader(l for l in f if not l.startswith("#"))]
    names, table = rows[0][1:], {}
    for r in rows[1:]:
        table[round(float(r[0]), 3)] = [float(x) if x else None for x in r[1:]]
    return names, table


def main():
    names, truth = load(sys.argv[1])
    _, est = load(sys.argv[2])
    print("%-26s" % "angle", " ".join("%9s" % ("%.1f-%.1f" % w) for w in WINDOWS))
    for i, name in enumerate(names):
        cells = []
        for a, b in WINDOWS:
            errs = [
                (est[t][i] - v[i]) ** 2
                for t, v in truth.items()
                if a <= t <= b and v[i] is not None and t in est
            ]
            cells.append("%9.2f" % math.sqrt(sum(errs) / len(errs)) if errs else "%9s" % "-")
        print("%-26s" % name, " ".join(cells))


if __name__ == "__main__":
    main()
