#!/usr/bin/env python3
"""An event simulator of a calibration session written apart from hmdkit, to check
`hmdkit intrinsics --events` against more than hmdkit's own generator (numpy and h5py only).

It shares nothing with `hmdkit synth board` but the inputs: the camera is read from the MATLAB /
ocam_python JSON as the reference facts describe it (1-based centre, u = column, scene at +z) and
rendered by casting each pixel's ray onto the board (hmdkit projects the board instead); the
checker is box-filtered analytically over each pixel's footprint (hmdkit supersamples). The
session differs too: a person's hand instead of a rig, i.e. minimum-jerk slides in random
in-plane directions with a twist and a tremor, holds of random length, carries along a curved
path; a textured background the board uncovers; vignetting and a lighting gradient; per-pixel
latency that grows in the dark. Events follow ESIM: log intensity, per-pixel ON / OFF
thresholds, crossings timed by linear interpolation between sub-frames rendered adaptively,
a refractory period, background noise.

Usage: esim_board.py --camera CAM.json --target T.yaml --out DIR [--moments 16] [--seed 1] ...
Writes DIR/session.h5 (dataset `event`: x, y, t_us, p; int64), DIR/session.event_meta.json
(sensor size) and DIR/truth.json (the camera file's path, the settings, and per slide its
times, the board's pose at its end and the inner corners' pixels there).
"""
import argparse
import json
import math
import os
import re
import sys

import numpy as np


def read_target(path):
    text = open(path).read()
    rows = int(re.search(r"rows:\s*(\d+)", text).group(1))
    cols = int(re.search(r"cols:\s*(\d+)", text).group(1))
    square = float(re.search(r"square_size_m:\s*([0-9.eE+-]+)", text).group(1))
    m = re.search(r"margin_squares:\s*([0-9.eE+-]+)", text)
    return rows, cols, square, float(m.group(1)) if m else 0.5


class Camera:
    """The Scaramuzza model in the MATLAB convention of the facts file."""

    def __init__(self, path):
        j = json.load(open(path))
        self.w, self.h = int(j["width"]), int(j["height"])
        self.pol = np.array(j["pol"], dtype=float)
        self.xc, self.yc = float(j["xc"]), float(j["yc"])
        self.stretch = np.array([[j.get("c", 1.0), j.get("d", 0.0)], [j.get("e", 0.0), 1.0]])

    def pixel_rays(self):
        """Unit ray of every pixel centre (0-based index i is MATLAB's i + 1), shape (h, w, 3)."""
        u, v = np.meshgrid(np.arange(self.w) + 1.0, np.arange(self.h) + 1.0)
        a = np.linalg.inv(self.stretch)
        du, dv = u - self.xc, v - self.yc
        x = a[0, 0] * du + a[0, 1] * dv
        y = a[1, 0] * du + a[1, 1] * dv
        rho = np.hypot(x, y)
        z = np.polynomial.polynomial.polyval(rho, self.pol)
        d = np.stack([x, y, z], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def project(self, p):
        """Pixel (0-based column, row) of camera-frame points (n, 3), by solving f(rho) / rho =
        z / r for rho with Newton steps; used only to choose the time step."""
        r = np.hypot(p[:, 0], p[:, 1])
        m = p[:, 2] / np.maximum(r, 1e-12)
        rho = np.full(len(p), 100.0)
        dpol = np.polynomial.polynomial.polyder(self.pol)
        for _ in range(30):
            g = np.polynomial.polynomial.polyval(rho, self.pol) - m * rho
            dg = np.polynomial.polynomial.polyval(rho, dpol) - m
            rho = np.clip(rho - g / dg, 0.0, 2.0 * max(self.w, self.h))
        x = rho * p[:, 0] / np.maximum(r, 1e-12)
        y = rho * p[:, 1] / np.maximum(r, 1e-12)
        uv = (self.stretch @ np.stack([x, y])).T + [self.xc, self.yc]
        return uv - 1.0


def rot(axis, angle):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def log_rot(r):
    c = np.clip((np.trace(r) - 1) / 2, -1, 1)
    a = math.acos(c)
    if a < 1e-9:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2 * math.sin(a))
    return w * a


def min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


class Session:
    """Board poses over time: per moment a hold, a slide, a hold, then a carry to the next."""

    def __init__(self, args, rng):
        self.segments = []  # (t0, t1, kind, pose_fn)
        self.moments = []
        t = 0.3
        prev = None
        for i in range(args.moments):
            r0, c0 = self.random_pose(args, rng)
            if prev is not None:
                dur = rng.uniform(0.6, 1.0)
                self.segments.append((t, t + dur, "carry", self.carry(prev, (r0, c0), rng)))
                t += dur
            hold = rng.uniform(0.25, 0.7)
            self.segments.append((t, t + hold, "hold", self.still(r0, c0)))
            t += hold
            if args.pattern == "one-direction":
                ang = 0.6
            elif args.pattern == "alternating":
                ang = 0.6 + math.pi * (i % 2)
            else:
                ang = rng.uniform(0, 2 * math.pi)
            length = rng.uniform(*args.slide_m)
            dur = rng.uniform(*args.slide_s)
            twist = math.radians(rng.uniform(-args.twist_deg, args.twist_deg))
            slide = self.slide(r0, c0, ang, length, twist, args.tremor_mm * 1e-3, rng)
            self.segments.append((t, t + dur, "slide", slide))
            self.moments.append({"slide_s": [t, t + dur], "length_m": length})
            t += dur
            r1, c1 = slide(1.0)
            hold = rng.uniform(0.25, 0.7)
            self.segments.append((t, t + hold, "hold", self.still(r1, c1)))
            t += hold
            prev = (r1, c1)
        self.end = t + 0.2

    @staticmethod
    def random_pose(args, rng):
        """R_cam_from_board, board centre in the camera (m): centre off-axis up to the limit,
        the board facing the lens within 45 deg, any roll."""
        off = math.radians(args.max_off_axis) * math.sqrt(rng.uniform(0.02, 1.0))
        az = rng.uniform(0, 2 * math.pi)
        dirn = np.array([math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), math.cos(off)])
        dist = rng.uniform(*args.distance_m)
        centre = dirn * dist
        # Board z axis points away from the camera (the board's front faces the lens).
        z = dirn.copy()
        tilt_axis = np.cross(z, rng.normal(size=3))
        z = rot(tilt_axis, math.radians(rng.uniform(0, 45))) @ z
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z], axis=1) @ rot([0, 0, 1], rng.uniform(0, 2 * math.pi))
        return r, centre

    @staticmethod
    def still(r, c):
        return lambda s: (r, c)

    @staticmethod
    def slide(r0, c0, ang, length, twist, tremor, rng):
        direction = r0 @ np.array([math.cos(ang), math.sin(ang), 0.0])
        f1, f2 = rng.uniform(7, 11), rng.uniform(7, 11)
        ph = rng.uniform(0, 2 * math.pi, 2)
        tremor_axes = r0[:, :2]

        def pose(s):
            m = min_jerk(s)
            wob = tremor * (math.sin(2 * math.pi * f1 * s + ph[0]) * tremor_axes[:, 0]
                            + math.sin(2 * math.pi * f2 * s + ph[1]) * tremor_axes[:, 1])
            return r0 @ rot([0, 0, 1], twist * m), c0 + direction * length * m + wob * math.sin(math.pi * s)
        return pose

    @staticmethod
    def carry(a, b, rng):
        (ra, ca), (rb, cb) = a, b
        w = log_rot(ra.T @ rb)
        bulge = rng.normal(size=3) * 0.08

        def pose(s):
            m = min_jerk(s)
            return ra @ rot(w if np.linalg.norm(w) > 0 else [0, 0, 1], np.linalg.norm(w) * m), \
                ca + (cb - ca) * m + bulge * math.sin(math.pi * s)
        return pose

    def pose(self, t):
        for t0, t1, kind, f in self.segments:
            if t <= t1:
                return f((t - t0) / (t1 - t0)), kind
        t0, t1, kind, f = self.segments[-1]
        return f(1.0), kind


class Renderer:
    def __init__(self, cam, target, args, rng):
        self.cam = cam
        self.rays = cam.pixel_rays()
        rows, cols, sq, margin = target
        self.sq = sq
        self.cols, self.rows = cols, rows
        # Squares span [-sq, cols * sq] x [-sq, rows * sq] with the origin at the first inner
        # corner; the white margin goes beyond.
        self.lo = np.array([-sq, -sq])
        self.hi = np.array([cols * sq, rows * sq])
        self.m = margin * sq
        v, u = np.mgrid[0 : cam.h, 0 : cam.w]
        # A static textured background (a far wall): low-frequency blotches.
        bg = np.zeros((cam.h, cam.w))
        for _ in range(12):
            k = rng.uniform(0.01, 0.06, 2)
            bg += np.sin(k[0] * u + rng.uniform(0, 6)) * np.sin(k[1] * v + rng.uniform(0, 6))
        self.background = 0.35 + 0.08 * bg / 3
        theta = np.arccos(np.clip(self.rays[..., 2], -1, 1))
        self.light = (1 - args.vignetting * (theta / (math.pi / 2)) ** 2) * (1 + 0.12 * self.rays[..., 0])
        self.black, self.white = args.black, args.white
        self.blur = args.blur_px

    @staticmethod
    def filtered_square_wave(x, w, period):
        """Box filter (width w) of the +-1 square wave that is +1 on [0, period/2)."""
        half = period / 2

        def integral(x):
            m = np.mod(x, period)
            return np.where(m < half, m, period - m)
        w = np.maximum(w, 1e-9)
        return (integral(x + w / 2) - integral(x - w / 2)) / w

    @staticmethod
    def filtered_box(x, w, a, b):
        w = np.maximum(w, 1e-9)
        return np.clip((x - a) / w + 0.5, 0, 1) - np.clip((x - b) / w + 0.5, 0, 1)

    def window(self, poses, step=8):
        """Rows and columns (slices) that hold the board in any of `poses`, from a coarse grid
        of rays, grown by a grid step and the blur."""
        d = self.rays[::step, ::step]
        on = np.zeros(d.shape[:2], bool)
        for r, c in poses:
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (r[:, 2] @ c) / (d @ r[:, 2])
            p = d * np.where(np.isfinite(s) & (s > 0), s, np.nan)[..., None] - c
            bx, by = p @ r[:, 0], p @ r[:, 1]
            grow = self.m + self.sq
            with np.errstate(invalid="ignore"):
                on |= (bx > self.lo[0] - grow) & (bx < self.hi[0] + grow) & (by > self.lo[1] - grow) & (by < self.hi[1] + grow)
        if not on.any():
            return None
        rows, cols = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))
        pad = step + int(math.ceil(3 * self.blur)) + 2
        return (slice(max(rows[0] * step - pad, 0), min(rows[-1] * step + pad, self.cam.h)),
                slice(max(cols[0] * step - pad, 0), min(cols[-1] * step + pad, self.cam.w)))

    def render(self, r, c, win=None):
        """The image (irradiance) with the board at R_cam_from_board `r`, origin `c`; only
        inside `win` (rows, cols), the background elsewhere."""
        img = self.light * self.background
        if win is None:
            win = self.window([(r, c)])
            if win is None:
                return img
        d = self.rays[win]
        n = r[:, 2]
        # The board plane is z_board = 0: points X = c + r @ (bx, by, 0).
        num = n @ c
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = num / den
        hit = (s > 0) & np.isfinite(s)
        s = np.where(hit, s, 0.0)
        p = d * s[..., None] - c
        bx = p @ r[:, 0]
        by = p @ r[:, 1]
        # Each pixel's footprint on the board, from neighbouring pixels.
        gxu, gxv = np.gradient(bx, axis=1), np.gradient(bx, axis=0)
        gyu, gyv = np.gradient(by, axis=1), np.gradient(by, axis=0)
        wx = np.minimum(np.abs(gxu) + np.abs(gxv), 3 * self.sq)
        wy = np.minimum(np.abs(gyu) + np.abs(gyv), 3 * self.sq)
        # The checker: +1 white where (i + j) is even, squares counted from -sq.
        sx = self.filtered_square_wave(bx + self.sq, wx, 2 * self.sq)
        sy = self.filtered_square_wave(by + self.sq, wy, 2 * self.sq)
        checker = 0.5 + 0.5 * sx * sy
        inside = self.filtered_box(bx, wx, self.lo[0], self.hi[0]) * self.filtered_box(by, wy, self.lo[1], self.hi[1])
        albedo = 1.0 * (1 - inside) + inside * checker
        albedo = self.black + (self.white - self.black) * albedo
        board = self.filtered_box(bx, wx, self.lo[0] - self.m, self.hi[0] + self.m) * \
            self.filtered_box(by, wy, self.lo[1] - self.m, self.hi[1] + self.m) * hit
        patch = self.light[win] * (board * albedo + (1 - board) * self.background[win])
        if self.blur > 0:
            patch = gaussian(patch, self.blur)
        img[win] = patch
        return img


def gaussian(img, sigma):
    rad = int(math.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-rad, rad + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(img, rad, mode="edge")
    out = sum(k[i] * pad[:, i : i + img.shape[1]] for i in range(2 * rad + 1))
    return sum(k[i] * out[i : i + img.shape[0], :] for i in range(2 * rad + 1))


class Pixels:
    """The ESIM pixel array: per-pixel ON / OFF thresholds, reference level, refractory period,
    and a latency that grows as the pixel gets darker."""

    def __init__(self, shape, args, rng):
        self.c_on = np.clip(rng.normal(args.threshold, args.threshold_sigma, shape), 0.05, None)
        self.c_off = np.clip(rng.normal(args.threshold, args.threshold_sigma, shape), 0.05, None)
        self.ref = None
        self.last = np.full(shape, -1e18)
        self.refractory = args.refractory_us
        self.latency = args.latency_us
        self.rng = rng

    def step(self, log_old, log_new, t0, t1, intensity, win):
        """Events of the pixels in `win` (rows, cols) as the log intensity goes from `log_old`
        to `log_new` between t0 and t1 (us): rows of (x, y, t_us, p)."""
        if self.ref is None:
            self.ref = log_new.copy()
            return np.zeros((0, 4), np.int64)
        h, w = log_new.shape
        ref = self.ref[win].copy()
        lo_all, hi_all = log_old[win], log_new[win]
        ww = ref.shape[1]
        diff = hi_all - ref
        out = []
        for sign, c_all in ((1, self.c_on), (-1, self.c_off)):
            c = c_all[win]
            n = np.floor(sign * diff / c).astype(np.int64)
            n[n < 0] = 0
            idx = np.flatnonzero(n)
            if idx.size == 0:
                continue
            cnt = n.ravel()[idx]
            rep = np.repeat(idx, cnt)
            k = np.arange(rep.size) - np.repeat(np.cumsum(cnt) - cnt, cnt) + 1
            level = ref.ravel()[rep] + sign * k * c.ravel()[rep]
            lo, hi = lo_all.ravel()[rep], hi_all.ravel()[rep]
            with np.errstate(divide="ignore", invalid="ignore"):
                frac = np.where(np.abs(hi - lo) > 1e-12, (level - lo) / (hi - lo), 1.0)
            t = t0 + np.clip(frac, 0, 1) * (t1 - t0)
            lat = self.latency * np.sqrt(0.3 / np.maximum(intensity[win].ravel()[rep], 0.02))
            t = t + lat * (1 + 0.2 * self.rng.normal(size=t.size))
            gpix = (win[0].start + rep // ww) * w + (win[1].start + rep % ww)
            out.append(np.stack([gpix, t, np.full(rep.size, 1 if sign > 0 else 0)], axis=1))
            ref.ravel()[idx] += sign * cnt * c.ravel()[idx]
        self.ref[win] = ref
        if not out:
            return np.zeros((0, 4), np.int64)
        ev = np.concatenate(out)
        ev = ev[np.lexsort((ev[:, 1], ev[:, 0]))]
        # Refractory period, pixel by pixel in time order (a dropped event does not restart
        # the period of the next).
        pix = ev[:, 0].astype(np.int64)
        t = ev[:, 1]
        first = np.r_[True, pix[1:] != pix[:-1]]
        last = self.last.ravel()
        prev_t = np.where(first, last[pix], np.r_[-1e18, t[:-1]])
        ev = ev[t - prev_t >= self.refractory]
        pix = ev[:, 0].astype(np.int64)
        if len(ev):
            np.maximum.at(last, pix, ev[:, 1])
        return np.stack([pix % w, pix // w, np.round(ev[:, 1]).astype(np.int64), ev[:, 2].astype(np.int64)], axis=1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--moments", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pattern", choices=["random", "alternating", "one-direction"], default="random")
    ap.add_argument("--max-off-axis", type=float, default=80.0)
    ap.add_argument("--distance-m", type=float, nargs=2, default=[0.8, 1.5])
    ap.add_argument("--slide-m", type=float, nargs=2, default=[0.03, 0.08])
    ap.add_argument("--slide-s", type=float, nargs=2, default=[0.7, 1.2])
    ap.add_argument("--twist-deg", type=float, default=1.5)
    ap.add_argument("--tremor-mm", type=float, default=0.3)
    ap.add_argument("--threshold", type=float, default=0.25)
    ap.add_argument("--threshold-sigma", type=float, default=0.04)
    ap.add_argument("--refractory-us", type=float, default=500.0)
    ap.add_argument("--latency-us", type=float, default=150.0)
    ap.add_argument("--noise-hz", type=float, default=0.2)
    ap.add_argument("--blur-px", type=float, default=0.5)
    ap.add_argument("--vignetting", type=float, default=0.35)
    ap.add_argument("--black", type=float, default=0.08)
    ap.add_argument("--white", type=float, default=0.85)
    ap.add_argument("--slide-step-px", type=float, default=0.4)
    ap.add_argument("--carry-step-px", type=float, default=6.0)
    args = ap.parse_args()
    import h5py

    rng = np.random.default_rng(args.seed)
    cam = Camera(args.camera)
    target = read_target(args.target)
    rows, cols, sq, margin = target
    # Points over the board whose image motion sets the time step.
    gx = np.linspace(-sq - margin * sq, (cols + margin) * sq, 9)
    gy = np.linspace(-sq - margin * sq, (rows + margin) * sq, 7)
    board = np.array([[x, y, 0.0] for x in gx for y in gy])
    board_centre = np.array([(cols - 1) * sq / 2, (rows - 1) * sq / 2, 0.0])
    session = Session(args, rng)
    renderer = Renderer(cam, target, args, rng)
    pixels = Pixels((cam.h, cam.w), args, rng)

    def pose_at(t):
        (r, c), kind = session.pose(t)
        # `c` is where the board's centre is: put the board's origin accordingly.
        return r, c - r @ board_centre, kind

    def outline(r, t):
        """The board points' pixels; NaN for those the lens cannot see (beyond 100 deg)."""
        p = (r @ board.T).T + t
        uv = cam.project(p)
        seen = np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2]) < math.radians(100)
        return np.where(seen[:, None], uv, np.nan)

    os.makedirs(args.out, exist_ok=True)
    h5_path = os.path.join(args.out, "session.h5")
    tmp = h5_path + ".part"
    f = h5py.File(tmp, "w")
    ds = f.create_dataset("event", shape=(0, 4), maxshape=(None, 4), dtype="i8", chunks=(65536, 4))
    total = 0
    buf = []

    def flush(force=False):
        nonlocal total, buf
        if not buf or (not force and sum(len(b) for b in buf) < 1_000_000):
            return
        ev = np.concatenate(buf)
        ev = ev[np.argsort(ev[:, 2], kind="stable")]
        ds.resize((total + len(ev), 4))
        ds[total:] = ev
        total += len(ev)
        buf = []

    t = 0.0
    r, tv, kind = pose_at(t)
    img = renderer.render(r, tv)
    log_old = np.log(img + 1e-3)
    pixels.step(log_old, log_old, 0, 0, img, None)
    frames = 0
    per_kind = {}
    events_kind = {}
    pending = np.zeros((0, 4), np.int64)
    while t < session.end:
        # The next sub-frame: the board moves at most the step's pixels on its outline.
        r, tv, kind = pose_at(t)
        step_px = args.slide_step_px if kind != "carry" else args.carry_step_px
        dt = 0.02
        if kind == "hold":
            nt = min(t + dt, session.end)
        else:
            p0 = outline(r, tv)
            while True:
                r1, tv1, _ = pose_at(t + dt)
                moves = np.linalg.norm(outline(r1, tv1) - p0, axis=1)
                move = np.nanmax(moves) if np.isfinite(moves).any() else 0.0
                if move <= step_px or dt < 1e-5:
                    break
                dt *= 0.5 * step_px / move if move > 2 * step_px else 0.5
            nt = min(t + dt, session.end)
        r1, tv1, kind1 = pose_at(nt)
        win = None
        if kind == "hold" and kind1 == "hold":
            new, log_new = img, log_old
        else:
            win = renderer.window([(r, tv), (r1, tv1)])
            new = renderer.render(r1, tv1, win) if win is not None else img
            log_new = np.log(new + 1e-3)
            frames += 1
            per_kind[kind] = per_kind.get(kind, 0) + 1
        if win is not None:
            ev = pixels.step(log_old, log_new, t * 1e6, nt * 1e6, 0.5 * (img + new), win)
        else:
            ev = np.zeros((0, 4), np.int64)
        # Background noise: uniform in space and time, either polarity.
        nn = rng.poisson(args.noise_hz * cam.w * cam.h * (nt - t))
        if nn:
            noise = np.stack([rng.integers(0, cam.w, nn), rng.integers(0, cam.h, nn),
                              rng.integers(int(t * 1e6), int(nt * 1e6) + 1, nn), rng.integers(0, 2, nn)], axis=1)
            ev = np.concatenate([ev, noise])
        # Latency pushes events past the step: hold them until their time has come.
        events_kind[kind] = events_kind.get(kind, 0) + len(ev)
        ev = np.concatenate([pending, ev])
        ready = ev[:, 2] <= nt * 1e6
        buf.append(ev[ready])
        pending = ev[~ready]
        flush()
        img, log_old, t = new, log_new, nt
    buf.append(pending)
    flush(force=True)
    f.close()
    os.replace(tmp, h5_path)
    with open(os.path.join(args.out, "session.event_meta.json"), "w") as m:
        json.dump({"width": cam.w, "height": cam.h}, m)
    # Where the board is at each slide's end: its inner corner 0 and axes (columns, rows) in
    # the camera frame, and the inner corners' pixels (0-based, as `project`).
    sq_m = target[2]
    for mo in session.moments:
        r, tv, _ = pose_at(mo["slide_s"][1])
        mo["R_cam_from_board"] = r.tolist()
        mo["t_cam_from_board_m"] = tv.tolist()
        pts = np.array([[c * sq_m, rr * sq_m, 0.0] for rr in range(rows) for c in range(cols)])
        mo["corners_px"] = cam.project((r @ pts.T).T + tv).tolist()
    with open(os.path.join(args.out, "truth.json"), "w") as m:
        json.dump({"camera": os.path.abspath(args.camera), "moments": session.moments,
                   "events": int(total), "subframes": frames, "events_by_phase": events_kind,
                   "settings": vars(args)}, m, indent=1)
    print(f"{h5_path}: {total} events over {session.end:.1f} s, {len(session.moments)} slides; "
          f"sub-frames rendered {per_kind}, events {events_kind}")


if __name__ == "__main__":
    sys.exit(main())
