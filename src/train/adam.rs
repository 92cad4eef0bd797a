//! Adam (Kingma and Ba) updating each parameter in place in one pass over its storage, with
//! its moment estimates kept beside it: no temporaries per step, and the moments can be saved
//! so that an interrupted training resumes exactly. `weight_decay` is decoupled (AdamW); the
//! paper's setting is plain Adam (0).

use std::collections::HashMap;
use std::sync::Mutex;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, Device, InplaceOp2, Layout, Result, Tensor, Var};
use serde::{Deserialize, Serialize};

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
        AdamParams { learning_rate: 5e-4, beta1: 0.9, beta2: 0.999, eps: 1e-7, weight_decay: 0.0 }
    }
}

struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
}

pub struct Adam {
    pub params: AdamParams,
    vars: Vec<(String, Var)>,
    moments: Vec<Mutex<Moments>>,
    step: u64,
}

struct Update<'a> {
    moments: &'a Mutex<Moments>,
    lr_t: f32,
    b1: f32,
    b2: f32,
    eps_t: f32,
    decay: f32,
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "adam-update"
    }

    fn cpu_fwd(&self, param: &mut CpuStorage, pl: &Layout, grad: &CpuStorage, gl: &Layout) -> Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (param, grad) else {
            return Err(candle_core::Error::Msg("adam needs f32 parameters".into()));
        };
        let (Some((p0, p1)), Some((g0, g1))) = (pl.contiguous_offsets(), gl.contiguous_offsets()) else {
            return Err(candle_core::Error::Msg("adam needs contiguous tensors".into()));
        };
        let mut mo = self.moments.lock().map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        let Moments { m, v } = &mut *mo;
        let (p, g) = (&mut p[p0..p1], &g[g0..g1]);
        let (b1, b2, c1, c2) = (self.b1, self.b2, 1.0 - self.b1, 1.0 - self.b2);
        let (lr, eps, decay) = (self.lr_t, self.eps_t, self.decay);
        for (((pi, gi), mi), vi) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *mi = b1 * *mi + c1 * gi;
            *vi = b2 * *vi + c2 * gi * gi;
            *pi -= lr * *mi / (vi.sqrt() + eps) + decay * *pi;
        }
        Ok(())
    }
}

impl Adam {
    pub fn new(vars: Vec<(String, Var)>, params: AdamParams) -> Adam {
        let moments = vars.iter().map(|(_, v)| Mutex::new(Moments { m: vec![0.0; v.elem_count()], v: vec![0.0; v.elem_count()] })).collect();
        Adam { params, vars, moments, step: 0 }
    }

    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update from the gradients of a backward pass.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let t = self.step as f64;
        let p = self.params;
        // Bias correction folded into the step size and epsilon (the Adam paper's form).
        let c1 = 1.0 - p.beta1.powf(t);
        let c2 = 1.0 - p.beta2.powf(t);
        let lr_t = (p.learning_rate * c2.sqrt() / c1) as f32;
        let eps_t = (p.eps * c2.sqrt()) as f32;
        for ((_, var), moments) in self.vars.iter().zip(&self.moments) {
            let Some(g) = grads.get(var) else { continue };
            let g = g.contiguous()?;
            let op = Update { moments, lr_t, b1: p.beta1 as f32, b2: p.beta2 as f32, eps_t, decay: (p.learning_rate * p.weight_decay) as f32 };
            var.as_tensor().inplace_op2(&g, &op)?;
        }
        Ok(())
    }

    /// Moments and step count as tensors (`<name>.m`, `<name>.v`, `step`), for resuming.
    pub fn state(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for ((name, var), mo) in self.vars.iter().zip(&self.moments) {
            let mo = mo.lock().map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
            out.insert(format!("{name}.m"), Tensor::from_slice(&mo.m, var.dims(), &Device::Cpu)?);
            out.insert(format!("{name}.v"), Tensor::from_slice(&mo.v, var.dims(), &Device::Cpu)?);
        }
        out.insert("step".into(), Tensor::from_slice(&[self.step as f64], 1, &Device::Cpu)?);
        Ok(out)
    }

    /// Restores [`Adam::state`].
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>) -> std::result::Result<(), String> {
        for ((name, var), mo) in self.vars.iter().zip(&self.moments) {
            let get = |k: String| -> std::result::Result<Vec<f32>, String> {
                let t = state.get(&k).ok_or_else(|| format!("optimiser state lacks {k}"))?;
                if t.elem_count() != var.elem_count() {
                    return Err(format!("optimiser state {k} has {} values, the parameter {}", t.elem_count(), var.elem_count()));
                }
                t.flatten_all().and_then(|t| t.to_vec1::<f32>()).map_err(|e| e.to_string())
            };
            let mut mo = mo.lock().map_err(|_| "poisoned".to_string())?;
            mo.m = get(format!("{name}.m"))?;
            mo.v = get(format!("{name}.v"))?;
        }
        let step = state.get("step").ok_or("optimiser state lacks step")?;
        self.step = step.to_vec1::<f64>().map_err(|e| e.to_string())?.first().copied().unwrap_or(0.0) as u64;
        Ok(())
    }
}
