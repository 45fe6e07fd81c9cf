//! Pair selection through the public API: counts, file parsing, and
//! retrieval by VLAD on synthetic collections whose "images" share local
//! descriptors within a scene.

use std::collections::BTreeSet;
use std::io::Write;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rdd_colmap::pairs::kmeans;
use rdd_colmap::pairs::{
    canonical, collection_vlad, exhaustive_pairs, pairs_from_file, reranked_retrieval_pairs, retrieval_pairs, select_pairs,
    sequential_pairs, GlobalDescriptors, ImagePair, LoopClosure, PairStrategy, PairsError, RerankOptions, SequentialOptions,
    StrongestDescriptors, VladOptions,
};

const DIM: usize = 64;

fn names(count: usize) -> Vec<String> {
    (0..count).map(|k| format!("img{k:04}.png")).collect()
}

fn unit(mut v: Vec<f32>) -> Vec<f32> {
    for row in v.chunks_exact_mut(DIM) {
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        row.iter_mut().for_each(|x| *x /= norm);
    }
    v
}

/// `scenes.len()` images; image `k` sees 150 of the 300 descriptors of
/// scene `scenes[k]`, with noise.
fn collection(scenes: &[usize], seed: u64) -> Vec<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scene_count = scenes.iter().max().map_or(0, |m| m + 1);
    let pools: Vec<Vec<f32>> = (0..scene_count).map(|_| unit((0..300 * DIM).map(|_| rng.random::<f32>() - 0.5).collect())).collect();
    scenes
        .iter()
        .map(|&s| {
            let chosen = rand::seq::index::sample(&mut rng, 300, 150);
            let rows = chosen.iter().flat_map(|k| pools[s][k * DIM..(k + 1) * DIM].to_vec());
            unit(rows.map(|x| x + 0.03 * (rng.random::<f32>() - 0.5)).collect())
        })
        .collect()
}

fn strongest_of(images: &[Vec<f32>], keypoints: usize) -> Result<StrongestDescriptors, PairsError> {
    StrongestDescriptors::collect(images.len(), DIM, keypoints, |k| Ok::<_, PairsError>(images[k].clone()))
}

fn vlad_of(images: &[Vec<f32>]) -> GlobalDescriptors {
    collection_vlad::<PairsError>(images.len(), DIM, &VladOptions::default(), |k| Ok(images[k].clone())).unwrap()
}

#[test]
fn exhaustive_has_n_choose_2_pairs() {
    for n in [0, 1, 2, 7, 30, 100] {
        let pairs = exhaustive_pairs(n);
        assert_eq!(pairs.len(), n * n.saturating_sub(1) / 2);
        assert_eq!(canonical(pairs.clone()), pairs);
    }
}

#[test]
fn auto_is_exhaustive_up_to_the_limit_and_retrieval_above() {
    let auto = PairStrategy::default();
    let no_retrieval = |_| panic!("no re-ranking for 30 images");
    let small =
        select_pairs::<PairsError>(&auto, &names(30), || panic!("no retrieval for 30 images"), no_retrieval, || panic!("no priors"))
            .unwrap();
    assert_eq!(small.len(), 30 * 29 / 2);

    // 31 images: retrieval with 20 neighbours each.
    let scenes: Vec<usize> = (0..31).map(|k| k % 2).collect();
    let images = collection(&scenes, 5);
    let mut computed = false;
    let large = select_pairs::<PairsError>(
        &auto,
        &names(31),
        || {
            computed = true;
            Ok(vlad_of(&images))
        },
        |keypoints| strongest_of(&images, keypoints),
        || panic!("no priors"),
    )
    .unwrap();
    assert!(computed);
    // The default re-ranking: 20 of the 30 others by their keypoints' distinctive mutual matches.
    let rerank = RerankOptions::default();
    let strongest = strongest_of(&images, rerank.keypoints).unwrap();
    let reranked = reranked_retrieval_pairs(&vlad_of(&images), &strongest, 20, &rerank);
    assert_eq!(large, reranked);
    // Fewer than 20 same-scene mates each: all of them are among the neighbours.
    for (a, b) in exhaustive_pairs(31) {
        if scenes[a] == scenes[b] {
            assert!(large.contains(&(a, b)), "pair ({a}, {b}) of one scene missing");
        }
    }
}

#[test]
fn sequential_pairs_follow_name_order_with_the_overlap() {
    // Names given out of order: pairs follow the sorted names.
    let mut shuffled = names(20);
    shuffled.reverse();
    let options = SequentialOptions { overlap: 3, ..Default::default() };
    let pairs = sequential_pairs(&shuffled, &options, None);
    let expected: usize = (0..20).map(|i: usize| 3.min(19 - i)).sum();
    assert_eq!(pairs.len(), expected);
    // Index k holds name 19 - k, so name neighbours are index neighbours.
    assert!(pairs.iter().all(|&(a, b)| b - a <= 3));
    assert!(pairs.contains(&(0, 3)) && !pairs.contains(&(0, 4)));
}

#[test]
fn loop_closure_finds_the_revisited_place() {
    // A loop: frame k sees place k mod 20, so frames 20 apart look alike.
    let scenes: Vec<usize> = (0..40).map(|k| k % 20).collect();
    let images = collection(&scenes, 8);
    let global = vlad_of(&images);
    let closure = LoopClosure { interval: 2, num_neighbors: 1 };
    let options = SequentialOptions { overlap: 2, quadratic_overlap: false, loop_closure: Some(closure) };
    let pairs = sequential_pairs(&names(40), &options, Some(&global));
    for query in (0..40).step_by(2) {
        let partner = (query + 20) % 40;
        assert!(pairs.contains(&(query.min(partner), query.max(partner))), "frame {query}");
    }
    let window_only = sequential_pairs(&names(40), &SequentialOptions { overlap: 2, ..Default::default() }, None);
    // 20 queries, each closing the loop with its partner: 10 distinct pairs.
    assert_eq!(pairs.len(), window_only.len() + 10);
}

#[test]
fn retrieval_finds_the_images_of_the_same_scene() {
    // Five scenes of six images: each image's five neighbours are its scene mates.
    let scenes: Vec<usize> = (0..30).map(|k| k % 5).collect();
    let images = collection(&scenes, 3);
    let pairs: BTreeSet<ImagePair> = retrieval_pairs(&vlad_of(&images), 5).into_iter().collect();
    let same_scene: BTreeSet<ImagePair> = exhaustive_pairs(30).into_iter().filter(|&(a, b)| scenes[a] == scenes[b]).collect();
    assert_eq!(pairs, same_scene);
}

#[test]
fn global_descriptors_are_unit_vectors() {
    let images = collection(&[0, 0, 1], 2);
    let global = vlad_of(&images);
    assert_eq!(global.count(), 3);
    assert_eq!(global.dim(), VladOptions::default().words * DIM);
    for k in 0..3 {
        let norm: f32 = global.row(k).iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "image {k}: norm {norm}");
    }
}

#[test]
fn kmeans_is_deterministic_for_a_seed() {
    let sample: Vec<f32> = collection(&[0, 1, 2], 4).concat();
    let a = kmeans::train(&sample, DIM, 16, 25, 42).unwrap();
    let b = kmeans::train(&sample, DIM, 16, 25, 42).unwrap();
    let c = kmeans::train(&sample, DIM, 16, 25, 43).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(a.words(), 16);
}

#[test]
fn pairs_file_is_read_with_errors_naming_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pairs.txt");
    let mut file = std::fs::File::create(&path).unwrap();
    writeln!(file, "img0002.png img0000.png\nimg0000.png img0002.png\nimg0001.png img0003.png").unwrap();
    assert_eq!(pairs_from_file(&path, &names(4)).unwrap(), vec![(0, 2), (1, 3)]);

    std::fs::write(&path, "img0000.png img0001.png\nimg0000.png\n").unwrap();
    let error = pairs_from_file(&path, &names(4)).unwrap_err().to_string();
    assert!(error.contains("pairs.txt, line 2"), "{error}");

    std::fs::write(&path, "img0000.png img0009.png\n").unwrap();
    let error = pairs_from_file(&path, &names(4)).unwrap_err().to_string();
    assert!(error.contains("line 1: unknown image `img0009.png`"), "{error}");

    let missing = dir.path().join("absent.txt");
    assert!(matches!(pairs_from_file(&missing, &names(4)), Err(PairsError::Read { .. })));
}
