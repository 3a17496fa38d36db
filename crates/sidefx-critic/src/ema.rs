//! An exponential moving average of the weights, as diffusion and flow
//! policies train: validation and the best checkpoint use the average,
//! whose weights move less between checks than the raw ones, and training
//! goes on from the raw weights. The decay warms up as
//! `min(decay, (1 + step) / (10 + step))`, so the first steps' weights (far
//! from any good model) leave the average quickly.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// The decay at `step` (0-based, the step just taken) of an average whose
/// settled decay is `decay`.
pub fn decay_at(decay: f64, step: usize) -> f64 {
    decay.min((1 + step) as f64 / (10 + step) as f64)
}

/// `average ← decay · average + (1 − decay) · model`, parameter by
/// parameter; `average` is a validation module (no autodiff), `model` may
/// train. Both must be one model (the same parameters in the same order).
pub fn update<M: Module>(average: M, model: &M, decay: f64) -> M {
    struct Collect(Vec<Tensor<1>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let v = p.val();
            let n = v.shape().num_elements();
            self.0.push(v.reshape([n]));
        }
    }
    struct Mix {
        model: std::vec::IntoIter<Tensor<1>>,
        decay: f64,
    }
    impl ModuleMapper for Mix {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let m = self
                .model
                .next()
                .expect("the average and the model are one model");
            let decay = self.decay;
            p.map(|a| {
                let dims = a.dims();
                a.mul_scalar(decay) + m.reshape(dims).mul_scalar(1.0 - decay)
            })
        }
    }
    let mut c = Collect(Vec::new());
    model.valid().visit(&mut c);
    average.map(&mut Mix {
        model: c.0.into_iter(),
        decay,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Device;

    fn values(l: &Linear) -> Vec<f32> {
        l.weight.val().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_average_moves_toward_the_model_by_one_minus_the_decay() {
        let device = Device::flex();
        let a = LinearConfig::new(3, 2).init(&device);
        let b = LinearConfig::new(3, 2).init(&device);
        let (va, vb) = (values(&a), values(&b));
        assert_ne!(va, vb);
        let avg = update(a.valid(), &b, 0.75);
        for ((x, y), z) in va.iter().zip(&vb).zip(values(&avg)) {
            assert!((0.75 * x + 0.25 * y - z).abs() < 1e-6);
        }
        // decay 0 is the model itself; the ids stay the average's
        let same = update(a.valid(), &b, 0.0);
        assert_eq!(values(&same), vb);
        assert_eq!(same.weight.id, a.weight.id);
    }

    #[test]
    fn the_decay_warms_up_then_holds() {
        assert!((decay_at(0.999, 0) - 0.1).abs() < 1e-12);
        assert!((decay_at(0.999, 90) - 91.0 / 100.0).abs() < 1e-12);
        assert_eq!(decay_at(0.99, 100_000), 0.99);
    }
}
