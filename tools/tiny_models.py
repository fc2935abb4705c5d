#!/usr/bin/env python3
"""Tiny ONNX models for hmdkit's contract tests (built with the onnx helper, no torch).

Usage: tiny_models.py OUT_DIR
  stateless_tiny.onnx    input lnes [1,2,192,256] -> j3d [1,16,3], where
                         j3d.flat[i] = (i + 1) * mean(lnes[0, i % 2]); metadata
                         hmdkit.j3d_frame = camera (its joints are taken as they are).
  stateless_tiny_undeclared.onnx   the same without the metadata entry (taken as the
                         authors' training frame: y and z change sign in `hmdkit run`).
  wrong_signature.onnx   input `input` [1,2,256,256] -> j3d [1,16,3] (breaks the contract).
"""
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def model(input_name, shape, path, j3d_frame=None):
    w = np.zeros((2, 48), dtype=np.float32)
    for i in range(48):
        w[i % 2, i] = i + 1
    nodes = [
        helper.make_node("ReduceMean", [input_name], ["m"], axes=[2, 3], keepdims=0),
        helper.make_node("MatMul", ["m", "w"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["j3d"]),
    ]
    graph = helper.make_graph(
        nodes, "tiny",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("j3d", TensorProto.FLOAT, [1, 16, 3])],
        initializer=[numpy_helper.from_array(w, "w"),
                     numpy_helper.from_array(np.array([1, 16, 3], dtype=np.int64), "shape")],
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    if j3d_frame:
        entry = m.metadata_props.add()
        entry.key, entry.value = "hmdkit.j3d_frame", j3d_frame
    onnx.checker.check_model(m)
    onnx.save(m, path)


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    model("lnes", [1, 2, 192, 256], os.path.join(out, "stateless_tiny.onnx"), "camera")
    model("lnes", [1, 2, 192, 256], os.path.join(out, "stateless_tiny_undeclared.onnx"))
    model("input", [1, 2, 256, 256], os.path.join(out, "wrong_signature.onnx"))


if __name__ == "__main__":
    main()
