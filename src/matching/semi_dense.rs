//! RDD*'s semi-dense matching (the paper's "Semi-Dense Matching"; the
//! reference's `DenseMatcher`): the sparse keypoints' dual-softmax mutual
//! nearest neighbours are anchors; a fundamental matrix fitted to them (our
//! LO-RANSAC, 1 px Sampson error, as the reference asks poselib for) checks
//! the dense points' own dual-softmax matches, each kept if it lies within
//! one descriptor cell (the reference's 4 px patch) of its epipolar line.
//! With fewer than 30 anchor inliers the pair keeps its anchors only.
//!
//! Matches stay between stored points: a dense match is filtered, not moved
//! onto its epipolar line as the reference moves it, because COLMAP builds
//! tracks from each image's keypoint ids, and a point moved differently in
//! every pair would no longer be one keypoint. Moving each point once, to
//! the mean of its feet over all its pairs (`scripts/dense_positions.py`),
//! lowered the reprojection error but left the pose accuracy as it was
//! (docs/performance.md), and would tie a point's position to every pair
//! matched so far, which a resumed or sharded `match` cannot keep.
//!
//! One deviation: the reference keeps a dense match when either coordinate
//! of its move onto the line is below 4 px, which keeps any distance from a
//! near-horizontal or near-vertical line; here the distance to the line is
//! what must be below it by default ([`LineTest`]).
use nalgebra::{Matrix3, Vector2};

use super::{DualSoftmaxMatcher, MatchError};
use crate::geometry::fundamental::{FundamentalEightPoint, FundamentalSevenPoint};
use crate::geometry::ransac::LoRansac;
use crate::geometry::RansacOptions;

/// The reference's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SemiDenseOptions {
    /// Sampson error (pixels) of an anchor inlier of F (the reference's `max_epipolar_error`).
    pub anchor_max_error: f64,
    /// Fewest anchor inliers for the dense matches to be used (`min_num_inliers`).
    pub min_anchor_inliers: usize,
    /// Largest move (pixels) of a dense match onto its epipolar line (`err_thr`, the descriptor stride).
    pub max_line_distance: f64,
    pub line_test: LineTest,
}

impl Default for SemiDenseOptions {
    fn default() -> Self {
        SemiDenseOptions { anchor_max_error: 1.0, min_anchor_inliers: 30, max_line_distance: 4.0, line_test: LineTest::Distance }
    }
}

/// What of a dense match's move onto its epipolar line must be below the limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineTest {
    /// Its length.
    Distance,
    /// Either coordinate, as the reference (for parity).
    EitherOffset,
}

impl LineTest {
    fn keeps(self, offset: Vector2<f64>, limit: f64) -> bool {
        match self {
            LineTest::Distance => offset.norm() < limit,
            LineTest::EitherOffset => offset.x.abs() < limit || offset.y.abs() < limit,
        }
    }
}

/// A dense match the epipolar geometry keeps, with the foot on its
/// epipolar line of the point in the second image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DenseMatch {
    pub indices: [u32; 2],
    pub on_line: Vector2<f64>,
}

/// One image's points: the first `sparse` are its keypoints, the rest its
/// dense points; `descriptors` has a row of `dim` values for each.
pub struct PointSet<'a> {
    pub points: &'a [Vector2<f64>],
    pub descriptors: &'a [f32],
    pub sparse: usize,
}

impl PointSet<'_> {
    fn part(&self, dense: bool, dim: usize) -> (&[f32], usize) {
        if dense {
            (&self.descriptors[self.sparse * dim..], self.points.len() - self.sparse)
        } else {
            (&self.descriptors[..self.sparse * dim], self.sparse)
        }
    }
}

/// Anchors and dense matches of one pair, as indices into each image's points.
#[derive(Clone, Debug)]
pub struct SemiDenseMatcher {
    pub matcher: DualSoftmaxMatcher,
    pub options: SemiDenseOptions,
}

impl SemiDenseMatcher {
    /// The pair's matches: the anchors F fits and the dense matches near
    /// their epipolar lines, or all anchors where F has too few inliers.
    pub fn match_pair(&self, a: &PointSet, b: &PointSet, dim: usize) -> Result<Vec<[u32; 2]>, MatchError> {
        let ((d0, n0), (d1, n1)) = (a.part(false, dim), b.part(false, dim));
        let anchors: Vec<[u32; 2]> = self.matcher.match_descriptors(d0, n0, d1, n1, dim)?.into_iter().map(|m| [m.i, m.j]).collect();
        let Some((f, inliers)) = self.fundamental(a, b, &anchors) else { return Ok(anchors) };
        if inliers.iter().filter(|&&k| k).count() < self.options.min_anchor_inliers {
            return Ok(anchors);
        }
        let mut out: Vec<[u32; 2]> = anchors.into_iter().zip(&inliers).filter(|(_, &k)| k).map(|(m, _)| m).collect();
        out.extend(self.dense_matches(&f, a, b, dim)?.into_iter().map(|m| m.indices));
        Ok(out)
    }

    /// The dense points' matches (indices into all points) that the
    /// epipolar geometry `f` keeps.
    pub fn dense_matches(&self, f: &Matrix3<f64>, a: &PointSet, b: &PointSet, dim: usize) -> Result<Vec<DenseMatch>, MatchError> {
        let ((d0, n0), (d1, n1)) = (a.part(true, dim), b.part(true, dim));
        let (offset_a, offset_b) = (a.sparse as u32, b.sparse as u32);
        Ok(self
            .matcher
            .match_descriptors(d0, n0, d1, n1, dim)?
            .into_iter()
            .filter_map(|m| {
                let indices = [m.i + offset_a, m.j + offset_b];
                let q = b.points[indices[1] as usize];
                let on_line = onto_line(f, &a.points[indices[0] as usize], &q);
                self.options.line_test.keeps(on_line - q, self.options.max_line_distance).then_some(DenseMatch { indices, on_line })
            })
            .collect())
    }

    /// F of the anchors and its inlier mask; `None` without enough anchors for a fit.
    fn fundamental(&self, a: &PointSet, b: &PointSet, anchors: &[[u32; 2]]) -> Option<(Matrix3<f64>, Vec<bool>)> {
        if anchors.len() < self.options.min_anchor_inliers.max(8) {
            return None;
        }
        let p1: Vec<Vector2<f64>> = anchors.iter().map(|m| a.points[m[0] as usize]).collect();
        let p2: Vec<Vector2<f64>> = anchors.iter().map(|m| b.points[m[1] as usize]).collect();
        let ransac = RansacOptions { max_error: self.options.anchor_max_error, ..Default::default() };
        let report = LoRansac::new(&ransac, FundamentalSevenPoint, FundamentalEightPoint).estimate(&p1, &p2);
        Some((report.model?, report.inlier_mask))
    }
}

/// The foot of the perpendicular from `q` (second image) on the epipolar
/// line `F p`.
pub fn onto_line(f: &Matrix3<f64>, p: &Vector2<f64>, q: &Vector2<f64>) -> Vector2<f64> {
    let line = f * p.push(1.0);
    let (a, b, c) = (line.x, line.y, line.z);
    let along = (a * q.x + b * q.y + c) / (a * a + b * b).max(f64::MIN_POSITIVE);
    Vector2::new(q.x - a * along, q.y - b * along)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_onto_a_horizontal_epipolar_line() {
        // Pure horizontal translation: F = [t]x with t = (1, 0, 0), lines y = y_p.
        let f = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        let p = Vector2::new(10.0, 20.0);
        assert!((onto_line(&f, &p, &Vector2::new(500.0, 23.0)) - Vector2::new(500.0, 20.0)).norm() < 1e-12);
        // 100 px off the line: the reference's test keeps it (its x offset is 0), ours does not.
        let q = Vector2::new(15.0, 120.0);
        let offset = onto_line(&f, &p, &q) - q;
        assert!(LineTest::EitherOffset.keeps(offset, 4.0) && !LineTest::Distance.keeps(offset, 4.0));
    }
}
