//! Synthetic scenes with known ground truth, for the tests and benchmarks
//! that need no photographs: [`two_view`], one pair of cameras and its
//! matches (the estimators); [`multi_view`], cameras on an arc with RDD-like
//! features written into a COLMAP database (`match`). The demo's rendered
//! room ([`crate::demo`]) is a user-facing command, not test support, and
//! lives with it.
pub mod multi_view;
pub mod two_view;

pub use multi_view::{MultiViewScene, MultiViewSpec, SceneView, SYNTHETIC_FEATURE_MODEL};
pub use two_view::{SceneKind, TwoViewScene, TwoViewSpec};
