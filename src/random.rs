//! Seeded random samples shared by the training data, the synthetic scenes
//! and the seeded test tensors, so that each draws its normal values the
//! same way.
use rand::Rng;

/// A standard normal draw (Box-Muller). The first uniform starts above 0 so
/// that its logarithm is finite; two uniforms a draw, the second branch of
/// the transform discarded, so a sequence of draws depends on its seed alone.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::standard_normal;

    #[test]
    fn draws_have_the_moments_of_a_standard_normal() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let variance = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let within_one = draws.iter().filter(|x| x.abs() < 1.0).count() as f64 / n as f64;
        // Standard errors at n = 200000: mean 0.0022, variance 0.0032, the fraction 0.001.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.015, "variance {variance}");
        assert!((within_one - 0.6827).abs() < 0.005, "P(|x| < 1) {within_one}");
    }
}
