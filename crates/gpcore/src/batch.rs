//! Many sequences at once: each gets its own [`Reconstructor`] (fresh state, shared model) and
//! the sequences run in parallel on a rayon pool.

use std::sync::Arc;

use rayon::prelude::*;

use crate::model::{EnergyConfig, Model};
use crate::reconstructor::Reconstructor;
use crate::{CoreError, RunError};

/// One sequence: `positions` (T, J, 3), `states` (T, J), `times` (T), row-major.
#[derive(Debug, Clone, Copy)]
pub struct SequenceRef<'a> {
    pub positions: &'a [f64],
    pub states: &'a [u8],
    pub times: &'a [f64],
}

/// Reconstruct every sequence into its `out` (T, J, 3) with `threads` workers (0: rayon's
/// default, one per core). The first failing sequence (in input order) gives the error.
pub fn run_many(
    model: &Arc<Model>,
    config: &EnergyConfig,
    sequences: &[SequenceRef<'_>],
    outs: &mut [&mut [f64]],
    threads: usize,
) -> Result<(), RunError> {
    if outs.len() != sequences.len() {
        return Err(CoreError::ShapeMismatch { what: "number of output arrays", expected: sequences.len(), got: outs.len() }.into());
    }
    config.validate()?;
    let work = || -> Vec<Result<(), RunError>> {
        sequences
            .par_iter()
            .zip(outs.par_iter_mut())
            .enumerate()
            .map(|(i, (seq, out))| {
                let mut rec = Reconstructor::new(Arc::clone(model), *config).map_err(|e| RunError::new(e).in_sequence(i))?;
                rec.run(seq.positions, seq.states, seq.times, out).map_err(|e| e.in_sequence(i))
            })
            .collect()
    };
    in_pool(threads, work)
}

/// [`run_many`] with every variant (a model and its options) at once: `outs[i][k]` (`T_i`, J, 3)
/// gets sequence `i` reconstructed with variant `k`, bit for bit as [`run_many`] with it gives
/// it, each sequence's body frames and raw GP predictions made once for all variants
/// ([`Reconstructor::run_variants`], which says what the variants must share).
pub fn run_many_variants(
    variants: &[(Arc<Model>, EnergyConfig)],
    sequences: &[SequenceRef<'_>],
    outs: &mut [Vec<&mut [f64]>],
    threads: usize,
) -> Result<(), RunError> {
    if outs.len() != sequences.len() {
        return Err(CoreError::ShapeMismatch { what: "number of output lists", expected: sequences.len(), got: outs.len() }.into());
    }
    for (_, c) in variants {
        c.validate()?;
    }
    let work = || -> Vec<Result<(), RunError>> {
        sequences
            .par_iter()
            .zip(outs.par_iter_mut())
            .enumerate()
            .map(|(i, (seq, out))| Reconstructor::run_variants(variants, seq.positions, seq.states, seq.times, out).map_err(|e| e.in_sequence(i)))
            .collect()
    };
    in_pool(threads, work)
}

/// `work` on `threads` workers (0: rayon's default pool); the first error in input order.
fn in_pool(threads: usize, work: impl FnOnce() -> Vec<Result<(), RunError>> + Send) -> Result<(), RunError> {
    let results = if threads == 0 {
        work()
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|_| RunError::new(CoreError::InvalidParameter { what: "could not start the worker threads" }))?;
        pool.install(work)
    };
    results.into_iter().collect()
}
