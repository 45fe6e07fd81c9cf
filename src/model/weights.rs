//! Tensor sources for building the network through candle's `VarBuilder`.
//!
//! [`TrackedWeights`] serves a loaded state_dict strictly, as the reference's
//! `load_state_dict(strict=True)`: a requested tensor that is missing or has
//! another shape is an error naming it, and [`TrackedWeights::unused`] lists
//! the tensors no module asked for. [`RandomWeights`] makes seeded random
//! tensors of whatever shapes the modules ask for (full-size tests, benches).
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::random::standard_normal;

/// Buffers the reference keeps in a state_dict but never computes with.
pub(crate) fn is_bookkeeping(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
}

/// A state_dict served strictly, remembering which tensors were used.
#[derive(Clone)]
pub struct TrackedWeights {
    tensors: Arc<BTreeMap<String, Tensor>>,
    used: Arc<Mutex<BTreeSet<String>>>,
}

impl TrackedWeights {
    pub fn new(tensors: BTreeMap<String, Tensor>) -> Self {
        Self { tensors: Arc::new(tensors), used: Arc::default() }
    }

    /// A `VarBuilder` over these tensors (f32, `device`).
    pub fn var_builder(&self, device: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), DType::F32, device.clone())
    }

    /// Tensors of the state_dict that no module used, bookkeeping excepted.
    pub fn unused(&self) -> Vec<String> {
        let used = self.used.lock().expect("weights lock");
        self.tensors.keys().filter(|k| !used.contains(*k) && !is_bookkeeping(k)).cloned().collect()
    }

    pub fn tensors(&self) -> &BTreeMap<String, Tensor> {
        &self.tensors
    }
}

impl SimpleBackend for TrackedWeights {
    fn get(&self, s: Shape, name: &str, _: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let t = self.get_unchecked(name, dtype, dev)?;
        if t.shape() != &s {
            candle_core::bail!("tensor `{name}`: checkpoint has shape {:?}, the model needs {:?}", t.dims(), s.dims());
        }
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let t = self.tensors.get(name).ok_or_else(|| candle_core::Error::Msg(format!("tensor `{name}`: missing from the checkpoint")))?;
        self.used.lock().expect("weights lock").insert(name.to_string());
        t.to_dtype(dtype)?.to_device(dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

/// A tensor of seeded normal values (over ChaCha8), so that
/// tests and benches see the same inputs on every run and every machine.
pub fn seeded_normal(mean: f32, std: f32, shape: impl Into<Shape>, seed: u64) -> candle_core::Result<Tensor> {
    let shape = shape.into();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values = (0..shape.elem_count()).map(|_| mean + std * standard_normal(&mut rng) as f32).collect();
    Tensor::from_vec(values, shape, &Device::Cpu)
}

/// Seeded random tensors, recorded so that they can be saved as a checkpoint.
///
/// Values are chosen so that no layer is trivial and activations stay in a
/// sane range: weights ~ U(-1, 1)/sqrt(fan_in), norm scales around 1,
/// running variances positive.
#[derive(Clone)]
pub struct RandomWeights {
    rng: Arc<Mutex<ChaCha8Rng>>,
    made: Arc<Mutex<BTreeMap<String, Tensor>>>,
}

impl RandomWeights {
    pub fn new(seed: u64) -> Self {
        Self { rng: Arc::new(Mutex::new(ChaCha8Rng::seed_from_u64(seed))), made: Arc::default() }
    }

    pub fn var_builder(&self, device: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), DType::F32, device.clone())
    }

    /// Every tensor made so far, by name (a state_dict).
    pub fn tensors(&self) -> BTreeMap<String, Tensor> {
        self.made.lock().expect("weights lock").clone()
    }

    fn values(&self, name: &str, shape: &Shape) -> Vec<f32> {
        let n = shape.elem_count();
        let dims = shape.dims();
        let fan_in: usize = if dims.len() > 1 { dims[1..].iter().product() } else { 1 };
        let mut rng = self.rng.lock().expect("weights lock");
        let mut uniform = |lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(lo..hi)).collect() };
        if name.ends_with("running_var") {
            uniform(0.5, 1.5)
        } else if name.ends_with("running_mean") || name.ends_with("bias") {
            uniform(-0.1, 0.1)
        } else if dims.len() == 1 && !name.ends_with("level_embed") {
            // Norm scales and layer-scale gammas.
            uniform(0.5, 1.5)
        } else {
            let bound = 1.0 / (fan_in as f32).sqrt();
            uniform(-bound, bound)
        }
    }
}

impl SimpleBackend for RandomWeights {
    fn get(&self, s: Shape, name: &str, _: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        if let Some(t) = self.made.lock().expect("weights lock").get(name) {
            return t.to_dtype(dtype)?.to_device(dev);
        }
        let t = Tensor::from_vec(self.values(name, &s), s, &Device::Cpu)?;
        self.made.lock().expect("weights lock").insert(name.to_string(), t.clone());
        t.to_dtype(dtype)?.to_device(dev)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("random weights cannot serve `{name}` without a shape")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}
