#!/usr/bin/env python3
"""A reader of the authors' EE3D dataset layout, written from the layout description in
shared/reference/eventego3d-facts.md section 7 (not from their code), to check that what
`hmdkit gt ee3d` writes is what their loaders read.

Usage: ee3d_reader.py ROOT OUT.json
Writes {split: [sequence names]} and, per sequence, its meta, frame start, marker matrix and
per frame: ego_j3d, ego_j2d, global_to_board_space, valid joints (in key order) and the number
of mask pixels > 127; with events.h5 (read with h5py), its event count, ON count, first time and
events per frame_index.
"""
import json
import os
import pickle
import sys

import numpy as np
from PIL import Image


def nan_to_none(a):
    return [[None if np.isnan(x) else float(x) for x in row] for row in np.asarray(a)]


def main():
    root, out = sys.argv[1:3]
    res = {"splits": {}, "sequences": {}}
    for split in ["train", "val", "test"]:
        p = os.path.join(root, split + ".txt")
        names = [l.strip() for l in open(p)] if os.path.exists(p) else []
        res["splits"][split] = [n for n in names if n]
    for name in sorted({n for v in res["splits"].values() for n in v}):
        d = os.path.join(root, name)
        meta = json.load(open(os.path.join(d, "event_meta.json")))
        local = pickle.load(open(os.path.join(d, "synced_local_pose_gt.pickle"), "rb"))
        start = pickle.load(open(os.path.join(d, "synced_pose_gt.pickle"), "rb"))["frame_start_index"]
        marker = pickle.load(open(os.path.join(d, "marker_to_fisheye_matrix.pickle"), "rb"))["marker_to_fisheye_matrix"]
        frames = []
        for i, f in enumerate(local):
            assert isinstance(f["ego_j3d"], np.ndarray) and f["ego_j3d"].shape == (16, 3)
            assert f["ego_j2d"].shape == (16, 2) and f["global_to_board_space"].shape == (4, 4)
            f["ego_j3d"][:, 1:] *= 1.0  # the loaders modify arrays in place: they must be writable
            valid = json.load(open(os.path.join(d, "valid_joints", f"{i}.json")))
            mask = np.asarray(Image.open(os.path.join(d, "Blender_Segmentation", str(i), "Segmentation", "Image0003.jpg")).convert("L"))
            assert mask.shape == (meta["height"], meta["width"])
            frames.append({
                "ego_j3d": nan_to_none(f["ego_j3d"]),
                "ego_j2d": nan_to_none(f["ego_j2d"]),
                "global_to_board_space": nan_to_none(f["global_to_board_space"]),
                "valid_names": list(valid.keys()),
                "valid": [int(v) for v in valid.values()],
                "mask_pixels": int((mask > 127).sum()),
            })
        seq = {"meta": meta, "frame_start_index": int(start),
               "marker_to_fisheye_matrix": nan_to_none(marker), "frames": frames}
        h5 = os.path.join(d, "events.h5")
        if os.path.exists(h5):
            import h5py  # only needed when the sequence has events
            with h5py.File(h5, "r") as f:
                ev = np.asarray(f["event"])
            assert ev.ndim == 2 and ev.shape[1] in (4, 5, 6), ev.shape
            x, y, t, p, fi = (ev[:, k] for k in range(5))
            assert (x >= 0).all() and (x < meta["width"]).all() and (y >= 0).all() and (y < meta["height"]).all()
            assert np.isin(p, [0, 1]).all() and (np.diff(t) >= 0).all()
            seq["events"] = {"count": int(len(ev)), "on": int(p.sum()),
                             "first_t_us": int(t[0]) if len(ev) else None,
                             "per_frame": [int((fi == k).sum()) for k in range(len(frames))],
                             "after_last_frame": int((fi >= len(frames)).sum()),
                             "negative_index": int((fi < 0).sum())}
        res["sequences"][name] = seq
    json.dump(res, open(out, "w"))


if __name__ == "__main__":
    main()
