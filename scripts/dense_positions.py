#!/usr/bin/env python3
"""Issue 21's question: should a dense point keep its grid position (what
`match --semi-dense` stores: the epipolar test only filters), or move once
per image to the mean of where its matches' epipolar lines put it?

For a database that `match --semi-dense` verified, every verified dense
match (both ends dense points, `rdd_dense_points`) gives each end the foot
of the perpendicular on the epipolar line of its partner (the pair's F).
Each dense point with feet moves to their mean; keypoints are left alone.
Writes the moved copy to OUT (matches and geometries unchanged) and prints
how many points moved and by how much; map both with `colmap mapper` to
compare.

    .venv-colmap/bin/python scripts/dense_positions.py DB OUT
"""
import shutil
import sqlite3
import sys

import numpy as np

MAX_IMAGES = 2147483647


def foot(lines, points):
    a, b, c = lines[:, 0], lines[:, 1], lines[:, 2]
    along = (a * points[:, 0] + b * points[:, 1] + c) / np.maximum(a * a + b * b, 1e-300)
    return points - np.stack([a * along, b * along], axis=1)


def main(db_path, out_path):
    shutil.copy(db_path, out_path)
    db = sqlite3.connect(out_path)
    sparse = dict(db.execute("SELECT image_id, sparse FROM rdd_dense_points"))
    keypoints = {}
    for image_id, rows, cols, data in db.execute("SELECT image_id, rows, cols, data FROM keypoints"):
        keypoints[image_id] = np.frombuffer(data, np.float32).reshape(rows, cols)[:, :2].astype(np.float64)
    sums = {i: np.zeros_like(k) for i, k in keypoints.items()}
    counts = {i: np.zeros(len(k)) for i, k in keypoints.items()}
    for pair_id, rows, data, F in db.execute("SELECT pair_id, rows, data, F FROM two_view_geometries WHERE config >= 2 AND rows > 0"):
        a, b = pair_id // MAX_IMAGES, pair_id % MAX_IMAGES
        if F is None or a not in sparse or b not in sparse:
            continue
        F = np.frombuffer(F, np.float64).reshape(3, 3)
        m = np.frombuffer(data, np.uint32).reshape(rows, 2)
        m = m[(m[:, 0] >= sparse[a]) & (m[:, 1] >= sparse[b])]
        p, q = keypoints[a][m[:, 0]], keypoints[b][m[:, 1]]
        ph, qh = np.column_stack([p, np.ones(len(p))]), np.column_stack([q, np.ones(len(q))])
        np.add.at(sums[b], m[:, 1], foot(ph @ F.T, q))
        np.add.at(counts[b], m[:, 1], 1)
        np.add.at(sums[a], m[:, 0], foot(qh @ F, p))
        np.add.at(counts[a], m[:, 0], 1)
    moves = []
    for image_id, k in keypoints.items():
        moved = counts[image_id] > 0
        new = k.copy()
        new[moved] = sums[image_id][moved] / counts[image_id][moved, None]
        moves.append(np.linalg.norm(new[moved] - k[moved], axis=1))
        rows, cols, data = db.execute("SELECT rows, cols, data FROM keypoints WHERE image_id = ?", (image_id,)).fetchone()
        full = np.frombuffer(data, np.float32).reshape(rows, cols).copy()
        full[:, :2] = new
        db.execute("UPDATE keypoints SET data = ? WHERE image_id = ?", (full.astype(np.float32).tobytes(), image_id))
    db.commit()
    moves = np.concatenate(moves)
    print(f"moved {len(moves)} dense points: mean {moves.mean():.3f} px, median {np.median(moves):.3f} px, 95th percentile {np.percentile(moves, 95):.3f} px")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
