#!/usr/bin/env python3
"""Writes tests/data/nuscenes-frames/: a tiny fabricated nuScenes dataset (official layout) for the frame
builder (src/nuscenes/frames.rs) — plain python, no dependencies, deterministic.

One scene `scene-0103` (a mini_val scene name) of two samples. Sample 0 has no earlier LIDAR_TOP reading
(the original pads its sweeps with the key sweep); sample 1's LIDAR_TOP `prev` chain is two non-key sweeps
and then sample 0's key reading. Every reading has its own ego pose (rotations about all axes, so a wrong
composition shows), the LiDAR and cameras their own calibrations. Points (x y z intensity ring) include
some inside the 1 m square the original's `_remove_close` drops, and some with only |x| or |y| < 1 (kept).
Images: flat-coloured 320x120 RGB PNGs (the tiny config's `camera.src_size_hw`), all six cameras, listed in
sample_data in an order unlike the config's. It is a separate folder from nuscenes-fake/ so the metric
fixture's devkit numbers stay untouched.
"""
import json
import math
import os
import struct
import zlib

OUT = os.path.join(os.path.dirname(__file__), "..", "..", "tests", "data", "nuscenes-frames")
VERSION = "v1.0-mini"
CAMS = ["CAM_BACK", "CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
W, H = 320, 120


def quat(yaw, pitch=0.0, roll=0.0):
    """w, x, y, z of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def png(path, rgb):
    raw = b"".join(b"\x00" + bytes(rgb) * W for _ in range(H))

    def chunk(kind, data):
        c = struct.pack(">I", len(data)) + kind + data
        return c + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
    data += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(data)


def pcd(path, rows):
    with open(path, "wb") as f:
        for r in rows:
            f.write(struct.pack("<5f", *r))


def main():
    tables = {k: [] for k in [
        "sample", "sample_data", "sample_annotation", "ego_pose", "calibrated_sensor", "sensor", "scene",
        "category", "attribute", "instance", "log"]}
    for d in ["samples/LIDAR_TOP", "sweeps/LIDAR_TOP"] + [f"samples/{c}" for c in CAMS]:
        os.makedirs(os.path.join(OUT, d), exist_ok=True)
    os.makedirs(os.path.join(OUT, VERSION), exist_ok=True)

    tables["log"].append({"token": "log0", "logfile": "fake", "vehicle": "fake", "date_captured": "2018-01-01",
                          "location": "singapore-onenorth"})
    tables["scene"].append({"token": "scene0", "name": "scene-0103", "description": "frames fixture",
                            "log_token": "log0", "nbr_samples": 2, "first_sample_token": "s0",
                            "last_sample_token": "s1"})
    t0 = 1533151603000000
    tables["sample"] += [
        {"token": "s0", "timestamp": t0, "scene_token": "scene0", "prev": "", "next": "s1"},
        {"token": "s1", "timestamp": t0 + 500000, "scene_token": "scene0", "prev": "s0", "next": ""},
    ]
    sensors = ["LIDAR_TOP"] + CAMS
    for i, ch in enumerate(sensors):
        tables["sensor"].append({"token": f"sensor-{ch}", "channel": ch,
                                 "modality": "lidar" if ch.startswith("LIDAR") else "camera"})
        if ch == "LIDAR_TOP":
            cs = {"translation": [0.94, 0.01, 1.84], "rotation": quat(-1.5707, 0.01, -0.02), "camera_intrinsic": []}
        else:
            yaw = {"CAM_FRONT": 0.0, "CAM_FRONT_LEFT": 0.9, "CAM_FRONT_RIGHT": -0.9, "CAM_BACK": math.pi,
                   "CAM_BACK_LEFT": 1.9, "CAM_BACK_RIGHT": -1.9}[ch]
            # camera looking along the yaw direction: z forward, x right, y down.
            q_look = quat(yaw - math.pi / 2, 0.0, -math.pi / 2)
            cs = {"translation": [1.5 * math.cos(yaw), 0.5 * math.sin(yaw), 1.5 + 0.01 * i], "rotation": q_look,
                  "camera_intrinsic": [[250.0 + i, 0.0, 160.0], [0.0, 251.0 + i, 60.0 + i], [0.0, 0.0, 1.0]]}
        tables["calibrated_sensor"].append({"token": f"cs-{ch}", "sensor_token": f"sensor-{ch}", **cs})

    def pose(token, ts, k):
        tables["ego_pose"].append({"token": token, "timestamp": ts,
                                   "translation": [600.0 + 3.1 * k, 1600.0 - 1.7 * k, 0.2 + 0.01 * k],
                                   "rotation": quat(0.3 + 0.05 * k, 0.01 * k, -0.015 * k)})

    # LIDAR_TOP readings, oldest first: key of s0, two sweeps, key of s1.
    lidar = [("lidar-s0", "s0", True, t0 - 2000, "samples"),
             ("lidar-sw1", "s1", False, t0 + 148000, "sweeps"),
             ("lidar-sw2", "s1", False, t0 + 301000, "sweeps"),
             ("lidar-s1", "s1", True, t0 + 499000, "samples")]
    k = 0
    for j, (token, sample, key, ts, folder) in enumerate(lidar):
        pose(f"ep-{token}", ts, k)
        k += 1
        name = f"{folder}/LIDAR_TOP/fake__LIDAR_TOP__{ts}.pcd.bin"
        # Far points, one inside the 1 m square, one with only |x| < 1, one with only |y| < 1.
        rows = [[5.0 + j, -3.0 + 0.5 * j, -1.0, 10.0 + j, 7.0], [-12.5, 8.25, 0.5, 3.0, 20.0],
                [0.3, -0.6, -1.2, 1.0, 2.0], [0.5, 4.0, -1.5, 2.0, 3.0], [-7.0, 0.2, -1.5, 4.0, 5.0]]
        pcd(os.path.join(OUT, name), rows)
        tables["sample_data"].append({
            "token": token, "sample_token": sample, "ego_pose_token": f"ep-{token}",
            "calibrated_sensor_token": "cs-LIDAR_TOP", "timestamp": ts, "fileformat": "pcd", "is_key_frame": key,
            "height": 0, "width": 0, "filename": name,
            "prev": lidar[j - 1][0] if j > 0 else "", "next": lidar[j + 1][0] if j + 1 < len(lidar) else ""})
    for s, (sample, ts0) in enumerate([("s0", t0), ("s1", t0 + 500000)]):
        for i, ch in enumerate(CAMS):
            ts = ts0 + 10000 * (i - 2)
            token = f"{ch.lower()}-{sample}"
            pose(f"ep-{token}", ts, k)
            k += 1
            name = f"samples/{ch}/fake__{ch}__{ts}.png"
            png(os.path.join(OUT, name), [40 * i + 10, 100 + 50 * s, 200 - 30 * i])
            tables["sample_data"].append({
                "token": token, "sample_token": sample, "ego_pose_token": f"ep-{token}",
                "calibrated_sensor_token": f"cs-{ch}", "timestamp": ts, "fileformat": "png", "is_key_frame": True,
                "height": H, "width": W, "filename": name,
                "prev": f"{ch.lower()}-s0" if s == 1 else "", "next": f"{ch.lower()}-s1" if s == 0 else ""})
    for name, rows in tables.items():
        with open(os.path.join(OUT, VERSION, f"{name}.json"), "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
