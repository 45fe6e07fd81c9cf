//! Matches and two-view geometries (COLMAP's `matches` and
//! `two_view_geometries` tables).
//!
//! Both are keyed by [`pair_id`] and stored for the ordered pair (smaller
//! image id first): writing (5, 2) stores the swapped matches (and the
//! inverted geometry) under (2, 5), and reading (5, 2) swaps them back, as
//! COLMAP's `WriteMatches` / `ReadMatches` do. Matches are `rows = N`,
//! `cols = 2`, `data` = N x 2 uint32 keypoint indices. F, E and H are 3x3
//! float64 row-major, `qvec` is (w, x, y, z) and `tvec` (x, y, z), float64;
//! a model that was not estimated is NULL (COLMAP 4's convention; COLMAP 3.8
//! reads NULL as zeros).
use nalgebra::{Matrix3, Quaternion, Translation3, UnitQuaternion};
use rusqlite::{params, OptionalExtension};

use super::database::Database;
use super::database_images::{f64_blob, f64s_from_blob, ImageId};
use super::error::Result;
use super::pair_id::{image_ids_from_pair_id, pair_id, should_swap, PairId};
use crate::geometry::{Rigid3, TwoViewConfig, TwoViewGeometry};

/// How far from 1 the norm of a stored quaternion may be to count as a
/// unit quaternion: float64 rounding of a normalised one, with margin.
const UNIT_TOLERANCE: f64 = 1e-12;

impl Database {
    /// Write the matches of images `id1` and `id2` (keypoint index in `id1`,
    /// in `id2`), replacing any the pair had.
    pub fn write_matches(&self, id1: ImageId, id2: ImageId, matches: &[[u32; 2]]) -> Result<()> {
        let stored = oriented(id1, id2, matches);
        self.conn
            .execute(
                "INSERT OR REPLACE INTO matches(pair_id, rows, cols, data) VALUES(?1, ?2, 2, ?3)",
                params![pair_id(id1, id2)? as i64, stored.len() as i64, u32_blob(&stored)],
            )
            .map_err(|e| self.error(&format!("write matches of images {id1}, {id2}"), e))?;
        Ok(())
    }

    /// The matches of images `id1` and `id2` in that order, or `None` when
    /// the pair has no matches row.
    pub fn matches(&self, id1: ImageId, id2: ImageId) -> Result<Option<Vec<[u32; 2]>>> {
        let row: Option<(i64, i64, Option<Vec<u8>>)> = self
            .conn
            .query_row("SELECT rows, cols, data FROM matches WHERE pair_id = ?1", [pair_id(id1, id2)? as i64], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?))
            })
            .optional()
            .map_err(|e| self.error(&format!("read matches of images {id1}, {id2}"), e))?;
        let Some((rows, cols, data)) = row else { return Ok(None) };
        let stored = self.match_matrix(&format!("matches of images {id1}, {id2}"), rows, cols, data.unwrap_or_default())?;
        Ok(Some(oriented(id1, id2, &stored)))
    }

    /// Write the verified geometry of images `id1` and `id2` (seen from
    /// `id1` to `id2`), replacing any the pair had.
    pub fn write_two_view_geometry(&self, id1: ImageId, id2: ImageId, geometry: &TwoViewGeometry) -> Result<()> {
        let g = if should_swap(id1, id2) { geometry.inverted() } else { geometry.clone() };
        let matrix = |m: Option<Matrix3<f64>>| m.map(|m| f64_blob(&row_major(&m)));
        let pose = g.cam2_from_cam1;
        let qvec = pose.map(|p| f64_blob(&[p.rotation.w, p.rotation.i, p.rotation.j, p.rotation.k]));
        let tvec = pose.map(|p| f64_blob(p.translation.vector.as_slice()));
        let pair = pair_id(id1, id2)? as i64;
        let base = params![
            pair,
            g.inlier_matches.len() as i64,
            u32_blob(&g.inlier_matches),
            i64::from(g.config.code()),
            matrix(g.f),
            matrix(g.e),
            matrix(g.h)
        ];
        let written = if self.geometries_have_pose {
            let mut values: Vec<&dyn rusqlite::ToSql> = base.to_vec();
            values.extend([&qvec as &dyn rusqlite::ToSql, &tvec]);
            // COLMAP 4's camera1/camera2 (the cameras the geometry was
            // estimated with) stay NULL: the cameras table has them.
            self.conn.execute(
                "INSERT OR REPLACE INTO two_view_geometries(pair_id, rows, cols, data, config, F, E, H, qvec, tvec) VALUES(?1, ?2, 2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                values.as_slice(),
            )
        } else {
            self.conn.execute(
                "INSERT OR REPLACE INTO two_view_geometries(pair_id, rows, cols, data, config, F, E, H) VALUES(?1, ?2, 2, ?3, ?4, ?5, ?6, ?7)",
                base,
            )
        };
        written.map_err(|e| self.error(&format!("write two-view geometry of images {id1}, {id2}"), e))?;
        Ok(())
    }

    /// The verified geometry of images `id1` and `id2`, seen from `id1`.
    pub fn two_view_geometry(&self, id1: ImageId, id2: ImageId) -> Result<Option<TwoViewGeometry>> {
        let pose_columns = if self.geometries_have_pose { "qvec, tvec" } else { "NULL, NULL" };
        let sql = format!("SELECT rows, cols, data, config, F, E, H, {pose_columns} FROM two_view_geometries WHERE pair_id = ?1");
        type Blob = Option<Vec<u8>>;
        let row: Option<(i64, i64, Blob, i64, [Blob; 5])> = self
            .conn
            .query_row(&sql, [pair_id(id1, id2)? as i64], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, [r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?, r.get(8)?]))
            })
            .optional()
            .map_err(|e| self.error(&format!("read two-view geometry of images {id1}, {id2}"), e))?;
        let Some((rows, cols, data, config, [f, e, h, qvec, tvec])) = row else { return Ok(None) };
        let what = format!("two-view geometry of images {id1}, {id2}");
        let inlier_matches = self.match_matrix(&what, rows, cols, data.unwrap_or_default())?;
        let config = i32::try_from(config)
            .ok()
            .and_then(TwoViewConfig::from_code)
            .ok_or_else(|| self.bad_row(&what, format!("two-view configuration {config} is not one of COLMAP's 0..=9")))?;
        let stored = TwoViewGeometry {
            config,
            inlier_matches,
            f: self.matrix3(&what, f)?,
            e: self.matrix3(&what, e)?,
            h: self.matrix3(&what, h)?,
            cam2_from_cam1: self.pose(&what, qvec, tvec)?,
        };
        Ok(Some(if should_swap(id1, id2) { stored.inverted() } else { stored }))
    }

    /// Matches and geometry of one pair in one transaction: a kill leaves
    /// both or neither.
    pub fn write_pair(&self, id1: ImageId, id2: ImageId, matches: &[[u32; 2]], geometry: &TwoViewGeometry) -> Result<()> {
        let tx = self.begin()?;
        self.write_matches(id1, id2, matches)?;
        self.write_two_view_geometry(id1, id2, geometry)?;
        tx.commit()
    }

    /// Matches of one pair without a geometry, in one transaction: a
    /// geometry a previous run stored for the pair (of other matches) goes.
    pub fn write_unverified_pair(&self, id1: ImageId, id2: ImageId, matches: &[[u32; 2]]) -> Result<()> {
        let tx = self.begin()?;
        self.write_matches(id1, id2, matches)?;
        let id = pair_id(id1, id2)? as i64;
        self.conn
            .execute("DELETE FROM two_view_geometries WHERE pair_id = ?1", [id])
            .map_err(|e| self.error(&format!("delete stale two-view geometry of images {id1}, {id2}"), e))?;
        tx.commit()
    }

    /// The pairs (smaller id first) that have a matches row.
    pub fn matched_pairs(&self) -> Result<Vec<(ImageId, ImageId)>> {
        self.pairs_of("matches")
    }

    /// The pairs (smaller id first) that have a two-view geometry row.
    pub fn verified_pairs(&self) -> Result<Vec<(ImageId, ImageId)>> {
        self.pairs_of("two_view_geometries")
    }

    /// Remove all two-view geometries (to re-verify), keeping the matches.
    pub fn clear_two_view_geometries(&self) -> Result<()> {
        self.conn.execute("DELETE FROM two_view_geometries", []).map_err(|e| self.error("clear two_view_geometries", e))?;
        Ok(())
    }

    fn pairs_of(&self, table: &str) -> Result<Vec<(ImageId, ImageId)>> {
        let ids: Vec<i64> = self
            .conn
            .prepare(&format!("SELECT pair_id FROM {table} ORDER BY pair_id"))
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| self.error(&format!("read pairs of {table}"), e))?;
        Ok(ids.into_iter().map(|id| image_ids_from_pair_id(id as PairId)).collect())
    }

    fn match_matrix(&self, what: &str, rows: i64, cols: i64, data: Vec<u8>) -> Result<Vec<[u32; 2]>> {
        if rows < 0 || (rows > 0 && cols != 2) || data.len() as i64 != rows * 2 * 4 {
            return Err(self.bad_row(what, format!("{rows} x {cols} with {} bytes is not a uint32 N x 2 match matrix", data.len())));
        }
        Ok(data
            .chunks_exact(8)
            .map(|c| [u32::from_le_bytes([c[0], c[1], c[2], c[3]]), u32::from_le_bytes([c[4], c[5], c[6], c[7]])])
            .collect())
    }

    fn matrix3(&self, what: &str, blob: Option<Vec<u8>>) -> Result<Option<Matrix3<f64>>> {
        let Some(values) = self.f64_values(what, blob, 9)? else { return Ok(None) };
        Ok(Some(Matrix3::from_row_slice(&values)))
    }

    fn pose(&self, what: &str, qvec: Option<Vec<u8>>, tvec: Option<Vec<u8>>) -> Result<Option<Rigid3>> {
        let (Some(q), Some(t)) = (self.f64_values(what, qvec, 4)?, self.f64_values(what, tvec, 3)?) else { return Ok(None) };
        let quaternion = Quaternion::new(q[0], q[1], q[2], q[3]);
        if quaternion.norm() == 0.0 {
            // COLMAP 3.x wrote a zero quaternion for "no pose".
            return Ok(None);
        }
        // A stored unit quaternion is kept bit for bit (so that a copied
        // geometry is the original); only one that is not is normalised.
        let rotation = if (quaternion.norm() - 1.0).abs() < UNIT_TOLERANCE {
            UnitQuaternion::new_unchecked(quaternion)
        } else {
            UnitQuaternion::from_quaternion(quaternion)
        };
        Ok(Some(Rigid3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation)))
    }

    /// `count` float64 values from a blob; `None` for NULL or empty.
    fn f64_values(&self, what: &str, blob: Option<Vec<u8>>, count: usize) -> Result<Option<Vec<f64>>> {
        match blob {
            None => Ok(None),
            Some(b) if b.is_empty() => Ok(None),
            Some(b) => match f64s_from_blob(&b) {
                Some(values) if values.len() == count => Ok(Some(values)),
                _ => Err(self.bad_row(what, format!("a blob of {} bytes where {count} float64 belong", b.len()))),
            },
        }
    }
}

/// Matches of (id1, id2) as stored for the ordered pair, or back.
fn oriented(id1: ImageId, id2: ImageId, matches: &[[u32; 2]]) -> Vec<[u32; 2]> {
    if should_swap(id1, id2) {
        matches.iter().map(|&[a, b]| [b, a]).collect()
    } else {
        matches.to_vec()
    }
}

fn u32_blob(pairs: &[[u32; 2]]) -> Vec<u8> {
    pairs.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[(r, c)];
        }
    }
    out
}
