"""Reference forward pass in float64 numpy, BatchNorm applied unfolded (the ONNX graph folds it)."""

import numpy as np


def _pads(size, k, stride, pad):
    if pad == "same":
        out = -(-size // stride)
        total = max((out - 1) * stride + k - size, 0)
        return total // 2, total - total // 2
    return pad, pad


def conv2d(x, w, stride, groups, pad):
    n, c, h, wd = x.shape
    o, _, k, _ = w.shape
    pt, pb = _pads(h, k, stride, pad)
    pl, pr = _pads(wd, k, stride, pad)
    x = np.pad(x, ((0, 0), (0, 0), (pt, pb), (pl, pr)))
    oh = (x.shape[2] - k) // stride + 1
    ow = (x.shape[3] - k) // stride + 1

    def tap(i, j):
        return x[:, :, i:i + stride * (oh - 1) + 1:stride, j:j + stride * (ow - 1) + 1:stride]

    if groups == c and w.shape[1] == 1:  # depthwise
        y = np.zeros((n, c, oh, ow))
        for i in range(k):
            for j in range(k):
                y += tap(i, j) * w[None, :, 0, i, j, None, None]
        return y
    if groups != 1:
        raise ValueError("only dense and depthwise convolutions")
    if k == 1:
        return np.einsum("nchw,oc->nohw", tap(0, 0), w[:, :, 0, 0])
    cols = np.stack([tap(i, j) for i in range(k) for j in range(k)], axis=2)  # n,c,k*k,oh,ow
    return np.einsum("nckhw,ock->nohw", cols, w.reshape(o, c, k * k))


def forward(layers, x):
    """x: float64 [N,3,S,S] preprocessed. Returns (features, logits)."""
    saved = []
    features = None
    for layer in layers:
        kind = layer[0]
        if kind == "conv":
            p = layer[1]
            x = conv2d(x, p["w"].astype(np.float64), p["stride"], p["groups"], p["pad"])
            gamma, beta, mean, var, eps = (np.asarray(v, np.float64) for v in p["bn"])
            x = (x - mean[:, None, None]) / np.sqrt(var[:, None, None] + eps) * gamma[:, None, None] \
                + beta[:, None, None]
            if p["relu6"]:
                x = np.clip(x, 0.0, 6.0)
        elif kind == "residual_begin":
            saved.append(x)
        elif kind == "residual_end":
            x = x + saved.pop()
        elif kind == "pool":
            x = x.mean(axis=(2, 3))
            features = x
        elif kind == "linear":
            x = x @ layer[1]["w"].astype(np.float64).T + layer[1]["b"]
    return features, x
