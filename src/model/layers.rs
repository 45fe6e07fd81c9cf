//! Small layers the reference takes from PyTorch, in its eval-mode form.
//! Each carries the model's [`Compute`], which picks the code of its forward.
use candle_core::{DType, Module, Result, Tensor, D};
use candle_nn::VarBuilder;

use super::kernels::activation::{gelu_erf_serial, relu_serial};
use super::kernels::convolution::conv2d_nchw;
use super::kernels::layer_norm::{layer_norm_cpu, NormWeights};
use super::kernels::resize::linear_taps;
use super::kernels::{autograd, cpu_f32, with_cpu_slice};
use super::Compute;
use crate::gemm::LinearWeights;

/// `nn.Conv2d`: weight `[out, in/groups, k, k]`, optional bias.
#[derive(Debug, Clone)]
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub stride: usize,
    pub padding: usize,
    pub compute: Compute,
}

impl Conv2d {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        vb: VarBuilder,
        compute: Compute,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        bias: bool,
    ) -> Result<Self> {
        let weight = vb.get((c_out, c_in, k, k), "weight")?;
        let bias = if bias { Some(vb.get(c_out, "bias")?) } else { None };
        Ok(Self { weight, bias, stride, padding, compute })
    }

    /// A convolution without bias followed by an eval-mode BatchNorm
    /// (`vb_bn`), folded into one convolution with bias.
    #[allow(clippy::too_many_arguments)]
    pub fn with_batch_norm(
        vb: VarBuilder,
        vb_bn: VarBuilder,
        compute: Compute,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bn: BatchNormKind,
    ) -> Result<Self> {
        let conv = Conv2d::new(vb, compute, c_in, c_out, k, stride, k / 2, false)?;
        let (scale, shift) = batch_norm_scale_shift(vb_bn, c_out, bn)?;
        Ok(Self { weight: conv.weight.broadcast_mul(&scale.reshape((c_out, 1, 1, 1))?)?, bias: Some(shift), ..conv })
    }

    /// `relu(self.forward(x))`, the ReLU fused into the CPU kernel where it runs.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        match self.cpu_kernel(x, true)? {
            Some(y) => Ok(y),
            None => relu(self.compute, &self.forward(x)?),
        }
    }

    /// The CPU kernel's output (with `relu`, through the ReLU), its
    /// differentiable twin's where an input needs a gradient; `None` where
    /// neither applies (no bias, another device).
    fn cpu_kernel(&self, x: &Tensor, relu: bool) -> Result<Option<Tensor>> {
        let Some(bias) = &self.bias else { return Ok(None) };
        if let Some(y) = conv2d_nchw(self.compute, x, &self.weight, bias, self.stride, self.padding, relu)? {
            return Ok(Some(y));
        }
        if !self.compute.kernels_on(x.device()) || self.weight.dim(2)? != self.weight.dim(3)? {
            return Ok(None);
        }
        autograd::convolution::conv2d(self.compute.gemm, x, &self.weight, bias, (self.stride, self.padding), relu).map(Some)
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if let Some(y) = self.cpu_kernel(x, false)? {
            return Ok(y);
        }
        let (_, _, kh, kw) = self.weight.dims4()?;
        let y = if kh == 1 && kw == 1 && self.stride == 1 && self.padding == 0 {
            conv1x1(x, &self.weight)?
        } else {
            x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?
        };
        match &self.bias {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

/// A 1x1 convolution as one matrix product over the pixels.
fn conv1x1(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let c_out = weight.dim(0)?;
    let w2 = weight.reshape((c_out, c))?;
    let x2 = x.reshape((n, c, h * w))?;
    w2.broadcast_left(n)?.matmul(&x2)?.reshape((n, c_out, h, w))
}

/// Which BatchNorm follows a convolution (all in eval mode, running statistics).
#[derive(Debug, Clone, Copy)]
pub enum BatchNormKind {
    /// `nn.BatchNorm2d` (eps 1e-5) or torchvision's FrozenBatchNorm2d.
    Affine,
    /// `nn.BatchNorm2d(affine=False)`: no weight or bias.
    NotAffine,
}

/// `y = x * scale + shift` per channel, from the running statistics.
fn batch_norm_scale_shift(vb: VarBuilder, c: usize, kind: BatchNormKind) -> Result<(Tensor, Tensor)> {
    const EPS: f64 = 1e-5;
    let mean = vb.get(c, "running_mean")?;
    let inv_std = (vb.get(c, "running_var")? + EPS)?.sqrt()?.recip()?;
    let (scale, beta) = match kind {
        BatchNormKind::Affine => ((vb.get(c, "weight")? * &inv_std)?, Some(vb.get(c, "bias")?)),
        BatchNormKind::NotAffine => (inv_std, None),
    };
    let shift = (&mean * &scale)?.neg()?;
    let shift = match beta {
        Some(b) => (b + shift)?,
        None => shift,
    };
    Ok((scale, shift))
}

/// `nn.GroupNorm(groups, c)` with eps 1e-5, on NCHW.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    groups: usize,
    weight: Tensor,
    bias: Tensor,
    compute: Compute,
}

impl GroupNorm {
    pub fn new(vb: VarBuilder, compute: Compute, groups: usize, c: usize) -> Result<Self> {
        Ok(Self { groups, weight: vb.get(c, "weight")?, bias: vb.get(c, "bias")?, compute })
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        const EPS: f32 = 1e-5;
        if self.compute.kernels_on(x.device()) {
            autograd::group_norm::group_norm(x, self.groups, &self.weight, &self.bias, EPS)
        } else {
            group_norm_ops(x, self.groups, &self.weight, &self.bias, EPS.into())
        }
    }
}

/// The tensor-ops twin of `nn.GroupNorm`, differentiable by candle's autograd.
pub(crate) fn group_norm_ops(x: &Tensor, groups: usize, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let g = x.reshape((n, groups, (c / groups) * h * w))?;
    let mean = g.mean_keepdim(D::Minus1)?;
    let centred = g.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?.reshape((n, c, h, w))?;
    normed.broadcast_mul(&weight.reshape((1, c, 1, 1))?)?.broadcast_add(&bias.reshape((1, c, 1, 1))?)
}

/// LayerNorm over the last dimension.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
    compute: Compute,
}

impl LayerNorm {
    pub fn new(vb: VarBuilder, compute: Compute, c: usize, eps: f32) -> Result<Self> {
        Ok(Self { weight: vb.get(c, "weight")?, bias: vb.get(c, "bias")?, eps, compute })
    }

    /// `LayerNorm(x + residual)` (fused on CPU).
    pub fn forward_sum(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        if self.compute.forward_kernels(&[x, residual, &self.weight, &self.bias]) {
            layer_norm_cpu(x, Some(residual), &self.weight, &self.bias, self.eps)
        } else {
            self.forward(&(x + residual)?)
        }
    }

    pub(crate) fn tensors(&self) -> [&Tensor; 2] {
        [&self.weight, &self.bias]
    }

    /// The norm's parameters copied out, for the fused CPU kernels.
    pub(crate) fn cpu_params(&self) -> Result<NormParams> {
        Ok(NormParams { weight: cpu_f32(&self.weight)?, bias: cpu_f32(&self.bias)?, eps: self.eps })
    }

    /// ConvNeXt's `channels_first` LayerNorm: normalise over C of NCHW.
    pub fn forward_channels_first(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.forward(&x.permute((0, 2, 3, 1))?)?;
        y.permute((0, 3, 1, 2))?.contiguous()
    }
}

/// A LayerNorm's parameters on CPU.
pub(crate) struct NormParams {
    weight: Vec<f32>,
    bias: Vec<f32>,
    eps: f32,
}

impl NormParams {
    pub(crate) fn borrowed(&self) -> NormWeights<'_> {
        NormWeights { weight: &self.weight, bias: &self.bias, eps: self.eps }
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.compute.forward_kernels(&[x, &self.weight, &self.bias]) {
            layer_norm_cpu(x, None, &self.weight, &self.bias, self.eps)
        } else if self.compute.kernels_on(x.device()) {
            autograd::layer_norm::layer_norm(x, &self.weight, &self.bias, self.eps)
        } else {
            // The fused op has no backward pass in candle 0.11 (it silently
            // cuts the gradient); the composed one is differentiable (training).
            candle_nn::ops::layer_norm_slow(&x.contiguous()?, &self.weight, &self.bias, self.eps)
        }
    }
}

/// Bilinear resize of NCHW to `(h, w)`, as `upsample_bilinear2d`;
/// differentiable by a kernel of ours on the CPU kernels.
pub fn resize_bilinear(compute: Compute, x: &Tensor, h: usize, w: usize, align_corners: bool) -> Result<Tensor> {
    if compute.kernels_on(x.device()) {
        autograd::resize::resize_bilinear(x, h, w, align_corners)
    } else {
        resize_bilinear_ops(x, h, w, align_corners)
    }
}

/// The tensor-ops twin: candle 0.11 has no backward pass for its
/// `upsample_bilinear2d`, so the resize is two matrix products with the
/// interpolation weights, which are differentiable.
pub(crate) fn resize_bilinear_ops(x: &Tensor, h: usize, w: usize, align_corners: bool) -> Result<Tensor> {
    let (_, _, h_in, w_in) = x.dims4()?;
    let rows = interpolation_matrix(h_in, h, align_corners, x.device())?; // [h, h_in]
    let cols = interpolation_matrix(w_in, w, align_corners, x.device())?; // [w, w_in]
    let y = x.contiguous()?.broadcast_matmul(&cols.t()?)?; // [n, c, h_in, w]
    rows.broadcast_matmul(&y) // [n, c, h, w]
}

/// `[size_out, size_in]` weights of 1-D linear interpolation.
fn interpolation_matrix(size_in: usize, size_out: usize, align_corners: bool, device: &candle_core::Device) -> Result<Tensor> {
    let mut m = vec![0f32; size_out * size_in];
    for (o, tap) in linear_taps(size_in, size_out, align_corners).into_iter().enumerate() {
        m[o * size_in + tap.first] += 1.0 - tap.t;
        m[o * size_in + tap.second] += tap.t;
    }
    Tensor::from_vec(m, (size_out, size_in), device)
}

/// Activation applied to a linear layer's output (fused on CPU).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epilogue {
    None,
    Relu,
    Gelu,
}

impl Epilogue {
    /// In place, on a block of output rows (CPU).
    pub(crate) fn apply(self, block: &mut [f32]) {
        match self {
            Epilogue::None => {}
            Epilogue::Relu => relu_serial(block),
            Epilogue::Gelu => gelu_erf_serial(block),
        }
    }

    fn on_tensor(self, y: Tensor, compute: Compute) -> Result<Tensor> {
        match self {
            Epilogue::None => Ok(y),
            Epilogue::Relu => relu(compute, &y),
            Epilogue::Gelu if compute.kernels_on(y.device()) => autograd::activation::gelu_erf(&y),
            Epilogue::Gelu => y.gelu_erf(),
        }
    }
}

/// `max(x, 0)`; differentiable by a kernel of ours on the CPU kernels.
pub fn relu(compute: Compute, x: &Tensor) -> Result<Tensor> {
    if compute.kernels_on(x.device()) {
        autograd::activation::relu(x)
    } else {
        x.relu()
    }
}

/// A transformer's feed-forward network, `second(activation(first(x)))`
/// over the last dimension. On CPU the two layers run block by block
/// ([`Gemm::feed_forward`](crate::gemm::Gemm::feed_forward)), so the wide hidden layer is never stored whole.
/// Both layers run with `first`'s [`Compute`].
pub fn feed_forward(x: &Tensor, first: &Linear, activation: Epilogue, second: &Linear) -> Result<Tensor> {
    if !first.compute.forward_kernels(&[x, &first.weight, &first.bias, &second.weight, &second.bias]) {
        return second.forward(&first.forward_then(x, activation)?);
    }
    second.with_weights(|w2| cpu_feed_forward(x, first, activation, w2, None))?
}

/// ConvNeXt's inverted bottleneck with its layer scale and residual
/// connection, `residual + scale * second(activation(first(x)))`. On CPU
/// one [`Gemm::feed_forward`](crate::gemm::Gemm::feed_forward), `scale` folded into `second`'s rows and the
/// residual added to each block of output rows while it is in cache: the
/// 4x-wide hidden layer never reaches memory, and no pass adds the residual.
/// Both layers run with `first`'s [`Compute`].
pub fn scaled_residual_feed_forward(
    x: &Tensor,
    first: &Linear,
    activation: Epilogue,
    second: &Linear,
    scale: &Tensor,
    residual: &Tensor,
) -> Result<Tensor> {
    if !first.compute.forward_kernels(&[x, &first.weight, &first.bias, &second.weight, &second.bias, scale, residual]) {
        return residual + second.forward(&first.forward_then(x, activation)?)?.broadcast_mul(scale)?;
    }
    let c_in = second.weight.dim(1)?;
    let scale = cpu_f32(scale)?;
    let weight: Vec<f32> =
        with_cpu_slice(&second.weight, |w| w.chunks_exact(c_in).zip(&scale).flat_map(|(row, s)| row.iter().map(move |v| v * s)).collect())?;
    let bias: Vec<f32> = cpu_f32(&second.bias)?.iter().zip(&scale).map(|(b, s)| b * s).collect();
    with_cpu_slice(residual, |r| cpu_feed_forward(x, first, activation, LinearWeights { weight: &weight, bias: &bias }, Some(r)))?
}

/// [`Gemm::feed_forward`](crate::gemm::Gemm::feed_forward) on CPU tensors: `x`'s last dimension replaced by
/// `second`'s outputs.
fn cpu_feed_forward(x: &Tensor, first: &Linear, activation: Epilogue, second: LinearWeights, residual: Option<&[f32]>) -> Result<Tensor> {
    let mut dims = x.dims().to_vec();
    *dims.last_mut().expect("non-empty") = second.bias.len();
    let out = with_cpu_slice(x, |xs| {
        first.with_weights(|w1| first.compute.gemm.chained_linears(xs, w1, &|block| activation.apply(block), second, residual))
    })??;
    Tensor::from_vec(out, dims, x.device())
}

/// `nn.Linear`: `x @ W^T + b` over the last dimension. On CPU one
/// [`Gemm::linear`](crate::gemm::Gemm::linear): the product starts from the bias, and the activation
/// runs on each block of output rows while it is in cache.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
    compute: Compute,
}

impl Linear {
    pub fn new(vb: VarBuilder, compute: Compute, c_in: usize, c_out: usize) -> Result<Self> {
        Ok(Self { weight: vb.get((c_out, c_in), "weight")?, bias: vb.get(c_out, "bias")?, compute })
    }

    /// The layer followed by `epilogue`.
    pub fn forward_then(&self, x: &Tensor, epilogue: Epilogue) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let (c_out, c_in) = self.weight.dims2()?;
        let rows = x.elem_count() / c_in;
        let mut out_dims = dims;
        *out_dims.last_mut().expect("non-empty") = c_out;
        if !self.compute.forward_kernels(&[x, &self.weight, &self.bias]) {
            let x = x.reshape((rows, c_in))?;
            let y = if self.compute.kernels_on(x.device()) {
                autograd::linear::linear(self.compute.gemm, &x, &self.weight, &self.bias)?
            } else {
                x.matmul(&self.weight.t()?)?.broadcast_add(&self.bias)?
            };
            return epilogue.on_tensor(y, self.compute)?.reshape(out_dims);
        }
        let gemm = self.compute.gemm;
        let out = with_cpu_slice(x, |xs| self.with_weights(|layer| gemm.linear(xs, layer, &|block| epilogue.apply(block))))??;
        Tensor::from_vec(out, out_dims, x.device())
    }

    pub(crate) fn tensors(&self) -> [&Tensor; 2] {
        [&self.weight, &self.bias]
    }

    /// The layer's parameters copied out, for the fused CPU kernels.
    pub(crate) fn cpu_params(&self) -> Result<LinearParams> {
        Ok(LinearParams { weight: cpu_f32(&self.weight)?, bias: cpu_f32(&self.bias)? })
    }

    /// This layer's CPU weights, borrowed.
    fn with_weights<R>(&self, f: impl FnOnce(LinearWeights) -> R) -> Result<R> {
        with_cpu_slice(&self.weight, |weight| with_cpu_slice(&self.bias, |bias| f(LinearWeights { weight, bias })))?
    }
}

/// A linear layer's parameters on CPU.
pub(crate) struct LinearParams {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl LinearParams {
    pub(crate) fn borrowed(&self) -> LinearWeights<'_> {
        LinearWeights { weight: &self.weight, bias: &self.bias }
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_then(x, Epilogue::None)
    }
}

/// Normalise an RGB image in [0, 1] (NCHW) with per-channel mean and std.
pub fn normalize_rgb(x: &Tensor, mean: [f32; 3], std: [f32; 3]) -> Result<Tensor> {
    let dev = x.device();
    let m = Tensor::new(&mean, dev)?.reshape((1, 3, 1, 1))?.to_dtype(DType::F32)?;
    let s = Tensor::new(&std, dev)?.reshape((1, 3, 1, 1))?;
    x.broadcast_sub(&m)?.broadcast_div(&s)
}
