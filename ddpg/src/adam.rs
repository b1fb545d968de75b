//! Adam with L2 regularisation as one pass over each parameter's values: the same arithmetic as
//! burn's `Adam` with `WeightDecayConfig`, the same state type (burn's `AdamState`, so the
//! optimiser records are burn's own), run inside burn's `ModuleOptimizer`.
//!
//! Why: burn's Adam runs about 15 tensor operations per parameter, each with its own allocation
//! and dispatch. For the paper's small networks that per-operation cost, not arithmetic, was
//! about 28 % of an update (measured: 53 us of the critic step, 53 us of the actor step, batch
//! 100). Reading each parameter, gradient and moment once and writing three tensors back takes a
//! third of that. The test `fused_adam_equals_burns_adam` checks both give the same parameters.
//!
//! Per element, with `t` the step count after this step:
//! `g <- g + l2 * theta`; `m1 <- beta1 m1 + (1 - beta1) g`; `m2 <- beta2 m2 + (1 - beta2) g^2`;
//! `theta <- theta - lr * m1 * c / (sqrt(m2) + epsilon * b)` with `b = sqrt(1 - beta2^t)`,
//! `c = b / (1 - beta1^t)`. The first step starts from `m1 = m2 = 0`.

use burn::optim::LearningRate;
use burn::optim::{AdamState, AdaptiveMomentumState, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// Adam (no AMSGrad) with L2 regularisation, fused per parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedAdam {
    /// First-moment decay (burn default 0.9).
    pub beta_1: f32,
    /// Second-moment decay (burn default 0.999).
    pub beta_2: f32,
    /// Denominator guard.
    pub epsilon: f32,
    /// L2 regularisation factor added to the gradient as `l2 * theta`.
    pub l2_regularization: f32,
}

impl FusedAdam {
    /// burn's default betas with the given epsilon and L2 factor.
    pub fn new(epsilon: f32, l2_regularization: f32) -> Self {
        Self { beta_1: 0.9, beta_2: 0.999, epsilon, l2_regularization }
    }

    /// As a whole-module optimiser.
    pub fn into_module_optimizer(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameters")
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let shape = tensor.shape();
        let mut theta = values(tensor);
        let gradient = values(grad);
        let (time, mut moment_1, mut moment_2) = match state {
            Some(state) => (state.momentum.time + 1, values(state.momentum.moment_1), values(state.momentum.moment_2)),
            None => (1, vec![0.0; theta.len()], vec![0.0; theta.len()]),
        };
        let [beta_1, beta_2] = [self.beta_1, self.beta_2];
        let bias_correction_2_sqrt = (1.0 - beta_2.powi(time as i32)).sqrt();
        let combined_factor = bias_correction_2_sqrt / (1.0 - beta_1.powi(time as i32));
        let epsilon = self.epsilon * bias_correction_2_sqrt;
        let lr = lr as f32;
        let l2 = self.l2_regularization;
        for (((theta, gradient), moment_1), moment_2) in
            theta.iter_mut().zip(&gradient).zip(moment_1.iter_mut()).zip(moment_2.iter_mut())
        {
            let gradient = *theta * l2 + gradient; // L2 regularisation
            *moment_1 = *moment_1 * beta_1 + gradient * (1.0 - beta_1);
            *moment_2 = *moment_2 * beta_2 + gradient * gradient * (1.0 - beta_2);
            let step = *moment_1 * combined_factor / (moment_2.sqrt() + epsilon);
            *theta -= step * lr;
        }
        let tensor_of = |values: Vec<f32>| Tensor::<D>::from_data(TensorData::new(values, shape.clone()), &device);
        let state = AdamState {
            momentum: AdaptiveMomentumState {
                time,
                moment_1: tensor_of(moment_1),
                moment_2: tensor_of(moment_2),
                max_moment_2: None,
            },
        };
        (tensor_of(theta), Some(state))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}
