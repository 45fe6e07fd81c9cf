#!/usr/bin/env python3
"""Our two-view geometries against pycolmap's on the same matches (issue 19).

For every pair of a database that `rdd-colmap match` verified, pycolmap's
`estimate_two_view_geometry` runs on the cameras, keypoints and matches read
back from the database, once per seed. Prints one line: pairs, the share
with our configuration (against pycolmap's first seed, then against any of
its seeds, and the pairs whose configuration pycolmap's seeds disagree on:
the E-or-F decision is a ratio test that its own randomness flips), the median relative inlier difference (ours minus
pycolmap's first seed, over its count), the same between pycolmap's own
seeds, how often ours is above all or below all seeds, and the pairs
pycolmap finds DEGENERATE that we wrote as verified.

    .venv-colmap/bin/python scripts/verification_vs_pycolmap.py DB [DB ...] [--seeds 0,1,2]

With several databases the figures are over the pairs of all of them.
"""
import argparse
import statistics

import numpy as np
import pycolmap

DEGENERATE = 1


def estimates(db, pair_id, matches, seeds, options):
    id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
    cameras = [db.read_camera(db.read_image(i).camera_id) for i in (id1, id2)]
    points = [db.read_keypoints(i)[:, :2].astype(np.float64) for i in (id1, id2)]
    out = []
    for seed in seeds:
        pycolmap.set_random_seed(seed)
        g = pycolmap.estimate_two_view_geometry(cameras[0], points[0], cameras[1], points[1], matches, options)
        out.append((int(g.config), len(g.inlier_matches)))
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("database", nargs="+")
    parser.add_argument("--seeds", default="0,1,2")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    options = pycolmap.TwoViewGeometryOptions()
    options.compute_relative_pose = True
    pairs, same, same_as_a_seed, seeds_disagree, above, below, degenerate = 0, 0, 0, 0, 0, 0, 0
    ours_vs_theirs, theirs_vs_theirs = [], []
    geometries = []
    for path in args.database:
        db = pycolmap.Database.open(path)
        geometries += [(db, pair_id, ours) for pair_id, ours in zip(*db.read_two_view_geometries())]
    for db, pair_id, ours in geometries:
        id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
        theirs = estimates(db, pair_id, db.read_matches(id1, id2), seeds, options)
        counts = [n for _, n in theirs]
        mine = len(ours.inlier_matches)
        pairs += 1
        same += int(ours.config) == theirs[0][0]
        configurations = {c for c, _ in theirs}
        same_as_a_seed += int(ours.config) in configurations
        seeds_disagree += len(configurations) > 1
        degenerate += theirs[0][0] == DEGENERATE and int(ours.config) != DEGENERATE
        above += mine > max(counts)
        below += mine < min(counts)
        if counts[0] > 0:
            ours_vs_theirs.append(abs(mine - counts[0]) / counts[0])
            theirs_vs_theirs += [abs(n - counts[0]) / counts[0] for n in counts[1:]]
    median = lambda v: statistics.median(v) if v else float("nan")
    print(
        f"pairs {pairs}  same configuration {100 * same / pairs:.1f} % (as one of pycolmap's seeds {100 * same_as_a_seed / pairs:.1f} %; "
        f"pycolmap's seeds disagree on {seeds_disagree})  "
        f"median |inlier difference| {100 * median(ours_vs_theirs):.2f} % (pycolmap seeds among themselves {100 * median(theirs_vs_theirs):.2f} %)  "
        f"ours above all seeds {above}, below all {below}  DEGENERATE for pycolmap but verified by us {degenerate} ({100 * degenerate / pairs:.1f} %)"
    )


if __name__ == "__main__":
    main()
