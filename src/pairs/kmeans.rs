//! Lloyd's k-means with k-means++ seeding, deterministic for a seed: the
//! visual vocabulary of [`vlad`](super::vlad).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::PairsError;
use crate::matching::similarity::{scaled_dot_products, Descriptors};

/// `k` centroids of `dim` values, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Codebook {
    centroids: Vec<f32>,
    dim: usize,
}

impl Codebook {
    /// Number of centroids (visual words).
    pub fn words(&self) -> usize {
        self.centroids.len() / self.dim
    }

    /// Values a centroid has.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Centroid `k`.
    pub fn centroid(&self, k: usize) -> &[f32] {
        &self.centroids[k * self.dim..(k + 1) * self.dim]
    }

    /// The nearest centroid (Euclidean) of every row of `points`.
    ///
    /// `|x - c|^2 = |x|^2 - 2 x.c + |c|^2`, so the nearest centroid maximises
    /// `x.c - |c|^2 / 2`: one GEMM for all points.
    pub fn assign(&self, points: &[f32]) -> Vec<usize> {
        let (n, k) = (points.len() / self.dim, self.words());
        let mut dots = vec![0.0f32; n * k];
        scaled_dot_products(
            Descriptors { data: points, count: n, dim: self.dim },
            Descriptors { data: &self.centroids, count: k, dim: self.dim },
            1.0,
            &mut dots,
        );
        let half_norms: Vec<f32> = (0..k).map(|c| 0.5 * squared_norm(self.centroid(c))).collect();
        dots.chunks_exact(k.max(1))
            .map(|row| {
                let score = |c: usize| row[c] - half_norms[c];
                (0..k).fold(0, |best, c| if score(c) > score(best) { c } else { best })
            })
            .collect()
    }
}

/// Trains `words` centroids on the rows of `points` with at most
/// `iterations` Lloyd iterations (fewer when the assignment settles).
pub fn train(points: &[f32], dim: usize, words: usize, iterations: usize, seed: u64) -> Result<Codebook, PairsError> {
    if words == 0 {
        return Err(PairsError::ZeroOption("the number of visual words"));
    }
    if dim == 0 {
        return Err(PairsError::ZeroOption("the descriptor dimension"));
    }
    let n = points.len() / dim.max(1);
    if n < words {
        return Err(PairsError::TooFewDescriptors { found: n, words });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut codebook = Codebook { centroids: seed_centroids(points, dim, words, &mut rng), dim };
    let mut assignment = codebook.assign(points);
    for _ in 0..iterations {
        codebook.centroids = centroid_means(points, &codebook, &assignment);
        let next = codebook.assign(points);
        if next == assignment {
            break;
        }
        assignment = next;
    }
    Ok(codebook)
}

/// k-means++: the first centroid uniformly, each next one with probability
/// proportional to the squared distance to the nearest centroid so far.
fn seed_centroids(points: &[f32], dim: usize, words: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let row = |k: usize| &points[k * dim..(k + 1) * dim];
    let n = points.len() / dim;
    let mut centroids = row(rng.random_range(0..n)).to_vec();
    let mut nearest: Vec<f32> = (0..n).map(|k| squared_distance(row(k), &centroids)).collect();
    while centroids.len() < words * dim {
        let total: f64 = nearest.iter().map(|&d| d as f64).sum();
        let chosen = if total > 0.0 {
            let mut target = rng.random::<f64>() * total;
            nearest
                .iter()
                .position(|&d| {
                    target -= d as f64;
                    target < 0.0
                })
                .unwrap_or(n - 1)
        } else {
            // Every point sits on a centroid already: any point will do.
            rng.random_range(0..n)
        };
        let new = row(chosen).to_vec();
        for (k, d) in nearest.iter_mut().enumerate() {
            *d = d.min(squared_distance(row(k), &new));
        }
        centroids.extend(new);
    }
    centroids
}

/// The mean of each centroid's points; a centroid left without points
/// moves to the point farthest from its own centroid.
fn centroid_means(points: &[f32], codebook: &Codebook, assignment: &[usize]) -> Vec<f32> {
    let (dim, words) = (codebook.dim, codebook.words());
    let mut sums = vec![0.0f64; words * dim];
    let mut counts = vec![0usize; words];
    for (point, &c) in points.chunks_exact(dim).zip(assignment) {
        counts[c] += 1;
        for (s, &x) in sums[c * dim..(c + 1) * dim].iter_mut().zip(point) {
            *s += x as f64;
        }
    }
    let mut centroids: Vec<f32> =
        sums.chunks_exact(dim).zip(&counts).flat_map(|(sum, &count)| sum.iter().map(move |&s| (s / count.max(1) as f64) as f32)).collect();
    let mut taken = vec![false; assignment.len()];
    for c in (0..words).filter(|&c| counts[c] == 0) {
        let farthest = (0..assignment.len())
            .filter(|&k| !taken[k])
            .map(|k| (k, squared_distance(&points[k * dim..(k + 1) * dim], codebook.centroid(assignment[k]))))
            .fold((0, f32::NEG_INFINITY), |best, cand| if cand.1 > best.1 { cand } else { best })
            .0;
        taken[farthest] = true;
        centroids[c * dim..(c + 1) * dim].copy_from_slice(&points[farthest * dim..(farthest + 1) * dim]);
    }
    centroids
}

fn squared_norm(x: &[f32]) -> f32 {
    x.iter().map(|v| v * v).sum()
}

fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_well_separated_clusters() {
        // Three tight clusters around (0, 0), (10, 0) and (0, 10).
        let centres = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let points: Vec<f32> = (0..300)
            .flat_map(|k| {
                let (x, y) = centres[k % 3];
                [x + rng.random::<f32>() - 0.5, y + rng.random::<f32>() - 0.5]
            })
            .collect();
        let codebook = train(&points, 2, 3, 50, 9).unwrap();
        let assignment = codebook.assign(&points);
        for k in 3..300 {
            assert_eq!(assignment[k], assignment[k % 3], "point {k}");
        }
        let mut found: Vec<(i32, i32)> =
            (0..3).map(|c| (codebook.centroid(c)[0].round() as i32, codebook.centroid(c)[1].round() as i32)).collect();
        found.sort();
        assert_eq!(found, vec![(0, 0), (0, 10), (10, 0)]);
    }

    #[test]
    fn too_few_points_is_an_error() {
        assert!(matches!(train(&[0.0, 1.0, 2.0, 3.0], 2, 3, 10, 0), Err(PairsError::TooFewDescriptors { found: 2, words: 3 })));
    }
}
