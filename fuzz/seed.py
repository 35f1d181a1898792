#!/usr/bin/env python3
"""Writes the fuzz seed corpora fuzz/seeds/TARGET/ from the repository's real files:
config/*.toml, config/demo/*.{toml,csv} (first lines of each CSV, recorder-style headers),
and the vendor's 3-Space test vectors (fuzz/seeds/threespace-test-vectors.json, copied from
shared/docs). Run from the repository root: python3 fuzz/seed.py"""
import json, os, glob, shutil

root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
seeds = os.path.join(root, "fuzz", "seeds")

def put(target, name, data):
    d = os.path.join(seeds, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)

for t in ["decoder", "command_parser", "recording_csv", "session_toml", "daemon_config",
          "tuning_toml", "stream_request"]:
    shutil.rmtree(os.path.join(seeds, t), ignore_errors=True)

vectors = json.load(open(os.path.join(seeds, "threespace-test-vectors.json")))
to_host = [bytes.fromhex(v["hex"]) for v in vectors if v["direction"] == "sensor_to_host"]
to_sensor = [bytes.fromhex(v["hex"]) for v in vectors if v["direction"] == "host_to_sensor"]
for v in vectors:
    b = bytes.fromhex(v["hex"])
    if v["direction"] == "host_to_sensor":
        put("command_parser", v["name"], b)
    else:
        # decoder input: [header fields | strict<<7, stream payload length, chunk, expects]
        for hdr, plen in [(0x47, 40), (0x57, 40), (0x00, 40), (0x47, 0), (0xC7, 40)]:
            put("decoder", f"{v['name']}_{hdr:02x}_{plen}", bytes([hdr, plen, 7, 1]) + b * 3)
put("command_parser", "all_commands", b"".join(to_sensor))
put("decoder", "mixed_wired", bytes([0x47, 40, 64, 2]) + b"".join(to_host))
put("decoder", "mixed_wireless", bytes([0x57, 40, 5, 3]) + b"".join(to_host))

for p in sorted(glob.glob(os.path.join(root, "config", "demo", "*.csv"))):
    lines = open(p).read().splitlines(keepends=True)
    name = os.path.basename(p)
    put("recording_csv", name, "".join(lines[:40]))
    if name in ("recording.csv", "calibration.csv"):
        # what the recorder writes: comment header with an embedded session, CRLF, a cut tail
        session = open(os.path.join(root, "config", "demo", "session.toml")).read()
        hdr = "# imupose recording (interfaces.md §2 CSV)\n# started_utc: 2026-12-14T03:21:42Z\n"
        hdr += "# --- session file begin ---\n" + "".join("# " + l + "\n" for l in session.splitlines())
        hdr += "# --- session file end ---\n"
        put("recording_csv", "recorder_" + name, hdr + "".join(lines[1:30]))
        put("recording_csv", "crlf_" + name, "".join(l.rstrip("\n") + "\r\n" for l in lines[:20]))
        put("recording_csv", "cut_" + name, "".join(lines[:20])[:-17])

for p in sorted(glob.glob(os.path.join(root, "config", "demo", "*.toml"))):
    put("session_toml", os.path.basename(p), open(p).read())
for p in sorted(glob.glob(os.path.join(root, "config", "*.toml"))):
    put("daemon_config", os.path.basename(p), open(p).read())

put("tuning_toml", "tuned.toml",
    "# imupose tune\nsigma_jerk = [80.0, 120.0, 60.0]\nsigma_gyro = [0.02, 0.03, 0.02]\n"
    "sigma_acc = [0.5, 0.6, 0.5]\nsigma_yaw = 0.05\n")
put("tuning_toml", "partial.toml", "sigma_yaw = 1e-3\n")
put("tuning_toml", "empty.toml", "")

for i, line in enumerate(['{"rate_hz": 50}\n', '{"rate_hz":200}', ' {"rate_hz": 1e-3} \r\n',
                          '{"rate_hz": -5}\n', '{"rate_hz": "fast"}\n', '{}\n', 'rate 50\n',
                          '{"rate_hz": 66.7, "extra": [1, {"a": null}]}\n']):
    put("stream_request", f"line{i}", line)
