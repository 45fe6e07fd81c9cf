//! How well `--pairs retrieval` finds the pairs worth matching (issue 19's
//! restated criterion). For each database, matched and verified on every
//! pair (`match --pairs exhaustive`), the true partners of an image are
//! those it shares >= 50 verified inliers with. For K = 5 and 10 it prints
//! the true pairs among the retrieval pairs at K (the union of each image's
//! K nearest by VLAD, exactly what `match --pairs retrieval` selects), the
//! true pairs an oracle ranking of each image's partners by their inlier
//! counts can hold at that K (the ceiling of any global descriptor), the
//! first as a share of the second and of all true pairs; per image, the
//! true partners among its own K neighbours against the most any ranking
//! can hold there (min(K, its true partners)), summed over the images (the
//! union of the lists depends on how mutual they are, this does not); then
//! the mean average precision of the VLAD ranking.
//!
//! `cargo bench --bench retrieval_quality -- DATABASE...`
use std::collections::{BTreeSet, HashMap};

use rdd_colmap::colmap::Database;
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::match_pipeline::schedule::{global_descriptors, strategy_pairs};
use rdd_colmap::pairs::retrieval::top_neighbors;
use rdd_colmap::pairs::{canonical, GlobalDescriptors, ImagePair, PairStrategy};

/// Fewest verified inliers of a true pair.
const MIN_INLIERS: usize = 50;

fn main() {
    rdd_colmap::process::configure();
    let paths: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    assert!(!paths.is_empty(), "usage: retrieval_quality DATABASE...");
    println!("| database | images | true pairs | K | retrieved true | oracle ceiling | of ceiling | of all true | per image: found / possible | mAP |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for path in paths {
        let db = Database::open_read_only(&path).expect("open the database");
        let collection = Collection::read(&db).expect("read the collection");
        let inliers = inlier_counts(&db, &collection);
        let truth: BTreeSet<ImagePair> = inliers.iter().filter(|(_, &n)| n >= MIN_INLIERS).map(|(&p, _)| p).collect();
        let global = global_descriptors(&db, &collection).expect("VLAD");
        let average_precision = mean_average_precision(&global, &truth);
        let n = collection.images.len();
        for k in [5, 10] {
            let retrieved: BTreeSet<ImagePair> = strategy_pairs(&db, &collection, &PairStrategy::Retrieval { num_neighbors: k })
                .expect("retrieval pairs")
                .into_iter()
                .collect();
            let found = retrieved.intersection(&truth).count();
            let ceiling = oracle_pairs(&inliers, n, k).intersection(&truth).count();
            let (own, possible) = per_image(&global, &truth, k);
            let share = |a: usize, b: usize| if b == 0 { "n/a".to_string() } else { format!("{:.1} %", 100.0 * a as f64 / b as f64) };
            println!(
                "| {path} | {n} | {} | {k} | {found} | {ceiling} | {} | {} | {own} / {possible} ({}) | {average_precision:.3} |",
                truth.len(),
                share(found, ceiling),
                share(found, truth.len()),
                share(own, possible)
            );
        }
    }
}

/// Verified inliers of every pair, by collection index (smaller first).
fn inlier_counts(db: &Database, collection: &Collection) -> HashMap<ImagePair, usize> {
    let index: HashMap<_, _> = collection.images.iter().enumerate().map(|(k, image)| (image.image_id, k)).collect();
    db.verified_pairs()
        .expect("verified pairs")
        .into_iter()
        .filter_map(|(a, b)| {
            let geometry = db.two_view_geometry(a, b).expect("geometry")?;
            let (i, j) = (index[&a], index[&b]);
            Some(((i.min(j), i.max(j)), geometry.inlier_matches.len()))
        })
        .collect()
}

/// Each image with its `k` partners of most inliers (ties to the lower index), canonical.
fn oracle_pairs(inliers: &HashMap<ImagePair, usize>, n: usize, k: usize) -> BTreeSet<ImagePair> {
    let count = |a: usize, b: usize| inliers.get(&(a.min(b), a.max(b))).copied().unwrap_or(0);
    let pairs = (0..n).flat_map(|q| {
        let mut others: Vec<usize> = (0..n).filter(|&o| o != q).collect();
        others.sort_by(|&a, &b| count(q, b).cmp(&count(q, a)).then(a.cmp(&b)));
        others.into_iter().take(k).map(move |o| (q, o))
    });
    canonical(pairs).into_iter().collect()
}

/// Over all images: the true partners among each image's own `k` VLAD
/// neighbours, and the most any ranking can put there.
fn per_image(global: &GlobalDescriptors, truth: &BTreeSet<ImagePair>, k: usize) -> (usize, usize) {
    let n = global.count();
    let queries: Vec<usize> = (0..n).collect();
    let found =
        top_neighbors(global, &queries, k, |q, o| q == o).into_iter().filter(|&(q, o)| truth.contains(&(q.min(o), q.max(o)))).count();
    let possible = (0..n).map(|q| truth.iter().filter(|&&(a, b)| a == q || b == q).count().min(k)).sum();
    (found, possible)
}

/// The mean over images with a true partner of the average precision of
/// their VLAD ranking of all other images.
fn mean_average_precision(global: &GlobalDescriptors, truth: &BTreeSet<ImagePair>) -> f64 {
    let n = global.count();
    let queries: Vec<usize> = (0..n).collect();
    let ranked = top_neighbors(global, &queries, n - 1, |q, o| q == o);
    let mut precisions = Vec::new();
    for q in 0..n {
        let relevant = |o: usize| truth.contains(&(q.min(o), q.max(o)));
        let total = (0..n).filter(|&o| o != q && relevant(o)).count();
        if total == 0 {
            continue;
        }
        let (mut hits, mut sum) = (0, 0.0);
        for (rank, &(_, o)) in ranked.iter().filter(|(query, _)| *query == q).enumerate() {
            if relevant(o) {
                hits += 1;
                sum += hits as f64 / (rank + 1) as f64;
            }
        }
        precisions.push(sum / total as f64);
    }
    precisions.iter().sum::<f64>() / precisions.len().max(1) as f64
}
