//! CPU kernels for the operations where candle's generic op is the
//! bottleneck. Each has a twin made of candle tensor ops (used on CUDA/Metal
//! and for training), and a test that the two agree.
pub mod deformable_sampling;
pub mod depthwise_conv;
pub mod point_sampling;

use candle_core::{Result, Tensor};

/// The contiguous f32 values of a CPU tensor, without a copy when possible.
pub(crate) fn cpu_f32(t: &Tensor) -> Result<Vec<f32>> {
    t.contiguous()?.flatten_all()?.to_vec1::<f32>()
}
