#!/usr/bin/env python3
"""Makes fixtures/semi_dense/pair.safetensors: the reference's RDD* dense
matching (its `DenseMatcher` methods, run step by step) on a synthetic pair.

Two pinhole views of random 3D points; each image has sparse keypoints and
dense points with 32-d unit descriptors (a point's descriptor plus noise in
each view), 0.3 px noise on the sparse points and up to 3 px on the dense
ones, and 20 % unrelated points. Stored: the inputs, and the reference's
anchors (dual-softmax MNN, threshold 0.01, inverse temperature 20), the
fundamental matrix poselib fitted to them with its inlier mask, the dense
MNN matches, and those its epipolar refinement kept with their refined
positions in the second image.

    python scripts/make_semi_dense_fixture.py REFERENCE_SRC OUT
with REFERENCE_SRC the reference repository's src/ (github:xtcpete/rdd), and
torch, poselib, safetensors installed.
"""
import sys

import numpy as np
import torch

sys.path.insert(0, sys.argv[1])
from matchers.dense_matcher import DenseMatcher  # noqa: E402
from safetensors.numpy import save_file  # noqa: E402

rng = np.random.default_rng(21)
DIM, WIDTH, HEIGHT, FOCAL = 32, 384, 256, 300.0


def rotation(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


K = np.array([[FOCAL, 0, WIDTH / 2], [0, FOCAL, HEIGHT / 2], [0, 0, 1]])
R2, t2 = rotation(0.12), np.array([-0.4, 0.05, 0.02])


def project(points, R, t):
    x = (K @ (R @ points.T + t[:, None])).T
    return x[:, :2] / x[:, 2:]


def unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def views(n, noise):
    """n true points seen in both images (shuffled in the second) and n/4 unrelated ones in each."""
    points = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(3, 6, n)])
    kp_a = project(points, np.eye(3), np.zeros(3)) + rng.normal(0, noise / 3, (n, 2))
    kp_b = project(points, R2, t2) + rng.uniform(-noise, noise, (n, 2))
    desc = unit(rng.normal(size=(n, DIM)))
    d_a, d_b = unit(desc + 0.05 * rng.normal(size=desc.shape)), unit(desc + 0.05 * rng.normal(size=desc.shape))
    extra = n // 4
    kp_a = np.vstack([kp_a, rng.uniform([0, 0], [WIDTH, HEIGHT], (extra, 2))])
    kp_b = np.vstack([kp_b, rng.uniform([0, 0], [WIDTH, HEIGHT], (extra, 2))])
    d_a = np.vstack([d_a, unit(rng.normal(size=(extra, DIM)))])
    d_b = np.vstack([d_b, unit(rng.normal(size=(extra, DIM)))])
    order = rng.permutation(len(kp_b))
    return kp_a, d_a, kp_b[order], d_b[order]


kp_a, desc_a, kp_b, desc_b = views(400, 0.3)
dense_a, ddesc_a, dense_b, ddesc_b = views(1200, 3.0)
t = lambda a: torch.tensor(a, dtype=torch.float32)
matcher = DenseMatcher(inv_temperature=20, thr=0.01)
anchors, _ = matcher.dual_softmax(t(desc_a), t(desc_b))
F, inliers = matcher.get_fundamental_matrix(t(kp_a)[anchors[:, 0]], t(kp_b)[anchors[:, 1]])
dense, _ = matcher.dual_softmax(t(ddesc_a), t(ddesc_b))
tags = torch.arange(len(dense), dtype=torch.float32)
_, refined_b, kept = matcher.refine_matches(t(dense_a)[dense[:, 0]], t(dense_b)[dense[:, 1]], tags, F, err_thr=4)
kept = kept.long()
out = {
    "keypoints_a": kp_a, "descriptors_a": desc_a, "keypoints_b": kp_b, "descriptors_b": desc_b,
    "dense_a": dense_a, "dense_descriptors_a": ddesc_a, "dense_b": dense_b, "dense_descriptors_b": ddesc_b,
    "anchors": anchors.numpy(), "fundamental": F.double().numpy(), "anchor_inliers": inliers.numpy().astype(np.uint8),
    "dense_matches": dense.numpy(), "kept": dense[kept].numpy(), "refined_b": refined_b.double().numpy(),
}
out = {k: np.ascontiguousarray(v.astype(np.float32) if v.dtype == np.float64 and k not in ("fundamental", "refined_b") else v) for k, v in out.items()}
out = {k: (v.astype(np.int64) if v.dtype.kind in "iu" and k != "anchor_inliers" else v) for k, v in out.items()}
save_file(out, sys.argv[2])
print(f"anchors {len(anchors)}, F inliers {int(inliers.sum())}, dense matches {len(dense)}, kept {len(kept)}")
