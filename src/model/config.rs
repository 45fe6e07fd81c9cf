//! The RDD model configuration, resolved as the reference's `build()` does:
//! `--model-config FILE.yaml` (yacs, upper-case keys under `RDD:`) >
//! `hyper_parameters.model_config` embedded in the checkpoint > defaults.
//!
//! Sizes that a tensor can tell (backbone family and widths, d_model, ffn
//! width, levels, detector widths) are read from the checkpoint's shapes by
//! [`crate::model::architecture`]; a value that a config states explicitly
//! must agree with the shapes, a default never overrides them.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{Error, Result};

/// Where the configuration came from (printed by `model-info`).
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigSource {
    YamlFile(PathBuf),
    Embedded,
    Defaults,
}

impl std::fmt::Display for ConfigSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigSource::YamlFile(p) => write!(f, "yaml file {}", p.display()),
            ConfigSource::Embedded => write!(f, "embedded in the checkpoint (hyper_parameters.model_config)"),
            ConfigSource::Defaults => write!(f, "reference defaults"),
        }
    }
}

/// Feed-forward activation of the encoder layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Relu,
    Gelu,
}

/// `RDD.DESCRIPTOR` of the reference config.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct DescriptorConfig {
    pub backbone: String,
    pub d_model: usize,
    pub num_encoder_layers: usize,
    pub nheads: usize,
    pub activation: Activation,
    pub dim_feedforward: usize,
    pub num_feature_levels: usize,
    pub enc_n_points: usize,
    pub use_deformable_transformer: bool,
}

/// Keypoint branch type (`RDD.DETECTOR.TYPE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorType {
    Legacy,
    SharedDescriptor,
}

/// `RDD.DETECTOR` of the reference config.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct DetectorConfig {
    #[serde(rename = "type")]
    pub kind: DetectorType,
    pub block_dims: Vec<usize>,
    pub input_dim: usize,
    pub upsample_dims: Vec<usize>,
}

/// `RDD` of the reference config.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct RddConfig {
    pub top_k: usize,
    pub detection_thr: f64,
    pub descriptor: DescriptorConfig,
    pub detector: DetectorConfig,
}

/// A resolved configuration plus which of its keys a source stated
/// explicitly (dotted lower-case paths such as `descriptor.d_model`).
#[derive(Debug, Clone)]
pub struct ResolvedConfig {
    pub config: RddConfig,
    pub source: ConfigSource,
    explicit: Vec<String>,
}

impl ResolvedConfig {
    /// Whether `path` (e.g. `descriptor.d_model`) was given by the source.
    pub fn is_explicit(&self, path: &str) -> bool {
        self.explicit.iter().any(|k| k == path)
    }
}

/// The reference defaults (`src/config/default.py`).
fn defaults() -> Value {
    serde_json::json!({
        "top_k": 4096,
        "detection_thr": 0.1,
        "train_detector": false,
        "descriptor": {
            "backbone": "convnext_tiny",
            "use_22k": true,
            "d_model": 256,
            "num_encoder_layers": 4,
            "nheads": 8,
            "dropout": 0.1,
            "activation": "gelu",
            "dim_feedforward": 1024,
            "num_feature_levels": 5,
            "enc_n_points": 8,
            "use_deformable_transformer": true,
            "pretrain_backbone": true
        },
        "detector": {
            "type": "legacy",
            "block_dims": [8, 16, 32, 64],
            "input_dim": 256,
            "upsample_dims": [128, 64],
            "joint_training": false
        }
    })
}

/// Resolve the configuration in the reference's order of precedence.
pub fn resolve(yaml: Option<&Path>, embedded: Option<&Value>) -> Result<ResolvedConfig> {
    let (overrides, source) = match (yaml, embedded) {
        (Some(path), _) => (read_yacs_yaml(path)?, ConfigSource::YamlFile(path.to_path_buf())),
        (None, Some(value)) => (unwrap_rdd(lower_keys(value)), ConfigSource::Embedded),
        (None, None) => (Value::Object(Map::new()), ConfigSource::Defaults),
    };
    let mut merged = defaults();
    let mut explicit = Vec::new();
    merge(&mut merged, &overrides, "", &mut explicit)?;
    let config: RddConfig = serde_json::from_value(merged).map_err(|e| Error::Config(format!("{source}: {e}")))?;
    Ok(ResolvedConfig { config, source, explicit })
}

/// A yacs YAML file: upper-case keys, the model under `RDD:`.
fn read_yacs_yaml(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
    let yaml: serde_yaml::Value = serde_yaml::from_str(&text).map_err(|e| Error::Config(format!("{}: not YAML: {e}", path.display())))?;
    let json = serde_json::to_value(yaml).map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
    let lowered = lower_keys(&json);
    match lowered.get("rdd") {
        Some(rdd) => Ok(rdd.clone()),
        None => Err(Error::Config(format!("{}: no `RDD:` section", path.display()))),
    }
}

/// The reference lower-cases every key (`lower_config`).
fn lower_keys(value: &Value) -> Value {
    match value {
        Value::Object(map) => Value::Object(map.iter().map(|(k, v)| (k.to_lowercase(), lower_keys(v))).collect()),
        other => other.clone(),
    }
}

/// An embedded config may be wrapped as `{'rdd': {...}}`.
fn unwrap_rdd(value: Value) -> Value {
    match value.get("rdd") {
        Some(inner) if value.get("descriptor").is_none() => inner.clone(),
        _ => value,
    }
}

/// yacs `merge_from_file` semantics: every key must exist in the defaults.
fn merge(base: &mut Value, over: &Value, prefix: &str, explicit: &mut Vec<String>) -> Result<()> {
    let Value::Object(over) = over else {
        return Err(Error::Config(format!("`{prefix}` must be a mapping")));
    };
    for (key, value) in over {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        let slot = base.get_mut(key.as_str()).ok_or_else(|| Error::Config(format!("unknown key `{path}`")))?;
        if slot.is_object() {
            merge(slot, value, &path, explicit)?;
        } else {
            *slot = value.clone();
            explicit.push(path);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_reference_defaults() {
        let r = resolve(None, None).unwrap();
        assert_eq!(r.config.top_k, 4096);
        assert_eq!(r.config.descriptor.d_model, 256);
        assert_eq!(r.config.descriptor.enc_n_points, 8);
        assert_eq!(r.config.detector.kind, DetectorType::Legacy);
        assert!(!r.is_explicit("descriptor.d_model"));
    }

    #[test]
    fn embedded_config_overrides_defaults_and_is_explicit() {
        let emb = serde_json::json!({"descriptor": {"enc_n_points": 4, "activation": "relu"}, "top_k": 512});
        let r = resolve(None, Some(&emb)).unwrap();
        assert_eq!(r.config.descriptor.enc_n_points, 4);
        assert_eq!(r.config.descriptor.activation, Activation::Relu);
        assert!(r.is_explicit("descriptor.enc_n_points"));
        assert!(r.is_explicit("top_k"));
        assert_eq!(r.source, ConfigSource::Embedded);
    }

    #[test]
    fn unknown_keys_are_rejected_as_yacs_does() {
        let emb = serde_json::json!({"descriptor": {"no_such_key": 1}});
        let err = resolve(None, Some(&emb)).unwrap_err().to_string();
        assert!(err.contains("descriptor.no_such_key"), "{err}");
    }
}
