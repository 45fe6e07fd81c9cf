//! VLAD global descriptors from the RDD local descriptors themselves.
//!
//! Jégou et al., "Aggregating local descriptors into a compact image
//! representation" (CVPR 2010): every local descriptor adds its residual
//! `x - c_k` to the block of its nearest visual word `c_k`. The aggregate is
//! then normalised as "All about VLAD" (Arandjelović and Zisserman, CVPR
//! 2013) and Jégou et al. (PAMI 2012) recommend against burstiness:
//! power law (signed square root), intra-normalisation (each word's block to
//! unit length, so that no word dominates) and a final L2 normalisation, so
//! that the dot product of two VLADs is their cosine similarity.
//!
//! The vocabulary is learned by k-means on a seeded random sample of the
//! collection's own descriptors: no second network and no external data.

use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::kmeans::{self, Codebook};
use super::retrieval::GlobalDescriptors;
use super::PairsError;

/// How the VLAD vocabulary is learned.
#[derive(Clone, Debug)]
pub struct VladOptions {
    /// Visual words; the VLAD has `words * dim` values.
    pub words: usize,
    /// Lloyd iterations at most.
    pub iterations: usize,
    /// Local descriptors sampled from the collection to train on.
    pub sample_size: usize,
    /// Seed of the sample and of the k-means++ seeding.
    pub seed: u64,
}

impl Default for VladOptions {
    fn default() -> Self {
        Self { words: 32, iterations: 25, sample_size: 50_000, seed: 0 }
    }
}

/// A VLAD encoder: the visual vocabulary.
#[derive(Clone, Debug)]
pub struct Vlad {
    codebook: Codebook,
}

impl Vlad {
    /// Learns the vocabulary from `sample` (rows of `dim` values).
    pub fn train(sample: &[f32], dim: usize, options: &VladOptions) -> Result<Self, PairsError> {
        let codebook = kmeans::train(sample, dim, options.words, options.iterations, options.seed)?;
        Ok(Self { codebook })
    }

    /// The vocabulary.
    pub fn codebook(&self) -> &Codebook {
        &self.codebook
    }

    /// Values of an encoding: one block of `dim` a word.
    pub fn encoding_len(&self) -> usize {
        self.codebook.words() * self.codebook.dim()
    }

    /// The normalised VLAD of one image's local descriptors (rows of `dim`);
    /// all zeros for an image without descriptors.
    pub fn encode(&self, descriptors: &[f32]) -> Vec<f32> {
        let mut vlad = self.residual_sums(descriptors);
        power_law(&mut vlad);
        for block in vlad.chunks_exact_mut(self.codebook.dim()) {
            normalise(block);
        }
        normalise(&mut vlad);
        vlad
    }

    /// `sum (x - c_k)` over the descriptors `x` whose nearest word is `c_k`.
    fn residual_sums(&self, descriptors: &[f32]) -> Vec<f32> {
        let dim = self.codebook.dim();
        let mut sums = vec![0.0f32; self.encoding_len()];
        for (x, k) in descriptors.chunks_exact(dim).zip(self.codebook.assign(descriptors)) {
            let centroid = self.codebook.centroid(k);
            for ((s, &xv), &c) in sums[k * dim..(k + 1) * dim].iter_mut().zip(x).zip(centroid) {
                *s += xv - c;
            }
        }
        sums
    }
}

/// Signed square root of every value.
fn power_law(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = x.signum() * x.abs().sqrt());
}

/// Scales `v` to unit length; a zero vector stays zero.
fn normalise(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 {
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

/// The VLADs of a whole collection of `count` images whose local
/// descriptors (rows of `dim`) `local(k)` returns; it is called twice an
/// image: once to sample the training set, once to encode.
pub fn collection_vlad<E: From<PairsError>>(
    count: usize,
    dim: usize,
    options: &VladOptions,
    mut local: impl FnMut(usize) -> Result<Vec<f32>, E>,
) -> Result<GlobalDescriptors, E> {
    let per_image = options.sample_size.div_ceil(count.max(1));
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut training = Vec::new();
    for image in 0..count {
        let descriptors = rows_of(image, local(image)?, dim)?;
        let n = descriptors.len() / dim;
        for k in sample(&mut rng, n, per_image.min(n)) {
            training.extend_from_slice(&descriptors[k * dim..(k + 1) * dim]);
        }
    }
    let vlad = Vlad::train(&training, dim, options)?;
    let mut encodings = Vec::with_capacity(count * vlad.encoding_len());
    for image in 0..count {
        encodings.extend(vlad.encode(&rows_of(image, local(image)?, dim)?));
    }
    Ok(GlobalDescriptors::new(encodings, vlad.encoding_len())?)
}

/// Checks that image `image`'s buffer holds whole rows of `dim` values.
fn rows_of(image: usize, data: Vec<f32>, dim: usize) -> Result<Vec<f32>, PairsError> {
    if dim == 0 || !data.len().is_multiple_of(dim) {
        return Err(PairsError::DescriptorShape { image, len: data.len(), dim });
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn unit_rows(count: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut data: Vec<f32> = (0..count * dim).map(|_| rng.random::<f32>() - 0.5).collect();
        data.chunks_exact_mut(dim).for_each(normalise);
        data
    }

    fn trained(dim: usize) -> Vlad {
        let options = VladOptions { words: 8, ..Default::default() };
        Vlad::train(&unit_rows(400, dim, 1), dim, &options).unwrap()
    }

    fn norm(v: &[f32]) -> f32 {
        v.iter().map(|x| x * x).sum::<f32>().sqrt()
    }

    #[test]
    fn encoding_is_unit_with_equal_word_blocks() {
        let (dim, vlad) = (16, trained(16));
        let v = vlad.encode(&unit_rows(60, dim, 2));
        assert_eq!(v.len(), 8 * dim);
        assert!((norm(&v) - 1.0).abs() < 1e-5);
        // Intra-normalisation: every word that received descriptors weighs the same.
        let blocks: Vec<f32> = v.chunks_exact(dim).map(norm).filter(|&n| n > 0.0).collect();
        for &b in &blocks {
            assert!((b - 1.0 / (blocks.len() as f32).sqrt()).abs() < 1e-5);
        }
    }

    #[test]
    fn encoding_follows_the_signed_square_root_of_the_residuals() {
        let (dim, vlad) = (16, trained(16));
        let x = unit_rows(30, dim, 3);
        let raw = vlad.residual_sums(&x);
        let v = vlad.encode(&x);
        for (block_raw, block) in raw.chunks_exact(dim).zip(v.chunks_exact(dim)) {
            let root: Vec<f32> = block_raw.iter().map(|r| r.signum() * r.abs().sqrt()).collect();
            let scale = norm(block) / norm(&root).max(f32::MIN_POSITIVE);
            for (&a, &b) in root.iter().zip(block) {
                assert!((a * scale - b).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn repeated_descriptors_do_not_change_the_encoding() {
        // Burstiness: the same set of descriptors twice gives the same VLAD.
        let (dim, vlad) = (16, trained(16));
        let x = unit_rows(40, dim, 4);
        let twice: Vec<f32> = x.iter().chain(&x).copied().collect();
        let (a, b) = (vlad.encode(&x), vlad.encode(&twice));
        assert!(a.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-5));
    }

    #[test]
    fn an_image_without_descriptors_encodes_to_zero() {
        assert!(trained(16).encode(&[]).iter().all(|&x| x == 0.0));
    }
}
