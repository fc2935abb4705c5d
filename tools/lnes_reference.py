#!/usr/bin/env python3
"""LNES frames from the formula of eventego3d-facts.md section 4, written independently of
hmdkit, for its LNES test.

Usage: lnes_reference.py EVENTS.bin SENSOR_W SENSOR_H WINDOW_US OUT.npy
EVENTS.bin: records of (int64 t_us, int16 x, int16 y, uint8 on), little endian, time-ordered.
OUT.npy: float32 (windows, 2, 192, 256): non-overlapping windows [t0 + kT, t0 + (k+1)T) from the
first event, value 1 - (t_newest_in_window - t) / T, channel = polarity, newest write wins.
"""
import sys

import numpy as np


def main():
    path, sw, sh, T, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    rec = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("on", "u1")])
    ev = np.fromfile(path, dtype=rec)
    t0 = int(ev["t"][0])
    k = (ev["t"] - t0) // T
    n = int(k.max()) + 1
    frames = np.zeros((n, 2, 192, 256), dtype=np.float32)
    for i in range(n):
        sel = np.nonzero(k == i)[0]
        if len(sel) == 0:
            continue
        newest = int(ev["t"][sel].max())
        for j in sel:  # in time order: the newest write wins
            x, y = int(ev["x"][j]), int(ev["y"][j])
            if not (0 <= x < sw and 0 <= y < sh):
                continue
            frames[i, int(ev["on"][j]), (y * 192) // sh, (x * 256) // sw] = 1.0 - (newest - int(ev["t"][j])) / T
    np.save(out, frames)


if __name__ == "__main__":
    main()
