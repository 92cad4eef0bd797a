#!/usr/bin/env python3
"""Run a model exported by `dlo export` with ONNX Runtime on a dataset split and print its
relative L3 error, as `dlo eval` prints it.

    pip install onnxruntime numpy
    python3 examples/python/predict_onnx.py --onnx mlp.onnx --dataset runs/datasets/two-wire-50

The model's input `row` [batch, 234] (double, or float for a model exported with
`--input f32`) is the paper's row up to the move: R_l_0 (9, row-major),
R_r_0 (9), t_l_0 (3), s_0 (64 x 3), R_l_1 (9), R_r_1 (9), t_l_1 (3). Its output `s_1`
[batch, 64, 3] is the predicted next state. The representation, whitening and any length
scaling are inside the model. A split file has 426 columns: those 234, after s_0, and then
the true s_1.

The relative error of a sample is L3(s_1, prediction) / L3(s_1, s_0). L3 is the distance the
paper uses: both polylines are parametrised by normalised arc length, and for each vertex of
one it takes the distance to the point of the other at the same parameter. The mean over the
vertices is taken both ways, and the two means are averaged.
"""
import argparse
import os
import sys

import numpy as np
import onnxruntime as ort

HALF = 9 + 9 + 3 + 192  # R_l, R_r, t_l, s: one state of a row
COLUMNS = 2 * HALF


def arc_params(p):
    """Normalised cumulative arc length at each vertex of polylines p [n, k, 3]."""
    seg = np.linalg.norm(np.diff(p, axis=1), axis=2)
    cum = np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    total = cum[:, -1:]
    uniform = np.broadcast_to(np.linspace(0.0, 1.0, p.shape[1]), cum.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, cum / np.where(total > 0, total, 1.0), uniform)


def one_way(a, ta, b, tb):
    """Mean over the vertices of a of the distance to b at the same normalised arc length."""
    n, k, _ = b.shape
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        j = np.clip(np.searchsorted(tb[i], ta[i], side="left") - 1, 0, k - 2)
        seg = tb[i][j + 1] - tb[i][j]
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(seg > 0, np.clip((ta[i] - tb[i][j]) / np.where(seg > 0, seg, 1.0), 0.0, 1.0), 0.0)
        q = b[i][j] + (b[i][j + 1] - b[i][j]) * f[:, None]
        out[i] = np.linalg.norm(a[i] - q, axis=1).mean()
    return out


def l3(a, b):
    """L3 distance between matching polylines a, b [n, 64, 3]."""
    ta, tb = arc_params(a), arc_params(b)
    return 0.5 * (one_way(a, ta, b, tb) + one_way(b, tb, a, ta))


def read_split(path):
    rows = np.loadtxt(path, comments="#", ndmin=2)
    if rows.shape[1] != COLUMNS:
        sys.exit(f"{path}: {rows.shape[1]} columns, expected {COLUMNS}")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--onnx", required=True, help="the model written by dlo export")
    ap.add_argument("--dataset", required=True, help="dataset folder, or the name of one under RUNS/datasets/")
    ap.add_argument("--split", default="test", choices=["train", "val", "test"])
    ap.add_argument("--runs", default="runs", help="the workbench's runs folder (default runs)")
    ap.add_argument("--batch", type=int, default=512, help="rows per ONNX Runtime call")
    a = ap.parse_args()

    folder = a.dataset if os.path.isdir(a.dataset) else os.path.join(a.runs, "datasets", a.dataset)
    rows = read_split(os.path.join(folder, f"{a.split}.tsv"))
    session = ort.InferenceSession(a.onnx, providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    # double unless the model was exported with --input f32
    dtype = np.float64 if session.get_inputs()[0].type == "tensor(double)" else np.float32

    x = np.concatenate([rows[:, :HALF], rows[:, HALF:HALF + 21]], axis=1).astype(dtype)
    s0 = rows[:, 21:HALF].reshape(-1, 64, 3)
    s1 = rows[:, HALF + 21:].reshape(-1, 64, 3)

    pred = np.concatenate(
        [session.run(["s_1"], {"row": x[i:i + a.batch]})[0] for i in range(0, len(x), a.batch)]
    ).astype(np.float64)

    rel = 100.0 * l3(s1, pred) / l3(s1, s0)
    l3_cm = 100.0 * l3(s1, pred)
    p = np.percentile(rel, [5, 25, 50, 75, 95])
    print(f"{meta.get('dlo.model', '?')} ({meta.get('dlo.representation', '?')}) on {os.path.basename(os.path.normpath(folder))} {a.split} ({len(rows)} samples), ONNX Runtime {ort.__version__}")
    print(f"  relative error [%]: median {p[2]:.2f}  mean {rel.mean():.2f}  p5 {p[0]:.2f}  p25 {p[1]:.2f}  p75 {p[3]:.2f}  p95 {p[4]:.2f}")
    print(f"  L3 [cm]: median {np.median(l3_cm):.3f}  mean {l3_cm.mean():.3f}")


if __name__ == "__main__":
    main()
