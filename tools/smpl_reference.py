#!/usr/bin/env python3
"""Independent SMPL forward pass (numpy), to cross-check hmdkit's Rust LBS.

Usage: smpl_reference.py MODEL.npz CASES.json OUT.json [--smplx]

CASES.json: [{"pose": [[wx, wy, wz] x 24], "betas": [b0, ...]}, ...]
OUT.json:   [{"vertices": [[x, y, z] x V], "joints": [[x, y, z] x 24]}, ...]

Follows the published SMPL equations (Loper et al. 2015): shape blend shapes, joint
regression, pose blend shapes from (R - I) of joints 1..23, forward kinematics, linear blend
skinning. With --smplx the `smplx` package's own `lbs` function is used instead (needs torch).
"""
import json
import sys

import numpy as np


def rodrigues(w):
    theta = np.linalg.norm(w)
    if theta < 1e-12:
        k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.eye(3) + k
    a = w / theta
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * (k @ k)


def forward_numpy(m, pose, betas):
    vt = m["v_template"].astype(np.float64)
    sd = m["shapedirs"].astype(np.float64)
    nb = min(len(betas), sd.shape[2])
    v_shaped = vt + np.einsum("vcb,b->vc", sd[:, :, :nb], np.asarray(betas[:nb], dtype=np.float64))
    jr = np.asarray(m["J_regressor"], dtype=np.float64)
    joints = jr @ v_shaped
    rots = np.stack([rodrigues(np.asarray(p, dtype=np.float64)) for p in pose])
    feat = (rots[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + np.einsum("vcp,p->vc", m["posedirs"].astype(np.float64), feat)
    parents = m["kintree_table"][0].astype(np.int64)
    n = len(parents)
    g = np.zeros((n, 4, 4))
    for k in range(n):
        local = np.eye(4)
        local[:3, :3] = rots[k]
        local[:3, 3] = joints[k] if k == 0 else joints[k] - joints[parents[k]]
        g[k] = local if k == 0 else g[parents[k]] @ local
    a = g.copy()
    for k in range(n):
        a[k, :3, 3] = g[k, :3, 3] - g[k, :3, :3] @ joints[k]
    t = np.einsum("vk,kij->vij", m["weights"].astype(np.float64), a)
    vh = np.concatenate([v_posed, np.ones((len(v_posed), 1))], axis=1)
    verts = np.einsum("vij,vj->vi", t, vh)[:, :3]
    return verts, g[:, :3, 3]


def forward_smplx(m, pose, betas):
    import torch
    from smplx.lbs import lbs

    nb = min(len(betas), m["shapedirs"].shape[2])
    dt = torch.float64
    posedirs = torch.tensor(m["posedirs"], dtype=dt).reshape(-1, 207).T
    verts, joints = lbs(
        torch.tensor([betas[:nb]], dtype=dt),
        torch.tensor(np.asarray(pose).reshape(1, -1), dtype=dt),
        torch.tensor(m["v_template"], dtype=dt)[None],
        torch.tensor(m["shapedirs"][:, :, :nb], dtype=dt),
        posedirs,
        torch.tensor(m["J_regressor"], dtype=dt),
        torch.tensor(m["kintree_table"][0].astype(np.int64)),
        torch.tensor(m["weights"], dtype=dt),
    )
    return verts[0].numpy(), joints[0].numpy()


def main():
    model, cases, out = sys.argv[1:4]
    use_smplx = "--smplx" in sys.argv[4:]
    m = dict(np.load(model))
    if m["kintree_table"][0][0] < 0:
        m["kintree_table"] = m["kintree_table"].copy()
        m["kintree_table"][0][0] = -1
    f = forward_smplx if use_smplx else forward_numpy
    res = []
    for c in json.load(open(cases)):
        v, j = f(m, c["pose"], c["betas"])
        res.append({"vertices": v.tolist(), "joints": j.tolist()})
    json.dump(res, open(out, "w"))


if __name__ == "__main__":
    main()
