#!/usr/bin/env python3
"""Homography benchmark on warps of the Strecha images (HPatches-viewpoint-like).

Each Strecha image (fountain-P11, Herz-Jesus-P8; never trained on) is the
reference of `--warps` pairs: a seeded random homography with perspective,
in-plane rotation up to 30 deg and scale 0.7-1.4 warps it with
cv2.warpPerspective at the reference's own size. Two methods match every pair:

- RDD: `rdd-colmap features` on both images (the binary, `--weights` passed
  through), then RDD's dual-softmax mutual nearest neighbours in numpy
  (inverse temperature 20, threshold `--min-confidence`, 0.01 unless given);
- SIFT: OpenCV SIFT (default parameters, at most 4096 keypoints), Lowe's ratio
  test 0.8 in both directions and the mutual check (hloc's "NN-ratio mutual").

Both then go through the same cv2.findHomography(RANSAC, 3 px, 10000
iterations, confidence 0.999). As in HPatches, the error of an estimate is the
mean distance between the reference's 4 corners mapped by the true and by the
estimated homography; the accuracy at t px is the fraction of pairs whose error
is at most t. A failed estimate (fewer than 4 matches, or RANSAC gives up)
counts as a miss.

Both methods see exactly the same pixels: the images are first downscaled
(area filter) to `--max-image-size` (0 = native 1536x1024) and written as PNG,
and the binary gets `--max-image-size 0` so that it does not resize again.

Usage: homography_benchmark.py [--weights FILE] [--quick] [--max-image-size S] ...
(scripts/homography_benchmark.sh creates the virtual environment and runs it).
"""
import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, asdict
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
SETS = ("fountain-P11", "Herz-Jesus-P8")
THRESHOLDS_PX = (3, 5, 10)

# The random viewpoint change (see `random_homography`).
MAX_ROTATION_DEG = 30.0
SCALE_RANGE = (0.7, 1.4)
# Perspective terms per unit of half the image size: the projective
# denominator stays within 1 +- 2 * this over the image (0.6..1.4 here).
MAX_PERSPECTIVE = 0.2
# Shift of the warped centre, as a fraction of the image size.
MAX_SHIFT = 0.1

# Dual-softmax matcher, the defaults of `rdd-colmap match` (and of RDD).
INV_TEMPERATURE = 20.0

SIFT_MAX_KEYPOINTS = 4096
LOWE_RATIO = 0.8

RANSAC_THRESHOLD_PX = 3.0
RANSAC_MAX_ITERS = 10000
RANSAC_CONFIDENCE = 0.999


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", help="RDD checkpoint for `rdd-colmap features` (default: the binary's own)")
    p.add_argument("--binary", default=os.environ.get("RDD_COLMAP", str(REPO / "target/release/rdd-colmap")),
                   help="rdd-colmap binary (default: $RDD_COLMAP, else target/release/rdd-colmap)")
    p.add_argument("--strecha", default=str(REPO.parent / "shared/images/strecha"),
                   help="folder with fountain-P11/ and Herz-Jesus-P8/")
    p.add_argument("--max-image-size", type=int, default=1024,
                   help="longer side both methods see (area downscale); 0 = native 1536x1024 [1024]")
    p.add_argument("--warps", type=int, default=5, help="homographies per reference image [5]")
    p.add_argument("--images-per-set", type=int, default=0,
                   help="reference images per set, evenly spaced (0 = all)")
    p.add_argument("--quick", action="store_true", help="2 reference images per set (20 pairs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-confidence", type=float, default=0.01,
                   help="dual-softmax threshold [0.01, the reference's; `match` gives the built-in model 0.001]")
    p.add_argument("--work-dir", help="keep the warped images and features here (default: a temporary folder)")
    p.add_argument("--json", help="also write the per-pair results to this file")
    args = p.parse_args()
    if args.quick and not args.images_per_set:
        args.images_per_set = 2
    return args


# --- Images and homographies ------------------------------------------------

def load_reference(path, max_size):
    """The image as both methods see it: downscaled (area filter) so that its
    longer side is at most `max_size` (0 = unchanged)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"{path}: cannot read the image")
    h, w = image.shape[:2]
    if max_size and max(w, h) > max_size:
        s = max_size / max(w, h)
        image = cv2.resize(image, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    return image


def random_homography(rng, w, h):
    """Maps reference pixels to warped pixels: about the image centre, a
    rotation and scale, then a perspective tilt, then a small shift."""
    half = max(w, h) / 2.0
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    angle = np.radians(rng.uniform(-MAX_ROTATION_DEG, MAX_ROTATION_DEG))
    scale = rng.uniform(*SCALE_RANGE)
    px, py = rng.uniform(-MAX_PERSPECTIVE, MAX_PERSPECTIVE, size=2) / half
    shift = rng.uniform(-MAX_SHIFT, MAX_SHIFT, size=2) * np.array([w, h])
    c, s = np.cos(angle), np.sin(angle)
    similarity = np.array([[scale * c, -scale * s, 0], [scale * s, scale * c, 0], [0, 0, 1]])
    perspective = np.array([[1, 0, 0], [0, 1, 0], [px, py, 1]])
    to_centre = translation(-centre)
    back = translation(centre + shift)
    H = back @ perspective @ similarity @ to_centre
    return H / H[2, 2]


def translation(t):
    return np.array([[1, 0, t[0]], [0, 1, t[1]], [0, 0, 1]], dtype=np.float64)


def corner_error(H_est, H_true, w, h):
    """HPatches' homography error: mean distance of the reference's 4 corners
    mapped by the estimated and by the true homography (inf if no estimate)."""
    if H_est is None:
        return float("inf")
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    return float(np.linalg.norm(project(H_est, corners) - project(H_true, corners), axis=1).mean())


def project(H, points):
    x = np.hstack([points, np.ones((len(points), 1))]) @ H.T
    return x[:, :2] / x[:, 2:]


# --- RDD: the binary's features, dual-softmax matching -----------------------

SAFETENSORS_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16,
                      "I64": np.int64, "I32": np.int32, "U8": np.uint8}


def read_safetensors(path):
    """All tensors of a .safetensors file as numpy arrays (the format is a
    little-endian u64 header length, a JSON header, then the raw data)."""
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    body = data[8 + n:]
    tensors = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        tensors[name] = np.frombuffer(body[start:end], dtype=SAFETENSORS_DTYPES[info["dtype"]]).reshape(info["shape"])
    return tensors


def safetensors_metadata(path):
    """The header's `__metadata__` (string pairs, e.g. `rdd_train_step`)."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        return json.loads(f.read(n)).get("__metadata__", {})


def rdd_features(binary, weights, image_path, out_path):
    """Keypoints (N x 2, pixels, pixel centres at integers as OpenCV) and unit
    descriptors (N x C) from `rdd-colmap features`."""
    cmd = [binary, "features", str(image_path), "-o", str(out_path), "--max-image-size", "0"]
    if weights:
        cmd += ["--weights", weights]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"rdd-colmap features {image_path} failed (exit {run.returncode}): {run.stderr.strip()}")
    t = read_safetensors(out_path)
    return t["keypoints"].astype(np.float64), t["descriptors"].astype(np.float32)


def dual_softmax_matches(d0, d1, min_confidence):
    """RDD's matcher: P = softmax(S, rows) * softmax(S, columns) with
    S = INV_TEMPERATURE * d0 . d1^T; pairs that are the maximum of their row
    and of their column of P, with P >= min_confidence."""
    if len(d0) == 0 or len(d1) == 0:
        return np.empty((0, 2), dtype=np.int64)
    S = INV_TEMPERATURE * (d0 @ d1.T)
    log_p = 2 * S - logsumexp(S, axis=1) - logsumexp(S, axis=0)
    best_j = log_p.argmax(axis=1)
    best_i = log_p.argmax(axis=0)
    i = np.arange(len(d0))
    keep = (best_i[best_j] == i) & (log_p[i, best_j] >= np.log(min_confidence))
    return np.stack([i[keep], best_j[keep]], axis=1)


def logsumexp(x, axis):
    m = x.max(axis=axis, keepdims=True)
    return m + np.log(np.exp(x - m).sum(axis=axis, keepdims=True))


# --- SIFT: OpenCV, ratio test and mutual check --------------------------------

SIFT = None


def sift_features(image):
    global SIFT
    if SIFT is None:
        SIFT = cv2.SIFT_create(nfeatures=SIFT_MAX_KEYPOINTS)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    keypoints, descriptors = SIFT.detectAndCompute(gray, None)
    points = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)
    if descriptors is None:
        descriptors = np.empty((0, 128), dtype=np.float32)
    return points, descriptors


def ratio_mutual_matches(d0, d1):
    """Nearest neighbours that pass Lowe's ratio test in both directions and
    are each other's nearest neighbour."""
    if len(d0) < 2 or len(d1) < 2:
        return np.empty((0, 2), dtype=np.int64)
    forward = ratio_nearest(d0, d1)
    backward = ratio_nearest(d1, d0)
    i = np.flatnonzero(forward >= 0)
    j = forward[i]
    keep = backward[j] == i
    return np.stack([i[keep], j[keep]], axis=1)


def ratio_nearest(a, b):
    """For each row of `a`, its nearest row of `b` if it passes the ratio test, else -1."""
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(a, b, k=2)
    nearest = np.full(len(a), -1, dtype=np.int64)
    for pair in knn:
        if len(pair) == 2 and pair[0].distance < LOWE_RATIO * pair[1].distance:
            nearest[pair[0].queryIdx] = pair[0].trainIdx
    return nearest


# --- The shared robust estimate ----------------------------------------------

def estimate_homography(p0, p1, matches):
    """The same RANSAC for both methods; (None, 0) when there is no estimate."""
    if len(matches) < 4:
        return None, 0
    H, mask = cv2.findHomography(p0[matches[:, 0]].astype(np.float32), p1[matches[:, 1]].astype(np.float32),
                                 cv2.RANSAC, RANSAC_THRESHOLD_PX, maxIters=RANSAC_MAX_ITERS,
                                 confidence=RANSAC_CONFIDENCE)
    if H is None or mask is None:
        return None, 0
    return H, int(mask.sum())


# --- The benchmark -----------------------------------------------------------

@dataclass
class PairResult:
    set: str
    image: str
    warp: int
    method: str
    keypoints0: int
    keypoints1: int
    matches: int
    inliers: int
    corner_error_px: float


def reference_images(strecha, set_name, per_set):
    """(index in the set, path) of the reference images; the index seeds the
    image's homographies, so that a subset (--quick) repeats the full run's pairs."""
    images = sorted(p for p in (Path(strecha) / set_name / "images").iterdir()
                    if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not images:
        raise RuntimeError(f"{strecha}/{set_name}/images: no images")
    indices = range(len(images))
    if per_set and per_set < len(images):
        indices = sorted({round(k * (len(images) - 1) / max(per_set - 1, 1)) for k in range(per_set)})
    return [(i, images[i]) for i in indices]


def benchmark_reference(args, work, set_index, set_name, image_index, path, timers):
    """All pairs of one reference image, both methods."""
    reference = load_reference(path, args.max_image_size)
    h, w = reference.shape[:2]
    rng = np.random.default_rng([args.seed, set_index, image_index])
    homographies = [random_homography(rng, w, h) for _ in range(args.warps)]
    views = [reference] + [cv2.warpPerspective(reference, H, (w, h)) for H in homographies]

    rdd, sift = [], []
    for k, view in enumerate(views):
        png = work / f"{set_name}_{path.stem}_{k}.png"
        cv2.imwrite(str(png), view)
        start = time.perf_counter()
        rdd.append(rdd_features(args.binary, args.weights, png, png.with_suffix(".safetensors")))
        timers["RDD"] += time.perf_counter() - start
        start = time.perf_counter()
        sift.append(sift_features(view))
        timers["SIFT"] += time.perf_counter() - start

    results = []
    for method, features, matcher in (("RDD", rdd, lambda d0, d1: dual_softmax_matches(d0, d1, args.min_confidence)), ("SIFT", sift, ratio_mutual_matches)):
        (p0, d0) = features[0]
        for k, H_true in enumerate(homographies):
            (p1, d1) = features[k + 1]
            start = time.perf_counter()
            matches = matcher(d0, d1)
            H_est, inliers = estimate_homography(p0, p1, matches)
            timers[method] += time.perf_counter() - start
            results.append(PairResult(set_name, path.name, k, method, len(p0), len(p1), len(matches), inliers,
                                      corner_error(H_est, H_true, w, h)))
    return results, (w, h)


def summary_rows(results):
    groups = [("all", results)] + [(s, [r for r in results if r.set == s]) for s in SETS]
    rows = []
    for method in ("RDD", "SIFT"):
        for group, rs in groups:
            rs = [r for r in rs if r.method == method]
            if not rs:
                continue
            errors = np.array([r.corner_error_px for r in rs])
            rows.append([group, method, str(len(rs))]
                        + [f"{100 * np.mean(errors <= t):.1f}" for t in THRESHOLDS_PX]
                        + [f"{np.median(errors):.2f}" if np.isfinite(np.median(errors)) else "inf",
                           f"{np.mean([r.matches for r in rs]):.0f}",
                           f"{np.mean([r.inliers for r in rs]):.0f}",
                           f"{np.mean([r.keypoints0 for r in rs]):.0f}"])
    return rows


def markdown_table(rows):
    header = ["set", "method", "pairs"] + [f"acc@{t}px %" for t in THRESHOLDS_PX] + \
             ["median err px", "mean matches", "mean inliers", "mean keypoints"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def describe_weights(weights):
    if not weights:
        return "the binary's default (seeded random weights unless a default model is built in)"
    step = safetensors_metadata(weights).get("rdd_train_step") if weights.endswith(".safetensors") else None
    return f"{weights}" + (f" (rdd_train_step {step})" if step is not None else "")


def main():
    args = parse_args()
    if not Path(args.binary).is_file():
        sys.exit(f"homography_benchmark: {args.binary} not found (build it with `cargo build --release`, or pass --binary)")
    if args.weights and not Path(args.weights).is_file():
        sys.exit(f"homography_benchmark: weights {args.weights} not found")
    tmp = None
    if args.work_dir:
        work = Path(args.work_dir)
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="homography_benchmark_")
        work = Path(tmp.name)

    start = time.perf_counter()
    timers = {"RDD": 0.0, "SIFT": 0.0}
    results, size = [], None
    try:
        for set_index, set_name in enumerate(SETS):
            for image_index, path in reference_images(args.strecha, set_name, args.images_per_set):
                pair_results, size = benchmark_reference(args, work, set_index, set_name, image_index, path, timers)
                results += pair_results
                done = [r for r in pair_results if r.method == "RDD"]
                print(f"{set_name}/{path.name}: corner errors RDD "
                      + " ".join(f"{r.corner_error_px:.1f}" for r in done) + " | SIFT "
                      + " ".join(f"{r.corner_error_px:.1f}" for r in pair_results if r.method == "SIFT"),
                      file=sys.stderr, flush=True)
    except RuntimeError as e:
        sys.exit(f"homography_benchmark: {e}")
    finally:
        if tmp is not None:
            tmp.cleanup()

    print(f"Homography benchmark: Strecha {' + '.join(SETS)}, {args.warps} warps per reference image "
          f"(rotation <= {MAX_ROTATION_DEG:.0f} deg, scale {SCALE_RANGE[0]}-{SCALE_RANGE[1]}, perspective, seed {args.seed})")
    print(f"Images: {size[0]}x{size[1]} for both methods ("
          + (f"--max-image-size {args.max_image_size}, area downscale" if args.max_image_size else "native size") + ")")
    print(f"RDD weights: {describe_weights(args.weights)}; dual-softmax MNN (inv. temperature {INV_TEMPERATURE:g}, "
          f"threshold {args.min_confidence:g})")
    print(f"SIFT: OpenCV {cv2.__version__}, <= {SIFT_MAX_KEYPOINTS} keypoints, ratio {LOWE_RATIO} + mutual check")
    print(f"Both: cv2.findHomography RANSAC {RANSAC_THRESHOLD_PX:g} px, {RANSAC_MAX_ITERS} iterations, "
          f"confidence {RANSAC_CONFIDENCE}; accuracy = pairs with mean corner error <= t (a failed estimate is a miss)")
    print()
    print(markdown_table(summary_rows(results)))
    print()
    print(f"Seconds: RDD {timers['RDD']:.1f} (features via the binary + matching + RANSAC), "
          f"SIFT {timers['SIFT']:.1f}, total {time.perf_counter() - start:.1f}")
    if args.json:
        # A failed estimate (infinite error) is written as null, to stay JSON.
        rows = [{k: (None if v == float("inf") else v) for k, v in asdict(r).items()} for r in results]
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
