//! Adam (Kingma and Ba) over flat parameter vectors, in one fused pass per parameter, with
//! its moment estimates kept beside it so that an interrupted training resumes exactly.
//! `weight_decay` is decoupled (AdamW); the paper's setting is plain Adam (0).

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::model::fast::FlatParams;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamParams {
    pub learning_rate: f64,
    pub beta1: f64,
    pub beta2: f64,
    /// Keras' default 1e-7 (the authors trained with Keras).
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        AdamParams {
            learning_rate: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
            weight_decay: 0.0,
        }
    }
}

impl AdamParams {
    /// An error naming the first setting that is not a usable number.
    pub fn validate(&self) -> Result<(), String> {
        let a = self;
        if !(a.learning_rate.is_finite() && a.learning_rate > 0.0) {
            return Err(format!(
                "learning rate {}: must be a positive, finite number",
                a.learning_rate
            ));
        }
        for (name, b) in [("beta1", a.beta1), ("beta2", a.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(format!("Adam's {name} {b}: must be in [0, 1)"));
            }
        }
        if !(a.eps.is_finite() && a.eps > 0.0) {
            return Err(format!(
                "Adam's epsilon {}: must be a positive, finite number",
                a.eps
            ));
        }
        if !(a.weight_decay.is_finite() && a.weight_decay >= 0.0) {
            return Err(format!(
                "weight decay {}: must be a finite number of at least 0",
                a.weight_decay
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct Adam {
    pub params: AdamParams,
    m: FlatParams,
    v: FlatParams,
    step: u64,
}

impl Adam {
    pub fn new(like: &FlatParams, params: AdamParams) -> Adam {
        Adam {
            params,
            m: like.zeros_like(),
            v: like.zeros_like(),
            step: 0,
        }
    }

    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update of `p` from a gradient.
    pub fn step(&mut self, p: &mut FlatParams, g: &mut FlatParams) {
        self.step_sum(p, std::slice::from_mut(g));
    }

    /// One update of `p` from the sum of gradient parts. The parts are zeroed as they are
    /// consumed, ready for the next batch's accumulation. (One thread: the update is bound
    /// by memory bandwidth, and a second thread measured slower.)
    pub fn step_sum(&mut self, p: &mut FlatParams, parts: &mut [FlatParams]) {
        self.step += 1;
        let t = self.step as f64;
        let a = self.params;
        // Bias correction folded into the step size and epsilon (the Adam paper's form).
        let c1 = 1.0 - a.beta1.powf(t);
        let c2 = 1.0 - a.beta2.powf(t);
        let lr = (a.learning_rate * c2.sqrt() / c1) as f32;
        let eps = (a.eps * c2.sqrt()) as f32;
        let (b1, b2) = (a.beta1 as f32, a.beta2 as f32);
        let decay = (a.learning_rate * a.weight_decay) as f32;
        let step = move |pi: &mut f32, mi: &mut f32, vi: &mut f32, gi: f32| {
            *mi = b1 * *mi + (1.0 - b1) * gi;
            *vi = b2 * *vi + (1.0 - b2) * gi * gi;
            *pi -= lr * *mi / (vi.sqrt() + eps) + decay * *pi;
        };
        // One work item per parameter tensor: the parameter, its moments and its gradient
        // parts (at most two parts are fused; more are summed into the first).
        let nparts = parts.len();
        let (first, rest) = parts.split_at_mut(1);
        if nparts > 2 {
            for g in rest[1..].iter_mut() {
                for (a, b) in first[0].values.iter_mut().zip(g.values.iter_mut()) {
                    a.iter_mut().zip(b.iter_mut()).for_each(|(x, y)| {
                        *x += *y;
                        *y = 0.0;
                    });
                }
            }
        }
        let second: Vec<Option<&mut Vec<f32>>> = match rest.first_mut() {
            Some(g) => g.values.iter_mut().map(Some).collect(),
            None => first[0].values.iter().map(|_| None).collect(),
        };
        type Item<'a> = (
            (&'a mut Vec<f32>, Option<&'a mut [u16]>),
            &'a mut Vec<f32>,
            &'a mut Vec<f32>,
            &'a mut Vec<f32>,
            Option<&'a mut Vec<f32>>,
        );
        let (values, packed) = p.values_and_packed();
        let work: Vec<Item> = values
            .iter_mut()
            .zip(packed)
            .zip(self.m.values.iter_mut())
            .zip(self.v.values.iter_mut())
            .zip(first[0].values.iter_mut())
            .zip(second)
            .map(|((((pv, mv), vv), g0), g1)| (pv, mv, vv, g0, g1))
            .collect();
        let update = |pv: &mut Vec<f32>,
                      mv: &mut Vec<f32>,
                      vv: &mut Vec<f32>,
                      g0: &mut Vec<f32>,
                      g1: Option<&mut Vec<f32>>| match g1 {
            None => {
                for (((pi, mi), vi), gi) in pv
                    .iter_mut()
                    .zip(mv.iter_mut())
                    .zip(vv.iter_mut())
                    .zip(g0.iter_mut())
                {
                    step(pi, mi, vi, *gi);
                    *gi = 0.0;
                }
            }
            Some(g1) => {
                for ((((pi, mi), vi), a), b) in pv
                    .iter_mut()
                    .zip(mv.iter_mut())
                    .zip(vv.iter_mut())
                    .zip(g0.iter_mut())
                    .zip(g1.iter_mut())
                {
                    step(pi, mi, vi, *a + *b);
                    *a = 0.0;
                    *b = 0.0;
                }
            }
        };
        let run = |((pv, pk), mv, vv, g0, g1): Item| {
            update(pv, mv, vv, g0, g1);
            // The weights' bf16 copy follows them (see `FlatParams::pack_bf16`).
            if let Some(pk) = pk {
                crate::model::fast::bf16::to_bf16_into(pv, pk);
            }
        };
        // Tensors are independent: large models update them on rayon's pool (the same
        // numbers in any order).
        let total: usize = work.iter().map(|w| w.0.0.len()).sum();
        if total >= 1 << 17 {
            use rayon::prelude::*;
            work.into_par_iter().for_each(run);
        } else {
            work.into_iter().for_each(run);
        }
    }

    /// Moments and step count as tensors (`<name>.m`, `<name>.v`, `step`), for resuming.
    pub fn state(&self) -> candle_core::Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for ((name, shape), (m, v)) in self
            .m
            .names
            .iter()
            .zip(&self.m.shapes)
            .zip(self.m.values.iter().zip(&self.v.values))
        {
            out.insert(
                format!("{name}.m"),
                Tensor::from_slice(m, shape.as_slice(), &Device::Cpu)?,
            );
            out.insert(
                format!("{name}.v"),
                Tensor::from_slice(v, shape.as_slice(), &Device::Cpu)?,
            );
        }
        out.insert(
            "step".into(),
            Tensor::from_slice(&[self.step as f64], 1, &Device::Cpu)?,
        );
        Ok(out)
    }

    /// Restores [`Adam::state`].
    pub(crate) fn load_state(&mut self, state: &HashMap<String, Tensor>) -> Result<(), String> {
        for (i, name) in self.m.names.clone().iter().enumerate() {
            for (suffix, dst) in [("m", &mut self.m.values[i]), ("v", &mut self.v.values[i])] {
                let k = format!("{name}.{suffix}");
                let t = state
                    .get(&k)
                    .ok_or_else(|| format!("optimiser state lacks {k}"))?;
                let v = t
                    .flatten_all()
                    .and_then(|t| t.to_vec1::<f32>())
                    .map_err(|e| e.to_string())?;
                if v.len() != dst.len() {
                    return Err(format!(
                        "optimiser state {k} has {} values, the parameter {}",
                        v.len(),
                        dst.len()
                    ));
                }
                *dst = v;
            }
        }
        let step = state.get("step").ok_or("optimiser state lacks step")?;
        self.step = step
            .to_vec1::<f64>()
            .map_err(|e| e.to_string())?
            .first()
            .copied()
            .unwrap_or(0.0) as u64;
        Ok(())
    }
}
