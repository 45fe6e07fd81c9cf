//! Position priors: where COLMAP's image reader puts a photo's GPS position,
//! and where its spatial matcher looks for it.
//!
//! - COLMAP 3.8 (legacy schema): the image row's `prior_tx`, `prior_ty`,
//!   `prior_tz` (latitude, longitude, altitude; NULL without GPS). The
//!   columns do not say whether they are GPS: the spatial matcher's `is_gps`
//!   option does, GPS by default.
//! - COLMAP 4 (modern schema): a `pose_priors` row for the image's data id
//!   (the image id, its camera as the sensor) with the position, its
//!   coordinate system, and no covariance or gravity (NaN blobs, as COLMAP
//!   writes them when it has none).
use std::collections::HashMap;

use rusqlite::params;

use super::camera::CameraId;
use super::database::Database;
use super::database_images::{f64_blob, f64s_from_blob, ImageId};
use super::error::Result;
use super::schema::SchemaGeneration;

/// COLMAP's `SensorType::CAMERA`.
const CAMERA_SENSOR: i64 = 0;

/// COLMAP's `PosePrior::CoordinateSystem`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CoordinateSystem {
    Undefined,
    /// Latitude and longitude in degrees, altitude in metres.
    Wgs84,
    Cartesian,
}

impl CoordinateSystem {
    fn code(self) -> i64 {
        match self {
            Self::Undefined => -1,
            Self::Wgs84 => 0,
            Self::Cartesian => 1,
        }
    }

    fn from_code(code: i64) -> Self {
        match code {
            0 => Self::Wgs84,
            1 => Self::Cartesian,
            _ => Self::Undefined,
        }
    }
}

/// The prior position of one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionPrior {
    /// NaN where the database has no value.
    pub position: [f64; 3],
    /// [`CoordinateSystem::Wgs84`] for a legacy database's columns.
    pub coordinate_system: CoordinateSystem,
}

impl Database {
    /// Set the position prior of image `image_id` (of camera `camera_id`), replacing any it had.
    pub fn write_position_prior(&self, image_id: ImageId, camera_id: CameraId, prior: &PositionPrior) -> Result<()> {
        let [x, y, z] = prior.position;
        let what = format!("write the position prior of image {image_id}");
        match self.schema() {
            SchemaGeneration::Legacy => self
                .conn
                .execute("UPDATE images SET prior_tx = ?1, prior_ty = ?2, prior_tz = ?3 WHERE image_id = ?4", params![x, y, z, image_id])
                .map(drop),
            SchemaGeneration::Modern => self
                .conn
                .execute("DELETE FROM pose_priors WHERE corr_data_id = ?1 AND corr_sensor_type = ?2", params![image_id, CAMERA_SENSOR])
                .and_then(|_| {
                    self.conn.execute(
                        "INSERT INTO pose_priors(pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, position, \
                         position_covariance, gravity, coordinate_system) VALUES(NULL, ?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                        params![
                            image_id,
                            camera_id,
                            CAMERA_SENSOR,
                            f64_blob(&prior.position),
                            f64_blob(&[f64::NAN; 9]),
                            f64_blob(&[f64::NAN; 3]),
                            prior.coordinate_system.code()
                        ],
                    )
                })
                .map(drop),
        }
        .map_err(|e| self.error(&what, e))
    }

    /// The position priors of the images that have one.
    pub fn position_priors(&self) -> Result<HashMap<ImageId, PositionPrior>> {
        match self.schema() {
            SchemaGeneration::Legacy => self.legacy_position_priors(),
            SchemaGeneration::Modern => self.modern_position_priors(),
        }
    }

    fn legacy_position_priors(&self) -> Result<HashMap<ImageId, PositionPrior>> {
        type Row = (ImageId, Option<f64>, Option<f64>, Option<f64>);
        let rows: Vec<Row> = self
            .conn
            .prepare("SELECT image_id, prior_tx, prior_ty, prior_tz FROM images")
            .and_then(|mut s| s.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))?.collect())
            .map_err(|e| self.error("read the images' position priors", e))?;
        Ok(rows
            .into_iter()
            .filter(|(_, x, y, z)| x.is_some() || y.is_some() || z.is_some())
            .map(|(id, x, y, z)| {
                let position = [x, y, z].map(|v| v.unwrap_or(f64::NAN));
                (id, PositionPrior { position, coordinate_system: CoordinateSystem::Wgs84 })
            })
            .collect())
    }

    fn modern_position_priors(&self) -> Result<HashMap<ImageId, PositionPrior>> {
        let rows: Vec<(ImageId, Option<Vec<u8>>, i64)> = self
            .conn
            .prepare("SELECT corr_data_id, position, coordinate_system FROM pose_priors WHERE corr_sensor_type = ?1")
            .and_then(|mut s| s.query_map([CAMERA_SENSOR], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?.collect())
            .map_err(|e| self.error("read the pose priors", e))?;
        rows.into_iter()
            .filter_map(|(id, blob, system)| Some((id, blob?, system)))
            .map(|(id, blob, system)| {
                let position = f64s_from_blob(&blob)
                    .and_then(|v| <[f64; 3]>::try_from(v).ok())
                    .ok_or_else(|| self.bad_row(format!("pose prior of image {id}"), "its position is not 3 doubles"))?;
                Ok((id, PositionPrior { position, coordinate_system: CoordinateSystem::from_code(system) }))
            })
            .collect()
    }
}
