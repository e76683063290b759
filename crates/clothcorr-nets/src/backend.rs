//! The one place the tensor backend is chosen, so that a GPU backend can be switched on later by a
//! feature without touching the layers.

/// Inference backend: burn's pure-Rust CPU backend.
pub type Cpu = burn::backend::Flex;
/// Training backend: [`Cpu`] with autodiff.
pub type CpuAutodiff = burn::backend::Autodiff<Cpu>;
