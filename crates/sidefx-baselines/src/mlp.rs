//! A plain MLP (linear layers with SiLU between), the network of both
//! FAIL-Detect scores in our port (the original uses 1-D conv U-Nets; the
//! reference port specifies MLPs of 3–4 × 512).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};
use sidefx_critic::burn;

#[derive(Config, Debug)]
pub struct MlpConfig {
    pub input: usize,
    pub output: usize,
    #[config(default = 512)]
    pub hidden: usize,
    /// Hidden layers.
    #[config(default = 3)]
    pub depth: usize,
}

impl MlpConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`sidefx_critic::seeding`]).
    pub fn init(&self, device: &Device) -> Mlp {
        let _hold = sidefx_critic::seeding::hold();
        sidefx_critic::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Mlp {
        let mut widths = vec![self.input];
        widths.extend(std::iter::repeat_n(self.hidden, self.depth));
        widths.push(self.output);
        Mlp {
            layers: widths
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
        }
    }
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(x);
            if i < last {
                x = silu(x);
            }
        }
        x
    }
}
