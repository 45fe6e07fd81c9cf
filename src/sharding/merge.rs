//! `merge`: COLMAP databases of RDD features (the shards of sharded
//! `extract` and `match` runs, or any others) into one.
//!
//! Images are unique by name and take new ids in name order, as one
//! unsharded run numbers them; an image that has features in two inputs
//! must have the same features in both. Cameras are shared as one run
//! would have shared them ([`CameraMapper`]); keypoints, descriptors and
//! each image's model are copied unchanged; matches and two-view
//! geometries follow their images to the new ids. The output is built in a
//! scratch file in one transaction and renamed over `output` at the end,
//! so a kill leaves the previous `output` (or none), never half a merge.
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::completeness::check_complete;
use super::error::ShardError;
use super::merge_cameras::CameraMapper;
use crate::colmap::{
    pair_id, Camera, CameraId, CameraKey, Database, DescriptorFormat, ImageId, ImageRow, PairId, PositionPrior, SchemaGeneration,
};

/// Hears of the merge's progress (the CLI draws a bar).
pub trait MergeProgress {
    /// A stage (`images`, `pairs`) of `total` items starts.
    fn start(&self, stage: &str, total: usize);
    fn advance(&self);
}

impl MergeProgress for () {
    fn start(&self, _: &str, _: usize) {}
    fn advance(&self) {}
}

/// What a merge wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MergeSummary {
    pub inputs: usize,
    pub images: usize,
    pub images_with_features: usize,
    pub cameras: usize,
    pub matched_pairs: usize,
    pub verified_pairs: usize,
    pub seconds: f64,
}

/// Merges `inputs` into `output` (replacing it), in the schema generation
/// `schema` (default: the first input's).
pub fn merge_databases(
    inputs: &[PathBuf],
    output: &Path,
    schema: Option<SchemaGeneration>,
    progress: &dyn MergeProgress,
) -> Result<MergeSummary, ShardError> {
    let start = Instant::now();
    if inputs.is_empty() {
        return Err(ShardError::Mismatch("no input database given".into()));
    }
    let sources: Vec<Source> = inputs.iter().map(|path| Source::open(path)).collect::<Result<_, _>>()?;
    check_complete(sources.iter().map(|s| (s.path.as_path(), &s.db)))?;
    check_one_format(&sources)?;
    let images = choose_images(&sources)?;
    let scratch = Scratch::new(output)?;
    let out = Database::open(&scratch.path, schema.unwrap_or(sources[0].db.schema()))?;
    let mut summary = MergeSummary { inputs: sources.len(), ..Default::default() };
    let tx = out.begin()?;
    let ids = write_images(&tx, &sources, &images, progress, &mut summary)?;
    write_pairs(&tx, &sources, &ids, progress, &mut summary)?;
    tx.commit()?;
    summary.cameras = out.num_cameras()?;
    out.close_self_contained()?;
    scratch.replace(output)?;
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

/// One input database, read-only, with what the merge needs of it at hand.
struct Source {
    path: PathBuf,
    db: Database,
    cameras: HashMap<CameraId, Camera>,
    keys: HashMap<ImageId, CameraKey>,
    priors: HashMap<ImageId, PositionPrior>,
    sparse_counts: HashMap<ImageId, usize>,
}

impl Source {
    fn open(path: &Path) -> Result<Self, ShardError> {
        let db = Database::open_read_only(path)?;
        let cameras = db.cameras()?.into_iter().map(|c| (c.camera_id, c)).collect();
        let keys = db.camera_keys()?;
        let priors = db.position_priors()?;
        let sparse_counts = db.sparse_counts()?;
        Ok(Source { path: path.to_path_buf(), db, cameras, keys, priors, sparse_counts })
    }
}

/// All inputs hold descriptors of one format (dimension and precision):
/// a database never mixes two.
fn check_one_format(sources: &[Source]) -> Result<(), ShardError> {
    let mut first: Option<(DescriptorFormat, &Path)> = None;
    for source in sources {
        for format in source.db.descriptor_formats()? {
            match first {
                None => first = Some((format, &source.path)),
                Some((seen, path)) if seen != format => {
                    return Err(ShardError::Mismatch(format!(
                        "{} holds descriptors of {format:?}, {} of {seen:?}: one database holds one kind",
                        source.path.display(),
                        path.display()
                    )))
                }
                Some(_) => {}
            }
        }
    }
    Ok(())
}

/// An image row of one input.
struct Candidate {
    input: usize,
    row: ImageRow,
    has_features: bool,
}

/// Every image name of the inputs, in name order, with its rows in all
/// inputs; the first is the one whose camera and features are taken (one
/// with features where there is one).
fn choose_images(sources: &[Source]) -> Result<BTreeMap<String, Vec<Candidate>>, ShardError> {
    let mut images: BTreeMap<String, Vec<Candidate>> = BTreeMap::new();
    for (input, source) in sources.iter().enumerate() {
        for row in source.db.images()? {
            let has_features = source.db.has_keypoints(row.image_id)? && source.db.has_descriptors(row.image_id)?;
            images.entry(row.name.clone()).or_default().push(Candidate { input, row, has_features });
        }
    }
    for (name, candidates) in &mut images {
        candidates.sort_by_key(|c| !c.has_features);
        let featured: Vec<&Candidate> = candidates.iter().filter(|c| c.has_features).collect();
        if let Some((first, others)) = featured.split_first() {
            let reference = Features::read(&sources[first.input].db, first.row.image_id)?;
            for other in others {
                if Features::read(&sources[other.input].db, other.row.image_id)? != reference {
                    let (first, second) = (sources[first.input].path.clone(), sources[other.input].path.clone());
                    return Err(ShardError::Conflict { name: name.clone(), first, second });
                }
            }
        }
    }
    Ok(images)
}

/// One image's features as stored.
#[derive(PartialEq)]
struct Features {
    keypoints: Vec<[f32; 2]>,
    descriptors: crate::colmap::Descriptors,
    model: Option<String>,
}

impl Features {
    fn read(db: &Database, image_id: ImageId) -> Result<Self, ShardError> {
        let missing = || db.bad_row(format!("features of image {image_id}"), "vanished while reading");
        Ok(Features {
            keypoints: db.keypoints(image_id)?.ok_or_else(missing)?,
            descriptors: db.descriptors(image_id)?.ok_or_else(missing)?,
            model: db.feature_model_of(image_id)?,
        })
    }
}

/// Each input image's new id and the keypoint count of its features there.
type IdMap = HashMap<(usize, ImageId), (ImageId, usize)>;

fn write_images(
    out: &Database,
    sources: &[Source],
    images: &BTreeMap<String, Vec<Candidate>>,
    progress: &dyn MergeProgress,
    summary: &mut MergeSummary,
) -> Result<IdMap, ShardError> {
    progress.start("images", images.len());
    let mut cameras = CameraMapper::default();
    let mut ids = IdMap::new();
    for (name, candidates) in images {
        let chosen = &candidates[0];
        let source = &sources[chosen.input];
        let camera = source.cameras.get(&chosen.row.camera_id).ok_or_else(|| {
            source.db.bad_row(format!("image {name}"), format!("names camera {}, which the database lacks", chosen.row.camera_id))
        })?;
        let key = source.keys.get(&chosen.row.image_id);
        let camera_id = cameras.camera_for(out, name, chosen.input, camera, key)?;
        let image_id = out.add_image(name, camera_id)?;
        if let Some(prior) = source.priors.get(&chosen.row.image_id) {
            out.write_position_prior(image_id, camera_id, prior)?;
        }
        let mut keypoints = 0;
        if chosen.has_features {
            let features = Features::read(&source.db, chosen.row.image_id)?;
            out.write_keypoints(image_id, &features.keypoints)?;
            out.write_descriptors(image_id, &features.descriptors)?;
            if let Some(model) = &features.model {
                out.write_feature_model(image_id, model)?;
            }
            if let Some(key) = key {
                out.write_camera_key(image_id, key)?;
            }
            if let Some(&sparse) = source.sparse_counts.get(&chosen.row.image_id) {
                out.write_sparse_count(image_id, sparse)?;
            }
            keypoints = features.keypoints.len();
            summary.images_with_features += 1;
        }
        for c in candidates {
            ids.insert((c.input, c.row.image_id), (image_id, keypoints));
        }
        summary.images += 1;
        progress.advance();
    }
    Ok(ids)
}

/// The matches and geometries of every input under the new ids. A pair in
/// two inputs must be the same in both.
fn write_pairs(
    out: &Database,
    sources: &[Source],
    ids: &IdMap,
    progress: &dyn MergeProgress,
    summary: &mut MergeSummary,
) -> Result<(), ShardError> {
    let mut total = 0;
    for source in sources {
        total += source.db.count("matches")? + source.db.count("two_view_geometries")?;
    }
    progress.start("pairs", total);
    let mut matched: HashMap<PairId, usize> = HashMap::new();
    let mut verified: HashMap<PairId, usize> = HashMap::new();
    for (input, source) in sources.iter().enumerate() {
        for (a, b) in source.db.matched_pairs()? {
            let (na, nb) = new_pair(source, ids, input, a, b)?;
            let matches = source.db.matches(a, b)?.unwrap_or_default();
            check_indices(source, (a, b), &matches, (ids[&(input, a)].1, ids[&(input, b)].1))?;
            if first_time(&mut matched, sources, input, na, nb, || Ok(out.matches(na, nb)? == Some(matches.clone())))? {
                out.write_matches(na, nb, &matches)?;
                summary.matched_pairs += 1;
            }
            progress.advance();
        }
        for (a, b) in source.db.verified_pairs()? {
            let (na, nb) = new_pair(source, ids, input, a, b)?;
            let Some(geometry) = source.db.two_view_geometry(a, b)? else { continue };
            check_indices(source, (a, b), &geometry.inlier_matches, (ids[&(input, a)].1, ids[&(input, b)].1))?;
            if first_time(&mut verified, sources, input, na, nb, || Ok(out.two_view_geometry(na, nb)?.as_ref() == Some(&geometry)))? {
                out.write_two_view_geometry(na, nb, &geometry)?;
                summary.verified_pairs += 1;
            }
            progress.advance();
        }
    }
    Ok(())
}

fn new_pair(source: &Source, ids: &IdMap, input: usize, a: ImageId, b: ImageId) -> Result<(ImageId, ImageId), ShardError> {
    let id = |i: ImageId| {
        ids.get(&(input, i))
            .map(|&(new, _)| new)
            .ok_or_else(|| source.db.bad_row(format!("pair of images {a}, {b}"), format!("image {i} has no row in images")))
    };
    Ok((id(a)?, id(b)?))
}

/// Matches must point into the features the merged images have.
fn check_indices(source: &Source, (a, b): (ImageId, ImageId), matches: &[[u32; 2]], (n1, n2): (usize, usize)) -> Result<(), ShardError> {
    match matches.iter().find(|[i, j]| *i as usize >= n1 || *j as usize >= n2) {
        None => Ok(()),
        Some([i, j]) => Err(ShardError::Mismatch(format!(
            "{}: the matches of images {a}, {b} name keypoints {i}, {j} but the merged images have {n1} and {n2} \
             (were they matched on other features?)",
            source.path.display()
        ))),
    }
}

/// Whether pair (`na`, `nb`) is new to the output; a pair seen before must
/// be the same (`same`), else the inputs disagree.
fn first_time(
    seen: &mut HashMap<PairId, usize>,
    sources: &[Source],
    input: usize,
    na: ImageId,
    nb: ImageId,
    same: impl FnOnce() -> Result<bool, ShardError>,
) -> Result<bool, ShardError> {
    let id = pair_id(na, nb)?;
    match seen.get(&id) {
        None => {
            seen.insert(id, input);
            Ok(true)
        }
        Some(_) if same()? => Ok(false),
        Some(&first) => Err(ShardError::Mismatch(format!(
            "the pair of merged images {na}, {nb} differs between {} and {}",
            sources[first].path.display(),
            sources[input].path.display()
        ))),
    }
}

/// The file a merge is built in, beside the output.
struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// A fresh scratch file (one a killed merge left is removed).
    fn new(output: &Path) -> Result<Self, ShardError> {
        let path = PathBuf::from(format!("{}.merging", output.display()));
        remove_database_files(&path)?;
        Ok(Scratch { path })
    }

    /// Put the finished merge in place of `output`. The output's own
    /// journal files go first: SQLite would replay a stale log into it.
    fn replace(self, output: &Path) -> Result<(), ShardError> {
        for suffix in ["-wal", "-shm"] {
            remove_file(&PathBuf::from(format!("{}{suffix}", output.display())))?;
        }
        std::fs::rename(&self.path, output).map_err(|source| ShardError::Io { path: output.to_path_buf(), source })
    }
}

fn remove_database_files(path: &Path) -> Result<(), ShardError> {
    for suffix in ["", "-wal", "-shm", "-journal"] {
        remove_file(&PathBuf::from(format!("{}{suffix}", path.display())))?;
    }
    Ok(())
}

fn remove_file(path: &Path) -> Result<(), ShardError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(ShardError::Io { path: path.to_path_buf(), source: e }),
        _ => Ok(()),
    }
}
