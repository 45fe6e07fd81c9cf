//! Multi-scale deformable attention (MSDeformAttn, Zhu et al. 2021): each
//! query predicts sampling offsets and attention weights from itself (plus
//! position), and reads the value maps of all levels at those points.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::kernels::deformable_sampling::{deformable_sampling, DeformableLayout};
use super::layers::Linear;

pub struct MsDeformAttn {
    sampling_offsets: Linear,
    attention_weights: Linear,
    value_proj: Linear,
    output_proj: Linear,
}

impl MsDeformAttn {
    pub fn new(vb: VarBuilder, d_model: usize, levels: usize, heads: usize, points: usize) -> Result<Self> {
        let samples = heads * levels * points;
        Ok(Self {
            sampling_offsets: Linear::new(vb.pp("sampling_offsets"), d_model, samples * 2)?,
            attention_weights: Linear::new(vb.pp("attention_weights"), d_model, samples)?,
            value_proj: Linear::new(vb.pp("value_proj"), d_model, d_model)?,
            output_proj: Linear::new(vb.pp("output_proj"), d_model, d_model)?,
        })
    }

    /// `query`, `input`: `[tokens, d]`, tokens of all levels in order.
    pub fn forward(&self, query: &Tensor, input: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
        let value = self.value_proj.forward(input)?;
        let offsets = self.sampling_offsets.forward(query)?;
        let logits = self.attention_weights.forward(query)?;
        let sampled = deformable_sampling(&value, &offsets, &logits, layout)?;
        self.output_proj.forward(&sampled)
    }
}
