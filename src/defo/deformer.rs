//! The assembly of Eq. 8–11 (v_sum, v_inv, v_fin, ψ̃ = ψ0(x − v_fin)) and the naive sequential
//! application of Eq. 6.

use super::*;

/// The assembly of Eq. 8–11 for one ψ0 and its aligned deformations u*_1 … u*_N, with every
/// buffer kept between calls (what a training loop calls once per step).
#[derive(Debug, Clone)]
pub struct Deformer<const D: usize> {
    pub(super) psi0: Grid<D>,
    pub(super) ustar: Vec<Grid<D>>,
    pub(super) fa: ForwardAdvection<D>,
    /// v_sum with a column of ones ([`fused_columns`] per node), for the fused scatter.
    pub(super) vsum: Vec<f32>,
    pub(super) scratch: Vec<f32>,
    pub(super) vinv: Vec<f32>,
    pub(super) vfin: Vec<f32>,
    pub(super) up: Resampler<D>,
    /// Per deformation, its largest component along the last axis (index units): bounds how
    /// far the forward advection pushes along that axis (`deform_into`).
    pub(super) reach_u: Vec<f32>,
    /// ∂v_fin/∂β_i per deformation (training scratch, see `learn`).
    pub(super) dv: Vec<Vec<f32>>,
}

impl<const D: usize> Deformer<D> {
    /// Checks the inputs: ψ0 scalar, every u*_i a deformation on one grid spanning ψ0's box.
    pub fn new(psi0: Grid<D>, ustar: Vec<Grid<D>>) -> Result<Self, DefoError> {
        check_scalar(&psi0, "psi0")?;
        let Some(first) = ustar.first() else {
            return Err(DefoError::Invalid("no aligned deformations".into()));
        };
        for (i, u) in ustar.iter().enumerate() {
            check_deformation(u, &format!("aligned deformation {}", i + 1))?;
            check_same_grid(first, u, &format!("aligned deformations 1 and {}", i + 1))?;
        }
        check_same_box(&psi0, first, "psi0 and the deformations")?;
        let n = first.num_nodes();
        let inv_h = 1.0 / first.spacing()[D - 1] as f32;
        let reach_u = ustar
            .iter()
            .map(|u| {
                let last = u.data().iter().skip(D - 1).step_by(D);
                last.fold(0f32, |m, &x| m.max(x.abs())) * inv_h
            })
            .collect();
        Ok(Deformer {
            fa: ForwardAdvection::new(first.dims(), first.spacing()),
            reach_u,
            up: Resampler::new(first.dims(), psi0.dims(), D),
            vsum: vec![0.0; n * fused_columns(D)],
            scratch: Vec::new(),
            vinv: vec![0.0; n * D],
            vfin: vec![0.0; n * D],
            dv: Vec::new(),
            psi0,
            ustar,
        })
    }

    pub fn psi0(&self) -> &Grid<D> {
        &self.psi0
    }

    pub fn aligned(&self) -> &[Grid<D>] {
        &self.ustar
    }

    pub fn count(&self) -> usize {
        self.ustar.len()
    }

    /// One finite weight β_i per deformation.
    pub(super) fn check_weights(&self, beta: &[f32]) -> Result<(), DefoError> {
        if beta.len() != self.ustar.len() {
            return Err(DefoError::Invalid(format!(
                "{} weights β for {} deformations",
                beta.len(),
                self.ustar.len()
            )));
        }
        match beta.iter().position(|b| !b.is_finite()) {
            Some(i) => Err(DefoError::Invalid(format!(
                "weight β_{} is {} (not finite)",
                i + 1,
                beta[i]
            ))),
            None => Ok(()),
        }
    }

    /// v_sum = Σ β_i u*_i (Eq. 8), v_inv = −Σ (1 − β_i) u*_i (Eq. 9) and v_fin by the forward
    /// advection v_fin(x + v_inv(x)) = v_sum(x) (Eq. 10).
    pub fn set_beta(&mut self, beta: &[f32]) -> Result<(), DefoError> {
        self.check_weights(beta)?;
        let us: Vec<&[f32]> = self.ustar.iter().map(|u| u.data()).collect();
        let fast = kernels::avx2_fma();
        // v_sum with a weight column of ones (for the fused scatter) and v_inv, per block of
        // 1024 nodes, one deformation at a time (vectorised)
        const B: usize = 1024;
        self.vsum
            .par_chunks_mut(B * fused_columns(D))
            .zip(self.vinv.par_chunks_mut(B * D))
            .enumerate()
            .for_each(|(j, (s, v))| {
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        let off = j * B * D;
                        v.fill(0.0);
                        let mut sum = [0f32; B * 4];
                        let sum = &mut sum[..v.len()];
                        for (u, &bt) in us.iter().zip(beta) {
                            let u = &u[off..off + v.len()];
                            for ((a, b), &x) in sum.iter_mut().zip(v.iter_mut()).zip(u) {
                                *a += bt * x;
                                *b -= (1.0 - bt) * x;
                            }
                        }
                        for (o, a) in s
                            .chunks_exact_mut(fused_columns(D))
                            .zip(sum.chunks_exact(D))
                        {
                            o[..D].copy_from_slice(a);
                            o[D] = 1.0;
                        }
                    },
                )
            });
        self.fa
            .prepare_push(&self.vinv, &self.vsum, &mut self.scratch, &mut self.vfin);
        Ok(())
    }

    /// The current v_fin (deformation grid, D components, world units).
    pub fn vfin(&self) -> &[f32] {
        &self.vfin
    }

    /// The current v_fin as a grid.
    pub fn vfin_grid(&self) -> Grid<D> {
        let g = &self.ustar[0];
        Grid::from_vec(g.dims(), g.origin(), g.spacing(), D, self.vfin.clone())
            .expect("deformation grid")
    }

    /// The forward advection state (for inspection and tests).
    pub fn forward_advection(&self) -> &ForwardAdvection<D> {
        &self.fa
    }

    /// ψ̃(x) = ψ0(x − v_fin(x)) (Eq. 11) into `out` (ψ0's layout).
    pub fn advect(&mut self, out: &mut [f32]) {
        advect_sdf_into(&self.psi0, &self.vfin, &mut self.up, 1.0, out);
    }

    /// [`Self::advect`] for ψ0's (x, y)-planes `planes` only ([`advect_sdf_planes_into`]).
    pub fn advect_planes(&mut self, out: &mut [f32], planes: std::ops::Range<usize>) {
        advect_sdf_planes_into(&self.psi0, &self.vfin, &mut self.up, 1.0, out, planes);
    }

    /// ∂v_fin/∂β_i by the same forward advection as v_fin (Eq. 18), into `out`.
    pub fn dvfin_dbeta(&mut self, i: usize, out: &mut [f32]) {
        self.fa.push(self.ustar[i].data(), out);
    }

    /// ψ̃ as a new grid for weights β.
    pub fn deform(&mut self, beta: &[f32]) -> Result<Grid<D>, DefoError> {
        let mut out = self.psi0.zeros_like(1);
        self.deform_into(beta, &mut out)?;
        Ok(out)
    }

    /// ψ̃ for weights β into `out` (a grid like ψ0's, e.g. the last call's), by
    /// [`Self::set_vfin`] and [`Self::advect`].
    pub fn deform_into(&mut self, beta: &[f32], out: &mut Grid<D>) -> Result<(), DefoError> {
        check_scalar(out, "output")?;
        check_same_grid(&self.psi0, out, "psi0 and the output")?;
        self.set_vfin(beta)?;
        self.advect(out.data_mut());
        Ok(())
    }

    /// v_fin for weights β as by [`Self::set_beta`] (up to the order of the scatter's sums, see
    /// [`ForwardAdvection::prepare_push_sums`]), without its buffers
    /// and table of targets ([`ForwardAdvection::prepare_push_sums`]): what generation needs.
    /// Afterwards [`Self::vfin`] is current, but v_sum, v_inv and the forward advection's
    /// targets are not (`set_beta` sets them).
    pub fn set_vfin(&mut self, beta: &[f32]) -> Result<(), DefoError> {
        self.check_weights(beta)?;
        // |v_inv| along the last axis ≤ Σ |1 − β_i| max |u*_i|; a target's floor node and the
        // one above it lie at most that, rounded up, plus one planes away (with a margin for
        // rounding)
        let bound: f32 = beta
            .iter()
            .zip(&self.reach_u)
            .map(|(b, m)| (1.0 - b).abs() * m)
            .sum();
        let reach = ((bound * (1.0 + 1e-5) + 1e-3).ceil() as usize).saturating_add(1);
        let us: Vec<&[f32]> = self.ustar.iter().map(|u| u.data()).collect();
        self.fa
            .prepare_push_sums(&us, beta, reach, &mut self.scratch, &mut self.vfin);
        Ok(())
    }
}

/// The naive sequential application of Eq. 6: ψ_i(x) = ψ_{i−1}(x − β_i u_i(x)).
pub fn apply_sequential<const D: usize>(
    psi0: &Grid<D>,
    us: &[Grid<D>],
    beta: &[f32],
) -> Result<Grid<D>, DefoError> {
    check_scalar(psi0, "psi0")?;
    if beta.len() != us.len() {
        return Err(DefoError::Invalid(format!(
            "{} weights β for {} deformations",
            beta.len(),
            us.len()
        )));
    }
    let mut cur = psi0.clone();
    for (i, (u, &b)) in us.iter().zip(beta).enumerate() {
        check_deformation(u, &format!("deformation {}", i + 1))?;
        check_same_box(psi0, u, &format!("psi0 and deformation {}", i + 1))?;
        cur = advect_sdf(&cur, u, b);
    }
    Ok(cur)
}
