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
//! the mean average precision of the VLAD ranking. Each K is measured with
//! VLAD's ranking alone and with the default re-ranking of its shortlist by
//! local matches (`match --pairs retrieval`'s default); the per-image and mAP
//! columns are VLAD's.
//!
//! `cargo bench --bench retrieval_quality -- DATABASE...`
use std::collections::BTreeSet;

use rdd_colmap::colmap::Database;
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::match_pipeline::schedule::{global_descriptors, strategy_pairs};
use rdd_colmap::pairs::retrieval::top_neighbors;
use rdd_colmap::pairs::{GlobalDescriptors, ImagePair, PairStrategy, RerankOptions, RetrievalOptions};

#[path = "../tests/support/retrieval.rs"]
mod retrieval;

use retrieval::{inlier_counts, oracle_pairs, true_pairs};

fn main() {
    rdd_colmap::process::configure();
    let paths: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    assert!(!paths.is_empty(), "usage: retrieval_quality DATABASE...");
    println!("| database | images | true pairs | K | ranking | retrieved true | oracle ceiling | of ceiling | of all true | per image (VLAD): found / possible | mAP (VLAD) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for path in paths {
        let db = Database::open_read_only(&path).expect("open the database");
        let collection = Collection::read(&db).expect("read the collection");
        let inliers = inlier_counts(&db, &collection);
        let truth = true_pairs(&inliers);
        let global = global_descriptors(&db, &collection).expect("VLAD");
        let average_precision = mean_average_precision(&global, &truth);
        let n = collection.images.len();
        for k in [5, 10] {
            let ceiling = oracle_pairs(&inliers, n, k).intersection(&truth).count();
            let (own, possible) = per_image(&global, &truth, k);
            let share = |a: usize, b: usize| if b == 0 { "n/a".to_string() } else { format!("{:.1} %", 100.0 * a as f64 / b as f64) };
            for (ranking, rerank) in [("VLAD", None), ("re-ranked", Some(RerankOptions::default()))] {
                let strategy = PairStrategy::Retrieval(RetrievalOptions { num_neighbors: k, rerank });
                let retrieved: BTreeSet<ImagePair> =
                    strategy_pairs(&db, &collection, &strategy).expect("retrieval pairs").into_iter().collect();
                let found = retrieved.intersection(&truth).count();
                println!(
                    "| {path} | {n} | {} | {k} | {ranking} | {found} | {ceiling} | {} | {} | {own} / {possible} ({}) | {average_precision:.3} |",
                    truth.len(),
                    share(found, ceiling),
                    share(found, truth.len()),
                    share(own, possible)
                );
            }
        }
    }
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
