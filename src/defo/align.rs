//! Backward sampling ψ(x) = ψ0(x − s·u(x)) and the aligned deformations u*_i of Eq. 7.

use super::*;

/// ψ(x) = ψ0(x − s·u(x)) for `u` (D components) on a grid spanning the same box as ψ0 at any
/// resolution, written into `out` (ψ0's layout). `up` maps u's grid to ψ0's (its scratch keeps
/// u's x-rows): in 3D and 4D u is resampled along x once per source row, blended over the axes
/// beyond y once per (x, y) plane of ψ0 and along y per row (in 2D blended and resampled per
/// row), so no fine copy of u is made; ψ0 is then sampled along the row eight nodes at a time
/// where the CPU has AVX2 (`kernels`).
pub fn advect_sdf_into<const D: usize>(
    psi0: &Grid<D>,
    u: &[f32],
    up: &mut Resampler<D>,
    scale: f32,
    out: &mut [f32],
) {
    let planes = if D < 3 {
        1
    } else {
        psi0.num_nodes() / (psi0.dims()[0] * psi0.dims()[1])
    };
    advect_sdf_planes_into(psi0, u, up, scale, out, 0..planes);
}

/// [`advect_sdf_into`] for the (x, y)-planes `planes` only (plane p: the nodes p·nx·ny ..
/// (p + 1)·nx·ny of `out`, the whole grid's buffer; the other nodes are left as they are): the
/// same values those planes get from the whole grid's call. 2D grids have one plane.
pub fn advect_sdf_planes_into<const D: usize>(
    psi0: &Grid<D>,
    u: &[f32],
    up: &mut Resampler<D>,
    scale: f32,
    out: &mut [f32],
    planes: std::ops::Range<usize>,
) {
    let st = Stencil::of(psi0);
    let inv_h: [f32; D] = std::array::from_fn(|a| scale / psi0.spacing()[a] as f32);
    let data = psi0.data();
    let row = |_: &mut (), idx: &[usize; D], disp: &[f32], o: &mut [f32]| {
        kernels::sample_sdf_row(&st, data, idx, disp, o)
    };
    for_each_resampled_row(st.dims(), u, up, &inv_h, out, planes, || (), row);
}

/// For every x-row of the (x, y)-planes `planes` of a grid of `dims` nodes (`out` its whole
/// buffer; plane p the nodes p·nx·ny .. (p + 1)·nx·ny), in parallel: `row(scratch, idx, disp, o)`
/// with `o` the row, `idx` its first node and `disp` the field `u` (D components per node of
/// `up`'s source grid) resampled onto it, component-major, component a times `scale[a]`; one
/// `scratch` from `init` per worker. 2D grids have one plane. In 3D and 4D u is resampled along
/// x once per source row, then per plane blended over the axes beyond y, and per row along y.
#[allow(clippy::too_many_arguments)]
pub(super) fn for_each_resampled_row<const D: usize, S>(
    dims: [usize; D],
    u: &[f32],
    up: &mut Resampler<D>,
    scale: &[f32; D],
    out: &mut [f32],
    planes: std::ops::Range<usize>,
    init: impl Fn() -> S + Sync + Send,
    row: impl Fn(&mut S, &[usize; D], &[f32], &mut [f32]) + Sync + Send,
) {
    let st = Stencil::new(dims, [1.0; D]);
    let nx = dims[0];
    let fast = kernels::avx2_fma();
    if D < 3 {
        // u on one target row, as displacements (component-major)
        let to_disp = |row_u: &[f32], disp: &mut [f32]| {
            for (i, v) in row_u.chunks_exact(D).enumerate() {
                for a in 0..D {
                    disp[a * nx + i] = v[a] * scale[a];
                }
            }
        };
        let upr = &*up;
        let scratch = || {
            let line = vec![0f32; upr.from[0] * D];
            (init(), line, vec![0f32; nx * D], vec![0f32; nx * D])
        };
        let ny = if D > 1 { dims[1] } else { 1 };
        out[planes.start * nx * ny..planes.end * nx * ny]
            .par_chunks_mut(nx)
            .enumerate()
            .for_each_init(scratch, |(s, line, row_u, disp), (r, o)| {
                let idx = st.unlinear(planes.start * nx * ny + r * nx);
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || {
                        upr.row(u, &idx, line, row_u);
                        to_disp(row_u, disp);
                    },
                );
                row(s, &idx, disp, o);
            });
        return;
    }
    let ny = dims[1];
    let mut rows = std::mem::take(&mut up.scratch[0]);
    up.x_rows(u, scale, &mut rows);
    let upr = &*up;
    let lx = D * nx;
    out[planes.start * nx * ny..planes.end * nx * ny]
        .par_chunks_mut(nx * ny)
        .enumerate()
        .for_each_init(
            || (init(), vec![0f32; upr.from[1] * lx], vec![0f32; lx]),
            |(s, plane, disp), (p, o)| {
                let mut idx = st.unlinear((planes.start + p) * nx * ny);
                kernels::maybe_avx2(
                    fast,
                    #[inline(always)]
                    || upr.plane_of_rows(&rows, &idx, plane),
                );
                for (iy, o) in o.chunks_exact_mut(nx).enumerate() {
                    idx[1] = iy;
                    kernels::maybe_avx2(
                        fast,
                        #[inline(always)]
                        || upr.row_of_plane(plane, iy, disp),
                    );
                    row(s, &idx, disp, o);
                }
            },
        );
    up.scratch[0] = rows;
}

/// ψ(x) = ψ0(x − s·u(x)) as a new grid.
pub fn advect_sdf<const D: usize>(psi0: &Grid<D>, u: &Grid<D>, s: f32) -> Grid<D> {
    let mut up = Resampler::new(u.dims(), psi0.dims(), D);
    let mut out = psi0.zeros_like(1);
    advect_sdf_into(psi0, u.data(), &mut up, s, out.data_mut());
    out
}

/// The aligned deformations of Eq. 7: u*_N = u_N and
/// u*_i(x) = u_i(x − Σ_{j>i} u*_j(x)), all on the grid of the inputs.
pub fn align<const D: usize>(us: &[Grid<D>]) -> Result<Vec<Grid<D>>, DefoError> {
    let mut out = Vec::new();
    align_into(us, &mut out, &mut Vec::new())?;
    Ok(out)
}

/// [`align`] into `out` (u*_1 … u*_N), reusing its grids when they already have the inputs'
/// shape, with `sum` as the scratch for Σ_{j>i} u*_j: allocation-free when called again with
/// the same buffers.
pub fn align_into<const D: usize>(
    us: &[Grid<D>],
    out: &mut Vec<Grid<D>>,
    sum: &mut Vec<f32>,
) -> Result<(), DefoError> {
    let Some(last) = us.last() else {
        return Err(DefoError::Invalid("no deformations to align".into()));
    };
    for (i, u) in us.iter().enumerate() {
        check_deformation(u, &format!("deformation {}", i + 1))?;
        check_same_grid(last, u, &format!("deformations {} and {}", i + 1, us.len()))?;
    }
    let n = us.len();
    out.truncate(n);
    for g in out.iter_mut() {
        if g.ncomp() != D || check_same_grid(last, g, "").is_err() {
            *g = last.zeros_like(D);
        }
    }
    while out.len() < n {
        out.push(last.zeros_like(D));
    }
    out[n - 1].data_mut().copy_from_slice(last.data());
    let st = Stencil::of(last);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / last.spacing()[a] as f32);
    sum.clear();
    sum.extend_from_slice(last.data());
    // blocks of whole (x, y) planes (rows in 1D): positions component-major, then sampled
    // eight at a time where the CPU has AVX2 (`kernels::sample_vec_at`)
    let dims = st.dims();
    let block = dims[0] * if D > 1 { dims[1] } else { 1 };
    let fast = kernels::avx2_fma();
    for i in (0..n - 1).rev() {
        let (u, s) = (&us[i], &sum[..]);
        out[i]
            .data_mut()
            .par_chunks_mut(block * D)
            .enumerate()
            .for_each_init(
                || vec![0f32; block * D],
                |q, (b, o)| {
                    let first = b * block;
                    let len = o.len() / D;
                    let q = &mut q[..len * D];
                    kernels::maybe_avx2(
                        fast,
                        #[inline(always)]
                        || {
                            let mut idx = st.unlinear(first);
                            for j in 0..len {
                                for a in 0..D {
                                    q[a * len + j] =
                                        idx[a] as f32 - s[(first + j) * D + a] * inv_h[a];
                                }
                                // next node in x-fastest order
                                for a in 0..D {
                                    idx[a] += 1;
                                    if idx[a] < dims[a] {
                                        break;
                                    }
                                    idx[a] = 0;
                                }
                            }
                        },
                    );
                    kernels::sample_vec_at(&st, u.data(), q, o);
                },
            );
        if i > 0 {
            sum.par_chunks_mut(4096)
                .zip(out[i].data().par_chunks(4096))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
        }
    }
    Ok(())
}
