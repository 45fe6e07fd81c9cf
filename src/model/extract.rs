//! From an image to RDD features, as the reference's `extract()` and
//! `extract_dense()`: resize to multiples of 32, run the network, DKD on the
//! score map, descriptors sampled bicubically from the L2-normalised
//! descriptor map; keypoints scaled back to the input image's pixels.
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::dkd::{top_k, Detections, Dkd, ScoreMap};
use super::kernels::point_sampling::{bicubic, image_to_map, mark_bicubic_taps, ChannelsLast};
use super::kernels::transpose::transpose;
use super::kernels::{cpu_f32, with_cpu_slice};
use super::layers::resize_bilinear;
use super::rdd::{Rdd, RddMaps};
use super::Compute;
use crate::profile;

/// What to extract.
#[derive(Debug, Clone, Copy)]
pub struct ExtractOptions {
    pub top_k: usize,
    /// RDD* dense extraction: the `n_limit` most matchable cells.
    pub dense: Option<usize>,
    pub dense_threshold: f32,
}

impl ExtractOptions {
    pub fn new(top_k: usize) -> Self {
        Self { top_k, dense: None, dense_threshold: 0.01 }
    }
}

/// Points with scores and unit descriptors (`dim` values a point).
#[derive(Debug, Clone, Default)]
pub struct PointFeatures {
    /// `(x, y)` in input-image pixels, the first pixel's centre at (0, 0).
    pub keypoints: Vec<[f32; 2]>,
    pub scores: Vec<f32>,
    pub descriptors: Vec<f32>,
    pub dim: usize,
}

impl PointFeatures {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Sparse features, plus the dense (RDD*) ones when asked for.
#[derive(Debug, Clone, Default)]
pub struct Features {
    pub sparse: PointFeatures,
    pub dense: Option<PointFeatures>,
    /// `(width, height)` of the input image.
    pub image_size: (usize, usize),
}

/// The reference's `preprocess_tensor`: bilinear (align_corners=False, no
/// antialias) to `(H // 32 * 32, W // 32 * 32)`.
pub fn resize_to_multiple_of_32(compute: Compute, image: &Tensor) -> Result<Tensor> {
    let (h, w) = (image.dim(2)?, image.dim(3)?);
    let (h32, w32) = (h / 32 * 32, w / 32 * 32);
    if h32 == 0 || w32 == 0 {
        candle_core::bail!("image of {w}x{h} pixels is smaller than 32x32");
    }
    if (h32, w32) == (h, w) {
        return Ok(image.clone());
    }
    resize_bilinear(compute, image, h32, w32, false)
}

impl Rdd {
    /// `image` on the model's device, resized to a multiple of 32.
    fn prepared(&self, image: &Tensor) -> Result<Tensor> {
        resize_to_multiple_of_32(self.compute(), &image.to_device(self.device())?)
    }

    /// Features of an RGB image in [0, 1], `[1, 3, H, W]` on any device;
    /// also returns the maps.
    pub fn extract(&self, image: &Tensor, options: &ExtractOptions) -> Result<(Features, RddMaps)> {
        let (h, w) = (image.dim(2)?, image.dim(3)?);
        let x = profile::stage("resize to /32", || self.prepared(image))?;
        let (h32, w32) = (x.dim(2)?, x.dim(3)?);
        let maps = self.forward(&x)?;
        profile::stage("DKD and descriptor sampling", || self.features_from_maps(maps, options, (w, h), (w32, h32)))
    }

    /// The features of [`Rdd::extract`] without its maps, for the
    /// extraction commands. Where no output reads a whole dense map (sparse
    /// features only, from a keypoint branch with a CNN of its own) the
    /// keypoints come first, and the descriptor branch computes its last
    /// encoder layer only at the tokens that their descriptors read.
    pub fn features(&self, image: &Tensor, options: &ExtractOptions) -> Result<Features> {
        let (h, w) = (image.dim(2)?, image.dim(3)?);
        let x = profile::stage("resize to /32", || self.prepared(image))?;
        let frame = (x.dim(3)?, x.dim(2)?);
        let scoremap = if options.dense.is_none() { self.own_score_map(&x)? } else { None };
        let Some(scoremap) = scoremap else {
            let maps = self.forward(&x)?;
            return profile::stage("DKD and descriptor sampling", || self.features_from_maps(maps, options, (w, h), frame)).map(|(f, _)| f);
        };
        let detections = profile::stage("DKD", || detect(&scoremap, options, frame))?;
        let read = |height, width| {
            let mut cells = vec![false; height * width];
            for p in &detections.keypoints {
                mark_bicubic_taps(&mut cells, height, width, image_to_map(p[0], frame.0, width), image_to_map(p[1], frame.1, height));
            }
            cells
        };
        let descriptor_map = self.descriptor_map_at(&x, &read)?;
        profile::stage("descriptor sampling", || {
            let sampler = DescriptorSampler::new(&descriptor_map, frame)?;
            let sparse = sampler.features(detections.keypoints, detections.scores, scale((w, h), frame));
            Ok(Features { sparse, dense: None, image_size: (w, h) })
        })
    }

    /// DKD on the score map, descriptors at the keypoints, dense points.
    fn features_from_maps(
        &self,
        maps: RddMaps,
        options: &ExtractOptions,
        (w, h): (usize, usize),
        (w32, h32): (usize, usize),
    ) -> Result<(Features, RddMaps)> {
        let sampler = DescriptorSampler::new(&maps.descriptor.descriptor_map, (w32, h32))?;
        let scale = scale((w, h), (w32, h32));
        let detections = detect(&maps.scoremap, options, (w32, h32))?;
        let sparse = sampler.features(detections.keypoints, detections.scores, scale);
        let dense = match options.dense {
            Some(n_limit) => {
                let (points, scores) = dense_points(&maps.descriptor.matchability, n_limit, options.dense_threshold, (w32, h32))?;
                Some(sampler.features(points, scores, scale))
            }
            None => None,
        };
        Ok((Features { sparse, dense, image_size: (w, h) }, maps))
    }
}

/// DKD on a `[1, 1, H, W]` score map of the /32 frame `(W, H)`.
fn detect(scoremap: &Tensor, options: &ExtractOptions, (width, height): (usize, usize)) -> Result<Detections> {
    let scoremap = ScoreMap { values: cpu_f32(scoremap)?, height, width };
    Ok(Dkd { top_k: options.top_k, ..Default::default() }.detect(&scoremap))
}

/// From the /32 frame's pixels to the input image's.
fn scale((w, h): (usize, usize), (w32, h32): (usize, usize)) -> [f32; 2] {
    [w as f32 / w32 as f32, h as f32 / h32 as f32]
}

/// Reads unit descriptors at points given in the /32 frame's pixels.
struct DescriptorSampler {
    map: Vec<f32>,
    height: usize,
    width: usize,
    dim: usize,
    frame: (usize, usize),
}

impl DescriptorSampler {
    /// L2-normalise over channels (F.normalize) and go channels-last.
    fn new(descriptor_map: &Tensor, frame: (usize, usize)) -> Result<Self> {
        let (_, dim, height, width) = descriptor_map.dims4()?;
        // Our parallel transpose: candle's strided copy of the 44 MB map ran on one thread.
        let mut map = with_cpu_slice(descriptor_map, |xs| transpose(xs, dim, height * width))?;
        map.par_chunks_mut(dim).for_each(normalize);
        Ok(Self { map, height, width, dim, frame })
    }

    fn features(&self, points: Vec<[f32; 2]>, scores: Vec<f32>, scale: [f32; 2]) -> PointFeatures {
        let map = ChannelsLast { values: &self.map, height: self.height, width: self.width, channels: self.dim };
        let mut descriptors = vec![0f32; points.len() * self.dim];
        descriptors.par_chunks_mut(self.dim.max(1)).zip(&points).for_each(|(out, p)| {
            let x = image_to_map(p[0], self.frame.0, self.width);
            let y = image_to_map(p[1], self.frame.1, self.height);
            bicubic(&map, x, y, out);
            normalize(out);
        });
        let keypoints = points.iter().map(|p| [p[0] * scale[0], p[1] * scale[1]]).collect();
        PointFeatures { keypoints, scores, descriptors, dim: self.dim }
    }
}

/// `F.normalize`: divide by the L2 norm, at least 1e-12.
fn normalize(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= norm);
}

/// RDD* dense points: the matchability map with a zero frame of 4 cells
/// (the reference's `filter`, then 1 more in `sample_dense_kpts`), its
/// `n_limit` best cells above `threshold`, at the cells' centres.
fn dense_points(matchability: &Tensor, n_limit: usize, threshold: f32, (w32, h32): (usize, usize)) -> Result<(Vec<[f32; 2]>, Vec<f32>)> {
    let (_, _, h, w) = matchability.dims4()?;
    let mut values = cpu_f32(matchability)?;
    let frame = 4;
    for y in 0..h {
        for x in 0..w {
            if y < frame || x < frame || y + frame >= h || x + frame >= w {
                values[y * w + x] = 0.0;
            }
        }
    }
    let n = n_limit.min((h * w).saturating_sub(1));
    let kept: Vec<usize> = top_k(&values, n).into_iter().filter(|&i| values[i] > threshold).collect();
    let (sx, sy) = (w32 as f32 / w as f32, h32 as f32 / h as f32);
    let points = kept.iter().map(|&i| [((i % w) as f32 + 0.5) * sx, ((i / w) as f32 + 0.5) * sy]).collect();
    let scores = kept.iter().map(|&i| values[i]).collect();
    Ok((points, scores))
}
