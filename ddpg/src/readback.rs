//! Tensor values read back into host vectors, shared by the update step ([`crate::agent`]) and
//! the plain policy ([`crate::policy`]), so that neither module needs the other for it.

use burn::tensor::Tensor;

/// Whether every float parameter of `module` is finite (no NaN, no infinity).
pub(crate) fn module_is_finite<M: burn::module::Module>(module: &M) -> bool {
    struct Finite(bool);
    impl burn::module::ModuleVisitor for Finite {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if self.0 {
                self.0 = read_f32(param.val()).iter().all(|v| v.is_finite());
            }
        }
    }
    let mut finite = Finite(true);
    module.visit(&mut finite);
    finite.0
}

/// Read a tensor's values as f32.
pub(crate) fn read_f32<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().try_into_vec::<f32>().expect("network outputs are f32")
}
