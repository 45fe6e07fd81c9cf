//! Pairs of images near each other by their position priors, as COLMAP's
//! spatial matcher (`spatial_matcher`, `SpatialMatchingOptions`): each
//! image is paired with its nearest images, up to `max_num_neighbors`, that
//! lie within `max_distance` (metres for GPS priors).
//!
//! The two COLMAPs differ, and the one that writes the database's schema is
//! followed ([`SpatialRule`]):
//!
//! - COLMAP 3.8 searches `max_num_neighbors` nearest positions *including
//!   the image itself*, so an image gets one neighbour less than asked, and
//!   rounds the Earth-centred coordinates to 32-bit floats as they are;
//! - COLMAP 4 searches one more and skips the image itself, subtracts the
//!   mean position before rounding to 32-bit floats, and keeps at least
//!   `min_num_neighbors` neighbours whatever their distance.
//!
//! Distances are compared in 32-bit floats as both do, so that ties and
//! the `max_distance` border fall as in COLMAP.
//!
//! One deviation: COLMAP 3.8 reads an image without GPS (NULL priors) as
//! NaN, not as the zeros it skips, and the NaN distances corrupt its
//! neighbour search (that image and others get arbitrary partners). Such an
//! image takes no part here, as in COLMAP 4.
use crate::colmap::{CoordinateSystem, PositionPrior, SchemaGeneration};
use crate::geometry::gps::ellipsoid_to_ecef;

use super::{canonical, ImagePair};

/// Which COLMAP's spatial matcher to follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpatialRule {
    Colmap3,
    Colmap4,
}

impl SpatialRule {
    /// The spatial matcher of the COLMAP that writes databases of `schema`.
    pub fn for_schema(schema: SchemaGeneration) -> Self {
        match schema {
            SchemaGeneration::Legacy => SpatialRule::Colmap3,
            SchemaGeneration::Modern => SpatialRule::Colmap4,
        }
    }
}

/// COLMAP's `SpatialMatchingOptions`, with its defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct SpatialOptions {
    pub max_num_neighbors: usize,
    /// COLMAP 4 only.
    pub min_num_neighbors: usize,
    pub max_distance: f64,
    /// Match on the horizontal position only (GPS altitude is often poor).
    pub ignore_z: bool,
    /// COLMAP 3.8: whether a legacy database's priors are latitude,
    /// longitude and altitude (else Cartesian). COLMAP 4 priors carry their
    /// coordinate system.
    pub is_gps: bool,
}

impl Default for SpatialOptions {
    fn default() -> Self {
        SpatialOptions { max_num_neighbors: 50, min_num_neighbors: 0, max_distance: 100.0, ignore_z: true, is_gps: true }
    }
}

/// The position priors of a collection's images, in its order, as the
/// database of the COLMAP of `rule` holds them.
pub struct SpatialPriors {
    pub priors: Vec<Option<PositionPrior>>,
    pub rule: SpatialRule,
}

/// The Cartesian positions the spatial matcher searches: GPS priors in
/// Earth-centred coordinates, the altitude taken as zero under `ignore_z`.
/// A prior that lacks what is used counts as none; so does COLMAP 3.8's
/// latitude and longitude both zero (how it reads a NULL prior).
pub fn prior_positions(priors: &SpatialPriors, options: &SpatialOptions) -> Vec<Option<[f64; 3]>> {
    priors.priors.iter().map(|prior| position(prior.as_ref()?, options, priors.rule)).collect()
}

fn position(prior: &PositionPrior, options: &SpatialOptions, rule: SpatialRule) -> Option<[f64; 3]> {
    let [x, y, z] = prior.position;
    let used = if options.ignore_z { [x, y, 0.0] } else { [x, y, z] };
    let zero_in_colmap3 = rule == SpatialRule::Colmap3 && x == 0.0 && y == 0.0 && (options.ignore_z || z == 0.0);
    if !used.iter().all(|v| v.is_finite()) || zero_in_colmap3 {
        return None;
    }
    let gps = match rule {
        SpatialRule::Colmap3 => options.is_gps,
        SpatialRule::Colmap4 => prior.coordinate_system == CoordinateSystem::Wgs84,
    };
    Some(if gps { ellipsoid_to_ecef(used) } else { used })
}

/// The canonical pairs of images by their Cartesian positions (`None`:
/// the image has no usable prior and takes no part).
pub fn spatial_pairs(positions: &[Option<[f64; 3]>], options: &SpatialOptions, rule: SpatialRule) -> Vec<ImagePair> {
    let located: Vec<(usize, [f64; 3])> = positions.iter().enumerate().filter_map(|(i, p)| Some((i, (*p)?))).collect();
    if located.is_empty() {
        return Vec::new();
    }
    let points = rounded_points(&located, rule);
    let knn = match rule {
        SpatialRule::Colmap3 => options.max_num_neighbors,
        SpatialRule::Colmap4 => options.max_num_neighbors + 1,
    }
    .min(points.len());
    let min_neighbors = match rule {
        SpatialRule::Colmap3 => 0,
        SpatialRule::Colmap4 => options.min_num_neighbors,
    };
    let max_squared = (options.max_distance * options.max_distance) as f32;
    let mut pairs = Vec::new();
    for (query, point) in points.iter().enumerate() {
        let mut order: Vec<(f32, usize)> = points.iter().enumerate().map(|(j, other)| (squared_distance(point, other), j)).collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (rank, &(distance, j)) in order.iter().take(knn).enumerate() {
            if j == query {
                continue;
            }
            if distance > max_squared && rank > min_neighbors {
                break;
            }
            pairs.push((located[query].0, located[j].0));
        }
    }
    canonical(pairs)
}

/// The positions as the COLMAP of `rule` hands them to its search index.
fn rounded_points(located: &[(usize, [f64; 3])], rule: SpatialRule) -> Vec<[f32; 3]> {
    let mean = match rule {
        SpatialRule::Colmap3 => [0.0; 3],
        SpatialRule::Colmap4 => {
            let n = located.len() as f64;
            [0, 1, 2].map(|k| located.iter().map(|(_, p)| p[k]).sum::<f64>() / n)
        }
    };
    located.iter().map(|(_, p)| [0, 1, 2].map(|k| (p[k] - mean[k]) as f32)).collect()
}

fn squared_distance(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Images on a line, 10 m apart; image 2 has no prior.
    fn line() -> Vec<Option<[f64; 3]>> {
        (0..6).map(|i| (i != 2).then_some([10.0 * i as f64, 0.0, 0.0])).collect()
    }

    #[test]
    fn nearest_within_the_distance() {
        let options = SpatialOptions { max_num_neighbors: 50, max_distance: 10.0, ..Default::default() };
        let pairs = spatial_pairs(&line(), &options, SpatialRule::Colmap4);
        assert_eq!(pairs, vec![(0, 1), (3, 4), (4, 5)]);
        assert_eq!(spatial_pairs(&line(), &options, SpatialRule::Colmap3), pairs);
    }

    #[test]
    fn colmap_3_counts_the_image_among_its_neighbours() {
        let options = SpatialOptions { max_num_neighbors: 1, max_distance: 1000.0, ..Default::default() };
        assert_eq!(spatial_pairs(&line(), &options, SpatialRule::Colmap3), Vec::<ImagePair>::new());
        // COLMAP 4: each image's one nearest; 1 is nearer 0 (10 m) than 3 (20 m).
        assert_eq!(spatial_pairs(&line(), &options, SpatialRule::Colmap4), vec![(0, 1), (3, 4), (4, 5)]);
    }

    #[test]
    fn colmap_4_keeps_the_minimum_number_of_neighbours() {
        // Each image's two nearest, ties to the lower index (3's are 4, then 1 before 5).
        let options = SpatialOptions { max_num_neighbors: 3, min_num_neighbors: 2, max_distance: 1.0, ..Default::default() };
        assert_eq!(spatial_pairs(&line(), &options, SpatialRule::Colmap4), vec![(0, 1), (0, 3), (1, 3), (3, 4), (3, 5), (4, 5)]);
    }
}
