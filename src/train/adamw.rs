//! AdamW (Loshchilov & Hutter), the update of candle-nn's `AdamW`, with the
//! moments kept by parameter name so that a run can save and resume them
//! (candle-nn's optimizer keeps its state private).
use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
pub use candle_nn::ParamsAdamW;

/// The optimizer state: step count and the first and second moments.
pub struct AdamW {
    pub params: ParamsAdamW,
    steps: usize,
    moments: BTreeMap<String, (Tensor, Tensor)>,
}

impl AdamW {
    pub fn new(params: ParamsAdamW) -> Self {
        Self { params, steps: 0, moments: BTreeMap::new() }
    }

    /// Updates done so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// One update of every variable that has a gradient in `grads`.
    pub fn step(&mut self, vars: &BTreeMap<String, Var>, grads: &GradStore) -> Result<()> {
        self.steps += 1;
        let p = &self.params;
        let scale_m = 1.0 / (1.0 - p.beta1.powi(self.steps as i32));
        let scale_v = 1.0 / (1.0 - p.beta2.powi(self.steps as i32));
        for (name, var) in vars {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let (m, v) = match self.moments.get(name) {
                Some(mv) => mv.clone(),
                None => (var.as_tensor().zeros_like()?, var.as_tensor().zeros_like()?),
            };
            let m = ((m * p.beta1)? + (g * (1.0 - p.beta1))?)?;
            let v = ((v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let update = ((&m * scale_m)? / ((&v * scale_v)?.sqrt()? + p.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - p.lr * p.weight_decay))?;
            var.set(&(decayed - (update * p.lr)?)?)?;
            self.moments.insert(name.clone(), (m.detach(), v.detach()));
        }
        Ok(())
    }

    /// The moments as named tensors (`m.<param>`, `v.<param>`), for saving.
    pub fn state_tensors(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (name, (m, v)) in &self.moments {
            out.insert(format!("m.{name}"), m.clone());
            out.insert(format!("v.{name}"), v.clone());
        }
        out
    }

    /// Restore a saved state (`steps` and the tensors of [`Self::state_tensors`]).
    pub fn restore(&mut self, steps: usize, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        self.steps = steps;
        self.moments.clear();
        for (key, m) in tensors {
            let Some(name) = key.strip_prefix("m.") else { continue };
            let v = tensors
                .get(&format!("v.{name}"))
                .ok_or_else(|| candle_core::Error::Msg(format!("optimizer state: `m.{name}` without `v.{name}`")))?;
            self.moments.insert(name.to_string(), (m.clone(), v.clone()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    fn quadratic_grads(x: &Var) -> GradStore {
        // f(x) = sum((x - 3)^2 * [1, 4, 9]).
        let w = Tensor::new(&[1f32, 4.0, 9.0], &Device::Cpu).unwrap();
        ((x.as_tensor() - 3.0).unwrap().sqr().unwrap() * w).unwrap().sum_all().unwrap().backward().unwrap()
    }

    fn params() -> ParamsAdamW {
        ParamsAdamW { lr: 0.1, weight_decay: 0.05, ..Default::default() }
    }

    #[test]
    fn same_updates_as_candle_nn() {
        let ours = Var::new(&[0f32, 1.0, -2.0], &Device::Cpu).unwrap();
        let theirs = Var::new(&[0f32, 1.0, -2.0], &Device::Cpu).unwrap();
        let vars: BTreeMap<String, Var> = [("x".to_string(), ours.clone())].into();
        let mut a = AdamW::new(params());
        let mut b = candle_nn::AdamW::new(vec![theirs.clone()], params()).unwrap();
        for _ in 0..7 {
            a.step(&vars, &quadratic_grads(&ours)).unwrap();
            b.step(&quadratic_grads(&theirs)).unwrap();
        }
        let (x, y) = (ours.to_vec1::<f32>().unwrap(), theirs.to_vec1::<f32>().unwrap());
        assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-6), "{x:?} vs {y:?}");
    }

    #[test]
    fn a_restored_state_continues_as_an_uninterrupted_run() {
        let straight = Var::new(&[0f32, 1.0, -2.0], &Device::Cpu).unwrap();
        let vars: BTreeMap<String, Var> = [("x".to_string(), straight.clone())].into();
        let mut opt = AdamW::new(params());
        for _ in 0..5 {
            opt.step(&vars, &quadratic_grads(&straight)).unwrap();
        }
        let resumed = Var::new(&[0f32, 1.0, -2.0], &Device::Cpu).unwrap();
        let rvars: BTreeMap<String, Var> = [("x".to_string(), resumed.clone())].into();
        let mut first = AdamW::new(params());
        for _ in 0..3 {
            first.step(&rvars, &quadratic_grads(&resumed)).unwrap();
        }
        let mut second = AdamW::new(params());
        second.restore(first.steps(), &first.state_tensors()).unwrap();
        for _ in 0..2 {
            second.step(&rvars, &quadratic_grads(&resumed)).unwrap();
        }
        assert_eq!(straight.to_vec1::<f32>().unwrap(), resumed.to_vec1::<f32>().unwrap());
    }
}
