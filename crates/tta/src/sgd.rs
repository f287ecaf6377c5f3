//! SGD with momentum as `torch.optim.SGD(params, lr, momentum)` (dampening 0, no Nesterov, no
//! weight decay), which candle does not have:
//! b₁ = g₁, bₜ = μ·bₜ₋₁ + gₜ; p ← p − lr·bₜ. Optionally each step's gradient is first scaled
//! down to a largest norm over all the variables (as `torch.nn.utils.clip_grad_norm_`).

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};

/// The optimiser over a fixed list of variables, with its momentum buffers.
pub struct SgdMomentum {
    vars: Vec<Var>,
    buffers: Vec<Option<Tensor>>,
    /// Learning rate.
    pub lr: f64,
    /// Momentum μ.
    pub momentum: f64,
    /// Largest gradient norm (the 2-norm over every variable's gradient together): a larger
    /// gradient is scaled down to it before it enters the momentum buffer. None: no limit.
    pub max_grad_norm: Option<f64>,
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
            max_grad_norm: None,
        }
    }

    /// The same optimiser with its gradients limited to norm `max` (None: no limit).
    pub fn with_max_grad_norm(mut self, max: Option<f64>) -> Self {
        self.max_grad_norm = max;
        self
    }

    /// One step with the gradients in `grads`; a variable without a gradient is left alone
    /// (and its buffer too), as PyTorch does for a parameter whose `.grad` is None.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let scale = match self.max_grad_norm {
            None => 1.0,
            Some(max) => {
                let mut sq = 0.0;
                for var in &self.vars {
                    if let Some(g) = grads.get(var.as_tensor()) {
                        sq += g.sqr()?.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
                    }
                }
                let norm = sq.sqrt();
                if norm > max {
                    max / norm
                } else {
                    1.0
                }
            }
        };
        for (var, buffer) in self.vars.iter().zip(&mut self.buffers) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Unlimited steps keep the gradient itself (no multiplication on the hot path).
            let g = &if scale < 1.0 { (g * scale)? } else { g.clone() };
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

    #[test]
    fn a_gradient_over_the_limit_is_scaled_to_it_before_the_momentum() {
        // f(p, q) = ½·a·(p² + q²), g = a·(p, q); limit 1 on a gradient of norm a·|(p, q)| = 15
        // at first, under 1 once the point is near the minimum.
        let (a, lr, mu, max) = (3.0f64, 0.05, 0.8, 1.0);
        let var = Var::new(&[3.0f64, 4.0], &Device::Cpu).unwrap();
        let mut opt = SgdMomentum::new(vec![var.clone()], lr, mu).with_max_grad_norm(Some(max));
        let (mut p, mut b) = ([3.0f64, 4.0], None::<[f64; 2]>);
        let mut clipped = 0;
        for _ in 0..40 {
            let loss = (var.as_tensor().sqr().unwrap() * (0.5 * a)).unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            let g = p.map(|x| a * x);
            let norm = (g[0] * g[0] + g[1] * g[1]).sqrt();
            let s = if norm > max { max / norm } else { 1.0 };
            clipped += usize::from(s < 1.0);
            let g = g.map(|x| x * s);
            let nb = b.map_or(g, |b| [mu * b[0] + g[0], mu * b[1] + g[1]]);
            p = [p[0] - lr * nb[0], p[1] - lr * nb[1]];
            b = Some(nb);
            let got = var.as_tensor().to_vec1::<f64>().unwrap();
            assert!(
                (got[0] - p[0]).abs() < 1e-14 && (got[1] - p[1]).abs() < 1e-14,
                "{got:?} vs {p:?}"
            );
        }
        // Both regimes were exercised.
        assert!(clipped > 0 && clipped < 40, "{clipped}");
    }
}
