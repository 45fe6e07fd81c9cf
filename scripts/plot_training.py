#!/usr/bin/env python3
"""Plot a training run's loss log (`<stem>.loss.csv` of `rdd-colmap train`)
as a PNG: the descriptor and keypoint losses, each as a moving average over
`--window` steps, against the step. Drawn with OpenCV so that it runs in
scripts/.venv-eval (created by scripts/homography_benchmark.sh).

Usage: scripts/.venv-eval/bin/python scripts/plot_training.py LOSS_CSV OUT_PNG [--window N] [--title T]
"""
import argparse
import csv

import cv2
import numpy as np

SIZE = (900, 500)  # width, height
MARGIN = (70, 40, 20, 50)  # left, top, right, bottom
SERIES = (("descriptor_loss", (200, 80, 30), "descriptor"), ("keypoint_loss", (30, 120, 220), "keypoint"))


def moving_average(values, window):
    kernel = np.ones(window) / window
    return np.convolve(values, kernel, mode="valid")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("csv")
    p.add_argument("png")
    p.add_argument("--window", type=int, default=25)
    p.add_argument("--title", default="")
    args = p.parse_args()
    with open(args.csv) as f:
        rows = list(csv.DictReader(f))
    steps = np.array([int(r["step"]) for r in rows])
    curves = []
    for column, colour, label in SERIES:
        values = np.array([float(r[column]) for r in rows])
        if len(values) >= args.window and np.any(values != 0):
            curves.append((steps[args.window - 1:], moving_average(values, args.window), colour, label))
    w, h = SIZE
    left, top, right, bottom = MARGIN
    image = np.full((h, w, 3), 255, np.uint8)
    lo = min(c[1].min() for c in curves)
    hi = max(c[1].max() for c in curves)
    lo, hi = np.floor(lo * 10) / 10, np.ceil(hi * 10) / 10
    x_of = lambda s: int(left + (s - steps[0]) / max(steps[-1] - steps[0], 1) * (w - left - right))
    y_of = lambda v: int(top + (hi - v) / max(hi - lo, 1e-9) * (h - top - bottom))
    font = cv2.FONT_HERSHEY_SIMPLEX
    for v in np.linspace(lo, hi, 6):
        cv2.line(image, (left, y_of(v)), (w - right, y_of(v)), (225, 225, 225), 1)
        cv2.putText(image, f"{v:.2f}", (5, y_of(v) + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for s in np.linspace(steps[0], steps[-1], 6):
        cv2.putText(image, f"{int(s)}", (x_of(s) - 15, h - bottom + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(image, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for i, (xs, ys, colour, label) in enumerate(curves):
        points = np.array([[x_of(x), y_of(y)] for x, y in zip(xs, ys)], np.int32)
        cv2.polylines(image, [points], False, colour, 2, cv2.LINE_AA)
        cv2.putText(image, label, (w - right - 120, top + 20 + 18 * i), font, 0.5, colour, 1, cv2.LINE_AA)
    title = args.title or f"loss, moving average over {args.window} steps"
    cv2.putText(image, title, (left, top - 12), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, "step", (w // 2, h - 10), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(args.png, image)


if __name__ == "__main__":
    main()
