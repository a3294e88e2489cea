"""Static int8 quantization of an exported backbone with onnxruntime's own tools.

Per-channel int8 weights, uint8 activations, QDQ format (ONNX Runtime's CPU provider fuses each
DequantizeLinear -> Conv -> QuantizeLinear into an integer convolution). The stem convolution
(it sees the normalized pixels) and the final Gemm (it makes the logits, stage 1's features)
stay fp32: quantized they cost most of the agreement with the fp32 model, and they are a small
part of the work. The activation ranges
are calibrated (min/max) on seeded random crops of scikit-image's sample photos: none of them
comes from a dataset posepipe is measured on, so the calibration is not tuned to its test data.
"""

import os

import numpy as np

# scikit-image's sample photos (8-bit PNG), colour and grey: people, animals, objects, textures.
CALIBRATION_PHOTOS = [
    "astronaut.png", "chelsea.png", "coffee.png", "motorcycle_left.png", "motorcycle_right.png",
    "ihc.png", "color.png", "logo.png", "horse.png", "camera.png", "brick.png", "grass.png",
    "gravel.png", "coins.png",
]
CALIBRATION_CROPS = 288
CALIBRATION_SEED = 0
# The int8 model against its fp32 source on held-out crops (another seed): the logits'
# correlation must reach this, else the export fails.
MIN_LOGIT_CORRELATION = 0.97


def random_crops(photos_dir, n, seed, preprocess, read_png):
    """`n` preprocessed tensors [1,3,S,S] of square crops (a quarter of the shorter side to all
    of it, anywhere) of the calibration photos in turn."""
    photos = [read_png(os.path.join(photos_dir, p)) for p in CALIBRATION_PHOTOS]
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        img = photos[k % len(photos)]
        h, w = img.shape[:2]
        side = int(rng.integers(min(h, w) // 4, min(h, w) + 1))
        y, x = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
        out.append(preprocess(img[y:y + side, x:x + side]))
    return out


def quantize(fp32_path, out_path, tensors):
    """Writes the int8 QDQ model of `fp32_path` to `out_path`, calibrated on `tensors`, after
    onnxruntime's pre-processing (shape inference and graph optimization; the symbolic shape
    pass is skipped: it needs sympy, and the input size is fixed)."""
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.rest = iter(tensors)

        def get_next(self):
            x = next(self.rest, None)
            return None if x is None else {"input": x}

    import onnx

    prepared = out_path + ".pre.onnx"
    quant_pre_process(fp32_path, prepared, skip_symbolic_shape=True)
    try:
        # The exporter leaves nodes unnamed; quantize_static excludes nodes by name.
        model = onnx.load(prepared)
        for k, node in enumerate(model.graph.node):
            node.name = node.name or f"{node.op_type}_{k}"
        onnx.save(model, prepared)
        nodes = model.graph.node
        if nodes[0].op_type != "Conv":
            raise ValueError(f"{fp32_path}: the first node is {nodes[0].op_type}, not the stem Conv")
        fp32_nodes = [nodes[0].name] + [n.name for n in nodes if n.op_type == "Gemm"]
        quantize_static(prepared, out_path, Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, nodes_to_exclude=fp32_nodes)
    finally:
        os.remove(prepared)


def agreement(fp32_path, int8_path, tensors):
    """The int8 model's logits against the fp32 model's on `tensors`: their correlation and
    how often the two top-1 classes agree."""
    import onnxruntime as ort

    a, b = (ort.InferenceSession(p, providers=["CPUExecutionProvider"])
            for p in (fp32_path, int8_path))
    la = np.concatenate([a.run(["logits"], {"input": x})[0] for x in tensors])
    lb = np.concatenate([b.run(["logits"], {"input": x})[0] for x in tensors])
    return dict(logit_correlation=float(np.corrcoef(la.ravel(), lb.ravel())[0, 1]),
                top1_agreement=float(np.mean(la.argmax(1) == lb.argmax(1))),
                crops=len(tensors))
