#!/usr/bin/env python3
"""Write the seed corpus of hmdkit's fuzz targets (tests/it/fuzz.rs) into fixtures/fuzz/.

Usage: fuzz_seeds.py HMDKIT_BINARY OUT_DIR   (OUT_DIR: fixtures/fuzz)

Seeds are small files of every format hmdkit reads, written where possible by the tools that
write them in the field: AEDAT 4 by iniVation's dv-processing, ROS 2 bags by mcap-ros2-support
(tools/ros2_events_write.py), events.h5 by h5py in the authors' layout, .npy/.npz by numpy,
pickles by Python's pickle; EVT 3.0, BVH, CSV, OBJ, PLY and JSON from their specifications;
camera files, EasyMocap rigs, SMPL parameters, trajectories (CSV and JSON) and hmd.yaml by
hmdkit itself (the formats
other tools write are tested in tests/it/formats.rs and tests/it/easymocap.rs). Needs numpy, h5py,
dv-processing and mcap-ros2-support (PyPI). Deterministic: the same files on every run.
"""
import json
import os
import pickle
import shutil
import struct
import subprocess
import sys
import tempfile

import numpy as np

W, H = 640, 480
HERE = os.path.dirname(os.path.abspath(__file__))


def events(n=600):
    """A small stream: t_us, x, y, on."""
    return [(1_000 + 37 * i, (7 * i) % W, (3 * i) % H, i % 3 == 0) for i in range(n)]


def put(out, target, name, data):
    d = os.path.join(out, target)
    os.makedirs(d, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    with open(os.path.join(d, name), mode) as f:
        f.write(data)


def aedat4(out):
    import dv_processing as dv
    for comp in ["NONE", "LZ4"]:
        path = os.path.join(out, "aedat4", f"dv_{comp.lower()}.aedat4")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        cfg = dv.io.MonoCameraWriter.EventOnlyConfig("DVXplorer_seed", (W, H))
        cfg.compression = getattr(dv.CompressionType, comp)
        w = dv.io.MonoCameraWriter(path, cfg)
        ev = events()
        for i in range(0, len(ev), 200):
            store = dv.EventStore()
            for t, x, y, on in ev[i:i + 200]:
                store.push_back(int(t), int(x), int(y), bool(on))
            w.writeEvents(store)
        del w


def mcap(out):
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, os.path.join(HERE, "ros2_events_write.py"), tmp], check=True)
        # Two message types: event_camera_msgs (mono encoding) and dvs_msgs.
        for name in ["mono.mcap", "dvs.mcap"]:
            with open(os.path.join(tmp, name), "rb") as f:
                put(out, "mcap", name, f.read())


def evt3(out):
    w = lambda kind, v: struct.pack("<H", (kind << 12) | v)
    raw = b"% format EVT3;height=480;width=640\n% end\n"
    for k in range(600):
        raw += w(0x8, k // 100) + w(0x6, (k % 100) * 40) + w(0x0, k % H) + w(0x2, (0x800 * (k % 2)) | (k % W))
    put(out, "evt3", "seed.raw", raw)


def events_h5(out):
    import h5py
    d = os.path.join(out, "events_h5")
    os.makedirs(d, exist_ok=True)
    ev = events(400)
    rows = np.array([[x, y, t, int(on), t // 33_000] for t, x, y, on in ev], dtype=np.int64)
    with h5py.File(os.path.join(d, "events.h5"), "w") as f:
        f.create_dataset("event", data=rows, chunks=(128, 5))
    with h5py.File(os.path.join(d, "float32.h5"), "w") as f:
        f.create_dataset("event", data=rows[:, :4].astype(np.float32))
    with open(os.path.join(d, "event_meta.json"), "w") as f:
        json.dump({"width": W, "height": H}, f)


def joints(out):
    names = ["Hips", "Spine", "Head"]
    rows = ["frame," + ",".join(f"{n}_{a}" for n in names for a in "xyz")]
    for k in range(4):
        rows.append(f"{k}," + ",".join(f"{0.1 * k + j:.3f}" for j in range(9)))
    rows.append("4," + ",".join([""] * 3 + ["nan"] * 3 + ["1.0"] * 3))
    put(out, "joints_csv", "joints.csv", "\n".join(rows) + "\n")
    arr = np.arange(4 * 3 * 3, dtype=np.float64).reshape(4, 3, 3) * 0.01
    arr[1, 2, :] = np.nan
    d = os.path.join(out, "npy")
    os.makedirs(d, exist_ok=True)
    np.save(os.path.join(d, "joints.npy"), arr)
    np.save(os.path.join(d, "joints_f32.npy"), arr.astype(np.float32))
    bvh = """HIERARCHY
ROOT Hips
{
  OFFSET 0.0 0.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0.0 10.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 5.0 0.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.033333
0 90 0 0 0 0 10 0 0
1 90 0 5 0 0 20 5 0
2 90 0 10 0 0 30 10 0
"""
    put(out, "bvh", "seed.bvh", bvh)


def meshes(out):
    put(out, "mesh", "seed.obj", "# vertices\nv 0 0 0\nv 1 0 0\nv 0 1 0.5\nvn 0 0 1\nf 1 2 3\n")
    put(out, "mesh", "ascii.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n0 1 0.5\n3 0 1 2\n")
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5]], dtype="<f4")
    hdr = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
           b"property float y\nproperty float z\nend_header\n")
    put(out, "mesh", "binary.ply", hdr + v.tobytes())


def npz(out):
    d = os.path.join(out, "npz")
    os.makedirs(d, exist_ok=True)
    a = np.arange(12, dtype=np.float64).reshape(4, 3)
    np.savez(os.path.join(d, "plain.npz"), v_template=a, f=np.array([[0, 1, 2], [1, 2, 3]], dtype=np.int64))
    np.savez_compressed(os.path.join(d, "compressed.npz"), v_template=a.astype(np.float32),
                        kintree_table=np.array([[-1, 0, 1, 2], [0, 1, 2, 3]], dtype=np.int32))


def keypoints(out):
    kp = [{"id": 0, "keypoints3d": [[0.1 * j, 0.2, 1.5, 0.9 if j % 5 else 0.0] for j in range(25)]}]
    put(out, "keypoints_json", "000000.json", json.dumps(kp))


def pickles(out):
    d = os.path.join(out, "pickle")
    os.makedirs(d, exist_ok=True)
    j = np.arange(2 * 16 * 3, dtype=np.float64).reshape(2, 16, 3) * 0.01
    frames = [{"ego_j3d": j[k], "ego_j2d": j[k][:, :2], "frame": k} for k in range(2)]
    for proto in [2, 4]:
        with open(os.path.join(d, f"poses_p{proto}.pkl"), "wb") as f:
            pickle.dump(frames, f, protocol=proto)
    with open(os.path.join(d, "array.pkl"), "wb") as f:
        pickle.dump(j, f, protocol=4)


def by_hmdkit(hmdkit, out):
    root = os.path.dirname(HERE)
    cam = os.path.join(root, "fixtures/cameras/eventego3d-intrinsics.json")
    with tempfile.TemporaryDirectory() as tmp:
        for target, name in [("camera_ocam", "calib_results.txt"), ("camera_json", "camera.json"),
                             ("camera_yaml", "camera.yaml")]:
            os.makedirs(os.path.join(out, target), exist_ok=True)
            subprocess.run([hmdkit, "camera", "convert", cam, os.path.join(out, target, name)],
                           check=True, stdout=subprocess.DEVNULL)
        seq = os.path.join(tmp, "seq")
        subprocess.run([hmdkit, "synth", "sequence", "--out", seq, "--frames", "2"], check=True,
                       stdout=subprocess.DEVNULL)
        os.makedirs(os.path.join(out, "smpl_json"), exist_ok=True)
        shutil.copy(os.path.join(seq, "smpl", "000000.json"), os.path.join(out, "smpl_json", "000000.json"))
        # A flat-vector variant, as many scripts write it.
        p = json.load(open(os.path.join(seq, "smpl", "000000.json")))
        for person in p:
            for k in ["Rh", "Th", "poses", "shapes"]:
                if k in person and isinstance(person[k][0], list):
                    person[k] = person[k][0]
        put(out, "smpl_json", "flat.json", json.dumps(p))
        os.makedirs(os.path.join(out, "trajectory"), exist_ok=True)
        shutil.copy(os.path.join(seq, "trajectory.csv"), os.path.join(out, "trajectory", "trajectory.csv"))
        studio = os.path.join(tmp, "studio")
        subprocess.run([hmdkit, "synth", "studio", "--camera", cam, "--out", studio, "--cameras", "2",
                        "--frames", "1", "--event-frames", "1"], check=True, stdout=subprocess.DEVNULL)
        os.makedirs(os.path.join(out, "easymocap_rig"), exist_ok=True)
        for n in ["intri.yml", "extri.yml"]:
            shutil.copy(os.path.join(studio, "capture", n), os.path.join(out, "easymocap_rig", n))
        rows = open(os.path.join(studio, "capture", "truth.csv")).read()
        put(out, "trajectory", "truth.csv", rows)
        # The JSON trajectory `track` writes, and the hmd.yaml it reads (T_event_from_head).
        hmd = os.path.join(studio, "handeye", "truth.yaml")
        subprocess.run([hmdkit, "track", "--quiet", "--rig", os.path.join(studio, "capture"),
                        "--target", os.path.join(studio, "handeye", "head.yaml"), "--hmd", hmd,
                        "-o", os.path.join(out, "trajectory", "track.json")],
                       check=True, stdout=subprocess.DEVNULL)
        os.makedirs(os.path.join(out, "hmd_yaml"), exist_ok=True)
        shutil.copy(hmd, os.path.join(out, "hmd_yaml", "hmd.yaml"))


def main():
    hmdkit, out = sys.argv[1:3]
    os.makedirs(out, exist_ok=True)
    for f in [aedat4, mcap, evt3, events_h5, joints, meshes, npz, keypoints, pickles]:
        f(out)
    by_hmdkit(hmdkit, out)


if __name__ == "__main__":
    main()
