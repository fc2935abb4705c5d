#!/usr/bin/env python3
"""onnxruntime's time per step on an hmdkit model, the baseline of `hmdkit bench run`.

Usage: ort_bench.py MODEL.onnx STEPS THREADS...
Runs the recurrence (buffer/key fed back) on seeded sparse LNES frames, after 3 warm-up steps,
and prints one JSON line per thread count: {"threads": n, "median_ms": m, "steps": k}.
"""
import json
import sys
import time

import numpy as np
import onnxruntime as ort


def main():
    model, steps = sys.argv[1], int(sys.argv[2])
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(8):
        f = np.zeros((1, 2, 192, 256), dtype=np.float32)
        hit = rng.random(f.shape) < 0.05
        f[hit] = rng.random(hit.sum()).astype(np.float32)
        frames.append(f)
    for threads in map(int, sys.argv[3:]):
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        s = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
        names = [i.name for i in s.get_inputs()]
        outs = [o.name for o in s.get_outputs()]
        buf = np.zeros((1, 2, 192, 256), dtype=np.float32)
        key = np.ones((1, 1, 48, 64), dtype=np.float32)
        times = []
        for k in range(steps + 3):
            feeds = {"lnes": frames[k % len(frames)]}
            if "buffer" in names:
                feeds["buffer"], feeds["key"] = buf, key
            t = time.perf_counter()
            r = dict(zip(outs, s.run(None, feeds)))
            dt = time.perf_counter() - t
            if "buffer_out" in r:
                buf, key = r["buffer_out"], r["key_out"]
            if k >= 3:
                times.append(dt * 1e3)
        print(json.dumps({"threads": threads, "median_ms": float(np.median(times)), "steps": steps}))


if __name__ == "__main__":
    main()
