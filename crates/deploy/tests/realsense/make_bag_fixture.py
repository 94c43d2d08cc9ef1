#!/usr/bin/env python3
"""Writes orchard.bag and color_only.bag: the recordings of orchard_raw.db3 (written by
pyrealsense2 2.59.1, make_fixture.py) in the ROS1 bag v2.0 layout of older RealSense
Viewers (librealsense's src/media/ros/ros_file_format.h, file version 3), so that the
.bag reader is checked against the very frames, intrinsics, depth units and extrinsics
the .db3 reader reads.

    pip install rosbags==0.11.9
    python3 make_bag_fixture.py   # in crates/deploy/tests/realsense

What librealsense's ROS1 writer (ros_writer.cpp) puts where, and what this writes:
- `<stream>/image/data`: sensor_msgs/Image, header.seq = frame number, header.stamp =
  the frame timestamp (ms) as ROS time;
- `<stream>/image/metadata`: one diagnostic_msgs/KeyValue per metadata field;
- `<stream>/info/camera_info`: sensor_msgs/CameraInfo (K = fx 0 cx / 0 fy cy / 0 0 1);
- `<sensor>/option/Depth Units/value`: std_msgs/Float32 (the option's display name);
- `<stream>/tf/<reference id>`: geometry_msgs/Transform, the rotation as librealsense's
  `rot2quat` turns a column-major rs2_extrinsics rotation into a quaternion.
orchard.bag and color_only.bag have uncompressed chunks (rosbags' default);
orchard_lz4.bag has LZ4 chunks, as librealsense's recorder writes with compression on.
"""

import math
import sqlite3
from pathlib import Path

from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

HERE = Path(__file__).resolve().parent
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)


def ros1(name):
    return ROS1.types[name]


def db3_messages(path):
    """(topic, type, timestamp ns, CDR bytes) in bag order."""
    c = sqlite3.connect(path)
    rows = c.execute(
        "SELECT t.name, t.type, m.timestamp, m.data FROM messages m "
        "JOIN topics t ON t.id = m.topic_id ORDER BY m.timestamp, m.id"
    ).fetchall()
    c.close()
    return rows


def fields(text):
    return dict(kv.split("=", 1) for kv in text.split(";") if "=" in kv)


def rot2quat(r):
    """librealsense's rot2quat (ros_file_format.h), column-major r[9], as it computes it."""
    m = [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]]  # m[col][row]
    tr = [
        m[0][0] + m[1][1] + m[2][2],
        m[0][0] - m[1][1] - m[2][2],
        -m[0][0] + m[1][1] - m[2][2],
        -m[0][0] - m[1][1] + m[2][2],
    ]
    if tr[0] >= tr[1] and tr[0] >= tr[2] and tr[0] >= tr[3]:
        s = 2 * math.sqrt(tr[0] + 1)
        w, x, y, z = s / 4, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif tr[1] >= tr[2] and tr[1] >= tr[3]:
        s = 2 * math.sqrt(tr[1] + 1)
        w, x, y, z = (m[2][1] - m[1][2]) / s, s / 4, (m[1][0] + m[0][1]) / s, (m[2][0] + m[0][2]) / s
    elif tr[2] >= tr[3]:
        s = 2 * math.sqrt(tr[2] + 1)
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[1][0] + m[0][1]) / s, s / 4, (m[1][2] + m[2][1]) / s
    else:
        s = 2 * math.sqrt(tr[3] + 1)
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, s / 4
    return x, y, z, -w


def header(seq, stamp_ns, frame_id=""):
    return ros1("std_msgs/msg/Header")(
        seq=seq,
        stamp=ros1("builtin_interfaces/msg/Time")(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame_id,
    )


def convert(rows, with_depth):
    """ROS1 (topic, type, time ns, message) from the .db3's rows."""
    out = []
    frame_numbers = {}  # (stream base, bag time) -> frame number, from the metadata text
    for topic, typ, ts, data in rows:
        if typ == "std_msgs/msg/String" and topic.endswith("/image/metadata"):
            text = ROS2.deserialize_cdr(data, typ).data
            f = fields(text)
            # ROS1 carries the frame number and device timestamp in the image header.
            ns = round(float(f["timestamp"]) * 1e6)
            frame_numbers[(topic.rsplit("/image/", 1)[0], ts)] = (int(f["Frame number"]), ns)
    for topic, typ, ts, data in rows:
        if not with_depth and "/Depth_" in topic:
            continue
        msg = ROS2.deserialize_cdr(data, typ)
        base = topic.rsplit("/image/", 1)[0]
        if topic == "/file_version":
            out.append((topic, "std_msgs/msg/UInt32", ts, ros1("std_msgs/msg/UInt32")(data=msg.data)))
        elif topic.endswith("/image/data"):
            m = ros1("sensor_msgs/msg/Image")(
                header=header(*frame_numbers[(base, ts)], msg.header.frame_id),
                height=msg.height, width=msg.width, encoding=msg.encoding,
                is_bigendian=msg.is_bigendian, step=msg.step, data=msg.data,
            )
            out.append((topic, "sensor_msgs/msg/Image", ts, m))
        elif topic.endswith("/image/metadata"):
            for k, v in fields(msg.data).items():
                kv = ros1("diagnostic_msgs/msg/KeyValue")(key=k, value=v)
                out.append((topic, "diagnostic_msgs/msg/KeyValue", ts, kv))
        elif topic.endswith("/image/camera_info"):
            seq, ns = frame_numbers.get((base, ts), (0, 0))
            m = ros1("sensor_msgs/msg/CameraInfo")(
                header=header(seq, ns, msg.header.frame_id),
                height=msg.height, width=msg.width, distortion_model=msg.distortion_model,
                D=msg.d, K=msg.k, R=msg.r, P=msg.p, binning_x=msg.binning_x,
                binning_y=msg.binning_y, roi=ros1("sensor_msgs/msg/RegionOfInterest")(
                    x_offset=msg.roi.x_offset, y_offset=msg.roi.y_offset, height=msg.roi.height,
                    width=msg.roi.width, do_rectify=msg.roi.do_rectify),
            )
            # ROS1 librealsense writes the stream's camera_info once, under info/.
            info = base + "/info/camera_info"
            if not any(o[0] == info for o in out):
                out.append((info, "sensor_msgs/msg/CameraInfo", ts, m))
        elif "/option/" in topic and topic.endswith("/value"):
            name = topic.split("/option/")[1][: -len("/value")].replace("_", " ")
            t = topic.split("/option/")[0] + f"/option/{name}/value"
            out.append((t, "std_msgs/msg/Float32", ts, ros1("std_msgs/msg/Float32")(data=float(msg.data))))
        elif "/tf/" in topic:
            f = fields(msg.data)
            r = [float(x) for x in f["rotation"].split(",")]
            t = [float(x) for x in f["translation"].split(",")]
            x, y, z, w = rot2quat(r)
            tf = ros1("geometry_msgs/msg/Transform")(
                translation=ros1("geometry_msgs/msg/Vector3")(x=t[0], y=t[1], z=t[2]),
                rotation=ros1("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w),
            )
            ref = topic.rsplit("/tf/", 1)[1].removeprefix("ref_")
            out.append((topic.rsplit("/tf/", 1)[0] + f"/tf/{ref}", "geometry_msgs/msg/Transform", ts, tf))
        elif typ == "std_msgs/msg/String" and topic.endswith("/description"):
            name = topic.split("/option/")[1][: -len("/description")].replace("_", " ")
            t = topic.split("/option/")[0] + f"/option/{name}/description"
            out.append((t, "std_msgs/msg/String", ts, ros1("std_msgs/msg/String")(data=msg.data)))
        elif typ == "std_msgs/msg/String" and topic.endswith("/info"):
            # Device/sensor info: KeyValue pairs in the ROS1 format.
            for k, v in fields(msg.data).items():
                kv = ros1("diagnostic_msgs/msg/KeyValue")(key=k, value=v)
                out.append((topic, "diagnostic_msgs/msg/KeyValue", ts, kv))
    return out


def write(path, msgs, lz4=False):
    path.unlink(missing_ok=True)
    w = Writer(path)
    if lz4:
        # As librealsense's recorder with compression on (its default): LZ4 chunks; small
        # chunks so that messages span several of them.
        w.set_compression(Writer.CompressionFormat.LZ4)
        w.chunk_threshold = 16 * 1024
    with w:
        conns = {}
        for topic, typ, ts, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ROS1)
            w.write(conns[topic], ts, ROS1.serialize_ros1(m, typ))
    print(path.name, path.stat().st_size, "bytes")


def main():
    rows = db3_messages(HERE / "orchard_raw.db3")
    write(HERE / "orchard.bag", convert(rows, with_depth=True))
    write(HERE / "color_only.bag", convert(rows, with_depth=False))
    write(HERE / "orchard_lz4.bag", convert(rows, with_depth=True), lz4=True)


if __name__ == "__main__":
    main()
