#!/usr/bin/env python3
"""An independent check of imupose's conventions and estimator (numpy only, not in CI).

Writes single-leg-squat sessions from a leg written here from interfaces.md alone, in
the y-up frames of a musculoskeletal engine (OpenSim's: X anterior, Y up, Z right), with
none of imupose's code: joint orders of the biomechanics literature (ankle: dorsiflexion,
then inversion, then rotation about the tibia; knee: Grood-Suntay flexion about the femur,
floating adduction, tibial rotation, with a Walker-like screw-home coupling and a femoral
roll-back translation; hip: flexion, adduction, rotation of the femur in the pelvis, ISB
order), sensor signals by finite differences of the sensors' poses (gyro from the
orientation, specific force from the second difference of position), sampled at
irregular ~90 Hz per sensor. The reference angles are the contract's decompositions
(interfaces.md section 1) of the segments' relative orientations. Each session is run
through `imupose replay` with the known placement (orientations, positions and segment
lengths in the session file) and scored.

    python3 tools/independent-check.py [--imupose target/release/imupose] [--sessions 6]
        [--noise] [--pelvis-turn F] [--tuning FILE] [--max-mean D] [--max-hip-ir D]
        [--dir DIR]

Prints per session and on average the RMS error of the seven angles, degrees; with
--max-mean / --max-hip-ir, exits 1 above them (`.ci/run` runs it so).
"""

import argparse
import math
import os
import subprocess
import sys

import numpy as np

G = 9.80665
# OpenSim-like coordinates (X anterior, Y up, Z right) -> contract (x anterior, y left, z up)
C = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
S = np.diag([1.0, 1.0, -1.0])  # mirror across the sagittal plane (left leg)
DEG = math.pi / 180


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def heading(r):
    """Heading (rad) of a segment's anterior axis in the horizontal plane (Y up)."""
    return math.atan2(-r[2, 0], r[0, 0])


def smooth(x):
    """0 -> 1 over x in [0, 1], C2 (smootherstep)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (x * (6 * x - 15) + 10)


class Subject:
    def __init__(self, rng, side, height, pelvis_turn=None):
        self.pelvis_turn = pelvis_turn
        self.side = side
        self.height = height
        self.tibia = 0.246 * height * rng.uniform(0.97, 1.03)
        self.thigh = 0.245 * height * rng.uniform(0.97, 1.03)
        # motion: per squat peaks (rad), a squat every ~3.6 s after 3 s of standing
        self.knee_peak = rng.uniform(60, 90) * DEG
        self.df_peak = rng.uniform(20, 30) * DEG
        self.hipf_peak = rng.uniform(35, 65) * DEG
        self.hipa_peak = rng.uniform(3, 10) * DEG
        self.hipr_peak = rng.uniform(-6, 8) * DEG
        self.anka_peak = rng.uniform(2, 6) * DEG  # knee medially over the foot
        self.ankr_peak = rng.uniform(-3, 5) * DEG
        self.walker = rng.uniform(5, 15) * DEG  # tibial internal rotation by 90 deg
        self.varus = rng.uniform(-3, 3) * DEG
        self.squats = 5
        self.period = 3.6
        self.stand = 3.0
        self.duration = self.stand + self.squats * self.period + 2.0

    def depth(self, t):
        """Squat depth 0..1 at time t (s)."""
        tau = t - self.stand
        if tau <= 0 or tau >= self.squats * self.period:
            return 0.0
        ph = (tau % self.period) / self.period
        return smooth(2 * ph) if ph < 0.5 else smooth(2 - 2 * ph)

    def segments(self, t):
        """World (OpenSim-like) rotations and origins of shank (at the ankle), thigh (at
        the knee) and pelvis (at the hip), right leg."""
        d = self.depth(t)
        df, inv, ankr = self.df_peak * d, self.anka_peak * d, self.ankr_peak * d
        k = self.knee_peak * d
        hf, ha, hr = self.hipf_peak * d, self.hipa_peak * d, self.hipr_peak * d
        # ankle: dorsiflexion (top forward) about the foot's medio-lateral axis, then
        # the knee medially over the foot (toward -Z for a right leg), then internal
        # rotation (anterior face medially) about the tibia's long axis
        r_shank = rz(-df) @ rx(-inv) @ ry(ankr)
        # knee, Grood-Suntay: flexion about the femur's medio-lateral axis, floating
        # adduction, tibial internal rotation (Walker-like, steepest near extension)
        g = (1 - math.exp(-k / (40 * DEG))) / (1 - math.exp(-90 / 40))
        tib_ir = self.walker * g
        add = self.varus * math.sin(min(k / (90 * DEG), 1.0) * math.pi)
        r_thigh_shank = rz(-k) @ rx(add) @ ry(tib_ir)  # shank in thigh
        r_thigh = r_shank @ r_thigh_shank.T
        # femoral roll-back: the knee centre sits a few mm posterior on the tibia when flexed
        roll = np.array([-0.006 * k / (90 * DEG), 0.0, 0.0])
        p_knee = r_shank @ (np.array([0.0, self.tibia, 0.0]) + roll)
        # hip, ISB order: femur in pelvis = flexion, adduction, internal rotation
        def pelvis(hr):
            return r_thigh @ (rz(hf) @ rx(ha) @ ry(hr)).T

        if self.pelvis_turn is not None:
            # counter-rotate the hip so that the pelvis turns by pelvis_turn times what
            # the leg's rotations alone give it (secant steps on the heading)
            target = self.pelvis_turn * heading(pelvis(hr))
            for _ in range(4):
                f0 = heading(pelvis(hr)) - target
                f1 = heading(pelvis(hr + 1e-6)) - target
                if abs(f1 - f0) < 1e-12:
                    break
                hr -= f0 * 1e-6 / (f1 - f0)
        r_pelvis = pelvis(hr)
        p_hip = p_knee + r_thigh @ np.array([0.0, self.thigh, 0.0])
        return [(r_shank, np.zeros(3)), (r_thigh, p_knee), (r_pelvis, p_hip)]

    def segments_side(self, t):
        segs = self.segments(t)
        if self.side == "right":
            return segs
        return [(S @ r @ S, S @ p) for (r, p) in segs]


def contract_angles(segs, side):
    """The contract's seven angles (degrees) of segment rotations (OpenSim-like world)."""
    rc = [C @ r @ C.T for (r, _) in segs]  # into contract coordinates
    m = 1.0 if side == "right" else -1.0
    # foot -> shank: Rz(m IR) Rx(-m add) Ry(flex) (the foot is the world)
    a = rc[0]
    ank_ir = math.atan2(-a[0, 1], a[1, 1]) * m
    ank_add = -math.asin(max(-1, min(1, a[2, 1]))) * m
    ank_fl = math.atan2(-a[2, 0], a[2, 2])
    # shank -> thigh: Ry(-knee) Rx Rz
    k = rc[0].T @ rc[1]
    knee = -math.atan2(k[0, 2], k[2, 2])
    # thigh -> pelvis: Ry(hip flex) Rx(-m hip add) Rz(-m hip IR)
    h = rc[1].T @ rc[2]
    hip_fl = math.atan2(h[0, 2], h[2, 2])
    hip_add = math.asin(max(-1, min(1, h[1, 2]))) * m
    hip_ir = -math.atan2(h[1, 0], h[1, 1]) * m
    return [v / DEG for v in (ank_ir, ank_add, ank_fl, knee, hip_fl, hip_add, hip_ir)]


def nominal_mounts(side, rng, misplace_deg):
    """Sensor -> segment rotations (OpenSim-like segment frames) and positions (m, from
    the ankle, knee, hip centre), after interfaces.md's placement table, misplaced."""
    m = 1.0 if side == "right" else -1.0
    # contract-frame axes: sensor x up, z out of the skin
    outs = [
        np.array([math.cos(math.pi / 4), m * math.sin(math.pi / 4), 0.0]),
        np.array([1.0, 0.0, 0.0]),
        np.array([-1.0, 0.0, 0.0]),
    ]
    mounts = []
    for z in outs:
        x = np.array([0.0, 0.0, 1.0])
        y = np.cross(z, x)
        r_c = np.column_stack([x, y, z])  # sensor -> contract segment frame
        mis = rx(rng.uniform(-1, 1) * misplace_deg * DEG) @ ry(
            rng.uniform(-1, 1) * misplace_deg * DEG
        ) @ rz(rng.uniform(-1, 1) * misplace_deg * DEG)
        mounts.append(C.T @ (mis @ r_c))  # in OpenSim-like segment coordinates
    return mounts


def quat(r):
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return [w, x, y, z]


def vee(m):
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2


def write_session(d, subj, rng, noise):
    side = subj.side
    mounts = nominal_mounts(side, rng, 5.0)
    m = 1.0 if side == "right" else -1.0
    # positions in the contract segment frame (x A, y L, z U), metres
    pos_c = [
        np.array([0.04, m * 0.04, 0.6 * subj.tibia]),
        np.array([0.08, 0.0, 0.10]),
        np.array([-0.10, m * 0.09, 0.05]),
    ]
    names = ["tibia", "thigh", "back"]
    with open(os.path.join(d, "session.toml"), "w") as f:
        f.write("[subject]\n")
        f.write(f"height = {subj.height:.4f}\nsex = \"female\"\nleg = \"{side}\"\n")
        f.write(f"tibia_length = {subj.tibia:.5f}\nthigh_length = {subj.thigh:.5f}\n")
        for k in range(3):
            q = quat(C @ mounts[k])
            p = pos_c[k]
            f.write(f"\n[sensors.{names[k]}]\n")
            f.write("orientation = [" + ", ".join(f"{v:.8f}" for v in q) + "]\n")
            f.write("position = [" + ", ".join(f"{v:.5f}" for v in p) + "]\n")
    # signals
    rows = []
    h = 1e-4
    up = np.array([0.0, -G, 0.0])  # gravity, OpenSim-like world
    for k in range(3):
        r_seg_s = mounts[k]
        r_pos = C.T @ pos_c[k]  # OpenSim-like segment coordinates
        gb = rng.normal(0, 0.5 * DEG, 3) if noise else np.zeros(3)
        ab = rng.normal(0, 0.02 * G, 3) if noise else np.zeros(3)
        t = rng.uniform(0, 0.011)
        while t < subj.duration - 0.01:
            poses = []
            for dt in (-h, 0.0, h):
                r, p = subj.segments_side(t + dt)[k]
                poses.append((r @ r_seg_s, p + r @ r_pos))
            rs = poses[1][0]
            gyro = vee(rs.T @ (poses[2][0] - poses[0][0]) / (2 * h))
            acc = (poses[2][1] - 2 * poses[1][1] + poses[0][1]) / (h * h)
            spec = rs.T @ (acc - up)
            if noise:
                gyro = gyro + gb + rng.normal(0, 0.02 * DEG * math.sqrt(90), 3)
                spec = spec + ab + rng.normal(0, 225e-6 * G * math.sqrt(90), 3)
            rows.append((t, names[k], gyro, spec))
            t += 1.0 / rng.uniform(80, 100)
    rows.sort(key=lambda r: r[0])
    with open(os.path.join(d, "recording.csv"), "w") as f:
        f.write("time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n")
        for t, n, g, a in rows:
            f.write(f"{t:.6f},{n}," + ",".join(f"{v:.7f}" for v in (*g, *a)) + "\n")
    with open(os.path.join(d, "truth.csv"), "w") as f:
        f.write(
            "time_s,ankle_internal_rotation,ankle_adduction,ankle_flexion,knee_flexion,"
            "hip_flexion,hip_adduction,hip_internal_rotation\n"
        )
        for i in range(int(subj.duration / 0.005)):
            t = i * 0.005
            a = contract_angles(subj.segments_side(t), side)
            f.write(f"{t:.3f}," + ",".join(f"{v:.5f}" for v in a) + "\n")


def score(d, skip=0.5):
    est = np.genfromtxt(os.path.join(d, "est.csv"), delimiter=",", names=True)
    tru = np.genfromtxt(os.path.join(d, "truth.csv"), delimiter=",", names=True)
    # the contract's seven angles (the file may carry more columns, e.g. imupose's `mode`)
    names = [n for n in tru.dtype.names[1:] if n in est.dtype.names]
    m = est["time_s"] > skip
    out = []
    for n in names:
        ref = np.interp(est["time_s"][m], tru["time_s"], tru[n])
        out.append(math.sqrt(np.mean((est[n][m] - ref) ** 2)))
    peaks = {n: float(np.max(np.abs(tru[n]))) for n in names}
    return names, out, peaks


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--imupose", default="target/release/imupose")
    ap.add_argument("--sessions", type=int, default=6)
    ap.add_argument("--noise", action="store_true", help="add algorithm.md 9.3 noise and biases")
    ap.add_argument("--dir", default="/tmp/imupose-independent")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tuning", help="a tuning file passed to imupose replay")
    ap.add_argument("--max-mean", type=float, default=None,
                    help="exit 1 if the mean over angles and sessions exceeds this (degrees)")
    ap.add_argument("--max-hip-ir", type=float, default=None,
                    help="exit 1 if the hip IR RMS averaged over sessions exceeds this")
    ap.add_argument("--pelvis-turn", type=float, default=None,
                    help="scale of the pelvis' turn: counter-rotate the hip so that the pelvis "
                    "turns by this fraction of what the leg's rotations give (0: faces forward)")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    total = np.zeros(7)
    for i in range(args.sessions):
        side = "right" if i % 2 == 0 else "left"
        height = [1.55, 1.72, 1.90][(i // 2) % 3]
        subj = Subject(rng, side, height, args.pelvis_turn)
        d = os.path.join(args.dir, f"s{i}")
        os.makedirs(d, exist_ok=True)
        write_session(d, subj, rng, args.noise)
        cmd = [args.imupose, "replay", os.path.join(d, "recording.csv"), "--session",
               os.path.join(d, "session.toml"), "--out", os.path.join(d, "est.csv")]
        if args.tuning:
            cmd += ["--tuning", args.tuning]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"replay failed: {r.stderr}")
        names, rms, peaks = score(d)
        total += np.array(rms)
        print(f"session {i} {side} {height:.2f} m: mean {np.mean(rms):.2f}  "
              + "  ".join(f"{n[:12]} {v:.2f}" for n, v in zip(names, rms))
              + f"  (peak knee {peaks['knee_flexion']:.0f}, hip IR {peaks['hip_internal_rotation']:.1f})")
    total /= args.sessions
    print("mean over sessions: " + "  ".join(f"{n} {v:.2f}" for n, v in zip(names, total))
          + f"  | mean {np.mean(total):.2f}")
    bad = []
    if args.max_mean is not None and np.mean(total) > args.max_mean:
        bad.append(f"mean {np.mean(total):.2f} > {args.max_mean}")
    if args.max_hip_ir is not None and total[6] > args.max_hip_ir:
        bad.append(f"hip IR {total[6]:.2f} > {args.max_hip_ir}")
    if bad:
        sys.exit("independent check failed: " + ", ".join(bad))


if __name__ == "__main__":
    main()
