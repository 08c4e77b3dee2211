//! Pure-Rust core of `kinect_recon`: the online hot path of the paper's method, numerically the
//! NumPy reference (`kinect_recon.reference`). No Python here: `cargo test` and `cargo bench`
//! run without an interpreter; the pyo3 layer lives in `crates/gpcore-py`.
//!
//! - [`kernel`]: the covariance function;
//! - [`sparse_gp`]: per-joint sparse-GP prediction (mean, noisy variance, mean gradient);
//! - [`skeleton`], [`normalize`]: the bone tree, body frame, retargeting, subject scale;
//! - [`reliability`]: behaviour, kinematics and tracking reliability;
//! - [`solver`]: the closed form and the damped Gauss-Newton frame solve;
//! - [`model`], [`reconstructor`]: the trained model and the stateful per-frame loop;
//! - [`batch`]: many sequences in parallel.
// Per-joint quantities live in parallel arrays indexed by joint (positions, variances, weights,
// reliabilities), as in the reference; index loops over them read as the formulas do.
#![allow(clippy::needless_range_loop)]

pub mod batch;
pub mod error;
pub mod kernel;
pub mod model;
pub mod normalize;
pub mod reconstructor;
pub mod reliability;
pub mod skeleton;
pub mod skeleton_fit;
pub mod solver;
pub mod simd;
pub mod sparse_gp;
pub mod synthetic;
pub mod vec3;

pub use batch::{run_many, run_many_variants, SequenceRef};
pub use error::{CoreError, RunError};
pub use kernel::{kernel_matrix, KernelParams};
pub use model::{EnergyConfig, Form, Model, ModelArrays, SolverKind, UpMode};
pub use reconstructor::{FrameInfo, FrameStatus, Reconstructor};
pub use reliability::{Combine, ReliabilityConfig};
pub use skeleton::Skeleton;
pub use skeleton_fit::SkeletonFit;
pub use sparse_gp::SparseGp;
