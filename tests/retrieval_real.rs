//! Retrieval on a real image set, as issue 19 measures it: the pairs that
//! `--pairs retrieval` selects at K = 5 hold at least 95% of the true pairs
//! (50 or more verified inliers in exhaustive matching) that an oracle
//! ranking of each image's partners by their inlier counts holds at that K.
//! VLAD's ranking alone held 84% on this set, every one of its top fives
//! true: its lists chose each other more often than the oracle's.

use std::collections::BTreeSet;

use crate::support::extract::{bin, shared};
use crate::support::matching::run_match_ok;
use crate::support::requirements::{met, Need};
use crate::support::retrieval::{inlier_counts, oracle_pairs, true_pairs};
use rdd_colmap::colmap::Database;
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::match_pipeline::schedule::strategy_pairs;
use rdd_colmap::pairs::{ImagePair, PairStrategy, RetrievalOptions};

const K: usize = 5;

#[test]
fn reranked_retrieval_holds_the_oracles_true_pairs_on_sceaux_castle() {
    if !met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sceaux.db");
    // The built-in model (no --weights) at its default size, as the figures were measured.
    let out =
        bin().arg("extract").arg("--database").arg(&path).arg("--image-path").arg(shared("images/sceaux_castle")).arg("--quiet").output();
    let out = out.expect("run rdd-colmap extract");
    assert!(out.status.success(), "extract failed:\n{}", String::from_utf8_lossy(&out.stderr));
    run_match_ok(&path, &["--pairs", "exhaustive", "--quiet"]);
    let db = Database::open_read_only(&path).unwrap();
    let collection = Collection::read(&db).unwrap();
    let inliers = inlier_counts(&db, &collection);
    let truth = true_pairs(&inliers);
    let ceiling = oracle_pairs(&inliers, collection.images.len(), K).intersection(&truth).count();
    let strategy = PairStrategy::Retrieval(RetrievalOptions::new(K));
    let retrieved: BTreeSet<ImagePair> = strategy_pairs(&db, &collection, &strategy).unwrap().into_iter().collect();
    let found = retrieved.intersection(&truth).count();
    assert!(ceiling > 0, "{} true pairs", truth.len());
    assert!(found * 100 >= ceiling * 95, "retrieval holds {found} true pairs, the oracle {ceiling}");
}
