//! Dual-softmax mutual nearest neighbour matching of RDD descriptors.
//!
//! - [`matcher`]: the matcher and its result, [`DualSoftmaxMatcher`] and [`Match`];
//! - [`similarity`]: the GEMM `S = inv_temperature * d0 . d1^T`, whole or by row blocks;
//! - [`softmax`]: pass 1, the normalisers of the row and column softmaxes;
//! - [`mutual`]: pass 2, the mutual maxima of the dual softmax;
//! - [`simd`]: the vectorised row kernels of both passes;
//! - [`semi_dense`]: RDD*'s semi-dense matching, anchors and epipolar-checked dense matches;
//! - [`error`] holds [`MatchError`].
pub mod error;
pub mod matcher;
pub mod mutual;
pub mod semi_dense;
pub mod simd;
pub mod similarity;
pub mod softmax;

pub use error::MatchError;
pub use matcher::{DualSoftmaxMatcher, Match, DEFAULT_MEMORY_BUDGET_BYTES};
pub use semi_dense::{DenseMatch, LineTest, PointSet, SemiDenseMatcher, SemiDenseOptions};
