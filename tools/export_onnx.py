#!/usr/bin/env python3
"""Export the EventEgo3D++ network as hmdkit's single-step ONNX model (docs/model.md).

The architecture follows eventego3d-facts.md section 5. The module names reproduce the
authors' checkpoint keys (eventego3d-checkpoint-keys.tsv), so their checkpoints load strictly.

Usage:
  export_onnx.py OUT.onnx [--checkpoint CKPT.pth] [--seed N] [--stateless]
                 [--reference OUT.npz --steps K]
  export_onnx.py --check-keys KEYS.tsv

--checkpoint   a state dict with exactly the 143 keys and shapes (optionally wrapped under
               'best_state_dict'); without it, seeded random weights are exported.
--stateless    export a model with only the `lnes` input (buffer zeros, key ones each call).
--reference    also run K recurrent steps through onnxruntime on seeded random LNES frames and
               store inputs and outputs (for hmdkit's tract agreement test).
--check-keys   compare the model's state dict (keys, shapes, dtypes) and its trainable
               parameter count with a key list, print the result, exit non-zero on mismatch.

Needs torch (and onnx; onnxruntime for --reference).
"""
import argparse
import ast
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

TRAINABLE_PARAMETERS = 1_245_779
LNES_H, LNES_W = 192, 256
OUT_H, OUT_W = 48, 64
JOINTS = 16


class DSC(nn.Module):
    """3x3 depthwise then 1x1 pointwise convolution, no bias."""

    def __init__(self, cin, cout, stride=1):
        super().__init__()
        self.conv_1 = nn.Conv2d(cin, cin, 3, stride, 1, groups=cin, bias=False)
        self.conv_2 = nn.Conv2d(cin, cout, 1, bias=False)

    def forward(self, x):
        return self.conv_2(self.conv_1(x))


class BlazeBlock(nn.Module):
    """relu(DSC_stride2(x) + channel_pad(maxpool2(x))), then n units x = relu(x + DSC(x))."""

    def __init__(self, cin, cout, units):
        super().__init__()
        self.cin, self.cout = cin, cout
        self.downsample_a = DSC(cin, cout, 2)
        self.conv = nn.ModuleList([DSC(cout, cout) for _ in range(units)])

    def forward(self, x):
        skip = F.max_pool2d(x, 2)
        skip = F.pad(skip, (0, 0, 0, 0, 0, self.cout - self.cin))
        x = F.relu(self.downsample_a(x) + skip)
        for unit in self.conv:
            x = F.relu(x + unit(x))
        return x


class DecoderStage(nn.Module):
    """DSC to the stage width, then two residual DSC units."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv_b = DSC(cin, cout)
        self.conv = nn.ModuleList([DSC(cout, cout) for _ in range(2)])

    def forward(self, x):
        x = F.relu(self.conv_b(x))
        for unit in self.conv:
            x = F.relu(x + unit(x))
        return x


class Head(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 1, bias=False)

    def forward(self, x):
        return self.conv(x)


class JointRegressor(nn.Module):
    """Heatmaps 16x48x64 -> 16x3 joints (m): 3 conv 4x4/2 + BN + ReLU, pool, MLP."""

    def __init__(self):
        super().__init__()
        self.j3d_regressor = nn.Sequential(
            nn.Conv2d(16, 32, 4, 2, 1), nn.BatchNorm2d(32), nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2, 1), nn.BatchNorm2d(64), nn.ReLU(),
            nn.Conv2d(64, 128, 4, 2, 1), nn.BatchNorm2d(128), nn.ReLU(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(),
            nn.Linear(128, 256), nn.BatchNorm1d(256), nn.ReLU(), nn.BatchNorm1d(256),
            nn.Linear(256, 512), nn.ReLU(),
            nn.Linear(512, 3 * JOINTS),
        )

    def forward(self, heatmaps):
        return self.j3d_regressor(heatmaps).view(-1, JOINTS, 3)


RESIZE_AS_MATMUL = False


def interp_matrix(n_out, n_in):
    """Bilinear weights with align_corners=True, out = A @ in along one axis (a constant)."""
    a = np.zeros((n_out, n_in), dtype=np.float32)
    for i in range(n_out):
        src = i * (n_in - 1) / (n_out - 1) if n_out > 1 else 0.0
        lo = min(int(src), n_in - 1)
        hi = min(lo + 1, n_in - 1)
        w = src - lo
        a[i, lo] += 1.0 - w
        a[i, hi] += w
    return torch.from_numpy(a)


def up(x, size):
    """Bilinear upsampling with align_corners=True, as ONNX Resize or (exactly the same
    interpolation) as two MatMuls with constant matrices, for engines without a fast Resize."""
    if not RESIZE_AS_MATMUL:
        return F.interpolate(x, size=size, mode="bilinear", align_corners=True)
    # All sizes are fixed by the contract: plain ints here, so the matrices export as constants.
    ah = interp_matrix(int(size[0]), int(x.shape[2]))
    aw = interp_matrix(int(size[1]), int(x.shape[3]))
    return torch.matmul(torch.matmul(ah, x), aw.t())


class BlazePose(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Sequential(nn.Conv2d(2, 16, 3, 2, 1, bias=True), nn.ReLU())
        self.backbone1 = nn.ModuleList([
            BlazeBlock(16, 32, 3), BlazeBlock(32, 64, 4),
            BlazeBlock(64, 128, 5), BlazeBlock(128, 192, 6),
        ])
        widths = [(192, 192), (384, 128), (256, 64), (128, 32)]
        self.heatmap_decoder = nn.ModuleList([DecoderStage(a, b) for a, b in widths])
        self.segmentation_decoder = nn.ModuleList([DecoderStage(a, b) for a, b in widths])
        self.heatmap_head = Head(64, JOINTS)
        self.segmentation_head = Head(64, 1)
        self.joint_regressor_hms = JointRegressor()

    @staticmethod
    def decode(stages, skips):
        """skips: [f1 48x64, f2 24x32, f3 12x16, f4 6x8]. Returns the 64@48x64 features and
        the stage outputs (before their skip concatenation)."""
        x = skips[3]
        outs = []
        for i, stage in enumerate(stages):
            y = stage(x)
            outs.append(y)
            x = torch.cat([y, skips[3 - i]], dim=1)
            if i < 3:
                x = up(x, (x.shape[2] * 2, x.shape[3] * 2))
        return x, outs

    def forward(self, x):
        x = self.conv1(x)
        skips = []
        for block in self.backbone1:
            x = block(x)
            skips.append(x)
        h, h_outs = self.decode(self.heatmap_decoder, skips)
        s, _ = self.decode(self.segmentation_decoder, skips)
        size = (OUT_H, OUT_W)
        terms = [F.relu(self.heatmap_head(h))] + [up(o[:, :JOINTS], size) for o in h_outs[1:3]]
        terms.append(h_outs[3][:, :JOINTS])
        heatmaps = sum(terms) / len(terms)
        seg = torch.sigmoid(self.segmentation_head(s))
        j3d = self.joint_regressor_hms(heatmaps)
        return j3d, heatmaps, seg


class ConfidenceNetwork(nn.Module):
    def __init__(self):
        super().__init__()
        self.network = nn.Sequential(
            nn.Conv2d(1, 16, 3, 1, 1), nn.PReLU(),
            nn.Conv2d(16, 32, 3, 1, 1), nn.PReLU(),
            nn.Conv2d(32, 64, 3, 1, 1), nn.PReLU(),
            nn.Conv2d(64, 1, 1, bias=False),
        )

    def forward(self, key):
        return self.network(key)


class Eros(nn.Module):
    def __init__(self):
        super().__init__()
        self.confidence_network = ConfidenceNetwork()


class EgoHPE(nn.Module):
    """The authors' module tree: blaze_pose (network) and EROS (confidence decoder)."""

    def __init__(self):
        super().__init__()
        self.blaze_pose = BlazePose()
        self.EROS = Eros()


class SingleStep(nn.Module):
    """hmdkit's single-step contract: the whole recurrence step of facts section 5."""

    def __init__(self, model, stateless=False):
        super().__init__()
        self.model = model
        self.stateless = stateless

    def forward(self, lnes, buffer=None, key=None):
        if self.stateless:
            buffer = torch.zeros_like(lnes)
            key = torch.ones(lnes.shape[0], 1, OUT_H, OUT_W)
        conf = torch.sigmoid(key * self.model.EROS.confidence_network(key))
        conf = up(conf, (LNES_H, LNES_W))
        combined = buffer * conf + lnes
        # Per-sample min and max with explicit axes: tract 0.23 treats an axes-less
        # ReduceMin/ReduceMax as a no-op.
        lo = torch.amin(combined, dim=(1, 2, 3), keepdim=True)
        span = torch.amax(combined, dim=(1, 2, 3), keepdim=True) - lo
        # Guard the authors' min-max against an all-constant frame (their code gives NaN).
        span = torch.where(span > 0, span, torch.ones_like(span))
        combined = (combined - lo) / span
        j3d, heatmaps, seg = self.model.blaze_pose(combined)
        if self.stateless:
            return j3d, heatmaps, seg
        return j3d, heatmaps, seg, combined, seg.clone()


def read_keys(path):
    rows = []
    for line in open(path).read().splitlines():
        if line.startswith("#") or line.startswith("key\t") or not line.strip():
            continue
        key, shape, dtype = line.split("\t")
        rows.append((key, list(ast.literal_eval(shape)), dtype))
    return rows


def check_keys(model, path):
    expected = read_keys(path)
    state = model.state_dict()
    found = [(k, list(v.shape), str(v.dtype).replace("torch.", "")) for k, v in state.items()]
    ok = True
    if [k for k, _, _ in found] != [k for k, _, _ in expected]:
        missing = sorted(set(k for k, _, _ in expected) - set(state))
        extra = sorted(set(state) - set(k for k, _, _ in expected))
        print(f"key mismatch: missing {missing}, unexpected {extra}")
        ok = False
    exp = {k: (s, d) for k, s, d in expected}
    for k, s, d in found:
        if k in exp and exp[k] != (s, d):
            print(f"{k}: expected {exp[k]}, found {(s, d)}")
            ok = False
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    print(f"{len(found)} keys (expected {len(expected)}), {params} trainable parameters "
          f"(expected {TRAINABLE_PARAMETERS})")
    return ok and params == TRAINABLE_PARAMETERS and len(found) == len(expected)


def load_checkpoint(model, path):
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(ckpt, dict) and "best_state_dict" in ckpt:
        ckpt = ckpt["best_state_dict"]
    state = model.state_dict()
    missing = [k for k in state if k not in ckpt]
    extra = [k for k in ckpt if k not in state]
    wrong = [f"{k}: {list(ckpt[k].shape)} (expected {list(state[k].shape)})"
             for k in state if k in ckpt and ckpt[k].shape != state[k].shape]
    if missing or extra or wrong:
        sys.exit(f"{path}: not an EventEgo3D++ checkpoint: missing {missing}, "
                 f"unexpected {extra}, wrong shapes {wrong}")
    model.load_state_dict(ckpt, strict=True)


def seeded_model(seed):
    torch.manual_seed(seed)
    model = EgoHPE()
    gen = torch.Generator().manual_seed(seed + 1)
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
            m.running_mean.copy_(0.1 * torch.randn(m.running_mean.shape, generator=gen))
            m.running_var.copy_(0.5 + torch.rand(m.running_var.shape, generator=gen))
    return model


def random_lnes(rng):
    """A sparse LNES-like frame: about 5 % of the pixels carry a value in (0, 1]."""
    frame = np.zeros((1, 2, LNES_H, LNES_W), dtype=np.float32)
    hit = rng.random(frame.shape) < 0.05
    frame[hit] = rng.random(hit.sum()).astype(np.float32)
    return frame


def write_reference(onnx_path, out, steps, stateless, seed):
    import onnxruntime as ort

    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed)
    buffer = np.zeros((1, 2, LNES_H, LNES_W), dtype=np.float32)
    key = np.ones((1, 1, OUT_H, OUT_W), dtype=np.float32)
    arrays = {}
    for k in range(steps):
        lnes = random_lnes(rng)
        feeds = {"lnes": lnes} if stateless else {"lnes": lnes, "buffer": buffer, "key": key}
        names = [o.name for o in sess.get_outputs()]
        outs = dict(zip(names, sess.run(None, feeds)))
        arrays[f"lnes_{k}"] = lnes
        for name in ("j3d", "heatmaps", "seg"):
            arrays[f"{name}_{k}"] = outs[name]
        if not stateless:
            buffer, key = outs["buffer_out"], outs["key_out"]
            arrays[f"buffer_out_{k}"] = buffer
    np.savez_compressed(out, **arrays)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", nargs="?")
    ap.add_argument("--checkpoint")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stateless", action="store_true")
    ap.add_argument("--reference")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--check-keys")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--matmul-upsample", action="store_true",
                    help="export upsampling as two constant MatMuls instead of ONNX Resize")
    args = ap.parse_args()
    global RESIZE_AS_MATMUL
    RESIZE_AS_MATMUL = args.matmul_upsample

    model = seeded_model(args.seed)
    if args.check_keys:
        sys.exit(0 if check_keys(model, args.check_keys) else 1)
    if not args.out:
        ap.error("OUT.onnx is required")
    if args.opset < 11:
        ap.error("opset >= 11 is required (bilinear upsampling must export as Resize)")
    if args.checkpoint:
        load_checkpoint(model, args.checkpoint)
    model.eval()
    step = SingleStep(model, args.stateless).eval()
    lnes = torch.zeros(1, 2, LNES_H, LNES_W)
    if args.stateless:
        inputs, in_names = (lnes,), ["lnes"]
        out_names = ["j3d", "heatmaps", "seg"]
    else:
        inputs = (lnes, torch.zeros(1, 2, LNES_H, LNES_W), torch.ones(1, 1, OUT_H, OUT_W))
        in_names = ["lnes", "buffer", "key"]
        out_names = ["j3d", "heatmaps", "seg", "buffer_out", "key_out"]
    with torch.no_grad():
        torch.onnx.export(step, inputs, args.out, input_names=in_names, output_names=out_names,
                          opset_version=args.opset, dynamo=False, do_constant_folding=True)
    declare_j3d_frame(args.out)
    if args.reference:
        write_reference(args.out, args.reference, args.steps, args.stateless, args.seed + 2)


def declare_j3d_frame(path):
    """Record the frame of `j3d` in the model's metadata (docs/model.md): the network is
    exported unchanged, and a network trained with the authors' code predicts their training
    frame (x right, y up, z backward: their loader rotates the ground truth 180 deg about x).
    `hmdkit run` reads the entry and turns the joints into its camera frame."""
    import onnx
    m = onnx.load(path)
    del m.metadata_props[:]
    entry = m.metadata_props.add()
    entry.key, entry.value = "hmdkit.j3d_frame", "eventego3d_training"
    onnx.save(m, path)


if __name__ == "__main__":
    main()
