"""Layer list -> ONNX graph: BatchNorm folded into each Conv, ReLU6 as Clip."""

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


def build(layers, name, input_size):
    nodes, inits = [], []
    counter = [0]

    def fresh(prefix):
        counter[0] += 1
        return f"{prefix}_{counter[0]}"

    def const(arr, prefix):
        n = fresh(prefix)
        inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), n))
        return n

    six, zero = const(np.array(6.0, np.float32), "six"), const(np.array(0.0, np.float32), "zero")
    x = "input"
    saved = []
    for layer in layers:
        kind = layer[0]
        if kind == "conv":
            p = layer[1]
            gamma, beta, mean, var, eps = (np.asarray(v, np.float64) for v in p["bn"])
            scale = gamma / np.sqrt(var + eps)
            w = (p["w"].astype(np.float64) * scale[:, None, None, None]).astype(np.float32)
            b = (beta - mean * scale).astype(np.float32)
            k = w.shape[2]
            attrs = dict(kernel_shape=[k, k], strides=[p["stride"]] * 2, group=p["groups"])
            if p["pad"] == "same":
                attrs["auto_pad"] = "SAME_UPPER"  # TensorFlow "same": the odd pixel at the end
            else:
                attrs["pads"] = [p["pad"]] * 4
            y = fresh("conv")
            nodes.append(helper.make_node("Conv", [x, const(w, "w"), const(b, "b")], [y], **attrs))
            if p["relu6"]:
                z = fresh("relu6")
                nodes.append(helper.make_node("Clip", [y, zero, six], [z]))
                y = z
            x = y
        elif kind == "residual_begin":
            saved.append(x)
        elif kind == "residual_end":
            y = fresh("add")
            nodes.append(helper.make_node("Add", [x, saved.pop()], [y]))
            x = y
        elif kind == "pool":
            y = fresh("pool")
            nodes.append(helper.make_node("GlobalAveragePool", [x], [y]))
            nodes.append(helper.make_node("Flatten", [y], ["features"], axis=1))
            x = "features"
        elif kind == "linear":
            p = layer[1]
            nodes.append(helper.make_node("Gemm", [x, const(p["w"].astype(np.float32), "fc_w"),
                                                   const(p["b"].astype(np.float32), "fc_b")],
                                          ["logits"], transB=1))
    feat_dim = next(l[1]["w"].shape[1] for l in layers if l[0] == "linear")
    classes = next(l[1]["w"].shape[0] for l in layers if l[0] == "linear")
    graph = helper.make_graph(
        nodes, name, [helper.make_tensor_value_info("input", TensorProto.FLOAT,
                                                    ["N", 3, input_size, input_size])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["N", classes]),
         helper.make_tensor_value_info("features", TensorProto.FLOAT, ["N", feat_dim])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="posepipe-export-models")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model
