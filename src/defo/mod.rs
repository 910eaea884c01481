//! Deformations of implicit surfaces (paper A, section 3 and appendix A), in 2, 3 and 4
//! dimensions with one implementation.
//!
//! - [`Stencil`]: multilinear sampling in index space, with the SDF extrapolation
//!   ∂ψ/∂n = ±1 outside the domain (paper A, "Special care is required for boundary
//!   conditions") and the analytic gradient of the interpolant.
//! - [`Resampler`]: separable linear resampling between two grids of the same box (deformations
//!   live on a coarser grid than the SDF).
//! - [`align`]: the aligned deformations u*_i of Eq. 7.
//! - [`ForwardAdvection`]: the push of Eq. 10 (linear weights, normalisation, fill-in), reused
//!   unchanged for ∂v_fin/∂β_i (Eq. 18).
//! - [`Deformer`]: v_sum, v_inv, v_fin and ψ̃ = ψ0(x − v_fin) (Eq. 8–11) with buffers kept
//!   between calls, so that a training loop allocates nothing.
//! - [`apply_sequential`] (Eq. 6, the naive method) and [`refine`] (Eq. 20–21).
//! - [`flow`]: the variational optical flow that computes end-point deformations.
//!
//! Deformation fields are grids with D components per node in world units (u_x, u_y, u_z, u_t);
//! a deformation u acts as ψ(x) = ψ0(x − u(x)).

pub mod flow;
pub mod learn;
pub mod nets;
pub mod run;
pub mod serve;
pub mod train;

mod align;
mod deformer;
mod forward;
mod fused;
mod refine;
mod resample;
mod stencil;

pub use align::*;
pub use deformer::*;
pub use forward::*;
pub use fused::*;
pub use refine::*;
pub use resample::*;
pub use stencil::*;

use crate::grid::Grid;
use rayon::prelude::*;

/// Why deformations could not be computed or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DefoError {
    #[error("{0}")]
    Mismatch(String),
    #[error("{0}")]
    Invalid(String),
}

const MAX_CORNERS: usize = 16;

/// Runs `f(lin, idx)` for every node of `dims`, in parallel over rows along x, with `out`
/// split into `ncomp` values per node.
pub fn par_nodes<const D: usize, F>(dims: [usize; D], ncomp: usize, out: &mut [f32], f: F)
where
    F: Fn(usize, &[usize; D], &mut [f32]) + Sync,
{
    let nx = dims[0];
    let st = Stencil::new(dims, [1.0; D]);
    let fast = kernels::avx2_fma();
    out.par_chunks_mut(nx * ncomp)
        .enumerate()
        .for_each(|(row, chunk)| {
            let body = || {
                let mut idx = st.unlinear(row * nx);
                for (i, node) in chunk.chunks_exact_mut(ncomp).enumerate() {
                    idx[0] = i;
                    f(row * nx + i, &idx, node);
                }
            };
            kernels::maybe_avx2(fast, body);
        });
}

/// Checks that two grids span the same box (within 1e-5 of a cell).
pub fn check_same_box<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    what: &str,
) -> Result<(), DefoError> {
    let (ha, hb) = (a.max_corner(), b.max_corner());
    for k in 0..D {
        let tol = 1e-5 * a.spacing()[k].min(b.spacing()[k]);
        if (a.origin()[k] - b.origin()[k]).abs() > tol || (ha[k] - hb[k]).abs() > tol {
            return Err(DefoError::Mismatch(format!(
                "{what}: the grids span different boxes: {:?}..{:?} vs {:?}..{:?}",
                a.origin(),
                ha,
                b.origin(),
                hb
            )));
        }
    }
    Ok(())
}

/// Checks that two grids have identical placement (dims, origin, spacing).
pub fn check_same_grid<const D: usize>(
    a: &Grid<D>,
    b: &Grid<D>,
    what: &str,
) -> Result<(), DefoError> {
    if a.dims() != b.dims() {
        return Err(DefoError::Mismatch(format!(
            "{what}: different grid sizes {:?} and {:?}",
            a.dims(),
            b.dims()
        )));
    }
    for k in 0..D {
        let tol = 1e-6 * a.spacing()[k];
        if (a.spacing()[k] - b.spacing()[k]).abs() > tol
            || (a.origin()[k] - b.origin()[k]).abs() > tol
        {
            return Err(DefoError::Mismatch(format!(
                "{what}: different placements: origin {:?} spacing {:?} vs origin {:?} spacing {:?}",
                a.origin(),
                a.spacing(),
                b.origin(),
                b.spacing()
            )));
        }
    }
    Ok(())
}

/// Checks that `u` is a deformation field: D components.
pub fn check_deformation<const D: usize>(u: &Grid<D>, what: &str) -> Result<(), DefoError> {
    if u.ncomp() != D {
        return Err(DefoError::Invalid(format!(
            "{what}: a {D}D deformation needs {D} components per node, found {}",
            u.ncomp()
        )));
    }
    Ok(())
}

/// Checks that `g` is a scalar field (an SDF).
pub fn check_scalar<const D: usize>(g: &Grid<D>, what: &str) -> Result<(), DefoError> {
    if g.ncomp() != 1 {
        return Err(DefoError::Invalid(format!(
            "{what}: expected a scalar grid (an SDF), found {} components per node",
            g.ncomp()
        )));
    }
    Ok(())
}

mod kernels;

#[cfg(test)]
mod tests;
