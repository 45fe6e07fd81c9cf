//! The matcher against the reference `DualSoftmaxMatcher`'s own outputs
//! (`../shared/parity/<case>.expected.safetensors`): identical index sets,
//! confidences within 1e-5, on the single-GEMM path and on the blocked one.
use crate::support::requirements;

use std::path::PathBuf;

use rdd_colmap::matching::{DualSoftmaxMatcher, Match};
use requirements::Need;
use safetensors::{Dtype, SafeTensors};

const CASES: [&str; 3] = ["v2_mini", "cvpr_mini", "v2_mini_shared"];

fn fixture(case: &str) -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/parity").join(format!("{case}.expected.safetensors"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A 2-d f32 tensor as (rows, columns, values).
fn matrix(tensors: &SafeTensors, name: &str) -> (usize, usize, Vec<f32>) {
    let view = tensors.tensor(name).unwrap_or_else(|e| panic!("tensor {name}: {e}"));
    assert_eq!(view.dtype(), Dtype::F32, "{name}");
    let values = view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()));
    let shape = view.shape();
    let columns = if shape.len() > 1 { shape[1] } else { 1 };
    (shape[0], columns, values.collect())
}

/// The reference's matches: `<prefix>.indices` (N x 2, i64) and `<prefix>.confidence`.
fn expected_matches(tensors: &SafeTensors, prefix: &str) -> Vec<Match> {
    let view = tensors.tensor(&format!("{prefix}.indices")).unwrap();
    assert_eq!(view.dtype(), Dtype::I64);
    let indices: Vec<i64> = view.data().chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
    let (_, _, confidence) = matrix(tensors, &format!("{prefix}.confidence"));
    assert_eq!(indices.len(), 2 * confidence.len(), "{prefix}");
    indices.chunks_exact(2).zip(confidence).map(|(ij, confidence)| Match { i: ij[0] as u32, j: ij[1] as u32, confidence }).collect()
}

fn assert_same_matches(case: &str, what: &str, ours: &[Match], reference: &[Match]) {
    let pairs = |m: &[Match]| m.iter().map(|m| (m.i, m.j)).collect::<Vec<_>>();
    assert_eq!(pairs(ours), pairs(reference), "{case} {what}: index sets differ");
    let worst = ours.iter().zip(reference).map(|(a, b)| (a.confidence - b.confidence).abs());
    let worst = worst.fold(0.0f32, f32::max);
    eprintln!("{case} {what}: {} matches, largest confidence difference {worst:.2e}", ours.len());
    for (a, b) in ours.iter().zip(reference) {
        assert!(
            (a.confidence - b.confidence).abs() <= 1e-5,
            "{case} {what}: match ({}, {}) confidence {} vs reference {}",
            a.i,
            a.j,
            a.confidence,
            b.confidence
        );
    }
}

fn check(case: &str, what: &str, desc0: &str, desc1: &str, prefix: &str) -> usize {
    let bytes = fixture(case);
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    let (n0, dim, d0) = matrix(&tensors, desc0);
    let (n1, dim1, d1) = matrix(&tensors, desc1);
    assert_eq!(dim, dim1);
    let reference = expected_matches(&tensors, prefix);

    let whole = DualSoftmaxMatcher::default();
    let ours = whole.match_descriptors(&d0, n0, &d1, n1, dim).unwrap();
    assert_same_matches(case, what, &ours, &reference);

    // A budget of 100 rows forces blocks of 96 rows (three chunks): the
    // blocked path must give the same matches bit for bit.
    let blocked = DualSoftmaxMatcher { memory_budget_bytes: 100 * n1 * 4, ..whole };
    let ours_blocked = blocked.match_descriptors(&d0, n0, &d1, n1, dim).unwrap();
    assert_eq!(ours_blocked, ours, "{case} {what}: blocked differs from whole");
    reference.len()
}

#[test]
fn synthetic_cases_match_the_reference() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    for case in CASES {
        let n = check(case, "synthetic", "match.synthetic.desc0", "match.synthetic.desc1", "match.synthetic");
        assert!(n >= 30, "{case}: the synthetic case has {n} matches");
    }
}

#[test]
fn image_pairs_match_the_reference() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    for case in CASES {
        check(case, "a_b", "a.descriptors", "b.descriptors", "match.a_b");
    }
}
