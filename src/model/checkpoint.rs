//! Loading RDD weights: PyTorch `.pth` zip files and `.safetensors`.
//!
//! The reference's `build()` accepts whatever `torch.save` wrote, so we do too,
//! without a conversion step:
//! - a `.pth` file is a zip holding `<archive>/data.pkl` (a pickle of the saved
//!   object, read by [`super::pickle`] without executing anything) and one file
//!   `<archive>/data/<key>` per tensor storage;
//! - the saved object is a bare state_dict, `{'model': state_dict}`, or a
//!   Lightning checkpoint `{'state_dict': {'model.<key>': ...}, 'hyper_parameters': ...}`;
//! - a `.safetensors` file holds the same keys as a bare state_dict.
//!
//! The format is told by the file's content, never by its extension.
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rayon::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors, View};

use super::pickle::{NodeId, Pickle, PickleError, Value};

/// Metadata key under which [`save_safetensors`] callers store the model config as JSON.
pub const CONFIG_METADATA_KEY: &str = "rdd_model_config";

/// The prefix Lightning puts before the keys of its `model` attribute.
const LIGHTNING_MODEL_PREFIX: &str = "model.";

/// Nesting depth beyond which the embedded config is taken for a reference cycle.
const MAX_CONFIG_DEPTH: usize = 64;

/// How the weights were stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointForm {
    /// `torch.save(model.state_dict())`.
    StateDict,
    /// `torch.save({'model': model.state_dict(), ...})`.
    ModelKey,
    /// A Lightning checkpoint: `{'state_dict': {'model.<key>': ...}, 'hyper_parameters': ..., ...}`.
    Lightning,
    /// A `.safetensors` file with the state_dict's keys.
    Safetensors,
}

/// The weights of an RDD model, as read from a checkpoint file.
#[derive(Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub form: CheckpointForm,
    /// The model's state_dict, keys as the reference's `RDD` module names them
    /// (e.g. `descriptor.backbone.0.encoder.model.stages.0.0.dwconv.weight`,
    /// `detector.block1.conv1.weight`), Lightning's `model.` prefix removed.
    /// Float tensors as f32 on CPU (f16/bf16/f64 converted); integer tensors
    /// (num_batches_tracked) as I64.
    pub tensors: BTreeMap<String, Tensor>,
    /// `hyper_parameters.model_config` of a Lightning checkpoint, or the
    /// [`CONFIG_METADATA_KEY`] metadata of a safetensors file, as plain JSON.
    pub embedded_config: Option<serde_json::Value>,
}

/// Why a checkpoint could not be read or written. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: cannot read the file: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: neither a PyTorch checkpoint (zip) nor a safetensors file")]
    UnknownFormat { path: PathBuf },
    #[error("{path}: not a readable zip archive (truncated or damaged?): {reason}")]
    Zip { path: PathBuf, reason: String },
    #[error("{path}: the zip holds no data.pkl, so torch.save did not write it")]
    MissingPickle { path: PathBuf },
    #[error("{path}: data.pkl: {source}")]
    Pickle { path: PathBuf, source: PickleError },
    #[error("{path}: written on a big-endian machine; only little-endian checkpoints are supported")]
    BigEndian { path: PathBuf },
    #[error("{path}: no state_dict found ({found})")]
    NoStateDict { path: PathBuf, found: String },
    #[error("{path}: tensor `{name}`: {reason}")]
    BadTensor { path: PathBuf, name: String, reason: String },
    #[error("{path}: tensor `{name}`: unsupported dtype {dtype}")]
    UnsupportedDtype { path: PathBuf, name: String, dtype: String },
    #[error("{path}: tensor `{name}`: its storage `data/{storage}` is missing from the archive")]
    MissingStorage { path: PathBuf, name: String, storage: String },
    #[error("{path}: tensor `{name}`: storage `data/{storage}` holds {available} bytes but the tensor needs {needed} (truncated file?)")]
    StorageTooShort { path: PathBuf, name: String, storage: String, needed: u64, available: u64 },
    #[error("{path}: not a valid safetensors file (truncated or damaged?): {reason}")]
    Safetensors { path: PathBuf, reason: String },
    #[error("{path}: embedded model config: {reason}")]
    Config { path: PathBuf, reason: String },
    #[error("{path}: cannot write safetensors: {reason}")]
    Write { path: PathBuf, reason: String },
}

impl Checkpoint {
    /// Reads a checkpoint in any of the [`CheckpointForm`]s.
    pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
        match sniff(path)? {
            FileFormat::Zip => load_pth(path),
            FileFormat::Safetensors => load_safetensors(path),
        }
    }
}

// ---------------------------------------------------------------------------
// Format detection
// ---------------------------------------------------------------------------

enum FileFormat {
    Zip,
    Safetensors,
}

/// Largest safetensors header we accept; real ones are a few hundred KiB.
const MAX_SAFETENSORS_HEADER: u64 = 100 << 20;

/// Tells the format by the first bytes: the zip local-header magic, or a
/// safetensors header (a little-endian u64 length followed by a JSON object).
fn sniff(path: &Path) -> Result<FileFormat, CheckpointError> {
    let io_error = |source| CheckpointError::Io { path: path.to_owned(), source };
    let mut head = Vec::with_capacity(9);
    File::open(path).map_err(io_error)?.take(9).read_to_end(&mut head).map_err(io_error)?;
    if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
        return Ok(FileFormat::Zip);
    }
    if head.len() == 9 && head[8] == b'{' {
        let header_len = u64::from_le_bytes([head[0], head[1], head[2], head[3], head[4], head[5], head[6], head[7]]);
        if header_len <= MAX_SAFETENSORS_HEADER {
            return Ok(FileFormat::Safetensors);
        }
    }
    Err(CheckpointError::UnknownFormat { path: path.to_owned() })
}

// ---------------------------------------------------------------------------
// PyTorch .pth (zip + pickle)
// ---------------------------------------------------------------------------

/// The zip of a `torch.save` file and the folder name its entries live under.
struct PthArchive {
    path: PathBuf,
    zip: zip::ZipArchive<BufReader<File>>,
    /// `<archive>/`: the folder name varies with the file name it was saved as.
    prefix: String,
}

/// Where a tensor's values are: a storage file of the archive, viewed with a strided layout.
struct TensorRecord {
    storage: String,
    element: Element,
    /// Number of elements the pickle says the storage has.
    storage_numel: usize,
    layout: StridedLayout,
}

fn load_pth(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let mut archive = PthArchive::open(path)?;
    let pickle = archive.read_pickle()?;
    let (form, state_dict) =
        find_state_dict(&pickle).ok_or_else(|| CheckpointError::NoStateDict { path: path.to_owned(), found: describe_root(&pickle) })?;
    let records = tensor_records(&pickle, state_dict, form, path)?;
    archive.check_byte_order()?;
    let tensors = archive.read_tensors(records)?;
    let embedded_config = match form {
        CheckpointForm::Lightning => {
            lightning_model_config(&pickle).map_err(|reason| CheckpointError::Config { path: path.to_owned(), reason })?
        }
        _ => None,
    };
    Ok(Checkpoint { path: path.to_owned(), form, tensors, embedded_config })
}

impl PthArchive {
    fn open(path: &Path) -> Result<Self, CheckpointError> {
        let file = File::open(path).map_err(|source| CheckpointError::Io { path: path.to_owned(), source })?;
        let zip = zip::ZipArchive::new(BufReader::new(file))
            .map_err(|e| CheckpointError::Zip { path: path.to_owned(), reason: e.to_string() })?;
        // The shallowest `.../data.pkl` is the saved object's pickle.
        let pickle_name = zip
            .file_names()
            .filter(|name| *name == "data.pkl" || name.ends_with("/data.pkl"))
            .min_by_key(|name| name.matches('/').count())
            .ok_or_else(|| CheckpointError::MissingPickle { path: path.to_owned() })?;
        let prefix = pickle_name.strip_suffix("data.pkl").unwrap_or_default().to_owned();
        Ok(PthArchive { path: path.to_owned(), zip, prefix })
    }

    /// The whole content of an entry, or None when the archive lacks it.
    fn read_entry(&mut self, name: &str) -> Result<Option<Vec<u8>>, CheckpointError> {
        let zip_error = |e: &dyn std::fmt::Display| CheckpointError::Zip { path: self.path.clone(), reason: format!("{name}: {e}") };
        let mut entry = match self.zip.by_name(name) {
            Ok(entry) => entry,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(zip_error(&e)),
        };
        let mut bytes = Vec::new();
        // Reading to the end lets the zip reader verify the entry's CRC.
        entry.read_to_end(&mut bytes).map_err(|e| zip_error(&e))?;
        Ok(Some(bytes))
    }

    fn read_pickle(&mut self) -> Result<Pickle, CheckpointError> {
        let name = format!("{}data.pkl", self.prefix);
        let bytes = self.read_entry(&name)?.ok_or_else(|| CheckpointError::MissingPickle { path: self.path.clone() })?;
        Pickle::parse(&bytes).map_err(|source| CheckpointError::Pickle { path: self.path.clone(), source })
    }

    /// Storages are raw memory dumps in the byte order of the machine that saved them.
    fn check_byte_order(&mut self) -> Result<(), CheckpointError> {
        let name = format!("{}byteorder", self.prefix);
        match self.read_entry(&name)? {
            Some(order) if order.trim_ascii() == b"big" => Err(CheckpointError::BigEndian { path: self.path.clone() }),
            _ => Ok(()),
        }
    }

    /// Reads each storage once (several tensors may view the same one) and
    /// materialises its tensors; storages no tensor of the state_dict uses are never read.
    fn read_tensors(&mut self, records: Vec<(String, TensorRecord)>) -> Result<BTreeMap<String, Tensor>, CheckpointError> {
        let mut by_storage: BTreeMap<String, Vec<(String, TensorRecord)>> = BTreeMap::new();
        for (name, record) in records {
            by_storage.entry(record.storage.clone()).or_default().push((name, record));
        }
        let mut tensors = BTreeMap::new();
        for (storage, views) in by_storage {
            let entry = format!("{}data/{storage}", self.prefix);
            let first_name = views[0].0.clone();
            let bytes = self.read_entry(&entry)?.ok_or_else(|| CheckpointError::MissingStorage {
                path: self.path.clone(),
                name: first_name,
                storage: storage.clone(),
            })?;
            for (name, record) in views {
                let tensor = self.materialise_view(&name, &record, &bytes)?;
                tensors.insert(name, tensor);
            }
        }
        Ok(tensors)
    }

    fn materialise_view(&self, name: &str, record: &TensorRecord, bytes: &[u8]) -> Result<Tensor, CheckpointError> {
        let span = record.layout.span();
        if span > record.storage_numel {
            let reason = format!("the view needs {span} elements but its storage declares {}", record.storage_numel);
            return Err(CheckpointError::BadTensor { path: self.path.clone(), name: name.to_owned(), reason });
        }
        let needed = span as u64 * record.element.size() as u64;
        if (bytes.len() as u64) < needed {
            return Err(CheckpointError::StorageTooShort {
                path: self.path.clone(),
                name: name.to_owned(),
                storage: record.storage.clone(),
                needed,
                available: bytes.len() as u64,
            });
        }
        materialise(bytes, record.element, &record.layout).map_err(|e| CheckpointError::BadTensor {
            path: self.path.clone(),
            name: name.to_owned(),
            reason: e.to_string(),
        })
    }
}

/// Finds the model's state_dict in the saved object, trying the three forms in turn.
fn find_state_dict(pickle: &Pickle) -> Option<(CheckpointForm, NodeId)> {
    let root = pickle.root();
    let holds_tensors =
        |id: NodeId| pickle.items(id).is_some_and(|items| items.iter().any(|&(_, v)| rebuild_tensor_args(pickle, v).is_some()));
    let nested = |key: &str| pickle.lookup(root, key).filter(|&id| holds_tensors(id));
    if let Some(sd) = nested("state_dict") {
        Some((CheckpointForm::Lightning, sd))
    } else if let Some(sd) = nested("model") {
        Some((CheckpointForm::ModelKey, sd))
    } else if holds_tensors(root) {
        Some((CheckpointForm::StateDict, root))
    } else {
        None
    }
}

/// What the saved object is, for the "no state_dict" error.
fn describe_root(pickle: &Pickle) -> String {
    let root = pickle.root();
    match pickle.items(root) {
        Some(items) => {
            let keys: Vec<String> = items.iter().take(20).map(|&(k, _)| describe(pickle, k)).collect();
            format!("the saved dict has keys [{}] and none holds tensors", keys.join(", "))
        }
        None => format!("the saved object is {}", describe(pickle, root)),
    }
}

/// A short human description of a value.
fn describe(pickle: &Pickle, id: NodeId) -> String {
    match pickle.get(id) {
        Value::Str(s) => format!("'{s}'"),
        Value::Int(i) => i.to_string(),
        Value::Global { module, name } => format!("the class {module}.{name}"),
        Value::Object(o) => match pickle.global(o.class) {
            Some((module, name)) => format!("a {module}.{name} object"),
            None => "an object".to_owned(),
        },
        other => format!("a {}", value_kind(other)),
    }
}

fn value_kind(value: &Value) -> &'static str {
    match value {
        Value::None => "None",
        Value::Bool(_) => "bool",
        Value::Int(_) => "int",
        Value::Float(_) => "float",
        Value::Str(_) => "str",
        Value::Bytes(_) => "bytes",
        Value::Tuple(_) => "tuple",
        Value::List(_) => "list",
        Value::Dict(_) => "dict",
        Value::Global { .. } => "class reference",
        Value::Object(_) => "object",
        Value::PersistentId(_) => "persistent id",
    }
}

/// The state_dict's tensors, by their names in the reference's `RDD` module.
/// Entries that are not tensors (e.g. `_extra_state`) hold no weights and are
/// left out. Of a Lightning state_dict only the `model.` attribute is kept.
fn tensor_records(
    pickle: &Pickle,
    state_dict: NodeId,
    form: CheckpointForm,
    path: &Path,
) -> Result<Vec<(String, TensorRecord)>, CheckpointError> {
    let items = pickle.items(state_dict).unwrap_or_default();
    let strip_prefix = form == CheckpointForm::Lightning
        && items.iter().any(|&(k, _)| pickle.as_str(k).is_some_and(|k| k.starts_with(LIGHTNING_MODEL_PREFIX)));
    let mut records = Vec::new();
    for (index, &(key, value)) in items.iter().enumerate() {
        let Some(args) = rebuild_tensor_args(pickle, value) else {
            continue;
        };
        let Some(name) = pickle.as_str(key) else {
            let reason = "the state_dict key is not a string".to_owned();
            return Err(CheckpointError::BadTensor { path: path.to_owned(), name: format!("#{index}"), reason });
        };
        let name = match (strip_prefix, name.strip_prefix(LIGHTNING_MODEL_PREFIX)) {
            (true, Some(stripped)) => stripped,
            (true, None) => continue,
            (false, _) => name,
        };
        let record = tensor_record(pickle, args, path, name)?;
        records.push((name.to_owned(), record));
    }
    Ok(records)
}

/// The argument tuple of `torch._utils._rebuild_tensor_v2` if `id` is a tensor,
/// looking through the wrappers torch uses for Parameters and tensor subclasses.
fn rebuild_tensor_args(pickle: &Pickle, id: NodeId) -> Option<NodeId> {
    let (module, name, object) = pickle.call(id)?;
    let args = pickle.sequence(object.args)?;
    match (module, name) {
        ("torch._utils", "_rebuild_tensor_v2") => Some(object.args),
        // _rebuild_parameter(data, requires_grad, backward_hooks[, state])
        ("torch._utils", "_rebuild_parameter") | ("torch._utils", "_rebuild_parameter_with_state") => {
            rebuild_tensor_args(pickle, *args.first()?)
        }
        // _rebuild_from_type_v2(func, type, args, state)
        ("torch._tensor", "_rebuild_from_type_v2") => {
            let is_v2 = pickle.global(*args.first()?) == Some(("torch._utils", "_rebuild_tensor_v2"));
            is_v2.then_some(*args.get(2)?)
        }
        _ => None,
    }
}

/// Reads `_rebuild_tensor_v2(storage, storage_offset, size, stride, ...)` where
/// storage is the persistent id `('storage', torch.<Type>Storage, key, location, numel)`.
fn tensor_record(pickle: &Pickle, args: NodeId, path: &Path, name: &str) -> Result<TensorRecord, CheckpointError> {
    let bad = |reason: &str| CheckpointError::BadTensor { path: path.to_owned(), name: name.to_owned(), reason: reason.to_owned() };
    let args = pickle.sequence(args).ok_or_else(|| bad("tensor arguments are not a tuple"))?;
    let [storage, offset, sizes, strides, ..] = args else {
        return Err(bad("_rebuild_tensor_v2 has fewer than 4 arguments"));
    };
    let Value::PersistentId(pid) = pickle.get(*storage) else {
        return Err(bad("the tensor's storage is not a persistent id"));
    };
    let pid = pickle.sequence(*pid).ok_or_else(|| bad("the storage record is not a tuple"))?;
    let [tag, class, key, _location, numel, ..] = pid else {
        return Err(bad("the storage record has fewer than 5 fields"));
    };
    if pickle.as_str(*tag) != Some("storage") {
        return Err(bad("the persistent id is not a storage record"));
    }
    let (_, class) = pickle.global(*class).ok_or_else(|| bad("the storage type is not a class"))?;
    let element = Element::from_storage_class(class).ok_or_else(|| CheckpointError::UnsupportedDtype {
        path: path.to_owned(),
        name: name.to_owned(),
        dtype: class.to_owned(),
    })?;
    let storage = pickle.as_str(*key).ok_or_else(|| bad("the storage key is not a string"))?.to_owned();
    let count = |id: NodeId, what: &str| {
        pickle.as_int(id).and_then(|v| usize::try_from(v).ok()).ok_or_else(|| bad(&format!("{what} is not a non-negative integer")))
    };
    let dims = |id: NodeId, what: &str| -> Result<Vec<usize>, CheckpointError> {
        let values = pickle.sequence(id).ok_or_else(|| bad(&format!("{what} is not a tuple")))?;
        values.iter().map(|&v| count(v, what)).collect()
    };
    let layout = StridedLayout::new(count(*offset, "storage offset")?, dims(*sizes, "size")?, dims(*strides, "stride")?)
        .map_err(|reason| bad(&reason))?;
    Ok(TensorRecord { storage, element, storage_numel: count(*numel, "storage size")?, layout })
}

/// `hyper_parameters.model_config` of a Lightning checkpoint, as plain JSON.
fn lightning_model_config(pickle: &Pickle) -> Result<Option<serde_json::Value>, String> {
    let config = pickle.lookup(pickle.root(), "hyper_parameters").and_then(|hp| pickle.lookup(hp, "model_config"));
    config.map(|id| to_json(pickle, id, "model_config", 0)).transpose()
}

/// Converts plain Python data (dict, list, tuple, str, int, float, bool, None) to JSON.
fn to_json(pickle: &Pickle, id: NodeId, at: &str, depth: usize) -> Result<serde_json::Value, String> {
    use serde_json::Value as Json;
    if depth > MAX_CONFIG_DEPTH {
        return Err(format!("`{at}` is nested too deeply (a reference cycle?)"));
    }
    let value = match pickle.get(id) {
        Value::None => Json::Null,
        Value::Bool(b) => Json::Bool(*b),
        Value::Int(i) => Json::from(*i),
        Value::Float(f) => {
            serde_json::Number::from_f64(*f).map(Json::Number).ok_or_else(|| format!("`{at}` is {f}, which JSON cannot hold"))?
        }
        Value::Str(s) => Json::String(s.clone()),
        Value::Tuple(elements) | Value::List(elements) => {
            let converted = elements.iter().enumerate().map(|(i, &e)| to_json(pickle, e, &format!("{at}[{i}]"), depth + 1));
            Json::Array(converted.collect::<Result<_, _>>()?)
        }
        _ => {
            let items = pickle.items(id).ok_or_else(|| format!("`{at}` is {}, not plain data", describe(pickle, id)))?;
            let mut object = serde_json::Map::new();
            for &(k, v) in items {
                let key = match pickle.get(k) {
                    Value::Str(s) => s.clone(),
                    Value::Int(i) => i.to_string(),
                    _ => return Err(format!("`{at}` has a key that is {}", describe(pickle, k))),
                };
                let converted = to_json(pickle, v, &format!("{at}.{key}"), depth + 1)?;
                object.insert(key, converted);
            }
            Json::Object(object)
        }
    };
    Ok(value)
}

// ---------------------------------------------------------------------------
// Tensor values: element types and strided views (shared by both formats)
// ---------------------------------------------------------------------------

/// The element type of stored values, as torch's storage classes and safetensors name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Element {
    F32,
    F16,
    BF16,
    F64,
    I64,
    I32,
    I16,
    I8,
    U32,
    U8,
    Bool,
}

impl Element {
    fn from_storage_class(class: &str) -> Option<Self> {
        Some(match class {
            "FloatStorage" => Element::F32,
            "HalfStorage" => Element::F16,
            "BFloat16Storage" => Element::BF16,
            "DoubleStorage" => Element::F64,
            "LongStorage" => Element::I64,
            "IntStorage" => Element::I32,
            "ShortStorage" => Element::I16,
            "CharStorage" => Element::I8,
            "ByteStorage" => Element::U8,
            "BoolStorage" => Element::Bool,
            _ => return None,
        })
    }

    fn from_safetensors(dtype: Dtype) -> Option<Self> {
        Some(match dtype {
            Dtype::F32 => Element::F32,
            Dtype::F16 => Element::F16,
            Dtype::BF16 => Element::BF16,
            Dtype::F64 => Element::F64,
            Dtype::I64 => Element::I64,
            Dtype::I32 => Element::I32,
            Dtype::I16 => Element::I16,
            Dtype::I8 => Element::I8,
            Dtype::U32 => Element::U32,
            Dtype::U8 => Element::U8,
            Dtype::BOOL => Element::Bool,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Element::F64 | Element::I64 => 8,
            Element::F32 | Element::I32 | Element::U32 => 4,
            Element::F16 | Element::BF16 | Element::I16 => 2,
            Element::I8 | Element::U8 | Element::Bool => 1,
        }
    }
}

/// A view into a storage: element `[i0, i1, ...]` is at `offset + Σ ik * strides[k]`.
#[derive(Debug, Clone, PartialEq)]
struct StridedLayout {
    offset: usize,
    sizes: Vec<usize>,
    strides: Vec<usize>,
    numel: usize,
    /// Storage elements the view reaches: one past its farthest element.
    span: usize,
}

impl StridedLayout {
    /// Validates the view; the arithmetic is checked since the numbers come from the file.
    fn new(offset: usize, sizes: Vec<usize>, strides: Vec<usize>) -> Result<Self, String> {
        if sizes.len() != strides.len() {
            return Err(format!("{} sizes but {} strides", sizes.len(), strides.len()));
        }
        let overflow = || format!("size {sizes:?} with strides {strides:?} overflows");
        let numel = sizes.iter().try_fold(1usize, |n, &s| n.checked_mul(s)).ok_or_else(overflow)?;
        let span = if numel == 0 {
            0
        } else {
            let last = sizes
                .iter()
                .zip(&strides)
                .try_fold(offset, |acc, (&size, &stride)| (size - 1).checked_mul(stride).and_then(|d| acc.checked_add(d)));
            last.and_then(|l| l.checked_add(1)).ok_or_else(overflow)?
        };
        Ok(StridedLayout { offset, sizes, strides, numel, span })
    }

    fn contiguous(sizes: Vec<usize>) -> Result<Self, String> {
        let mut strides = vec![1; sizes.len()];
        for k in (0..sizes.len().saturating_sub(1)).rev() {
            strides[k] = strides[k + 1] * sizes[k + 1].max(1);
        }
        Self::new(0, sizes, strides)
    }

    fn span(&self) -> usize {
        self.span
    }

    /// Row-major without gaps (dimensions of size 1 may have any stride).
    fn is_row_major(&self) -> bool {
        let mut expected = 1;
        for (&size, &stride) in self.sizes.iter().zip(&self.strides).rev() {
            if size != 1 && stride != expected {
                return false;
            }
            expected *= size;
        }
        true
    }

    /// Storage indices of the elements in row-major order of the view.
    fn indices(&self) -> impl Iterator<Item = usize> + '_ {
        let mut counter = vec![0usize; self.sizes.len()];
        let mut next = self.offset;
        (0..self.numel).map(move |_| {
            let current = next;
            // Odometer: bump the last dimension, carry into the earlier ones.
            for d in (0..counter.len()).rev() {
                counter[d] += 1;
                next += self.strides[d];
                if counter[d] < self.sizes[d] {
                    break;
                }
                next -= self.strides[d] * self.sizes[d];
                counter[d] = 0;
            }
            current
        })
    }
}

/// Decodes the elements of a view, in row-major order. `bytes` must hold `layout.span()` elements.
fn gather<T>(bytes: &[u8], size: usize, layout: &StridedLayout, decode: impl Fn(&[u8]) -> T) -> Vec<T> {
    if layout.is_row_major() {
        let start = layout.offset * size;
        return bytes[start..start + layout.numel * size].chunks_exact(size).map(decode).collect();
    }
    layout.indices().map(|i| decode(&bytes[i * size..(i + 1) * size])).collect()
}

/// A contiguous CPU tensor from stored little-endian values: floats as f32, integers as i64.
fn materialise(bytes: &[u8], element: Element, layout: &StridedLayout) -> candle_core::Result<Tensor> {
    let size = element.size();
    let floats = |decode: fn(&[u8]) -> f32| gather(bytes, size, layout, decode);
    let ints = |decode: fn(&[u8]) -> i64| gather(bytes, size, layout, decode);
    let shape = layout.sizes.clone();
    let cpu = &Device::Cpu;
    match element {
        Element::F32 => Tensor::from_vec(floats(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])), shape, cpu),
        Element::F16 => Tensor::from_vec(floats(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()), shape, cpu),
        Element::BF16 => Tensor::from_vec(floats(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()), shape, cpu),
        Element::F64 => {
            Tensor::from_vec(floats(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32), shape, cpu)
        }
        Element::I64 => Tensor::from_vec(ints(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])), shape, cpu),
        Element::I32 => Tensor::from_vec(ints(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]).into()), shape, cpu),
        Element::U32 => Tensor::from_vec(ints(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]).into()), shape, cpu),
        Element::I16 => Tensor::from_vec(ints(|b| i16::from_le_bytes([b[0], b[1]]).into()), shape, cpu),
        Element::I8 => Tensor::from_vec(ints(|b| i8::from_le_bytes([b[0]]).into()), shape, cpu),
        Element::U8 | Element::Bool => Tensor::from_vec(ints(|b| b[0].into()), shape, cpu),
    }
}

// ---------------------------------------------------------------------------
// safetensors
// ---------------------------------------------------------------------------

/// Reads the file through a memory map: reading a full-size model (135 MB)
/// into a buffer first took ~0.1 s of copying and page faults on one thread.
fn load_safetensors(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let io_error = |source| CheckpointError::Io { path: path.to_owned(), source };
    let file = File::open(path).map_err(io_error)?;
    // SAFETY: the map is read only while decoding, into tensors of our own;
    // as with any memory map, another process truncating the file meanwhile
    // would fault, which a checkpoint being loaded does not expect.
    let bytes = unsafe { memmap2::MmapOptions::new().populate().map(&file) }.map_err(io_error)?;
    Checkpoint::from_safetensors_bytes(&bytes, path)
}

impl Checkpoint {
    /// Reads safetensors bytes held in memory (the built-in model); `path`
    /// names them in messages.
    pub fn from_safetensors_bytes(bytes: &[u8], path: &Path) -> Result<Checkpoint, CheckpointError> {
        let invalid = |e: safetensors::SafeTensorError| CheckpointError::Safetensors { path: path.to_owned(), reason: e.to_string() };
        let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(invalid)?;
        let file = SafeTensors::deserialize(bytes).map_err(invalid)?;
        // Decoded in parallel: a full-size model is ~100 MB of values, and
        // this ran alone on the main thread before any of the network's work.
        let views: Vec<_> = file.iter().collect();
        let tensors = views
            .into_par_iter()
            .map(|(name, view)| {
                let element = Element::from_safetensors(view.dtype()).ok_or_else(|| CheckpointError::UnsupportedDtype {
                    path: path.to_owned(),
                    name: name.to_owned(),
                    dtype: format!("{:?}", view.dtype()),
                })?;
                let bad = |reason: String| CheckpointError::BadTensor { path: path.to_owned(), name: name.to_owned(), reason };
                let layout = StridedLayout::contiguous(view.shape().to_vec()).map_err(bad)?;
                let tensor = materialise(view.data(), element, &layout).map_err(|e| bad(e.to_string()))?;
                Ok((name.to_owned(), tensor))
            })
            .collect::<Result<BTreeMap<_, _>, CheckpointError>>()?;
        let embedded_config = match metadata.metadata().as_ref().and_then(|m| m.get(CONFIG_METADATA_KEY)) {
            Some(json) => Some(serde_json::from_str(json).map_err(|e| CheckpointError::Config {
                path: path.to_owned(),
                reason: format!("metadata `{CONFIG_METADATA_KEY}` is not JSON: {e}"),
            })?),
            None => None,
        };
        Ok(Checkpoint { path: path.to_owned(), form: CheckpointForm::Safetensors, tensors, embedded_config })
    }
}

/// A tensor's bytes as safetensors stores them.
struct StoredTensor {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &StoredTensor {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// The values of `tensor` in row-major order, each converted to little-endian bytes.
fn encode<T: candle_core::WithDType, const N: usize>(tensor: &Tensor, to_bytes: fn(T) -> [u8; N]) -> candle_core::Result<Vec<u8>> {
    Ok(tensor.flatten_all()?.to_vec1::<T>()?.into_iter().flat_map(to_bytes).collect())
}

fn stored_tensor(tensor: &Tensor) -> Result<StoredTensor, String> {
    use candle_core::DType;
    let (dtype, data) = match tensor.dtype() {
        DType::F32 => (Dtype::F32, encode(tensor, f32::to_le_bytes)),
        DType::F16 => (Dtype::F16, encode(tensor, half::f16::to_le_bytes)),
        DType::BF16 => (Dtype::BF16, encode(tensor, half::bf16::to_le_bytes)),
        DType::F64 => (Dtype::F64, encode(tensor, f64::to_le_bytes)),
        DType::I64 => (Dtype::I64, encode(tensor, i64::to_le_bytes)),
        DType::U32 => (Dtype::U32, encode(tensor, u32::to_le_bytes)),
        DType::U8 => (Dtype::U8, encode(tensor, u8::to_le_bytes)),
        other => return Err(format!("dtype {other:?} is not supported")),
    };
    let data = data.map_err(|e| e.to_string())?;
    Ok(StoredTensor { dtype, shape: tensor.dims().to_vec(), data })
}

/// Writes `tensors` as a safetensors file (e.g. random full-size weights, a trained model).
/// `metadata` may carry the model config as JSON under [`CONFIG_METADATA_KEY`];
/// [`Checkpoint::load`] returns it as `embedded_config`.
pub fn save_safetensors(
    tensors: &BTreeMap<String, Tensor>,
    metadata: Option<HashMap<String, String>>,
    path: &Path,
) -> Result<(), CheckpointError> {
    let write_error = |reason: String| CheckpointError::Write { path: path.to_owned(), reason };
    let stored = tensors
        .iter()
        .map(|(name, t)| stored_tensor(t).map(|s| (name.as_str(), s)).map_err(|e| write_error(format!("tensor `{name}`: {e}"))))
        .collect::<Result<Vec<_>, _>>()?;
    let views = stored.iter().map(|(name, s)| (*name, s));
    safetensors::tensor::serialize_to_file(views, metadata, path).map_err(|e| write_error(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::super::pickle::assemble::Stream;
    use super::*;
    use std::io::Write;

    #[test]
    fn strided_indices_follow_the_view() {
        // A transposed 2x3 matrix stored row-major as [0 1 2; 3 4 5], starting at element 2.
        let layout = StridedLayout::new(2, vec![3, 2], vec![1, 3]).unwrap();
        assert!(!layout.is_row_major());
        assert_eq!(layout.span(), 2 + 2 + 3 + 1);
        assert_eq!(layout.indices().collect::<Vec<_>>(), vec![2, 5, 3, 6, 4, 7]);
        // A broadcast (stride 0) dimension repeats elements.
        let layout = StridedLayout::new(1, vec![2, 2], vec![0, 1]).unwrap();
        assert_eq!(layout.indices().collect::<Vec<_>>(), vec![1, 2, 1, 2]);
        assert!(StridedLayout::new(0, vec![usize::MAX, 3], vec![1, 1]).is_err());
        assert!(StridedLayout::new(0, vec![2], vec![1, 1]).is_err());
    }

    /// One `_rebuild_tensor_v2` call as torch.save pickles it, for [`pth_file`].
    struct View<'a> {
        name: &'a str,
        storage_class: &'a str,
        storage: &'a str,
        storage_numel: i32,
        offset: i32,
        sizes: &'a [i32],
        strides: &'a [i32],
    }

    /// Appends an OrderedDict state_dict of the given views, keys prefixed with `prefix`.
    fn state_dict(s: &mut Stream, views: &[View], prefix: &str) {
        s.global("collections", "OrderedDict").op(b')').op(b'R').op(b'(');
        for v in views {
            s.str(&format!("{prefix}{}", v.name)).global("torch._utils", "_rebuild_tensor_v2").op(b'(');
            s.op(b'(').str("storage").global("torch", v.storage_class).str(v.storage).str("cpu").int(v.storage_numel);
            s.op(b't').op(b'Q').int(v.offset).int_tuple(v.sizes).int_tuple(v.strides).op(0x89);
            s.global("collections", "OrderedDict").op(b')').op(b'R').op(b't').op(b'R');
        }
        s.op(b'u');
    }

    /// A `.pth` zip with a bare state_dict of the given views and storages.
    fn pth_file(dir: &Path, views: &[View], storages: &[(&str, Vec<u8>)]) -> PathBuf {
        let mut s = Stream::new();
        state_dict(&mut s, views, "");
        pth_zip(dir, &s.stop(), storages)
    }

    /// A `.pth` zip around a pickle and its storages.
    fn pth_zip(dir: &Path, pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> PathBuf {
        let path = dir.join("hand_made.pth");
        let mut zip = zip::ZipWriter::new(File::create(&path).unwrap());
        let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zip.start_file("archive/data.pkl", options).unwrap();
        zip.write_all(pickle).unwrap();
        for (key, bytes) in storages {
            zip.start_file(format!("archive/data/{key}"), options).unwrap();
            zip.write_all(bytes).unwrap();
        }
        zip.finish().unwrap();
        path
    }

    fn le_f32(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn pth_views_with_offsets_strides_and_dtypes() {
        let dir = tempfile::tempdir().unwrap();
        let storage: Vec<f32> = (0..8).map(|i| i as f32).collect();
        let halves: Vec<u8> = [1.5f32, -2.0].iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect();
        let bf: Vec<u8> = [0.25f32, 3.0].iter().flat_map(|&v| half::bf16::from_f32(v).to_le_bytes()).collect();
        let doubles: Vec<u8> = [0.125f64].iter().flat_map(|v| v.to_le_bytes()).collect();
        let longs: Vec<u8> = [7i64, -3].iter().flat_map(|v| v.to_le_bytes()).collect();
        let views = [
            // The transpose of [[2 3 4] [5 6 7]] (storage from element 2), shared storage "0".
            View { name: "t", storage_class: "FloatStorage", storage: "0", storage_numel: 8, offset: 2, sizes: &[3, 2], strides: &[1, 3] },
            View { name: "tail", storage_class: "FloatStorage", storage: "0", storage_numel: 8, offset: 6, sizes: &[2], strides: &[1] },
            View { name: "h", storage_class: "HalfStorage", storage: "1", storage_numel: 2, offset: 0, sizes: &[2], strides: &[1] },
            View { name: "b", storage_class: "BFloat16Storage", storage: "2", storage_numel: 2, offset: 0, sizes: &[2], strides: &[1] },
            View { name: "d", storage_class: "DoubleStorage", storage: "3", storage_numel: 1, offset: 0, sizes: &[], strides: &[] },
            View { name: "n", storage_class: "LongStorage", storage: "4", storage_numel: 2, offset: 1, sizes: &[1], strides: &[1] },
        ];
        let storages = [("0", le_f32(&storage)), ("1", halves), ("2", bf), ("3", doubles), ("4", longs)];
        let path = pth_file(dir.path(), &views, &storages);
        let ckpt = Checkpoint::load(&path).unwrap();
        assert_eq!(ckpt.form, CheckpointForm::StateDict);
        assert!(ckpt.embedded_config.is_none());
        let t = &ckpt.tensors["t"];
        assert_eq!(t.dims(), &[3, 2]);
        assert_eq!(t.to_vec2::<f32>().unwrap(), vec![vec![2., 5.], vec![3., 6.], vec![4., 7.]]);
        assert_eq!(ckpt.tensors["tail"].to_vec1::<f32>().unwrap(), vec![6., 7.]);
        assert_eq!(ckpt.tensors["h"].to_vec1::<f32>().unwrap(), vec![1.5, -2.0]);
        assert_eq!(ckpt.tensors["b"].to_vec1::<f32>().unwrap(), vec![0.25, 3.0]);
        assert_eq!(ckpt.tensors["d"].to_scalar::<f32>().unwrap(), 0.125);
        assert_eq!(ckpt.tensors["n"].to_vec1::<i64>().unwrap(), vec![-3]);
    }

    #[test]
    fn pth_storage_too_short_or_missing_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let view = View { name: "w", storage_class: "FloatStorage", storage: "0", storage_numel: 4, offset: 0, sizes: &[4], strides: &[1] };
        let path = pth_file(dir.path(), &[view], &[("0", le_f32(&[1., 2., 3.]))]);
        let err = Checkpoint::load(&path).unwrap_err();
        assert!(matches!(err, CheckpointError::StorageTooShort { needed: 16, available: 12, .. }), "{err}");
        let view = View { name: "w", storage_class: "FloatStorage", storage: "0", storage_numel: 2, offset: 0, sizes: &[4], strides: &[1] };
        let path = pth_file(dir.path(), &[view], &[("0", le_f32(&[1., 2., 3., 4.]))]);
        assert!(matches!(Checkpoint::load(&path).unwrap_err(), CheckpointError::BadTensor { .. }));
        let view = View { name: "w", storage_class: "FloatStorage", storage: "9", storage_numel: 1, offset: 0, sizes: &[1], strides: &[1] };
        let path = pth_file(dir.path(), &[view], &[]);
        assert!(matches!(Checkpoint::load(&path).unwrap_err(), CheckpointError::MissingStorage { .. }));
        let view =
            View { name: "w", storage_class: "ComplexFloatStorage", storage: "0", storage_numel: 1, offset: 0, sizes: &[1], strides: &[1] };
        let path = pth_file(dir.path(), &[view], &[("0", le_f32(&[1., 2.]))]);
        assert!(matches!(Checkpoint::load(&path).unwrap_err(), CheckpointError::UnsupportedDtype { .. }));
    }

    fn scalar_view<'a>(name: &'a str, storage: &'a str) -> View<'a> {
        View { name, storage_class: "FloatStorage", storage, storage_numel: 1, offset: 0, sizes: &[], strides: &[] }
    }

    #[test]
    fn model_key_form_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Stream::new();
        s.op(b'}').op(b'(').str("epoch").int(3).str("model");
        state_dict(&mut s, &[scalar_view("w", "0")], "");
        let path = pth_zip(dir.path(), &s.op(b'u').stop(), &[("0", le_f32(&[4.0]))]);
        let ckpt = Checkpoint::load(&path).unwrap();
        assert_eq!(ckpt.form, CheckpointForm::ModelKey);
        assert_eq!(ckpt.tensors["w"].to_scalar::<f32>().unwrap(), 4.0);
    }

    #[test]
    fn lightning_form_keeps_only_the_model_and_reads_its_config() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Stream::new();
        s.op(b'}').op(b'(').str("state_dict");
        // Another attribute of the LightningModule ("teacher.") is not the model.
        state_dict(&mut s, &[scalar_view("model.w", "0"), scalar_view("teacher.t", "1")], "");
        s.str("hyper_parameters").global("lightning.fabric.utilities.data", "AttributeDict").op(b')').op(0x81);
        s.op(b'(').str("model_config").op(b'}').op(b'(').str("list").op(b'(').int(1).float(2.5).op(0x88).op(b'N').str("x");
        s.op(b'l').str("nested").op(b'}').str("k").int(-7).op(b's').op(b'u').op(b'u');
        s.str("optimizer_states").global("torch.optim", "Adam").op(b')').op(b'R').op(b'u');
        // Storage "1" (the teacher's) is absent: it must not be read.
        let path = pth_zip(dir.path(), &s.stop(), &[("0", le_f32(&[4.0]))]);
        let ckpt = Checkpoint::load(&path).unwrap();
        assert_eq!(ckpt.form, CheckpointForm::Lightning);
        assert_eq!(ckpt.tensors.keys().collect::<Vec<_>>(), vec!["w"]);
        let expected = serde_json::json!({"list": [1, 2.5, true, null, "x"], "nested": {"k": -7}});
        assert_eq!(ckpt.embedded_config, Some(expected));
    }
}
