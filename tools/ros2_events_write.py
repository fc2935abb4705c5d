#!/usr/bin/env python3
"""ROS 2 MCAP bags of a seeded event stream, written with mcap-ros2-support (PyPI), for
hmdkit's decoder tests. The payload encodings are built here from their specifications,
independently of hmdkit.

Usage: ros2_events_write.py OUT_DIR
Writes OUT_DIR/<enc>.mcap for enc in mono, libcaer, libcaer_cmp, evt3 (event_camera_msgs/
EventPacket on /events, plus a /other topic hmdkit must ignore), dvs.mcap (dvs_msgs/EventArray)
and OUT_DIR/expected.bin: records (int64 t_us, int16 x, int16 y, uint8 on), little endian.
"""
import os
import sys

import numpy as np
from mcap_ros2.writer import Writer

TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"
PACKET = ("std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\n"
          "string encoding\nbool is_bigendian\nuint8[] events\n" + SEP + HEADER + SEP + TIME)
ARRAY = ("std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
         + SEP + HEADER + SEP + "MSG: dvs_msgs/Event\nuint16 x\nuint16 y\nbuiltin_interfaces/Time ts\nbool polarity\n"
         + SEP + TIME)
STRING = "string data\n"
W, H = 640, 480
T0_US = 1_700_000_000_000_000  # Unix microseconds


def stream():
    rng = np.random.default_rng(11)
    n = 6000
    t = T0_US + np.cumsum(rng.integers(0, 40, n))
    x = rng.integers(0, W, n)
    y = rng.integers(0, H, n)
    on = rng.integers(0, 2, n)
    return [(int(a), int(b), int(c), int(d)) for a, b, c, d in zip(t, x, y, on)]


def word(kind, v):
    return ((kind << 12) | v).to_bytes(2, "little")


def enc_mono(ev, base_ns):
    return b"".join(((p << 63) | (y << 48) | (x << 32) | (t * 1000 - base_ns)).to_bytes(8, "little")
                    for t, x, y, p in ev)


def enc_libcaer(ev, base_ns):
    out = b""
    for t, x, y, p in ev:
        out += ((x << 17) | (y << 2) | (p << 1)).to_bytes(4, "little")
        out += int(t - base_ns // 1000).to_bytes(4, "little", signed=True)
    return out


def enc_cmp(ev, base_ns):
    out, i = b"", 0
    while i < len(ev):
        t, x, y, p = ev[i]
        rel = t - base_ns // 1000
        out += word(0, (rel >> 12) & 0xFFF) + word(1, rel & 0xFFF) + word(2, x)
        # Events at the same time and column with y, y+1, ... as one VECT_8 group.
        j = i + 1
        while j < len(ev) and j - i < 8 and ev[j][0] == t and ev[j][1] == x and ev[j][3] == p \
                and ev[j][2] == y + (j - i):
            j += 1
        if j - i > 1:
            out += word(4, (p << 11) | y) + word(5, (1 << (j - i)) - 1)
        else:
            out += word(3, (p << 11) | y)
        i = j
    return out


class Evt3:
    def __init__(self):
        self.high = None

    def enc(self, ev):
        out = b""
        for t, x, y, p in ev:
            rel = t - T0_US  # the sensor clock starts at 0
            high = (rel >> 12) & 0xFFF
            out += word(0x8, high) + word(0x6, rel & 0xFFF) + word(0x0, y) + word(0x2, (p << 11) | x)
        return out


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    ev = stream()
    # Force a few vector groups: runs of 3 events in one column at one time.
    for k in range(100, 6000, 500):
        t, x, y, p = ev[k]
        y = min(y, H - 4)
        for d in range(3):
            ev[k + d] = (t, x, y + d, p)
    ev.sort(key=lambda e: e[0])
    rec = np.array(ev, dtype=[("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("on", "u1")])
    rec.tofile(os.path.join(out, "expected.bin"))
    packets = [ev[i:i + 700] for i in range(0, len(ev), 700)]
    evt3 = Evt3()
    for enc in ["mono", "libcaer", "libcaer_cmp", "evt3"]:
        with open(os.path.join(out, f"{enc}.mcap"), "wb") as f:
            w = Writer(output=f)
            schema = w.register_msgdef("event_camera_msgs/msg/EventPacket", PACKET)
            other = w.register_msgdef("std_msgs/msg/String", STRING)
            for s, pk in enumerate(packets):
                base_ns = pk[0][0] * 1000
                payload = {"mono": enc_mono, "libcaer": enc_libcaer, "libcaer_cmp": enc_cmp}.get(enc)
                data = payload(pk, base_ns) if payload else evt3.enc(pk)
                stamp = {"sec": base_ns // 10**9, "nanosec": base_ns % 10**9}
                msg = {"header": {"stamp": stamp, "frame_id": "event_camera"}, "height": H, "width": W,
                       "seq": s, "time_base": 0 if enc == "evt3" else base_ns, "encoding": enc,
                       "is_bigendian": False, "events": data}
                w.write_message(topic="/events", schema=schema, message=msg, log_time=base_ns,
                                publish_time=base_ns, sequence=s)
                w.write_message(topic="/other", schema=other, message={"data": "ignore me"},
                                log_time=base_ns, publish_time=base_ns, sequence=s)
            w.finish()
    # evt3 times are the sensor clock from 0: expected_evt3.bin.
    rec3 = rec.copy()
    rec3["t"] -= T0_US
    rec3.tofile(os.path.join(out, "expected_evt3.bin"))
    with open(os.path.join(out, "dvs.mcap"), "wb") as f:
        w = Writer(output=f)
        schema = w.register_msgdef("dvs_msgs/msg/EventArray", ARRAY)
        for s, pk in enumerate(packets):
            events = [{"x": x, "y": y, "ts": {"sec": t // 10**6, "nanosec": (t % 10**6) * 1000},
                       "polarity": bool(p)} for t, x, y, p in pk]
            t = pk[0][0] * 1000
            msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "dvs"},
                   "height": H, "width": W, "events": events}
            w.write_message(topic="/dvs/events", schema=schema, message=msg, log_time=t,
                            publish_time=t, sequence=s)
        w.finish()


if __name__ == "__main__":
    main()
