#!/usr/bin/env python3
"""Reference outputs of OpenCV for the deterministic parts of posemble's photometric augmentation
(src/train/augment/), read by tests/it/train_augment.rs.

Run (throw-away environment, not part of the build):
    pip install --target /tmp/cv2 opencv-python-headless numpy
    PYTHONPATH=/tmp/cv2 python3 tests/data/augment/make_reference.py          # writes reference.json
    PYTHONPATH=/tmp/cv2 python3 tests/data/augment/make_reference.py --exhaustive /tmp/cv2dump
The second form also writes every uint8 colour through RGB->Lab, Lab->RGB, RGB->grey, RGB->HSV,
HSV->RGB and ISONoise's noiseless float HLS round trip as raw
files for the ignored test
`train_augment::exhaustive_colour_conversions_match_opencv_dump`.

The albumentations 1.1.0 functions are restated here from its source (functional.py) with the same cv2 and
numpy calls, so no albumentations install is needed. Inputs come from numpy RandomState(seed) and are stored
beside the outputs.
"""
import json
import os
import sys

import cv2
import numpy as np

rs = np.random.RandomState(20240613)


def img(h, w, c=3):
    return rs.randint(0, 256, size=(h, w, c) if c else (h, w)).astype(np.uint8)


def smooth_plane(h, w):
    """A plane with structure (gradients, a blob, noise) so CLAHE tiles differ."""
    y, x = np.mgrid[0:h, 0:w]
    v = 40 + 120 * x / max(w - 1, 1) + 60 * np.exp(-((x - w / 3) ** 2 + (y - h / 2) ** 2) / (0.1 * w * h))
    v = v + rs.normal(0, 12, size=(h, w))
    return np.clip(v, 0, 255).astype(np.uint8)


def L(a):
    a = np.asarray(a).reshape(-1)
    if a.dtype == np.float32:  # shortest repr that round-trips the f32
        return [float(str(x)) for x in a]
    return a.tolist()


# albumentations 1.1.0 functional.py, uint8 paths
def adjust_brightness(img, factor):
    lut = np.arange(0, 256) * factor
    lut = np.clip(lut, 0, 255).astype(np.uint8)
    return cv2.LUT(img, lut)


def adjust_contrast(img, factor):
    mean = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).mean()
    lut = np.arange(0, 256) * factor
    lut = lut + mean * (1 - factor)
    lut = np.clip(lut, 0, 255).astype(np.uint8)
    return cv2.LUT(img, lut)


def adjust_saturation(img, factor):
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    gray = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
    return cv2.addWeighted(img, factor, gray, 1 - factor, gamma=0)


def adjust_hue(img, factor):
    img = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    lut = np.arange(0, 256, dtype=np.int16)
    lut = np.mod(lut + 180 * factor, 180).astype(np.uint8)
    img[..., 0] = cv2.LUT(img[..., 0], lut)
    return cv2.cvtColor(img, cv2.COLOR_HSV2RGB)


def clahe_rgb(img, clip_limit):
    clahe_mat = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(8, 8))
    img = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    img[:, :, 0] = clahe_mat.apply(img[:, :, 0])
    return cv2.cvtColor(img, cv2.COLOR_LAB2RGB)


def unsharpen(img, k, strength):  # surfemb/data/tfms.py, with the draws given
    blur = cv2.GaussianBlur(img, (k, k), k / 3)
    return cv2.addWeighted(img, 1 + strength, blur, -strength, 0)


def main():
    ref = {"opencv": cv2.__version__, "numpy": np.__version__}

    cases = []
    for (h, w) in [(7, 9), (1, 1), (2, 5), (5, 1)]:
        a = img(h, w)
        cases.append({"w": w, "h": h, "ksize": 3, "sigma": 0.0, "input": L(a),
                      "output": L(cv2.GaussianBlur(a, (3, 3), 0))})
    for k in (3, 5, 7):
        for (h, w) in [(11, 13), (2, 3)]:
            a = img(h, w)
            cases.append({"w": w, "h": h, "ksize": k, "sigma": k / 3, "input": L(a),
                          "output": L(cv2.GaussianBlur(a, (k, k), k / 3))})
    ref["gaussian_blur"] = cases

    ref["gaussian_kernel"] = [{"ksize": k, "sigma": k / 3, "kernel": L(cv2.getGaussianKernel(k, k / 3, ktype=cv2.CV_64F))}
                              for k in (3, 5, 7)]

    cases = []
    for k, s in [(3, 0.7), (5, 1.3), (7, 1.9)]:
        a = img(6, 40)
        cases.append({"w": 40, "h": 6, "ksize": k, "strength": s, "input": L(a), "output": L(unsharpen(a, k, s))})
    ref["unsharpen"] = cases

    cases = []
    for (h, w) in [(9, 10), (6, 37), (3, 3), (4, 2), (2, 6)]:
        b = img(h, w, 0)
        cases.append({"w": w, "h": h, "input": L(b),
                      "bilinear_bgr": L(cv2.cvtColor(b, cv2.COLOR_BAYER_BG2BGR)),
                      "edge_aware_bgr": L(cv2.cvtColor(b, cv2.COLOR_BAYER_BG2BGR_EA))})
    ref["demosaic"] = cases

    cases = []
    for (h, w, clip) in [(29, 37, 1.0), (29, 37, 2.5), (29, 37, 4.0), (24, 32, 2.0), (3, 5, 3.0), (16, 21, 1.7)]:
        p = smooth_plane(h, w)
        out = cv2.createCLAHE(clipLimit=clip, tileGridSize=(8, 8)).apply(p)
        cases.append({"w": w, "h": h, "clip": clip, "input": L(p), "output": L(out)})
    ref["clahe_gray"] = cases

    cases = []
    for (h, w, clip) in [(20, 30, 2.7), (9, 11, 1.2)]:
        a = np.stack([smooth_plane(h, w), smooth_plane(h, w)[::-1], smooth_plane(h, w)[:, ::-1]], axis=-1)
        a = np.ascontiguousarray(a)
        cases.append({"w": w, "h": h, "clip": clip, "input": L(a), "output": L(clahe_rgb(a, clip))})
    ref["clahe_rgb"] = cases

    rgb = img(1, 300)
    lab = img(1, 300)
    ref["lab"] = {"rgb": L(rgb), "rgb_to_lab": L(cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)),
                  "lab": L(lab), "lab_to_rgb": L(cv2.cvtColor(lab, cv2.COLOR_LAB2RGB))}

    hsv = img(3, 40)
    hsv[..., 0] = rs.randint(0, 180, size=(3, 40))
    ref["hsv"] = {"rgb": L(rgb), "rgb_to_hsv": L(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)),
                  "gray": L(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)),
                  "hsv_w": 40, "hsv_h": 3, "hsv": L(hsv), "hsv_to_rgb": L(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))}

    rgb = rgb[:, :150]
    f = (rgb.astype(np.float32) * np.float32(1 / 255)).reshape(1, -1, 3)
    hls = cv2.cvtColor(f, cv2.COLOR_RGB2HLS)
    hls2 = hls.copy()
    hls2[..., 0] = rs.uniform(0, 360, size=hls2.shape[:2]).astype(np.float32)
    ref["hls"] = {"rgb": L(rgb), "rgb_to_hls": L(hls), "hls": L(hls2),
                  "hls_to_rgb": L(cv2.cvtColor(hls2, cv2.COLOR_HLS2RGB)),
                  "round_trip_u8": L((cv2.cvtColor(hls, cv2.COLOR_HLS2RGB) * 255).astype(np.uint8))}

    cases = []
    for op, fn, factors in [("brightness", adjust_brightness, (0.83, 1.17)),
                            ("contrast", adjust_contrast, (0.81, 1.19)),
                            ("saturation", adjust_saturation, (0.85, 1.15)),
                            ("hue", adjust_hue, (0.07, -0.03))]:
        for fac in factors:
            a = img(2, 40)
            cases.append({"op": op, "factor": fac, "w": 40, "h": 2, "input": L(a), "output": L(fn(a.copy(), fac))})
    ref["color_jitter"] = cases

    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "reference.json"), "w") as fh:
        json.dump(ref, fh, separators=(",", ":"))

    if len(sys.argv) == 3 and sys.argv[1] == "--exhaustive":
        out = sys.argv[2]
        os.makedirs(out, exist_ok=True)
        allc = np.arange(1 << 24, dtype=np.uint32)
        cube = np.stack([(allc >> 16) & 255, (allc >> 8) & 255, allc & 255], axis=-1).astype(np.uint8).reshape(4096, 4096, 3)
        cv2.cvtColor(cube, cv2.COLOR_RGB2LAB).tofile(os.path.join(out, "rgb_to_lab.u8"))
        cv2.cvtColor(cube, cv2.COLOR_LAB2RGB).tofile(os.path.join(out, "lab_to_rgb.u8"))
        cv2.cvtColor(cube, cv2.COLOR_RGB2HSV).tofile(os.path.join(out, "rgb_to_hsv.u8"))
        cv2.cvtColor(cube, cv2.COLOR_RGB2GRAY).tofile(os.path.join(out, "rgb_to_gray.u8"))
        hsvc = cube.reshape(-1, 3).copy()
        hsvc[:, 0] = hsvc[:, 0] % 180
        # rows of 4096 px: all through the 32-px SIMD blocks; rows of 31 px: all scalar
        cv2.cvtColor(hsvc.reshape(4096, 4096, 3), cv2.COLOR_HSV2RGB).tofile(os.path.join(out, "hsv_to_rgb_simd.u8"))
        tail = hsvc[: 31 * 65536].reshape(65536, 31, 3)
        cv2.cvtColor(tail, cv2.COLOR_HSV2RGB).tofile(os.path.join(out, "hsv_to_rgb_tail31.u8"))
        f = cube.astype(np.float32) * np.float32(1 / 255)
        rt = cv2.cvtColor(cv2.cvtColor(f, cv2.COLOR_RGB2HLS), cv2.COLOR_HLS2RGB) * 255
        rt.astype(np.uint8).tofile(os.path.join(out, "hls_round_trip.u8"))
        f7 = f.reshape(-1, 3)[: 7 * (1 << 21)].reshape(-1, 7, 3)  # rows of 7 px: all scalar
        rt7 = cv2.cvtColor(cv2.cvtColor(f7, cv2.COLOR_RGB2HLS), cv2.COLOR_HLS2RGB) * 255
        rt7.astype(np.uint8).tofile(os.path.join(out, "hls_round_trip_tail7.u8"))
        cv2.cvtColor(f.reshape(-1, 3)[: 1 << 22].reshape(1024, 4096, 3), cv2.COLOR_RGB2HLS).tofile(
            os.path.join(out, "rgb_to_hls_simd.f32"))
        cv2.cvtColor(f7[: 1 << 19], cv2.COLOR_RGB2HLS).tofile(os.path.join(out, "rgb_to_hls_tail7.f32"))


if __name__ == "__main__":
    main()
