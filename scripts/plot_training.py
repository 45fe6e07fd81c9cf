#!/usr/bin/env python3
"""Plot a training run as a PNG: its loss log (`<stem>.loss.csv` of
`rdd-colmap train`), the descriptor and keypoint losses as moving averages
over `--window` steps against the step; and, with `--eval`, the campaign's
evaluation log (models/training/campaign.eval.csv) below it: AUC@10 on the
measuring sets (mean of the three, one camera for a set and a camera an
image) and the mean verified inliers a pair, at `--eval-threshold`. Drawn
with OpenCV so that it runs in scripts/.venv-eval (created by
scripts/homography_benchmark.sh).

Usage: scripts/.venv-eval/bin/python scripts/plot_training.py LOSS_CSV OUT_PNG
           [--window N] [--title T] [--eval EVAL_CSV] [--eval-threshold P]
"""
import argparse
import csv
from collections import defaultdict

import cv2
import numpy as np

WIDTH, PANEL_HEIGHT = 900, 400
MARGIN = (70, 40, 20, 50)  # left, top, right, bottom
LOSSES = (("descriptor_loss", (200, 80, 30), "descriptor"), ("keypoint_loss", (30, 120, 220), "keypoint"))
CAMERAS = (("single", (40, 150, 40), "AUC@10, one camera"), ("default", (160, 60, 160), "AUC@10, a camera an image"))
FONT = cv2.FONT_HERSHEY_SIMPLEX


def moving_average(values, window):
    kernel = np.ones(window) / window
    return np.convolve(values, kernel, mode="valid")


def panel(curves, x_range, title, digits=2):
    """One plot: `curves` as (xs, ys, colour, label) on shared axes; points
    are marked where a curve has few of them (evaluations)."""
    w, h = WIDTH, PANEL_HEIGHT
    left, top, right, bottom = MARGIN
    image = np.full((h, w, 3), 255, np.uint8)
    lo = min(c[1].min() for c in curves)
    hi = max(c[1].max() for c in curves)
    scale = 10 ** digits / 10
    lo, hi = np.floor(lo * scale) / scale, np.ceil(hi * scale) / scale
    hi = hi if hi > lo else lo + 1 / scale
    (x0, x1) = x_range
    x_of = lambda s: int(left + (s - x0) / max(x1 - x0, 1) * (w - left - right))
    y_of = lambda v: int(top + (hi - v) / (hi - lo) * (h - top - bottom))
    for v in np.linspace(lo, hi, 6):
        cv2.line(image, (left, y_of(v)), (w - right, y_of(v)), (225, 225, 225), 1)
        cv2.putText(image, f"{v:.{digits}f}", (5, y_of(v) + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for s in np.linspace(x0, x1, 6):
        cv2.putText(image, f"{int(s)}", (x_of(s) - 15, h - bottom + 18), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(image, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for i, (xs, ys, colour, label) in enumerate(curves):
        points = np.array([[x_of(x), y_of(y)] for x, y in zip(xs, ys)], np.int32)
        cv2.polylines(image, [points], False, colour, 2, cv2.LINE_AA)
        if len(points) < 50:
            for p in points:
                cv2.circle(image, tuple(int(c) for c in p), 4, colour, -1, cv2.LINE_AA)
        cv2.putText(image, label, (w - right - 250, top + 20 + 18 * i), FONT, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(image, title, (left, top - 12), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, "step", (w // 2, h - 10), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return image


def loss_curves(path, window):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    steps = np.array([int(r["step"]) for r in rows])
    curves = []
    for column, colour, label in LOSSES:
        values = np.array([float(r[column]) for r in rows])
        if len(values) >= window and np.any(values != 0):
            curves.append((steps[window - 1:], moving_average(values, window), colour, label))
    return steps, curves


def evaluation_curves(path, threshold):
    """Per camera setting, the mean AUC@10 over the sets at each step where
    every set was scored; and the mean inliers a pair with one camera."""
    by_step = defaultdict(dict)
    with open(path) as f:
        for r in csv.DictReader(f):
            if r["min_confidence"] == threshold:
                by_step[(r["cameras"], int(r["step"]))][r["set"]] = r
    sets = max((len(v) for v in by_step.values()), default=0)
    auc = []
    for cameras, colour, label in CAMERAS:
        steps = sorted(s for (c, s), v in by_step.items() if c == cameras and len(v) == sets)
        if steps:
            means = [np.mean([float(r["auc10"]) for r in by_step[(cameras, s)].values()]) for s in steps]
            auc.append((np.array(steps), np.array(means), colour, label))
    steps = sorted(s for (c, s), v in by_step.items() if c == "single" and len(v) == sets)
    inliers = [np.mean([float(r["mean_inliers"]) for r in by_step[("single", s)].values()]) for s in steps]
    return auc, [(np.array(steps), np.array(inliers), (30, 120, 220), "mean verified inliers a pair")] if steps else []


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("csv")
    p.add_argument("png")
    p.add_argument("--window", type=int, default=25)
    p.add_argument("--title", default="")
    p.add_argument("--eval")
    p.add_argument("--eval-threshold", default="0.01")
    args = p.parse_args()
    steps, curves = loss_curves(args.csv, args.window)
    x_range = (steps[0], steps[-1])
    panels = [panel(curves, x_range, args.title or f"loss, moving average over {args.window} steps")]
    if args.eval:
        auc, inliers = evaluation_curves(args.eval, args.eval_threshold)
        where = f"fountain-P11, Herz-Jesus-P8, Herz-Jesus-P25; match threshold {args.eval_threshold}"
        if auc:
            panels.append(panel(auc, x_range, f"AUC@10, mean of {where}", digits=1))
        if inliers:
            panels.append(panel(inliers, x_range, f"mean verified inliers a pair, one camera, mean of the sets", digits=0))
    cv2.imwrite(args.png, np.vstack(panels))


if __name__ == "__main__":
    main()
