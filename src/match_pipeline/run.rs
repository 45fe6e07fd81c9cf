//! The `match` run: read the collection, schedule the pairs, match and
//! verify them in parallel, and write each pair from a single writer.
//!
//! Three actors: rayon workers match and verify pairs, reading features
//! through the bounded [`FeatureCache`] (its own read connection); one
//! writer thread owns the write connection and commits each pair (matches
//! and geometry) in one transaction; a bounded channel between them keeps
//! at most a few results in flight. A `kill -9` therefore loses only the
//! pairs not yet committed, and the next run skips the committed ones.
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::Instant;

use rayon::prelude::*;

use crate::colmap::{Database, SchemaGeneration, ShardRecord, ShardRole};
use crate::matching::SemiDenseMatcher;
use crate::pairs::{ImagePair, PairStrategy, RetrievalOptions};
use crate::sharding::fingerprint::fingerprint;
use crate::sharding::Shard;

use super::cache::FeatureCache;
use super::collection::Collection;
use super::error::MatchPipelineError;
use super::pair::{PairProcessor, PairResult};
use super::schedule::{strategy_pairs, tile_size, Schedule};
use super::summary::MatchSummary;
use super::MatchOptions;

/// Hears of the run's progress (the CLI draws a progress bar).
pub trait MatchProgress: Sync {
    /// Matching starts on `pairs` pairs.
    fn start(&self, pairs: usize);
    /// One more pair is committed.
    fn advance(&self);
}

/// No progress reporting.
impl MatchProgress for () {
    fn start(&self, _: usize) {}
    fn advance(&self) {}
}

/// Matches (and verifies) the database at `path` under `options`.
pub fn match_database(path: &Path, options: &MatchOptions, progress: &dyn MatchProgress) -> Result<MatchSummary, MatchPipelineError> {
    let start = Instant::now();
    options.check()?;
    if !path.is_file() {
        return Err(MatchPipelineError::DatabaseMissing(path.to_path_buf()));
    }
    let reader = match &options.output {
        None => Database::open(path, SchemaGeneration::Legacy)?,
        Some(_) => Database::open_read_only(path)?,
    };
    let collection = Collection::read(&reader)?;
    if options.semi_dense.is_some() && collection.sparse_counts.is_empty() {
        return Err(MatchPipelineError::NoDensePoints(path.to_path_buf()));
    }
    let matcher = options.matcher.resolve(collection.matching_defaults());
    let tile = tile_size(options.cache_budget_bytes, mean_image_bytes(&reader, &collection)?, collection.images.len());
    let verify = options.verification.is_some();
    let all = strategy_pairs(&reader, &collection, &options.strategy)?;
    let (writer, shard) = match &options.output {
        None => (Database::open(path, SchemaGeneration::Legacy)?, None),
        Some(output) => open_output(output, &reader, &collection, &all, options.shard)?,
    };
    let all = match options.shard {
        Some(shard) => shard.select(all),
        None => all,
    };
    let schedule = Schedule::new(all, &writer, &collection, verify, options.overwrite, tile)?;
    let mut summary = MatchSummary {
        images: collection.images.len(),
        images_without_features: collection.without_features,
        strategy: describe(&options.strategy.resolve(collection.images.len())),
        pairs_selected: schedule.selected,
        pairs_already_done: schedule.already_done,
        verification: verify,
        feature_model: collection.feature_model.clone(),
        min_confidence: matcher.threshold,
        inv_temperature: matcher.inv_temperature,
        ..Default::default()
    };
    progress.start(schedule.pairs.len());
    let cache = FeatureCache::new(reader, &collection.images, collection.dim, options.cache_budget_bytes);
    let semi_dense = options.semi_dense.clone().map(|options| SemiDenseMatcher { matcher: matcher.clone(), options });
    let processor =
        PairProcessor { collection: &collection, cache: &cache, matcher, verification: options.verification.clone(), semi_dense };
    let (sender, receiver) = sync_channel::<PairResult>(IN_FLIGHT);
    let counts = &mut summary;
    let (written, processed) = std::thread::scope(|scope| {
        let writing = scope.spawn(move || write_all(writer, receiver, progress, counts));
        let processed = process_all(&processor, &schedule, sender);
        (writing.join().expect("the database writer panicked"), processed)
    });
    // The writer's error first: a failed write also stops the workers.
    let writer = written?;
    processed?;
    if let Some(record) = shard {
        writer.write_shard_record(&ShardRecord { finished: true, ..record })?;
    }
    summary.feature_loads = cache.loads();
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

/// Results waiting for the writer at most.
const IN_FLIGHT: usize = 64;

/// Matches and verifies the scheduled pairs batch by batch (a batch is
/// consecutive in the cache-friendly order), sending each result to the
/// writer. Stops early when the writer has stopped.
fn process_all(processor: &PairProcessor, schedule: &Schedule, sender: SyncSender<PairResult>) -> Result<(), MatchPipelineError> {
    let batch = (8 * rayon::current_num_threads()).max(32);
    let writer_gone = AtomicBool::new(false);
    for pairs in schedule.pairs.chunks(batch) {
        pairs.par_iter().try_for_each_with(sender.clone(), |sender, &pair| -> Result<(), MatchPipelineError> {
            if writer_gone.load(Ordering::Relaxed) {
                return Ok(());
            }
            let result = processor.process(pair)?;
            if sender.send(result).is_err() {
                writer_gone.store(true, Ordering::Relaxed);
            }
            Ok(())
        })?;
        if writer_gone.load(Ordering::Relaxed) {
            break;
        }
    }
    Ok(())
}

/// The single writer: commits each pair in its own transaction, then
/// counts and reports it.
fn write_all(
    db: Database,
    results: Receiver<PairResult>,
    progress: &dyn MatchProgress,
    summary: &mut MatchSummary,
) -> Result<Database, MatchPipelineError> {
    for result in results {
        write_pair(&db, &result)?;
        summary.record(&result);
        progress.advance();
    }
    Ok(db)
}

/// The database a run with `--output` writes: new, with copies of the
/// features database's cameras and images (so pair ids mean the same in
/// both), or one such run left, which must hold the same job. A shard's
/// record goes in unfinished; the run marks it finished at its end.
fn open_output(
    output: &Path,
    features: &Database,
    collection: &Collection,
    pairs: &[ImagePair],
    shard: Option<Shard>,
) -> Result<(Database, Option<ShardRecord>), MatchPipelineError> {
    let db = Database::open(output, SchemaGeneration::Legacy)?;
    let other_job = |held: String| MatchPipelineError::OutputOfAnotherJob { output: output.to_path_buf(), held };
    if db.num_images()? == 0 {
        db.copy_images_of(features)?;
    } else if db.images()? != features.images()? {
        return Err(other_job(format!("the images of another database than {}", features.path().display())));
    }
    let job = match_job(collection, pairs);
    let shard = shard.unwrap_or(Shard { index: 0, count: 1 });
    if let Some(old) = db.shard_record(ShardRole::Match)?.filter(|old| old.job != job || old.count != shard.count) {
        return Err(other_job(format!("shard {}/{} of match job {}", old.index, old.count, old.job)));
    }
    let record = ShardRecord { role: ShardRole::Match, index: shard.index, count: shard.count, job, finished: false };
    db.write_shard_record(&record)?;
    Ok((db, Some(record)))
}

/// The fingerprint of a match job: the features database's matchable
/// images (id and name) and the whole pair list.
fn match_job(collection: &Collection, pairs: &[ImagePair]) -> String {
    let images = collection.images.iter().map(|i| format!("{} {}", i.image_id, i.name));
    let pair_bytes: Vec<u8> = pairs.iter().flat_map(|&(a, b)| [a as u64, b as u64]).flat_map(u64::to_le_bytes).collect();
    let parts: Vec<Vec<u8>> = images.map(String::into_bytes).chain([pair_bytes]).collect();
    fingerprint(parts.iter().map(Vec::as_slice))
}

/// One pair in one transaction: its matches and its geometry, or when not
/// verified its matches and no (stale) geometry.
fn write_pair(db: &Database, pair: &PairResult) -> Result<(), MatchPipelineError> {
    match &pair.geometry {
        Some(geometry) => db.write_pair(pair.id1, pair.id2, &pair.matches, geometry)?,
        None => db.write_unverified_pair(pair.id1, pair.id2, &pair.matches)?,
    }
    Ok(())
}

/// Average bytes of one image's cached features.
fn mean_image_bytes(db: &Database, collection: &Collection) -> Result<usize, MatchPipelineError> {
    let keypoints = db.num_keypoints()? / collection.images.len().max(1);
    Ok(keypoints * (collection.dim * std::mem::size_of::<f32>() + 2 * std::mem::size_of::<f64>()))
}

/// The strategy in words, for the summary.
fn describe(strategy: &PairStrategy) -> String {
    match strategy {
        PairStrategy::Exhaustive => "exhaustive".into(),
        PairStrategy::Sequential(o) => match &o.loop_closure {
            None => format!("sequential, overlap {}", o.overlap),
            Some(l) => {
                format!("sequential, overlap {}, loop closure every {} frames with {} neighbours", o.overlap, l.interval, l.num_neighbors)
            }
        },
        PairStrategy::Retrieval(RetrievalOptions { num_neighbors, rerank: None }) => format!("retrieval, {num_neighbors} neighbours"),
        PairStrategy::Retrieval(RetrievalOptions { num_neighbors, rerank: Some(r) }) => format!(
            "retrieval, {num_neighbors} neighbours, re-ranked from {} by the matches of {} keypoints",
            r.candidates(*num_neighbors),
            r.keypoints
        ),
        PairStrategy::Spatial(o) => format!("spatial, up to {} neighbours within {} m", o.max_num_neighbors, o.max_distance),
        PairStrategy::File(path) => format!("pairs file {}", path.display()),
        PairStrategy::Auto { .. } => "auto".into(),
    }
}
