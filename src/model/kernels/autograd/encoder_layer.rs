//! A post-norm encoder layer of training as one candle op with a backward
//! pass of ours, chained from the layers' own backward kernels. Composed
//! of one op a layer, the graph held some twenty nodes of token rows a
//! layer, and candle's autograd gives every node's gradient a zeroed
//! tensor and an addition on the calling thread; here the gradients of
//! the token rows are summed in the op's own buffers.
use std::ops::Range;
use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::{activation, layer_norm, like_inputs, linear, ThreeGradients};
use crate::buffers::par_zeros;
use crate::gemm::{Gemm, LinearWeights};
use crate::model::config::Activation;
use crate::model::kernels::deformable_sampling::{sample, sample_backward, DeformableLayout};
use crate::model::kernels::elementwise::{add_in_place, sum};
use crate::model::kernels::layer_norm::NormWeights;
use crate::model::kernels::{contiguous_f32, with_cpu_slice};

/// A layer's parameters, each `[weight, bias]`: the value projection, the
/// sampling offsets, the attention weights, the output projection, the
/// feed-forward's two linear layers, then the two norms.
pub struct EncoderLayerParams<'a> {
    pub linears: [[&'a Tensor; 2]; 6],
    pub norms: [[&'a Tensor; 2]; 2],
    pub eps: f32,
}

/// Which of [`EncoderLayerParams::linears`] is which.
const VALUE: usize = 0;
const OFFSETS: usize = 1;
const LOGITS: usize = 2;
const OUTPUT: usize = 3;
const FIRST: usize = 4;
const SECOND: usize = 5;

/// `norm2(x + linear2(activation(linear1(x))))` of `x = norm1(src +
/// attention(src + pos, src))`, for `src` and `pos` `[tokens, d]`;
/// differentiable in `src`, `pos` and every parameter. The products run on
/// `gemm`.
pub fn encoder_layer(
    gemm: Gemm,
    src: &Tensor,
    pos: &Tensor,
    params: &EncoderLayerParams,
    layout: &DeformableLayout,
    activation: Activation,
) -> Result<Tensor> {
    let tensors: Vec<&Tensor> = params.linears.iter().chain(&params.norms).flatten().copied().collect();
    let mut ranges = Vec::with_capacity(tensors.len());
    let mut at = 0;
    for t in &tensors {
        ranges.push(at..at + t.elem_count());
        at += t.elem_count();
    }
    let outputs = params.linears.map(|[w, _]| w.dim(0)).into_iter().collect::<Result<Vec<_>>>()?;
    let packed = Tensor::cat(&tensors.iter().map(|t| t.flatten_all()).collect::<Result<Vec<_>>>()?, 0)?;
    let op = FusedLayer { gemm, layout: layout.clone(), activation, eps: params.eps, ranges, outputs, saved: Mutex::new(None) };
    src.contiguous()?.apply_op3(&pos.contiguous()?, &packed, op)
}

struct FusedLayer {
    gemm: Gemm,
    layout: DeformableLayout,
    activation: Activation,
    eps: f32,
    /// Each parameter's values in the packed tensor, in the order of
    /// [`EncoderLayerParams`]' weights and biases.
    ranges: Vec<Range<usize>>,
    /// The outputs of each linear layer.
    outputs: Vec<usize>,
    /// What the backward pass reads, kept by the forward pass.
    saved: Mutex<Option<Saved>>,
}

/// The forward pass's intermediate rows.
struct Saved {
    value: Vec<f32>,
    offsets: Vec<f32>,
    logits: Vec<f32>,
    sampled: Vec<f32>,
    /// `src + attention`, the first norm's input.
    first_sum: Vec<f32>,
    first_norm: Vec<f32>,
    /// The feed-forward's hidden layer before and after the activation.
    hidden: Vec<f32>,
    activated: Vec<f32>,
    /// `first_norm + feed-forward`, the second norm's input.
    second_sum: Vec<f32>,
}

/// The packed parameters as slices.
struct Weights<'a> {
    linears: Vec<(&'a [f32], &'a [f32], usize)>,
    norms: Vec<(&'a [f32], &'a [f32])>,
}

impl Weights<'_> {
    fn linear(&self, i: usize) -> LinearWeights<'_> {
        LinearWeights { weight: self.linears[i].0, bias: self.linears[i].1 }
    }

    /// Linear layer `i`'s weight and output count, for its backward pass.
    fn linear_weight(&self, i: usize) -> (&[f32], usize) {
        (self.linears[i].0, self.linears[i].2)
    }

    fn norm(&self, i: usize, eps: f32) -> NormWeights<'_> {
        NormWeights { weight: self.norms[i].0, bias: self.norms[i].1, eps }
    }
}

impl FusedLayer {
    fn weights<'a>(&self, packed: &'a [f32]) -> Weights<'a> {
        let slice = |i: usize| &packed[self.ranges[i].clone()];
        Weights {
            linears: (0..6).map(|i| (slice(2 * i), slice(2 * i + 1), self.outputs[i])).collect(),
            norms: (6..8).map(|i| (slice(2 * i), slice(2 * i + 1))).collect(),
        }
    }

    /// The layer's output and what its backward pass reads.
    fn forward(&self, src: &[f32], pos: &[f32], w: &Weights) -> (Vec<f32>, Saved) {
        let gemm = self.gemm;
        let linear = |x: &[f32], i: usize| gemm.linear(x, w.linear(i), &|_| {});
        let query = sum(src, pos);
        let (value, offsets, logits) = (linear(src, VALUE), linear(&query, OFFSETS), linear(&query, LOGITS));
        drop(query);
        let sampled = sample(&self.layout, &value, &offsets, &logits);
        let first_sum = sum(src, &linear(&sampled, OUTPUT));
        let first_norm = w.norm(0, self.eps).par_rows(&first_sum, None);
        let hidden = linear(&first_norm, FIRST);
        let mut activated = hidden.clone();
        activation::apply_in_place(self.activation, &mut activated);
        let second_sum = sum(&first_norm, &linear(&activated, SECOND));
        let out = w.norm(1, self.eps).par_rows(&second_sum, None);
        (out, Saved { value, offsets, logits, sampled, first_sum, first_norm, hidden, activated, second_sum })
    }

    /// The gradients of `src`, `pos` and the packed parameters for `grad_out`.
    fn backward(&self, src: &[f32], pos: &[f32], w: &Weights, s: &Saved, grad_out: &[f32]) -> Result<[Vec<f32>; 3]> {
        let gemm = self.gemm;
        let mut params: Vec<Vec<f32>> = vec![Vec::new(); self.ranges.len()];
        let mut keep = |i: usize, (weight, bias): (Vec<f32>, Vec<f32>)| {
            params[2 * i] = weight;
            params[2 * i + 1] = bias;
        };
        // The second norm and the feed-forward network.
        let [grad_second_sum, norm_weight, norm_bias] = layer_norm::backward(&s.second_sum, w.norms[1].0, self.eps, grad_out);
        keep(7, (norm_weight, norm_bias));
        let mut grad_hidden = par_zeros(s.hidden.len());
        keep(SECOND, linear::backward_into(gemm, &s.activated, w.linear_weight(SECOND), &grad_second_sum, &mut grad_hidden, false)?);
        activation::backward_in_place(self.activation, &s.hidden, &s.activated, &mut grad_hidden);
        let mut grad_first_norm = grad_second_sum;
        keep(FIRST, linear::backward_into(gemm, &s.first_norm, w.linear_weight(FIRST), &grad_hidden, &mut grad_first_norm, true)?);
        drop(grad_hidden);
        // The first norm and the attention.
        let [grad_first_sum, norm_weight, norm_bias] = layer_norm::backward(&s.first_sum, w.norms[0].0, self.eps, &grad_first_norm);
        keep(6, (norm_weight, norm_bias));
        let mut grad_sampled = par_zeros(s.sampled.len());
        keep(OUTPUT, linear::backward_into(gemm, &s.sampled, w.linear_weight(OUTPUT), &grad_first_sum, &mut grad_sampled, false)?);
        let [grad_value, grad_offsets, grad_logits] = sample_backward(&self.layout, &s.value, &s.offsets, &s.logits, &grad_sampled);
        drop(grad_sampled);
        let mut grad_src = grad_first_sum;
        keep(VALUE, linear::backward_into(gemm, src, w.linear_weight(VALUE), &grad_value, &mut grad_src, true)?);
        let query = sum(src, pos);
        let mut grad_pos = par_zeros(query.len());
        keep(OFFSETS, linear::backward_into(gemm, &query, w.linear_weight(OFFSETS), &grad_offsets, &mut grad_pos, false)?);
        keep(LOGITS, linear::backward_into(gemm, &query, w.linear_weight(LOGITS), &grad_logits, &mut grad_pos, true)?);
        // The query is src + pos: its gradient is both's.
        add_in_place(&mut grad_src, &grad_pos);
        Ok([grad_src, grad_pos, params.concat()])
    }
}

impl CustomOp3 for FusedLayer {
    fn name(&self) -> &'static str {
        "encoder-layer-training"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (src, pos, packed) = (contiguous_f32(s1, l1)?, contiguous_f32(s2, l2)?, contiguous_f32(s3, l3)?);
        let (tokens, d) = l1.shape().dims2()?;
        if tokens != self.layout.tokens() || pos.len() != src.len() || packed.len() != self.ranges.last().map_or(0, |r| r.end) {
            candle_core::bail!("encoder layer: tokens {:?}, positions {:?} or parameters do not fit the layout", l1.shape(), l2.shape());
        }
        let (out, saved) = self.forward(src, pos, &self.weights(packed));
        *self.saved.lock().expect("encoder layer's saved rows") = Some(saved);
        Ok((CpuStorage::F32(out), Shape::from((tokens, d))))
    }

    fn bwd(&self, src: &Tensor, pos: &Tensor, packed: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let saved = self.saved.lock().expect("encoder layer's saved rows");
        let Some(saved) = saved.as_ref() else { candle_core::bail!("encoder layer: backward pass without a forward pass") };
        let [grad_src, grad_pos, grad_params] = with_cpu_slice(src, |s| {
            with_cpu_slice(pos, |p| {
                with_cpu_slice(packed, |w| with_cpu_slice(grad_out, |g| self.backward(s, p, &self.weights(w), saved, g)))
            })
        })?????;
        like_inputs([(grad_src, src), (grad_pos, pos), (grad_params, packed)])
    }
}
