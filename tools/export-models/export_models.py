#!/usr/bin/env python3
"""Export ImageNet backbones shipped in PyPI wheels to ONNX, and check each export.

    export_models.py --lite0-pth F --mobilenetv2-pth F --photos DIR --labels F --out DIR [--check]

For each backbone writes OUT/<name>.onnx (input `input` [N,3,S,S]; outputs `logits` [N,1000]
and the pooled `features`) and OUT/<name>.toml (the posepipe backbone config: model file,
input size, normalization). Then checks, on the photos coffee.png and chelsea.png:
  * onnxruntime's logits against a float64 numpy forward pass: max |difference| <= 1e-4;
  * top-5 classes: coffee must show an espresso or a cup, chelsea a cat class.
EfficientNet-Lite0 is also quantized to int8 (quantize.py: OUT/efficientnet-lite0-int8.onnx and
its config), checked by the same top-5 test and against the fp32 model on held-out crops
(logit correlation >= quantize.MIN_LOGIT_CORRELATION).
It writes OUT/parity.json (the numbers) and OUT/parity/<name>.{input,logits}.f32 (a
preprocessed tensor and onnxruntime-python's logits for it, so the Rust side can be checked
against the same tensor). With --check it exports nothing and re-checks existing files.
Exit status 1 when any check fails. Only numpy, onnx and onnxruntime are imported.
"""

import argparse
import json
import os
import struct
import sys
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nets  # noqa: E402
import numpy_forward  # noqa: E402
import quantize  # noqa: E402
import torch_legacy  # noqa: E402

MAX_LOGIT_DIFF = 1e-4
INPUT_SIZE = 224
COFFEE_OK = {967, 968, 504}  # espresso, cup, coffee mug
CAT_CLASSES = set(range(281, 286))  # tabby, tiger cat, Persian, Siamese, Egyptian cat

BACKBONES = {
    "efficientnet-lite0": dict(build=nets.efficientnet_lite0, mean=[127.0] * 3, std=[128.0] * 3,
                               arg="lite0_pth"),
    "mobilenetv2": dict(build=nets.mobilenet_v2, mean=[123.675, 116.28, 103.53],
                        std=[58.395, 57.12, 57.375], arg="mobilenetv2_pth"),
}
# int8 models (quantize.py) of an exported backbone: name -> the fp32 backbone it is made from.
INT8 = {"efficientnet-lite0-int8": "efficientnet-lite0"}
BACKBONES.update({n: dict(BACKBONES[src], int8_of=src) for n, src in INT8.items()})


def read_png_rgb(path):
    """8-bit grey/RGB (with or without alpha) non-interlaced PNG -> uint8 [H,W,3] (enough for
    the photos used here; grey is repeated in the three channels)."""
    data = open(path, "rb").read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, hdr = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    w, h, depth, ctype, _, _, interlace = hdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(ctype)
    if depth != 8 or channels is None or interlace:
        raise ValueError(f"{path}: only 8-bit grey or RGB (alpha allowed) non-interlaced PNG")
    raw = zlib.decompress(idat)
    stride = w * channels
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:  # sub, average, paeth depend on the pixel to the left: go pixel by pixel
            cur = np.zeros(stride, np.int32)
            for x in range(stride):
                a = cur[x - channels] if x >= channels else 0
                b = prev[x]
                c = prev[x - channels] if x >= channels else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) >> 1
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + pred) & 255
        out[y] = cur
        prev = cur
    img = out.reshape(h, w, channels).astype(np.uint8)
    return np.repeat(img[:, :, :1], 3, axis=2) if channels < 3 else img[:, :, :3]


def resize_bilinear(img, oh, ow):
    """Half-pixel-centre bilinear resize of float [H,W,C]."""
    h, w = img.shape[:2]
    ys = np.clip((np.arange(oh) + 0.5) * h / oh - 0.5, 0, h - 1)
    xs = np.clip((np.arange(ow) + 0.5) * w / ow - 0.5, 0, w - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    wy, wx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = img[y0][:, x0] * (1 - wx) + img[y0][:, x1] * wx
    bot = img[y1][:, x0] * (1 - wx) + img[y1][:, x1] * wx
    return top * (1 - wy) + bot * wy


def preprocess(rgb, mean, std, size=INPUT_SIZE):
    """Shorter side to size*256/224, centre crop size x size, (pixel - mean) / std, NCHW."""
    h, w = rgb.shape[:2]
    short = round(size * 256 / 224)
    nh, nw = (short, round(w * short / h)) if h <= w else (round(h * short / w), short)
    img = resize_bilinear(rgb.astype(np.float64), nh, nw)
    t, l = (nh - size) // 2, (nw - size) // 2
    img = img[t:t + size, l:l + size]
    img = (img - np.array(mean)) / np.array(std)
    return img.transpose(2, 0, 1)[None].astype(np.float32)


def write_config(path, name):
    b = BACKBONES[name]
    with open(path, "w") as f:
        f.write(f"""# posepipe backbone config, written by tools/export-models/export_models.py.
# Any ImageNet ONNX classifier drops in with a file like this one.
name = "{name}"
# ONNX file, relative to this config.
model = "{name}.onnx"
input = "input"
# The paper's colour feature: the 1000 ImageNet logits. "features" is the pooled layer.
output = "logits"
input_size = {INPUT_SIZE}
# value = (pixel - mean) / std, per RGB channel, pixel in 0-255.
mean_rgb = {b['mean']}
std_rgb = {b['std']}
""")


def check_photos(name, model_path, photos, labels, parity_dir, reference=None):
    """Top-5 classes of the photos through onnxruntime (coffee must show an espresso or a cup,
    chelsea a cat); with `reference` (the float64 layer list) the max |logit difference| to
    the numpy forward pass too. Writes coffee's tensor and logits for the Rust-side check."""
    import onnxruntime as ort

    sess = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    b = BACKBONES[name]
    report = dict(top5={}, ok=True)
    for photo, ok_set in (("coffee.png", COFFEE_OK), ("chelsea.png", CAT_CLASSES)):
        x = preprocess(read_png_rgb(os.path.join(photos, photo)), b["mean"], b["std"])
        logits_ort, feats_ort = sess.run(["logits", "features"], {"input": x})
        if reference is not None:
            feats_np, logits_np = numpy_forward.forward(reference, x.astype(np.float64))
            diff = float(np.abs(logits_ort - logits_np).max())
            fdiff = float(np.abs(feats_ort - feats_np).max())
            report["max_abs_logit_diff"] = max(report.get("max_abs_logit_diff", 0.0), diff)
            report["max_abs_feature_diff"] = max(report.get("max_abs_feature_diff", 0.0), fdiff)
        top = [int(i) for i in np.argsort(-logits_ort[0])[:5]]
        report["top5"][photo] = [[i, labels[i]] for i in top]
        if not ok_set & set(top):
            report["ok"] = False
            report.setdefault("failures", []).append(f"{photo}: top-5 {top} misses {sorted(ok_set)}")
        if photo == "coffee.png":
            os.makedirs(parity_dir, exist_ok=True)
            x.tofile(os.path.join(parity_dir, f"{name}.input.f32"))
            logits_ort.astype(np.float32).tofile(os.path.join(parity_dir, f"{name}.logits.f32"))
    if report.get("max_abs_logit_diff", 0.0) > MAX_LOGIT_DIFF:
        report["ok"] = False
        report.setdefault("failures", []).append(
            f"max |logit difference| {report['max_abs_logit_diff']:.2e} > {MAX_LOGIT_DIFF}")
    return report


def export_int8(name, source, out, photos, check_only):
    """The int8 model of `source` (quantize.py), unless `check_only`; its agreement with the
    fp32 model on held-out crops of the calibration photos (another seed)."""
    b = BACKBONES[source]
    prep = lambda img: preprocess(img, b["mean"], b["std"])  # noqa: E731
    fp32_path, int8_path = (os.path.join(out, f"{n}.onnx") for n in (source, name))
    if not check_only:
        tensors = quantize.random_crops(photos, quantize.CALIBRATION_CROPS,
                                        quantize.CALIBRATION_SEED, prep, read_png_rgb)
        quantize.quantize(fp32_path, int8_path, tensors)
        write_config(os.path.join(out, f"{name}.toml"), name)
    held_out = quantize.random_crops(photos, 48, quantize.CALIBRATION_SEED + 1, prep, read_png_rgb)
    return quantize.agreement(fp32_path, int8_path, held_out)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--lite0-pth", required=True)
    ap.add_argument("--mobilenetv2-pth", required=True)
    ap.add_argument("--photos", required=True, help="folder with coffee.png and chelsea.png")
    ap.add_argument("--labels", required=True, help="imagenet1k_clean_names.json")
    ap.add_argument("--out", required=True)
    ap.add_argument("--check", action="store_true", help="re-check existing exports only")
    args = ap.parse_args()

    labels = json.load(open(args.labels))
    os.makedirs(args.out, exist_ok=True)
    reports = {}
    for name, b in BACKBONES.items():
        model_path = os.path.join(args.out, f"{name}.onnx")
        parity_dir = os.path.join(args.out, "parity")
        if "int8_of" in b:
            agree = export_int8(name, b["int8_of"], args.out, args.photos, args.check)
            r = reports[name] = check_photos(name, model_path, args.photos, labels, parity_dir)
            r["against_fp32"] = agree
            if agree["logit_correlation"] < quantize.MIN_LOGIT_CORRELATION:
                r["ok"] = False
                r.setdefault("failures", []).append(
                    f"logit correlation with {b['int8_of']} {agree['logit_correlation']:.4f} "
                    f"< {quantize.MIN_LOGIT_CORRELATION}")
            summary = (f"against {b['int8_of']}: logit correlation "
                       f"{agree['logit_correlation']:.4f}, top-1 agreement "
                       f"{agree['top1_agreement']:.2f} on {agree['crops']} crops")
        else:
            layers = b["build"](torch_legacy.load(getattr(args, b["arg"])))
            if not args.check:
                import onnx_build
                import onnx

                onnx.save(onnx_build.build(layers, name, INPUT_SIZE), model_path)
                write_config(os.path.join(args.out, f"{name}.toml"), name)
            r = reports[name] = check_photos(name, model_path, args.photos, labels, parity_dir,
                                             reference=layers)
            summary = f"max |logit diff| {r['max_abs_logit_diff']:.2e}"
        print(f"{name}: {summary}  "
              f"{'ok' if r['ok'] else 'FAILED: ' + '; '.join(r['failures'])}")
        for photo, top in r["top5"].items():
            print(f"  {photo}: " + ", ".join(f"{label} ({i})" for i, label in top))
    with open(os.path.join(args.out, "parity.json"), "w") as f:
        json.dump(reports, f, indent=1)
    return 0 if all(r["ok"] for r in reports.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
