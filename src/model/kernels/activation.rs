//! Element-wise activations on CPU buffers: the exact (erf) GELU that
//! ConvNeXt and the encoder use, vectorised, since candle's `gelu_erf`
//! calls libm's erf one value at a time.
use crate::simd::{exp, multiversion};

/// `erf` by Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7), branch-free.
#[inline(always)]
fn erf(x: f32) -> f32 {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [0.254_829_6, -0.284_496_74, 1.421_413_8, -1.453_152_1, 1.061_405_4];
    let ax = x.abs();
    let t = 1.0 / (1.0 + P * ax);
    let poly = ((((A[4] * t + A[3]) * t + A[2]) * t + A[1]) * t + A[0]) * t;
    let y = 1.0 - poly * exp(-ax * ax);
    y.copysign(x)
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
