//! Pure-Rust core of kinect_recon: the covariance kernel and, later, sparse-GP prediction,
//! reliability scoring and the per-frame solve. No Python here: `cargo test` and `cargo bench`
//! run without an interpreter; the pyo3 layer lives in `crates/gpcore-py`.

pub mod error;
pub mod kernel;

pub use error::CoreError;
pub use kernel::{KernelParams, kernel_matrix};
