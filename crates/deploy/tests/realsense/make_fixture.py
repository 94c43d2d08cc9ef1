#!/usr/bin/env python3
"""Record the RealSense test fixtures with librealsense itself (pyrealsense2 >= 2.57).

A software device (rs.software_device) with a depth sensor (Z16) and a colour sensor (RGB8)
streams a synthetic orchard scene with known 3D truth: a plane (the canopy) at PLANE_MM in
front of the depth camera (tilted: Z = PLANE_MM + PLANE_TILT Y) and one orange sphere (the fruit) per frame. librealsense's
recorder (rs.recorder) wraps the device and writes the recording, as the RealSense Viewer
would: rosbag2 SQLite `.db3` since librealsense 2.57.

Writes, next to this script:
- `orchard.db3`: depth + colour, FRAMES frame pairs, compressed as the Viewer records by
  default (`.../image/data/compressedDepth` and `.../compressed`: PNG);
- `orchard_raw.db3`: the same with compression off (`.../image/data`: sensor_msgs/Image);
- `color_only.db3`: the colour stream alone (a recording without depth);
- `orchard_truth.json`: per frame the fruit truth `deploy simulate --camera-truth` reads
  (`frames[i].fruits[j]`: `center_mm` and `radius_mm` in the colour camera frame, `bbox` of
  its visible colour pixels), the intrinsics, depth units, extrinsics, per-frame sphere centres
  (depth and colour camera frames, mm) and each depth frame's median of valid pixels, mm,
  computed here from the very u16 values handed to librealsense, and what librealsense's
  own playback (rs.context().load_device) reads back from `orchard.db3`.

Usage: python3 make_fixture.py   (needs `pip install pyrealsense2`, `libusb-1.0-0`)

The committed fixtures were made with pyrealsense2 2.59.1.11053 (the PyPI wheel, librealsense
2.59.1) on CPython 3.11.7, Debian 12 with libusb-1.0-0 2:1.0.26-1. librealsense 2.59 writes
only `.db3` ("Output file must have .db3 extension" for a `.bag`), so no ROS1 fixture.
"""

import json
import math
import os
import sys

import pyrealsense2 as rs

HERE = os.path.dirname(os.path.abspath(__file__))
W, H = 64, 48
FPS = 30
FRAMES = 3
PLANE_MM = 900.0
# The canopy plane Z = PLANE_MM + PLANE_TILT * Y (mm): tilted, so medians are not round.
PLANE_TILT = 0.25
# 0.1 mm per unit (not the D435's default 1 mm) so that a reader ignoring Depth_Units fails.
DEPTH_UNITS_M = 0.0001
DEPTH_K = dict(fx=100.0, fy=100.0, ppx=32.0, ppy=24.0)
COLOR_K = dict(fx=102.0, fy=101.0, ppx=31.5, ppy=23.5)
# Depth-to-colour extrinsics (librealsense: p_color = R p_depth + t, R column-major, t in m):
# the colour imager 15 mm to the right of the depth imager, as on a D435.
EXTR_T_M = [-0.015, 0.0, 0.0]
# Sphere (fruit) per frame: centre in the depth camera frame, mm, and radius, mm.
# At 0.7-0.8 m, inside the Aubo i5's reach from the default eye-to-hand mount.
SPHERES = [
    ([0.0, 0.0, 700.0], 40.0),
    ([60.0, -30.0, 750.0], 40.0),
    ([-70.0, 40.0, 800.0], 45.0),
]
PLANE_RGB = (40, 110, 40)
FRUIT_RGB = (240, 140, 20)


def intrinsics(k):
    i = rs.intrinsics()
    i.width, i.height = W, H
    i.fx, i.fy, i.ppx, i.ppy = k["fx"], k["fy"], k["ppx"], k["ppy"]
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def hit(origin, d, sphere):
    """Nearest intersection of the ray origin + s d (s > 0) with the sphere or the plane."""
    (c, r) = sphere
    oc = [origin[j] - c[j] for j in range(3)]
    a = sum(x * x for x in d)
    b = 2.0 * sum(oc[j] * d[j] for j in range(3))
    cc = sum(x * x for x in oc) - r * r
    disc = b * b - 4 * a * cc
    if disc >= 0:
        s = (-b - math.sqrt(disc)) / (2 * a)
        if s > 0:
            return [origin[j] + s * d[j] for j in range(3)], True
    s = (PLANE_MM + PLANE_TILT * origin[1] - origin[2]) / (d[2] - PLANE_TILT * d[1])
    return [origin[j] + s * d[j] for j in range(3)], False


def render_depth(sphere):
    """Z16 values: the Z (not the range) of the first surface, in depth units."""
    k = DEPTH_K
    out = []
    for v in range(H):
        for u in range(W):
            d = [(u - k["ppx"]) / k["fx"], (v - k["ppy"]) / k["fy"], 1.0]
            p, _ = hit([0.0, 0.0, 0.0], d, sphere)
            out.append(int(round(p[2] / (DEPTH_UNITS_M * 1000.0))))
    return out


def render_color(sphere):
    """RGB8 from the colour camera (at -t in the depth frame, R = I)."""
    k = COLOR_K
    origin = [-EXTR_T_M[j] * 1000.0 for j in range(3)]
    out = bytearray()
    us, vs = [], []
    for v in range(H):
        for u in range(W):
            d = [(u - k["ppx"]) / k["fx"], (v - k["ppy"]) / k["fy"], 1.0]
            _, fruit = hit(origin, d, sphere)
            out += bytes(FRUIT_RGB if fruit else PLANE_RGB)
            if fruit:
                us.append(u)
                vs.append(v)
    # The fruit's visible box, pixel edges [x1, y1, x2, y2].
    box = [min(us), min(vs), max(us) + 1, max(vs) + 1]
    return bytes(out), box


def median_mm(values):
    valid = sorted(x for x in values if x > 0)
    n = len(valid)
    m = valid[n // 2] if n % 2 else (valid[n // 2 - 1] + valid[n // 2]) / 2.0
    return m * DEPTH_UNITS_M * 1000.0


def record(path, with_depth, compress=True):
    if os.path.exists(path):
        os.remove(path)
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Citrus synthetic D435")
    dev.register_info(rs.camera_info.serial_number, "000000000001")
    depth_sensor = dev.add_sensor("Stereo Module") if with_depth else None
    color_sensor = dev.add_sensor("RGB Camera")
    profiles = {}
    if with_depth:
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = rs.stream.depth, 0, 0
        vs.width, vs.height, vs.fps, vs.bpp = W, H, FPS, 2
        vs.fmt = rs.format.z16
        vs.intrinsics = intrinsics(DEPTH_K)
        profiles["depth"] = depth_sensor.add_video_stream(vs)
        depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
    cs = rs.video_stream()
    cs.type, cs.index, cs.uid = rs.stream.color, 0, 1
    cs.width, cs.height, cs.fps, cs.bpp = W, H, FPS, 3
    cs.fmt = rs.format.rgb8
    cs.intrinsics = intrinsics(COLOR_K)
    profiles["color"] = color_sensor.add_video_stream(cs)
    if with_depth:
        e = rs.extrinsics()
        e.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        e.translation = EXTR_T_M
        profiles["depth"].register_extrinsics_to(profiles["color"], e)

    rec = rs.recorder(path, dev, compress)
    # Frames reach the file through the recorder's sensors (they wrap the software ones).
    rec_sensors = rec.query_sensors()
    frames_seen = []
    for s in rec_sensors:
        s.open(s.get_stream_profiles()[0])
        s.start(lambda f: frames_seen.append(f.get_frame_number()))

    truth = {"frames": []}
    for i in range(FRAMES):
        sphere = SPHERES[i % len(SPHERES)]
        ts = 1000.0 + i * 1000.0 / FPS
        if with_depth:
            depth = render_depth(sphere)
            f = rs.software_video_frame()
            f.pixels = bytes(b for x in depth for b in x.to_bytes(2, "little"))
            f.bpp, f.stride = 2, 2 * W
            f.timestamp, f.domain, f.frame_number = ts, rs.timestamp_domain.hardware_clock, i + 1
            f.profile = profiles["depth"].as_video_stream_profile()
            depth_sensor.on_video_frame(f)
        f = rs.software_video_frame()
        f.pixels, box = render_color(sphere)
        f.bpp, f.stride = 3, 3 * W
        f.timestamp, f.domain, f.frame_number = ts, rs.timestamp_domain.hardware_clock, i + 1
        f.profile = profiles["color"].as_video_stream_profile()
        color_sensor.on_video_frame(f)
        c, r = sphere
        c_color = [c[j] + EXTR_T_M[j] * 1000.0 for j in range(3)]
        entry = {"timestamp_ms": ts, "sphere_depth_mm": c, "sphere_color_mm": c_color,
                 "radius_mm": r,
                 # What `deploy simulate --camera-truth` reads: colour camera frame.
                 "fruits": [{"center_mm": c_color, "radius_mm": r, "bbox": box}]}
        if with_depth:
            entry["depth_median_mm"] = median_mm(depth)
        truth["frames"].append(entry)

    for s in rec_sensors:
        s.stop()
        s.close()
    del rec  # closes the file
    return truth, len(frames_seen)


def read_back(path):
    """What librealsense's playback device reports for the recording."""
    dev = rs.context().load_device(path)
    ps = [p for s in dev.query_sensors() for p in s.get_stream_profiles()]
    d = [p for p in ps if p.stream_type() == rs.stream.depth][0]
    c = [p for p in ps if p.stream_type() == rs.stream.color][0]
    e = d.get_extrinsics_to(c)
    ki = lambda p: (lambda i: [i.width, i.height, i.fx, i.fy, i.ppx, i.ppy])(
        p.as_video_stream_profile().get_intrinsics())
    return {"depth_intrinsics": ki(d), "color_intrinsics": ki(c),
            "depth_scale": dev.first_depth_sensor().get_depth_scale(),
            "depth_to_color_rotation": list(e.rotation),
            "depth_to_color_translation_m": list(e.translation)}


def main():
    truth, seen = record(os.path.join(HERE, "orchard.db3"), True)
    _, seen_r = record(os.path.join(HERE, "orchard_raw.db3"), True, False)
    _, seen_c = record(os.path.join(HERE, "color_only.db3"), False)
    truth.update({
        "librealsense": rs.__version__,
        "width": W, "height": H, "depth_units_m": DEPTH_UNITS_M, "plane_mm": PLANE_MM, "plane_tilt": PLANE_TILT,
        "depth_intrinsics": DEPTH_K, "color_intrinsics": COLOR_K,
        "depth_to_color_translation_m": EXTR_T_M,
        "frames_delivered": seen, "raw_frames_delivered": seen_r,
        "playback": read_back(os.path.join(HERE, "orchard.db3")), "color_only_frames_delivered": seen_c,
    })
    with open(os.path.join(HERE, "orchard_truth.json"), "w") as fh:
        json.dump(truth, fh, indent=1)
        fh.write("\n")
    print(json.dumps({"orchard_frames_delivered": seen, "color_only": seen_c}))


if __name__ == "__main__":
    sys.exit(main())
