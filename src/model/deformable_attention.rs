//! Multi-scale deformable attention (MSDeformAttn, Zhu et al. 2021): each
//! query predicts sampling offsets and attention weights from itself (plus
//! position), and reads the value maps of all levels at those points.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::kernels::deformable_sampling::{deformable_sampling, DeformableLayout};
use super::layers::Linear;
use super::Compute;
use crate::profile;

pub struct MsDeformAttn {
    sampling_offsets: Linear,
    attention_weights: Linear,
    value_proj: Linear,
    output_proj: Linear,
    compute: Compute,
}

impl MsDeformAttn {
    pub fn new(vb: VarBuilder, compute: Compute, d_model: usize, levels: usize, heads: usize, points: usize) -> Result<Self> {
        let samples = heads * levels * points;
        Ok(Self {
            sampling_offsets: Linear::new(vb.pp("sampling_offsets"), compute, d_model, samples * 2)?,
            attention_weights: Linear::new(vb.pp("attention_weights"), compute, d_model, samples)?,
            value_proj: Linear::new(vb.pp("value_proj"), compute, d_model, d_model)?,
            output_proj: Linear::new(vb.pp("output_proj"), compute, d_model, d_model)?,
            compute,
        })
    }

    /// `query`, `input`: `[tokens, d]`, tokens of all levels in order. The
    /// query is taken by value and dropped before the sampling, where the
    /// encoder's memory peaks. (On the CPU kernels the whole encoder layer
    /// runs as one kernel instead: [`crate::model::kernels::encoder_layer`]
    /// for inference, [`crate::model::kernels::autograd::encoder_layer`]
    /// for training.)
    pub fn forward(&self, query: Tensor, input: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
        let (value, offsets, logits) = profile::stage("encoder > attention linears", || -> Result<_> {
            Ok((self.value_proj.forward(input)?, self.sampling_offsets.forward(&query)?, self.attention_weights.forward(&query)?))
        })?;
        drop(query);
        let sampled =
            profile::stage("encoder > deformable sampling", || deformable_sampling(self.compute, &value, &offsets, &logits, layout))?;
        profile::stage("encoder > attention linears", || self.output_proj.forward(&sampled))
    }

    /// The value projection, sampling offsets, attention weights and
    /// output projection, in that order.
    pub(crate) fn linears(&self) -> [&Linear; 4] {
        [&self.value_proj, &self.sampling_offsets, &self.attention_weights, &self.output_proj]
    }
}
