//! SGD with momentum as `torch.optim.SGD(params, lr, momentum)` (dampening 0, no Nesterov, no
//! weight decay), which candle does not have:
//! b₁ = g₁, bₜ = μ·bₜ₋₁ + gₜ; p ← p − lr·bₜ.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// The optimiser over a fixed list of variables, with its momentum buffers.
pub struct SgdMomentum {
    vars: Vec<Var>,
    buffers: Vec<Option<Tensor>>,
    /// Learning rate.
    pub lr: f64,
    /// Momentum μ.
    pub momentum: f64,
}

impl SgdMomentum {
    /// Starts with empty momentum buffers.
    pub fn new(vars: Vec<Var>, lr: f64, momentum: f64) -> Self {
        let buffers = vec![None; vars.len()];
        SgdMomentum {
            vars,
            buffers,
            lr,
            momentum,
        }
    }

    /// One step with the gradients in `grads`; a variable without a gradient is left alone
    /// (and its buffer too), as PyTorch does for a parameter whose `.grad` is None.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        for (var, buffer) in self.vars.iter().zip(&mut self.buffers) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let b = match buffer.take() {
                None => g.clone(),
                Some(b) => ((b * self.momentum)? + g)?,
            };
            var.set(&(var.as_tensor() - (&b * self.lr)?)?)?;
            *buffer = Some(b);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn momentum_steps_follow_the_closed_form_on_a_quadratic() {
        // f(p) = ½·a·p², g = a·p: p₁ = p₀ − lr·a·p₀, then b accumulates.
        let (a, lr, mu, p0) = (3.0f64, 0.05, 0.8, 2.0);
        let var = Var::new(&[p0], &Device::Cpu).unwrap();
        let mut opt = SgdMomentum::new(vec![var.clone()], lr, mu);
        let (mut p, mut b) = (p0, None::<f64>);
        for _ in 0..6 {
            let loss = (var.as_tensor().sqr().unwrap() * (0.5 * a)).unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            let g = a * p;
            let nb = b.map_or(g, |b| mu * b + g);
            p -= lr * nb;
            b = Some(nb);
            let got = var.as_tensor().to_vec1::<f64>().unwrap()[0];
            assert!((got - p).abs() < 1e-15, "{got} vs {p}");
        }
    }
}
