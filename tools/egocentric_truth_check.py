#!/usr/bin/env python3
"""Independent recomputation of the ground truth of a sequence `hmdkit synth egocentric`
wrote, from the files it wrote: the SMPL parameters (hmdkit/smpl/*.json, EasyMocap layout),
the body model (hmdkit/model.npz), the headset trajectory (hmdkit/trajectory.csv, M_WE) and
the authors' intrinsics JSON the sequence was rendered with.

Usage: egocentric_truth_check.py SEQUENCE_DIR INTRINSICS.json OUT.json

Joints: tools/smpl_reference.py's numpy forward pass, EasyMocap's x = R(Rh) x + Th, the
SMPL-24 -> 16 joint choice of the facts file, then M_WE. Pixels: the authors' convention
(their loader's 180 deg rotation about x, their affine and centre, v = H - v) with the
Scaramuzza forward polynomial solved exactly for each ray (Newton from their inverse
polynomial), so no approximation of theirs enters. Writes the largest differences to the
stored ego_j3d (m) and ego_j2d (px), and how much the head joint moves in the camera frame
(the camera is rigid with the head: it must not).
"""
import csv
import glob
import json
import os
import pickle
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from smpl_reference import forward_numpy, rodrigues  # noqa: E402

# SMPL joint of each of the 16 joints: head, neck, right shoulder, elbow, wrist, left
# shoulder, elbow, wrist, right hip, knee, ankle, foot, left hip, knee, ankle, foot.
SMPL_OF_16 = [15, 12, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, 1, 4, 7, 10]


def exact_pixel(p, o):
    """Pixel of an authors'-frame direction p (x, y, z forward) with the forward polynomial."""
    x, y, z = p
    norm = np.hypot(x, y)
    theta = np.arctan(z / norm)
    rho = sum(a * theta**k for k, a in enumerate(o["invpol"]))
    pol = np.asarray(o["pol"], dtype=np.float64)
    dpol = np.array([k * a for k, a in enumerate(pol)][1:])
    # The ray (x, y, -pol(rho)) or (x, y, pol(rho)) up to scale: take the sign that fits.
    f = lambda r, s: s * np.polyval(pol[::-1], r) - (z / norm) * r  # noqa: E731
    s = min((1.0, -1.0), key=lambda s: abs(f(rho, s)))
    for _ in range(50):
        g = f(rho, s)
        dg = s * np.polyval(dpol[::-1], rho) - z / norm
        step = g / dg
        rho -= step
        if abs(step) < 1e-13:
            break
    u = x / norm * rho * o["c"] + y / norm * rho * o["d"] + o["xc"]
    v = x / norm * rho * o["e"] + y / norm * rho + o["yc"]
    return np.array([u, o["height"] - v])


def main():
    seq, intrinsics, out = sys.argv[1:4]
    o = json.load(open(intrinsics))
    src = os.path.join(seq, "hmdkit")
    model = dict(np.load(os.path.join(src, "model.npz")))
    with open(os.path.join(src, "trajectory.csv")) as f:
        rows = list(csv.DictReader(f))
    frames = pickle.load(open(os.path.join(seq, "synced_local_pose_gt.pickle"), "rb"))
    files = sorted(glob.glob(os.path.join(src, "smpl", "*.json")))
    assert len(files) == len(frames) == len(rows), (len(files), len(frames), len(rows))
    worst3 = worst2 = 0.0
    compared2 = 0
    heads = []
    for k, (fn, row, stored) in enumerate(zip(files, rows, frames)):
        person = json.load(open(fn))[0]
        pose = np.asarray(person["poses"][0], dtype=np.float64).reshape(24, 3)
        betas = np.asarray(person["shapes"][0], dtype=np.float64)
        rh = np.asarray(person["Rh"][0], dtype=np.float64)
        th = np.asarray(person["Th"][0], dtype=np.float64)
        _, joints = forward_numpy(model, pose, betas)
        world = joints @ rodrigues(rh).T + th
        m_we = np.array([[float(row[f"M_WE_{r}{c}"]) for c in range(4)] for r in range(4)])
        cam = world @ m_we[:3, :3].T + m_we[:3, 3]
        j16 = cam[SMPL_OF_16]
        heads.append(j16[0])
        j3d = np.asarray(stored["ego_j3d"], dtype=np.float64)
        worst3 = max(worst3, float(np.abs(j3d - j16).max()))
        j2d = np.asarray(stored["ego_j2d"], dtype=np.float64)
        for j in range(16):
            if not np.all(np.isfinite(j2d[j])):
                continue
            q = j16[j]
            got = exact_pixel(np.array([q[0], -q[1], q[2]]), o)
            worst2 = max(worst2, float(np.linalg.norm(got - j2d[j])))
            compared2 += 1
    heads = np.asarray(heads)
    res = {
        "frames": len(frames),
        "max_j3d_diff_m": worst3,
        "max_j2d_diff_px": worst2,
        "j2d_compared": compared2,
        "head_motion_in_camera_m": float(np.abs(heads - heads[0]).max()),
    }
    json.dump(res, open(out, "w"))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
