//! Tensor values read back into host vectors, shared by the update step ([`crate::agent`]) and
//! the plain policy ([`crate::policy`]), so that neither module needs the other for it.

use burn::tensor::Tensor;

/// Read a tensor's values as f32.
pub(crate) fn read_f32<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().try_into_vec::<f32>().expect("network outputs are f32")
}
