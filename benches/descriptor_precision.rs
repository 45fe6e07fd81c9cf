//! Would half-precision descriptors match as float32 ones do? For every
//! pair of a database's images, the dual-softmax matches of the stored
//! float32 descriptors against those of the same descriptors rounded to
//! float16 (what `f16` storage would give back): the share of float32
//! matches that float16 also finds, and of float16 matches that float32
//! finds, over all pairs.
//!
//! `cargo bench --bench descriptor_precision -- DATABASE [MIN_CONFIDENCE]`
//! (default: the threshold of the model that made the features).
use half::f16;
use rdd_colmap::colmap::Database;
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::match_pipeline::MatcherSettings;
use std::collections::HashSet;

fn main() {
    rdd_colmap::process::configure();
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let path = args.first().expect("usage: descriptor_precision DATABASE [MIN_CONFIDENCE]");
    let db = Database::open_read_only(path).expect("open the database");
    let collection = Collection::read(&db).expect("read the collection");
    let settings = MatcherSettings { threshold: args.get(1).map(|t| t.parse().expect("MIN_CONFIDENCE")), ..Default::default() };
    let matcher = settings.resolve(collection.matching_defaults());
    let dim = collection.dim;
    let full: Vec<Vec<f32>> = collection
        .images
        .iter()
        .map(|image| db.descriptors(image.image_id).expect("descriptors").expect("features").as_slice().to_vec())
        .collect();
    let half: Vec<Vec<f32>> = full.iter().map(|d| d.iter().map(|&v| f16::from_f32(v).to_f32()).collect()).collect();
    let matches = |d: &[Vec<f32>], a: usize, b: usize| -> HashSet<(u32, u32)> {
        let m = matcher.match_descriptors(&d[a], d[a].len() / dim, &d[b], d[b].len() / dim, dim).expect("match");
        m.into_iter().map(|m| (m.i, m.j)).collect()
    };
    let (mut n32, mut n16, mut both, mut worst) = (0usize, 0usize, 0usize, 1.0f64);
    let n = collection.images.len();
    for a in 0..n {
        for b in a + 1..n {
            let (m32, m16) = (matches(&full, a, b), matches(&half, a, b));
            let common = m32.intersection(&m16).count();
            worst = worst.min(common as f64 / m32.len().max(1) as f64);
            (n32, n16, both) = (n32 + m32.len(), n16 + m16.len(), both + common);
        }
    }
    println!(
        "{path}: {} pairs, {dim}-d, threshold {}: {n32} float32 matches, {n16} float16; {:.3}% of float32 matches found by float16 \
         (worst pair {:.3}%), {:.3}% of float16 matches found by float32",
        n * (n - 1) / 2,
        matcher.threshold,
        100.0 * both as f64 / n32.max(1) as f64,
        100.0 * worst,
        100.0 * both as f64 / n16.max(1) as f64
    );
}
