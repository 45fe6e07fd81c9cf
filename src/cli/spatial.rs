//! `match --pairs spatial`'s options: COLMAP's spatial matcher options with
//! its defaults, under our names and COLMAP's spellings (`SpatialMatching.*`
//! in 3.8 and 4.x).
use rdd_colmap::pairs::SpatialOptions;

use super::verification::parse_bool;

#[derive(clap::Args)]
pub struct SpatialArgs {
    /// Spatial: most neighbours of an image [50].
    #[arg(long, value_name = "N", visible_alias = "SpatialMatching.max_num_neighbors")]
    spatial_max_neighbors: Option<usize>,
    /// Spatial: fewest neighbours of an image, however far (COLMAP 4's option; modern databases) [0].
    #[arg(long, value_name = "N", visible_alias = "SpatialMatching.min_num_neighbors")]
    spatial_min_neighbors: Option<usize>,
    /// Spatial: farthest neighbour, metres for GPS priors [100].
    #[arg(long, value_name = "M", visible_alias = "SpatialMatching.max_distance")]
    spatial_max_distance: Option<f64>,
    /// Spatial: compare horizontal positions only (1/0) [1].
    #[arg(long, value_name = "BOOL", value_parser = parse_bool, visible_alias = "SpatialMatching.ignore_z")]
    spatial_ignore_z: Option<bool>,
    /// Spatial: a legacy database's priors are GPS latitude, longitude and altitude, not
    /// Cartesian (1/0; modern databases say so per prior) [1].
    #[arg(long, value_name = "BOOL", value_parser = parse_bool, visible_alias = "SpatialMatching.is_gps")]
    spatial_is_gps: Option<bool>,
}

impl SpatialArgs {
    /// COLMAP's defaults with the options given on the command line.
    pub fn options(&self) -> SpatialOptions {
        let d = SpatialOptions::default();
        SpatialOptions {
            max_num_neighbors: self.spatial_max_neighbors.unwrap_or(d.max_num_neighbors),
            min_num_neighbors: self.spatial_min_neighbors.unwrap_or(d.min_num_neighbors),
            max_distance: self.spatial_max_distance.unwrap_or(d.max_distance),
            ignore_z: self.spatial_ignore_z.unwrap_or(d.ignore_z),
            is_gps: self.spatial_is_gps.unwrap_or(d.is_gps),
        }
    }
}
