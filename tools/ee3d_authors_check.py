#!/usr/bin/env python3
"""Re-statement of what the EventEgo3D++ training code does with an EE3D sequence, written
from the behaviour of their code (github Chris10M/EventEgo3D_plus_plus: the real-data loader,
its 180 deg rotation about x, `camera_to_j2d_batch`, ocam_python's `world2cam`), not copied
from it. It checks that what `hmdkit gt ee3d` writes is self-consistent under their code.

Usage: ee3d_authors_check.py SEQUENCE_DIR INTRINSICS.json OUT.json

For each frame and joint with a stored ego_j2d: the loader's rotation of ego_j3d (x right,
y down, z forward -> x right, y up, z backward), then their projection: z negated, the
inverse polynomial `invpol` of theta = atan(z / |xy|), the affine (c, d, e) and the JSON
centre used as given, then v = H - v. Writes the per-joint distance to the stored ego_j2d and
the joint's angle off the optical axis, and, with events.h5, how each event's frame_index
fares in their `pose_list[index]` lookup (Python indexing: -1 is the last element).
"""
import json
import os
import pickle
import sys

import numpy as np


def rotate_x_180(p):
    r = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    return p @ r.T


def authors_projection(j3d_training, o):
    """Pixels of training-frame joints (N x 3) as their camera_to_j2d_batch computes them."""
    p = j3d_training.copy()
    p[:, 2] *= -1.0
    norm = np.linalg.norm(p[:, :2], axis=1)
    theta = np.arctan(p[:, 2] / norm)
    rho = np.zeros_like(theta)
    for k, a in enumerate(o["invpol"]):
        rho += a * theta**k
    x = p[:, 0] / norm * rho
    y = p[:, 1] / norm * rho
    u = x * o["c"] + y * o["d"] + o["xc"]
    v = x * o["e"] + y + o["yc"]
    return np.stack([u, o["height"] - v], axis=1)


def main():
    seq, intrinsics, out = sys.argv[1:4]
    o = json.load(open(intrinsics))
    frames = pickle.load(open(os.path.join(seq, "synced_local_pose_gt.pickle"), "rb"))
    joints = []
    for k, f in enumerate(frames):
        j3d = np.asarray(f["ego_j3d"], dtype=np.float64)
        stored = np.asarray(f["ego_j2d"], dtype=np.float64)
        training = rotate_x_180(j3d)  # what their loader hands the training loop
        got = authors_projection(training, o)
        for j in range(16):
            if not np.all(np.isfinite(stored[j])) or not np.all(np.isfinite(j3d[j])):
                continue
            off_axis = np.degrees(np.arctan2(np.linalg.norm(j3d[j, :2]), j3d[j, 2]))
            joints.append({"frame": k, "joint": j, "off_axis_deg": float(off_axis),
                           "diff_px": float(np.linalg.norm(got[j] - stored[j])),
                           "du": float(got[j, 0] - stored[j, 0]),
                           "dv": float(got[j, 1] - stored[j, 1])})
    res = {"joints": joints}
    h5 = os.path.join(seq, "events.h5")
    if os.path.exists(h5):
        import h5py
        with h5py.File(h5, "r") as f:
            fi = np.asarray(f["event"])[:, 4]
        annotated = not_annotated = 0
        for index in fi.tolist():
            try:
                frames[int(index)]  # their lookup, Python indexing
                annotated += 1
            except IndexError:
                not_annotated += 1
        res["events"] = {"annotated": annotated, "not_annotated": not_annotated,
                         "negative_index": int((fi < 0).sum())}
    json.dump(res, open(out, "w"))


if __name__ == "__main__":
    main()
