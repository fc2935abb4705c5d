#!/usr/bin/env python3
"""Multiply-adds of one step of an ONNX model, by kind: the independent count that
tests/it/infer.rs checks hmdkit's (crates/hmdkit-kernels/src/roofline.rs) against.

Usage: count_multiply_adds.py MODEL.onnx [-v]
Shapes come from onnxruntime: every Conv and Gemm/MatMul output is made a graph output and
the model runs once on random inputs (free dimensions set to 1). A convolution does
output size x kernel size x input channels per group; a Gemm or MatMul, M x K x N.
Prints one JSON object: {"total": n, "by_kind": {...}}.
"""
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def main():
    model = onnx.load(sys.argv[1])
    weights = {i.name: list(i.dims) for i in model.graph.initializer}
    nodes = [n for n in model.graph.node if n.op_type in ("Conv", "Gemm", "MatMul")]
    del model.graph.output[:]
    for n in nodes:
        model.graph.output.append(
            onnx.helper.make_tensor_value_info(n.output[0], onnx.TensorProto.FLOAT, None)
        )
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feeds = {
        i.name: rng.random([d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
        for i in session.get_inputs()
    }
    by_kind = {}
    for n, out in zip(nodes, session.run(None, feeds)):
        if n.op_type == "Conv":
            o, i_per_group, kh, kw = weights[n.input[1]]
            group = next((a.i for a in n.attribute if a.name == "group"), 1)
            if group == 1:
                kind = "matrix products (1x1 convolutions, Gemm)" if kh * kw == 1 else "dense convolutions"
            else:
                kind = "depthwise convolutions" if i_per_group == 1 else "grouped convolutions"
            count = int(np.prod(out.shape)) * kh * kw * i_per_group
        else:
            kind = "matrix products (1x1 convolutions, Gemm)"
            w = weights[n.input[1]]
            trans_b = next((a.i for a in n.attribute if a.name == "transB"), 0)
            k = w[1] if (n.op_type == "Gemm" and trans_b) else w[0]
            count = int(np.prod(out.shape)) * k
        by_kind[kind] = by_kind.get(kind, 0) + count
        if "-v" in sys.argv:
            print(n.name, kind, out.shape, count, file=sys.stderr)
    print(json.dumps({"total": sum(by_kind.values()), "by_kind": by_kind}))


if __name__ == "__main__":
    main()
