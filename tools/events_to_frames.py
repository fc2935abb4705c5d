#!/usr/bin/env python3
"""Frames reconstructed from a simulated raw session without a neural network, to check
`hmdkit intrinsics --images [--trails]` on reconstructions hmdkit did not make itself
(numpy, h5py and PIL only).

The reconstruction is the event high-pass filter of Scheerlinck, Barnes and Mahony
("Continuous-time intensity estimation using event cameras", ACCV 2018) without frames: each
event adds its polarity times a nominal contrast to its pixel's log intensity, which decays
with time constant TAU. At time T the estimate is therefore

    L(T) = sum over events before T of  C * p * exp(-(T - t) / TAU),

the log image minus a TAU-weighted average of the images before it: a moving board leaves
an inverted, fading ghost of where it was (the trail), and pixels whose threshold differs from
the nominal one leave fixed-pattern noise. hmdkit's own simulator models the trail the
other way (a lagged image: a positive ghost), so the two check the trail fit differently.

One frame per slide, at the slide's end, for the sessions of `tools/esim_board.py`
(DIR/session.h5 and DIR/truth.json). Writes DIR/frames/slide_NN.png (8-bit, the log
estimate's 0.5 and 99.5 percentiles mapped to black and white).

Usage: events_to_frames.py DIR [--tau-s 0.5] [--contrast 0.25] [--out DIR/frames]
"""
import argparse
import json
import math
import os
import sys

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session")
    ap.add_argument("--tau-s", type=float, default=0.5, help="the filter's time constant (s)")
    ap.add_argument("--contrast", type=float, default=None,
                    help="the nominal contrast per event (default: the simulator's mean threshold)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import h5py
    from PIL import Image

    with open(os.path.join(args.session, "truth.json")) as f:
        truth = json.load(f)
    with open(os.path.join(args.session, "session.event_meta.json")) as f:
        meta = json.load(f)
    w, h = meta["width"], meta["height"]
    c = args.contrast if args.contrast is not None else truth["settings"]["threshold"]
    out = args.out or os.path.join(args.session, "frames")
    os.makedirs(out, exist_ok=True)
    tau_us = args.tau_s * 1e6
    with h5py.File(os.path.join(args.session, "session.h5"), "r") as f:
        ev = f["event"]
        t_all = ev[:, 2]
        for i, m in enumerate(truth["moments"]):
            end_us = m["slide_s"][1] * 1e6
            # Events older than 12 time constants weigh less than 1e-5: leave them out.
            lo = int(np.searchsorted(t_all, end_us - 12 * tau_us))
            hi = int(np.searchsorted(t_all, end_us, side="right"))
            e = ev[lo:hi]
            weight = c * np.where(e[:, 3] > 0, 1.0, -1.0) * np.exp(-(end_us - e[:, 2]) / tau_us)
            log = np.bincount(e[:, 1] * w + e[:, 0], weights=weight, minlength=w * h).reshape(h, w)
            a, b = np.percentile(log, [0.5, 99.5])
            img = np.clip((log - a) / max(b - a, 1e-9), 0, 1)
            path = os.path.join(out, f"slide_{i:02d}.png")
            Image.fromarray(np.round(img * 255).astype(np.uint8)).save(path + ".part.png")
            os.replace(path + ".part.png", path)
    print(f"{out}: {len(truth['moments'])} frames, tau {args.tau_s} s, contrast {c}")


if __name__ == "__main__":
    sys.exit(main())
