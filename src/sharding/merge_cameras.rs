//! The cameras of a merged database: shared between images from different
//! inputs exactly as one `extract` run over all of them would have shared
//! them. Where the inputs recorded each image's camera key, `extract`'s own
//! [`CameraAssigner`] replays its decisions in image name order (a camera it
//! makes new is the one the image's own run made, since a run that saw
//! fewer images before it also made one new). Images without a record keep
//! the cameras their database gave them.
use std::collections::HashMap;

use super::error::ShardError;
use crate::colmap::{Camera, CameraAssigner, CameraChoice, CameraId, CameraKey, ColmapError, Database};

/// Maps the cameras of the inputs' images to the output's.
#[derive(Default)]
pub struct CameraMapper {
    replay: Option<CameraAssigner>,
    /// (input, its camera id) -> output camera id.
    by_source: HashMap<(usize, CameraId), CameraId>,
}

impl CameraMapper {
    /// The output camera of image `name` of input `input`, whose camera
    /// there is `source`; writes a new camera into `out` where needed.
    pub fn camera_for(
        &mut self,
        out: &Database,
        name: &str,
        input: usize,
        source: &Camera,
        key: Option<&CameraKey>,
    ) -> Result<CameraId, ShardError> {
        let id = match key {
            Some(key) => self.replayed(out, name, source, key)?,
            None => match self.by_source.get(&(input, source.camera_id)) {
                Some(&id) => id,
                None => out.add_camera(source)?,
            },
        };
        self.by_source.entry((input, source.camera_id)).or_insert(id);
        Ok(id)
    }

    fn replayed(&mut self, out: &Database, name: &str, source: &Camera, key: &CameraKey) -> Result<CameraId, ShardError> {
        let assigner = self.replay.get_or_insert_with(|| CameraAssigner::replaying(key.sharing));
        if assigner.sharing() != key.sharing {
            return Err(ShardError::Mismatch(format!(
                "image {name} was extracted with camera sharing {}, images before it with {}: extract all shards with the same options",
                key.sharing.name(),
                assigner.sharing().name()
            )));
        }
        let decision =
            assigner.assign_keyed(name, source.width, source.height, key.exif_key.clone(), || source.clone()).map_err(|e| match e {
                ColmapError::Invalid { reason, .. } => ShardError::Mismatch(format!("image {name} {reason}")),
                other => other.into(),
            })?;
        let id = match &decision.choice {
            CameraChoice::Existing(id) => *id,
            CameraChoice::New(camera) => out.add_camera(camera)?,
        };
        assigner.confirm(decision, id);
        Ok(id)
    }
}
