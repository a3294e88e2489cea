"""ImageNet backbones as a flat layer list built from a state dict.

One description feeds both the ONNX builder and the numpy reference forward pass, so the
parity check tests the ONNX encoding (padding, layout, BatchNorm folding) against plain
numpy operations, and the top-5 check on real photos tests the description itself.

Layers:
  ("conv", dict(w, bn=(gamma, beta, mean, var, eps), stride, groups, pad, relu6))
      pad is "same" (TensorFlow: out = ceil(in / stride), the odd pixel padded at the end)
      or an int (symmetric).
  ("residual_begin",) / ("residual_end",): add the tensor saved at begin to the current one.
  ("pool",): global average pool, marks the `features` output.
  ("linear", dict(w, b)): the classifier, marks the `logits` output.
"""


def _bn(sd, prefix, eps):
    return (sd[prefix + ".weight"], sd[prefix + ".bias"], sd[prefix + ".running_mean"],
            sd[prefix + ".running_var"], eps)


def _conv(sd, wkey, bn_prefix, eps, stride, pad, relu6):
    w = sd[wkey]
    groups = w.shape[0] if w.shape[1] == 1 and w.shape[0] > 1 else 1
    return ("conv", dict(w=w, bn=_bn(sd, bn_prefix, eps), stride=stride, groups=groups, pad=pad,
                         relu6=relu6))


# EfficientNet-Lite0 stages: (repeats, kernel, stride, expand, in, out).
LITE0_STAGES = [(1, 3, 1, 1, 32, 16), (2, 3, 2, 6, 16, 24), (2, 5, 2, 6, 24, 40),
                (3, 3, 2, 6, 40, 80), (3, 5, 1, 6, 80, 112), (4, 5, 2, 6, 112, 192),
                (1, 3, 1, 6, 192, 320)]


def efficientnet_lite0(sd):
    eps = 1e-3
    layers = [_conv(sd, "_conv_stem.weight", "_bn0", eps, 2, "same", True)]
    b = 0
    for repeats, _k, stride, expand, cin, cout in LITE0_STAGES:
        for r in range(repeats):
            s, i = (stride, cin) if r == 0 else (1, cout)
            p = f"_blocks.{b}."
            skip = s == 1 and i == cout
            if skip:
                layers.append(("residual_begin",))
            if expand != 1:
                layers.append(_conv(sd, p + "_expand_conv.weight", p + "_bn0", eps, 1, "same", True))
            layers.append(_conv(sd, p + "_depthwise_conv.weight", p + "_bn1", eps, s, "same", True))
            layers.append(_conv(sd, p + "_project_conv.weight", p + "_bn2", eps, 1, "same", False))
            if skip:
                layers.append(("residual_end",))
            b += 1
    layers.append(_conv(sd, "_conv_head.weight", "_bn1", eps, 1, "same", True))
    layers.append(("pool",))
    layers.append(("linear", dict(w=sd["_fc.weight"], b=sd["_fc.bias"])))
    return layers


# torchvision MobileNetV2 settings: (expand t, out c, repeats n, stride s).
MOBILENETV2_SETTINGS = [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2),
                        (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)]


def mobilenet_v2(sd):
    eps = 1e-5
    layers = [_conv(sd, "features.0.0.weight", "features.0.1", eps, 2, 1, True)]
    f, cin = 1, 32
    for t, c, n, s in MOBILENETV2_SETTINGS:
        for r in range(n):
            stride = s if r == 0 else 1
            p = f"features.{f}.conv."
            skip = stride == 1 and cin == c
            if skip:
                layers.append(("residual_begin",))
            if t == 1:
                layers.append(_conv(sd, p + "0.0.weight", p + "0.1", eps, stride, 1, True))
                layers.append(_conv(sd, p + "1.weight", p + "2", eps, 1, 0, False))
            else:
                layers.append(_conv(sd, p + "0.0.weight", p + "0.1", eps, 1, 0, True))
                layers.append(_conv(sd, p + "1.0.weight", p + "1.1", eps, stride, 1, True))
                layers.append(_conv(sd, p + "2.weight", p + "3", eps, 1, 0, False))
            if skip:
                layers.append(("residual_end",))
            f, cin = f + 1, c
    layers.append(_conv(sd, "features.18.0.weight", "features.18.1", eps, 1, 0, True))
    layers.append(("pool",))
    layers.append(("linear", dict(w=sd["classifier.1.weight"], b=sd["classifier.1.bias"])))
    return layers
