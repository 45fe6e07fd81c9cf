//! Loading the reference's checkpoints in their three forms (Lightning `.ckpt.pth`,
//! bare state_dict `.pth`, `.safetensors`) from `../shared/parity`, checked
//! against what the files themselves say (zip entries, safetensors header,
//! `manifest.json`), plus bad files that must give errors, not panics.
use crate::support::requirements;

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use candle_core::{DType, Tensor};
use rdd_colmap::model::checkpoint::{save_safetensors, Checkpoint, CheckpointError, CheckpointForm, CONFIG_METADATA_KEY};
use requirements::Need;

fn parity(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/parity").join(name);
    assert!(path.exists(), "missing fixture {}", path.display());
    path
}

fn load(name: &str) -> Checkpoint {
    let path = parity(name);
    Checkpoint::load(&path).unwrap_or_else(|e| panic!("loading {name}: {e}"))
}

fn manifest_config(case: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(parity("manifest.json")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
    manifest[case]["model_config"].clone()
}

/// The tensor's values as the little-endian bytes torch or safetensors would store.
fn stored_bytes(t: &Tensor) -> Vec<u8> {
    let flat = t.flatten_all().unwrap();
    match t.dtype() {
        DType::F32 => flat.to_vec1::<f32>().unwrap().iter().flat_map(|v| v.to_le_bytes()).collect(),
        DType::I64 => flat.to_vec1::<i64>().unwrap().iter().flat_map(|v| v.to_le_bytes()).collect(),
        other => panic!("unexpected dtype {other:?}"),
    }
}

/// The `data/<key>` storage entries of a torch.save zip, by key.
fn zip_storages(path: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut zip = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let names: Vec<String> = zip.file_names().map(str::to_owned).collect();
    let mut storages = BTreeMap::new();
    for name in names {
        if let Some((_, key)) = name.split_once("/data/") {
            let mut bytes = Vec::new();
            zip.by_name(&name).unwrap().read_to_end(&mut bytes).unwrap();
            storages.insert(key.to_owned(), bytes);
        }
    }
    storages
}

fn shape(ckpt: &Checkpoint, key: &str) -> Vec<usize> {
    ckpt.tensors.get(key).unwrap_or_else(|| panic!("{}: no tensor {key}", ckpt.path.display())).dims().to_vec()
}

/// What every checkpoint of the reference model satisfies.
fn check_common(ckpt: &Checkpoint) {
    assert!(ckpt.tensors.keys().all(|k| !k.starts_with("model.")), "a key kept Lightning's prefix");
    assert!(ckpt.tensors.keys().all(|k| k.starts_with("descriptor.") || k.starts_with("detector.")));
    assert_eq!(shape(ckpt, "descriptor.transformer.level_embed"), vec![5, 64]);
    for (key, t) in &ckpt.tensors {
        let expected = if key.ends_with("num_batches_tracked") { DType::I64 } else { DType::F32 };
        assert_eq!(t.dtype(), expected, "{key}");
        // BatchNorm / FrozenBatchNorm variances: a misread storage would not stay positive.
        if key.ends_with("running_var") {
            let min = t.min_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(min > 0.0, "{key}: min {min}");
        }
    }
    assert!(ckpt.tensors.keys().any(|k| k.ends_with("running_var")));
}

/// Every tensor must equal, bit for bit, a storage of the archive, each storage
/// used once, and torch numbers storages in state_dict order, so the first tensor is `data/0`.
fn check_values_against_storages(ckpt: &Checkpoint, first_key: &str) -> BTreeMap<String, Vec<u8>> {
    let mut unused = zip_storages(&ckpt.path);
    for (key, t) in &ckpt.tensors {
        let bytes = stored_bytes(t);
        let found = unused.iter().find(|(_, s)| **s == bytes).map(|(k, _)| k.clone());
        let found = found.unwrap_or_else(|| panic!("{key}: values match no storage of the archive"));
        if key == first_key {
            assert_eq!(found, "0", "{key} should be the first storage");
        }
        unused.remove(&found);
    }
    unused
}

#[test]
fn lightning_checkpoint_loads_model_weights_and_embedded_config() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let ckpt = load("v2_mini.ckpt.pth");
    assert_eq!(ckpt.form, CheckpointForm::Lightning);
    check_common(&ckpt);
    assert_eq!(shape(&ckpt, "descriptor.backbone.0.encoder.model.downsample_layers.0.0.weight"), vec![32, 3, 4, 4]);
    assert_eq!(shape(&ckpt, "descriptor.backbone.0.encoder.model.stages.0.0.dwconv.weight"), vec![32, 1, 7, 7]);
    assert_eq!(shape(&ckpt, "detector.block1.conv1.weight"), vec![8, 3, 3, 3]);
    assert_eq!(shape(&ckpt, "detector.block1.bn1.num_batches_tracked"), Vec::<usize>::new());
    assert_eq!(ckpt.embedded_config, Some(manifest_config("v2_mini")));

    // The storages left over are the optimizer's: the model never needs them.
    let optimizer_storages = check_values_against_storages(&ckpt, "detector.block1.conv1.weight");
    assert!(!optimizer_storages.is_empty(), "the Lightning fixture should hold optimizer state");
    let dir = tempfile::tempdir().unwrap();
    let stripped = dir.path().join("no_optimizer_storages.pth");
    copy_zip_without(&ckpt.path, &stripped, |name| name.split_once("/data/").is_some_and(|(_, key)| optimizer_storages.contains_key(key)));
    let reloaded = Checkpoint::load(&stripped).unwrap();
    assert_eq!(reloaded.tensors.len(), ckpt.tensors.len());
    for (key, t) in &ckpt.tensors {
        assert_eq!(stored_bytes(t), stored_bytes(&reloaded.tensors[key]), "{key}");
    }
}

#[test]
fn bare_state_dict_loads_resnet_weights_without_config() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let ckpt = load("cvpr_mini.pth");
    assert_eq!(ckpt.form, CheckpointForm::StateDict);
    check_common(&ckpt);
    assert_eq!(shape(&ckpt, "descriptor.backbone.0.encoder.body.layer1.0.conv1.weight"), vec![16, 64, 1, 1]);
    assert_eq!(shape(&ckpt, "descriptor.backbone.0.encoder.body.layer1.0.bn1.running_var"), vec![16]);
    assert_eq!(shape(&ckpt, "descriptor.backbone.0.encoder.body.conv1.weight")[0], 64);
    assert!(ckpt.embedded_config.is_none());
    let unused = check_values_against_storages(&ckpt, "detector.block1.conv1.weight");
    assert!(unused.is_empty(), "storages {:?} belong to no tensor", unused.keys());
}

#[test]
fn safetensors_loads_exactly_what_its_header_says() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let ckpt = load("v2_mini_shared.safetensors");
    assert_eq!(ckpt.form, CheckpointForm::Safetensors);
    check_common(&ckpt);
    assert!(ckpt.embedded_config.is_none());

    let bytes = std::fs::read(&ckpt.path).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
    let data = &bytes[8 + header_len..];
    let entries: Vec<_> = header.iter().filter(|(k, _)| *k != "__metadata__").collect();
    assert_eq!(entries.len(), ckpt.tensors.len());
    for (key, info) in entries {
        let t = &ckpt.tensors[key];
        let dims: Vec<usize> = info["shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
        assert_eq!(t.dims(), dims.as_slice(), "{key}");
        let dtype = if t.dtype() == DType::F32 { "F32" } else { "I64" };
        assert_eq!(info["dtype"], dtype, "{key}");
        let offsets = info["data_offsets"].as_array().unwrap();
        let (start, end) = (offsets[0].as_u64().unwrap() as usize, offsets[1].as_u64().unwrap() as usize);
        assert_eq!(stored_bytes(t), &data[start..end], "{key}");
    }
}

#[test]
fn convnext_fixtures_agree_on_backbone_and_projection_shapes() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    // Same backbone and d_model in both v2 cases, though from two different formats.
    let lightning = load("v2_mini.ckpt.pth");
    let safetensors = load("v2_mini_shared.safetensors");
    let shapes = |c: &Checkpoint| -> BTreeMap<String, Vec<usize>> {
        c.tensors
            .iter()
            .filter(|(k, _)| k.starts_with("descriptor.backbone.") || k.starts_with("descriptor.input_proj."))
            .map(|(k, t)| (k.clone(), t.dims().to_vec()))
            .collect()
    };
    let reference = shapes(&safetensors);
    assert!(reference.len() > 20);
    assert_eq!(shapes(&lightning), reference);
}

#[test]
fn save_then_load_is_exact_with_config() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let original = load("v2_mini_shared.safetensors");
    let config = manifest_config("v2_mini_shared");
    let metadata = HashMap::from([(CONFIG_METADATA_KEY.to_owned(), config.to_string())]);
    let dir = tempfile::tempdir().unwrap();
    // A non-`.safetensors` name: the format is told by content.
    let path = dir.path().join("weights.bin");
    save_safetensors(&original.tensors, Some(metadata), &path).unwrap();
    let reloaded = Checkpoint::load(&path).unwrap();
    assert_eq!(reloaded.form, CheckpointForm::Safetensors);
    assert_eq!(reloaded.embedded_config, Some(config));
    assert_eq!(reloaded.tensors.keys().collect::<Vec<_>>(), original.tensors.keys().collect::<Vec<_>>());
    for (key, t) in &original.tensors {
        let r = &reloaded.tensors[key];
        assert_eq!((r.dtype(), r.dims()), (t.dtype(), t.dims()), "{key}");
        assert_eq!(stored_bytes(r), stored_bytes(t), "{key}");
    }
}

/// Writes a copy of a zip leaving out the entries `drop` selects.
fn copy_zip_without(from: &Path, to: &Path, drop: impl Fn(&str) -> bool) {
    let mut source = zip::ZipArchive::new(std::fs::File::open(from).unwrap()).unwrap();
    let mut out = zip::ZipWriter::new(std::fs::File::create(to).unwrap());
    for i in 0..source.len() {
        let entry = source.by_index_raw(i).unwrap();
        if !drop(entry.name()) {
            out.raw_copy_file(entry).unwrap();
        }
    }
    out.finish().unwrap();
}

fn write_zip(path: &Path, entries: &[(&str, &[u8])]) {
    let mut zip = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, bytes) in entries {
        zip.start_file(*name, options).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap();
}

fn load_error(path: &Path) -> CheckpointError {
    let err = Checkpoint::load(path).err().unwrap_or_else(|| panic!("{} loaded", path.display()));
    let file_name = path.file_name().unwrap().to_str().unwrap();
    assert!(err.to_string().contains(file_name), "message does not name the file: {err}");
    err
}

#[test]
fn truncated_copies_are_errors() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for name in ["v2_mini.ckpt.pth", "cvpr_mini.pth", "v2_mini_shared.safetensors"] {
        let bytes = std::fs::read(parity(name)).unwrap();
        for keep in [bytes.len() / 2, bytes.len() - 1, 9, 4] {
            let path = dir.path().join(format!("cut_{keep}_{name}"));
            std::fs::write(&path, &bytes[..keep]).unwrap();
            let err = load_error(&path);
            println!("{name} cut to {keep} bytes: {err}");
        }
    }
}

#[test]
fn a_storage_cut_short_is_named() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    // Same archive, but the storage of the first tensor loses its last bytes.
    let source = parity("cvpr_mini.pth");
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&source).unwrap()).unwrap();
    let names: Vec<String> = zip.file_names().map(str::to_owned).collect();
    let mut entries = Vec::new();
    for name in &names {
        let mut bytes = Vec::new();
        zip.by_name(name).unwrap().read_to_end(&mut bytes).unwrap();
        if name.ends_with("/data/0") {
            bytes.truncate(bytes.len() - 4);
        }
        entries.push((name.as_str(), bytes));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("short_storage.pth");
    let refs: Vec<(&str, &[u8])> = entries.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    write_zip(&path, &refs);
    match load_error(&path) {
        CheckpointError::StorageTooShort { name, storage, needed, available, .. } => {
            assert_eq!((name.as_str(), storage.as_str()), ("detector.block1.conv1.weight", "0"));
            assert_eq!(needed, available + 4);
        }
        other => panic!("unexpected error {other}"),
    }
}

#[test]
fn foreign_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Random bytes (a fixed xorshift stream, so the test is reproducible).
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let random: Vec<u8> = (0..4096)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state as u8
        })
        .collect();
    let path = dir.path().join("random.pth");
    std::fs::write(&path, &random).unwrap();
    assert!(matches!(load_error(&path), CheckpointError::UnknownFormat { .. }));

    let mut fake_zip = b"PK\x03\x04".to_vec();
    fake_zip.extend(&random);
    let path = dir.path().join("fake_zip.pth");
    std::fs::write(&path, &fake_zip).unwrap();
    assert!(matches!(load_error(&path), CheckpointError::Zip { .. }));

    let path = dir.path().join("empty.pth");
    std::fs::write(&path, b"").unwrap();
    assert!(matches!(load_error(&path), CheckpointError::UnknownFormat { .. }));

    let path = dir.path().join("no_pickle.pth");
    write_zip(&path, &[("archive/byteorder", b"little")]);
    assert!(matches!(load_error(&path), CheckpointError::MissingPickle { .. }));

    // {'epoch': 3}: a valid torch.save file without weights.
    let path = dir.path().join("no_weights.pth");
    write_zip(&path, &[("archive/data.pkl", b"\x80\x02}q\x00X\x05\x00\x00\x00epochq\x01K\x03s.")]);
    let err = load_error(&path);
    assert!(matches!(err, CheckpointError::NoStateDict { .. }), "{err}");
    assert!(err.to_string().contains("'epoch'"), "{err}");

    let path = dir.path().join("bad_pickle.pth");
    write_zip(&path, &[("archive/data.pkl", b"\x80\x02}X\xff\xff\xff\x7f")]);
    assert!(matches!(load_error(&path), CheckpointError::Pickle { .. }));

    let path = dir.path().join("missing.pth");
    assert!(matches!(load_error(&path), CheckpointError::Io { .. }));
}
