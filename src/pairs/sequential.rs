//! Neighbours in image-name order, for video frames: hloc's
//! `pairs_from_sequential` (COLMAP's sequential matcher does the same).
//!
//! Each frame is paired with the next `overlap` frames and, with quadratic
//! overlap, with the frames `2^k` ahead beyond the window. Loop closure adds,
//! for every `interval`-th frame, its most similar frames by the global
//! descriptor, those already in its sequential window excepted.

use super::retrieval::{top_neighbors, GlobalDescriptors};
use super::{canonical, ImagePair};

/// Retrieval-based loop closure of the sequential pairs.
#[derive(Clone, Debug)]
pub struct LoopClosure {
    /// Every `interval`-th frame (in name order) is a query (hloc: 2).
    pub interval: usize,
    /// Neighbours retrieved per query (hloc: 5).
    pub num_neighbors: usize,
}

/// Options of sequential pairing.
#[derive(Clone, Debug)]
pub struct SequentialOptions {
    /// Frames ahead each frame is paired with (hloc: 10).
    pub overlap: usize,
    /// Also pair frame `i` with `i + 2^k` beyond the window.
    pub quadratic_overlap: bool,
    /// Retrieval every few frames; needs global descriptors.
    pub loop_closure: Option<LoopClosure>,
}

impl Default for SequentialOptions {
    fn default() -> Self {
        Self { overlap: 10, quadratic_overlap: false, loop_closure: None }
    }
}

/// Sequential pairs of the images named `names` (indices into `names`).
/// `global` is used by loop closure only (`None` without it).
pub fn sequential_pairs(names: &[String], options: &SequentialOptions, global: Option<&GlobalDescriptors>) -> Vec<ImagePair> {
    let mut order: Vec<usize> = (0..names.len()).collect();
    order.sort_by(|&a, &b| names[a].cmp(&names[b]));
    let mut pairs: Vec<ImagePair> = window_pairs(order.len(), options).into_iter().map(|(a, b)| (order[a], order[b])).collect();
    if let (Some(closure), Some(global)) = (&options.loop_closure, global) {
        pairs.extend(loop_closure_pairs(&order, options, closure, global));
    }
    canonical(pairs)
}

/// Pairs of positions in the sequence: each with the next `overlap`, and
/// with quadratic overlap `i + 2^(j - i)` when it reaches beyond the window.
fn window_pairs(count: usize, options: &SequentialOptions) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    for i in 0..count {
        for j in i + 1..count.min(i + options.overlap + 1) {
            pairs.push((i, j));
            let jump = 1usize.checked_shl((j - i) as u32).unwrap_or(usize::MAX);
            if options.quadratic_overlap && jump > options.overlap && i.saturating_add(jump) < count {
                pairs.push((i, i + jump));
            }
        }
    }
    pairs
}

/// The positions a query at position `q` is already paired with
/// sequentially (hloc's `match_mask`): the window on both sides and, with
/// quadratic overlap, the powers of two up to `2^overlap` on both sides.
fn in_window(q: usize, other: usize, options: &SequentialOptions) -> bool {
    let distance = q.abs_diff(other);
    distance <= options.overlap
        || (options.quadratic_overlap && distance.is_power_of_two() && distance.trailing_zeros() as usize <= options.overlap)
}

/// Retrieval pairs (of images) of every `interval`-th frame, outside its window.
fn loop_closure_pairs(order: &[usize], options: &SequentialOptions, closure: &LoopClosure, global: &GlobalDescriptors) -> Vec<ImagePair> {
    let mut position_of = vec![0; order.len()];
    for (position, &image) in order.iter().enumerate() {
        position_of[image] = position;
    }
    let queries: Vec<usize> = order.iter().copied().step_by(closure.interval.max(1)).collect();
    let excluded = |q: usize, db: usize| in_window(position_of[q], position_of[db], options);
    top_neighbors(global, &queries, closure.num_neighbors, excluded)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(count: usize) -> Vec<String> {
        (0..count).map(|k| format!("frame{k:03}.jpg")).collect()
    }

    #[test]
    fn window_pairs_each_frame_with_the_next_overlap() {
        let options = SequentialOptions { overlap: 2, ..Default::default() };
        let pairs = sequential_pairs(&names(5), &options, None);
        assert_eq!(pairs, vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]);
    }

    #[test]
    fn quadratic_overlap_adds_powers_of_two_beyond_the_window() {
        let options = SequentialOptions { overlap: 2, quadratic_overlap: true, loop_closure: None };
        let pairs = sequential_pairs(&names(12), &options, None);
        // Frame 0: 1, 2 in the window, then 2^2 = 4 (2^1 = 2 is not beyond it).
        let of_zero: Vec<usize> = pairs.iter().filter(|p| p.0 == 0).map(|p| p.1).collect();
        assert_eq!(of_zero, vec![1, 2, 4]);
        assert!(in_window(0, 4, &options) && !in_window(0, 3, &options) && !in_window(0, 8, &options));
    }
}
