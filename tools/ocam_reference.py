#!/usr/bin/env python3
"""Independent reference for OCamCalib's calib_results.txt, written from the toolbox's
published C functions (cam2world / world2cam), in pure Python, for cross-checking hmdkit.

Usage: ocam_reference.py calib_results.txt < queries
Each query line is either "c2w ROW COL" (pixel, 0-based, OCamCalib order) or
"w2c X Y Z" (a point in OCamCalib's frame: x along rows, y along columns, scene at -z).
Prints one result line per query: the unit ray "x y z", or the pixel "row col".
"""
import math
import sys


def read_model(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                rows.append([float(t) for t in line.split()])
    ss = rows[0][1:1 + int(rows[0][0])]
    invpol = rows[1][1:1 + int(rows[1][0])]
    xc, yc = rows[2]
    c, d, e = rows[3]
    return ss, invpol, xc, yc, c, d, e


def cam2world(m, row, col):
    ss, _, xc, yc, c, d, e = m
    inv_det = 1.0 / (c - d * e)
    xp = inv_det * ((row - xc) - d * (col - yc))
    yp = inv_det * (-e * (row - xc) + c * (col - yc))
    r = math.hypot(xp, yp)
    zp = sum(a * r ** i for i, a in enumerate(ss))
    n = math.sqrt(xp * xp + yp * yp + zp * zp)
    return xp / n, yp / n, zp / n


def world2cam(m, x, y, z):
    _, invpol, xc, yc, c, d, e = m
    norm = math.hypot(x, y)
    if norm == 0:
        return xc, yc
    theta = math.atan(z / norm)
    rho = sum(a * theta ** i for i, a in enumerate(invpol))
    u, v = x / norm * rho, y / norm * rho
    return u * c + v * d + xc, u * e + v + yc


def main():
    m = read_model(sys.argv[1])
    for line in sys.stdin:
        t = line.split()
        if not t:
            continue
        if t[0] == "c2w":
            print("%.12f %.12f %.12f" % cam2world(m, float(t[1]), float(t[2])))
        elif t[0] == "w2c":
            print("%.9f %.9f" % world2cam(m, float(t[1]), float(t[2]), float(t[3])))


if __name__ == "__main__":
    main()
