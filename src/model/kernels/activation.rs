//! Element-wise activations on CPU buffers: the exact (erf) GELU that
//! ConvNeXt and the encoder use, vectorised, since candle's `gelu_erf`
//! calls libm's erf one value at a time.
use crate::simd::multiversion;

/// `erf` by the rational minimax approximation Eigen and XLA use for f32
/// (an odd degree-13 over an even degree-8 polynomial, error of a few ulp),
/// on `x` clamped to [-4, 4], beyond which erf is +-1 in f32. One division
/// and no exponential: Abramowitz & Stegun 7.1.26 needs both, which made GELU
/// a visible part of an extraction's time.
#[inline(always)]
pub(crate) fn erf(x: f32) -> f32 {
    const ALPHA: [f32; 7] =
        [-2.726_142_3e-10, 2.770_681_4e-8, -2.101_024e-6, -5.692_506_4e-5, -7.349_906_3e-4, -2.954_6e-3, -1.609_603_3e-2];
    const BETA: [f32; 5] = [-1.456_607_2e-5, -2.133_740_6e-4, -1.682_827e-3, -7.373_329_2e-3, -1.426_473_9e-2];
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let p = ALPHA.iter().fold(0.0, |p, &a| p * x2 + a);
    let q = BETA.iter().fold(0.0, |q, &b| q * x2 + b);
    x * p / q
}

multiversion! {
    /// GELU (erf form, as PyTorch's default `nn.GELU`) in place, on this
    /// thread (the caller runs it on blocks of a layer's output).
    pub fn gelu_erf_serial(values: &mut [f32]) {
        for v in values.iter_mut() {
            *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

/// ReLU in place on this thread.
pub fn relu_serial(values: &mut [f32]) {
    values.iter_mut().for_each(|v| *v = v.max(0.0));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gelu_matches_the_erf_definition() {
        let xs: Vec<f32> = (-1200..=1200).map(|i| i as f32 * 0.01).collect();
        let mut ys = xs.clone();
        gelu_erf_serial(&mut ys);
        let dev = candle_core::Device::Cpu;
        let reference = candle_core::Tensor::new(xs.as_slice(), &dev).unwrap().gelu_erf().unwrap().to_vec1::<f32>().unwrap();
        for ((x, y), r) in xs.iter().zip(&ys).zip(&reference) {
            assert!((y - r).abs() <= 2e-6 * (1.0 + x.abs()), "gelu({x}) = {y}, want {r}");
        }
    }
}
