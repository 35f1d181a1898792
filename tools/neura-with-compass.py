#!/usr/bin/env python3
"""Adds the Xsens magnetometer to the real trial neura-sparse01 (docs/estimator.md, "The
compass"): reads the trial's contract directory (recording.csv, truth.csv, session*.toml,
xsens-angles.csv) and its raw Xsens exports, and writes into OUT a copy of the contract
directory whose recording carries the optional mag_x, mag_y, mag_z columns
(docs/formats.md, raw recording CSV).

The Xsens export gives the field normalised to the Earth's (about 1); it is written in uT
at a nominal 50 uT per unit (the estimator uses only the field's direction and its norm
relative to the first standing's, so the scale does not matter). Rows are matched by
time (k / 100 s, the raw sample index; docs FORMAT.md). Standard library only.

    python3 tools/neura-with-compass.py ../shared/real-data/neura-sparse01 OUT
"""

import glob
import os
import shutil
import sys

SENSORS = {"tibia": "00B40C35", "thigh": "00B40C3C", "back": "00B40B91"}
UT_PER_UNIT = 50.0
FS = 100.0


def load_mag(raw, sid):
    (path,) = glob.glob(os.path.join(raw, "rawimu", "S02-Trial-Walk-1-000_%s.txt" % sid))
    with open(path) as f:
        lines = [l for l in f if not l.startswith("//")]
    head = lines[0].strip().split(",")
    col = {h: i for i, h in enumerate(head)}
    out = []
    for l in lines[1:]:
        c = l.strip().split(",")
        out.append(tuple(float(c[col[k]]) * UT_PER_UNIT for k in ("Mag_X", "Mag_Y", "Mag_Z")))
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    trial, out = sys.argv[1], sys.argv[2]
    contract = os.path.join(trial, "contract")
    raw = os.path.join(trial, "raw")
    mags = {name: load_mag(raw, sid) for name, sid in SENSORS.items()}
    os.makedirs(out, exist_ok=True)
    for f in os.listdir(contract):
        if f.endswith(".toml") or f in ("truth.csv", "xsens-angles.csv", "phases.csv"):
            shutil.copy(os.path.join(contract, f), os.path.join(out, f))
    n = 0
    with open(os.path.join(contract, "recording.csv")) as src, \
            open(os.path.join(out, "recording.csv"), "w") as dst:
        header = False
        for line in src:
            if line.startswith("#") or not line.strip():
                dst.write(line)
                continue
            if not header:
                dst.write(line.rstrip("\n") + ",mag_x,mag_y,mag_z\n")
                header = True
                continue
            c = line.rstrip("\n").split(",")
            k = round(float(c[0]) * FS)
            m = mags[c[1]][k]
            dst.write(line.rstrip("\n") + ",%.3f,%.3f,%.3f\n" % m)
            n += 1
    print("%s: %d rows with the compass" % (os.path.join(out, "recording.csv"), n))


if __name__ == "__main__":
    main()
