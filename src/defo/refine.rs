//! The refinement of Eq. 20–21: ψ(x) = ψ̃(x − w_j), w piecewise constant over regions χ_j
//! (the paper's), or — beyond the paper — w interpolated multilinearly between its nodes.

use super::*;

/// How the refinement field w is read between its nodes. Training and generation use the same
/// one (model.json's `refinement`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Refinement {
    /// Eq. 21: each node's w_j holds over its region χ_j, the nodes nearest to it (the paper's;
    /// generated surfaces show steps where regions meet).
    #[default]
    Constant,
    /// w interpolated multilinearly between its nodes (as the deformations u_i are): a smooth
    /// ψ(x) = ψ̃(x − w(x)).
    Smooth,
}

impl Refinement {
    pub fn name(self) -> &'static str {
        match self {
            Refinement::Constant => "constant",
            Refinement::Smooth => "smooth",
        }
    }
}

/// For each axis and each node i of a grid with `dims` nodes, the two refinement nodes
/// multilinear interpolation blends and their weights: ((i0, 1 − f), (i1, f)); one node of
/// weight 1 on an axis with a single refinement node. The same node-aligned mapping as
/// [`Resampler`] and [`regions`].
pub(crate) fn blend_tables<const D: usize>(
    dims: [usize; D],
    w_dims: [usize; D],
) -> [Vec<[(usize, f32); 2]>; D] {
    std::array::from_fn(|a| {
        (0..dims[a])
            .map(|i| {
                if w_dims[a] < 2 || dims[a] < 2 {
                    return [(0, 1.0), (0, 0.0)];
                }
                let x = i as f64 * (w_dims[a] - 1) as f64 / (dims[a] - 1) as f64;
                let i0 = (x.floor() as usize).min(w_dims[a] - 2);
                let f = (x - i0 as f64) as f32;
                [(i0, 1.0 - f), (i0 + 1, f)]
            })
            .collect()
    })
}

/// The regions χ_j of Eq. 21 along each axis: for node i of a grid with `dims` nodes, the
/// nearest node of a refinement grid with `w_dims` nodes over the same box. One definition for
/// generation ([`refine`]) and training (`learn::refine_loss_and_grad`).
pub(crate) fn regions<const D: usize>(dims: [usize; D], w_dims: [usize; D]) -> [Vec<usize>; D] {
    std::array::from_fn(|a| {
        let ratio = if dims[a] > 1 && w_dims[a] > 1 {
            (w_dims[a] - 1) as f64 / (dims[a] - 1) as f64
        } else {
            0.0
        };
        (0..dims[a])
            .map(|i| ((i as f64 * ratio).round() as usize).min(w_dims[a] - 1))
            .collect()
    })
}

/// The refinement of Eq. 20–21: ψ(x) = ψ̃(x − w_j) with w piecewise constant, w_j the vector of
/// the node of `w`'s grid nearest to x (its region χ_j, [`regions`]).
pub fn refine<const D: usize>(psi: &Grid<D>, w: &Grid<D>) -> Result<Grid<D>, DefoError> {
    refine_with(psi, w, Refinement::Constant)
}

/// ψ(x) = ψ̃(x − w(x)) with w read as `mode` says.
pub fn refine_with<const D: usize>(
    psi: &Grid<D>,
    w: &Grid<D>,
    mode: Refinement,
) -> Result<Grid<D>, DefoError> {
    let mut out = psi.zeros_like(1);
    refine_into(psi, w, &mut out, mode)?;
    Ok(out)
}

/// [`refine`] into `out` (a grid like `psi`'s, e.g. the last call's: no new memory to fault in
/// per call).
pub fn refine_into<const D: usize>(
    psi: &Grid<D>,
    w: &Grid<D>,
    out: &mut Grid<D>,
    mode: Refinement,
) -> Result<(), DefoError> {
    let ny = if D > 1 { psi.dims()[1] } else { 1 };
    let planes = psi.num_nodes() / (psi.dims()[0] * ny);
    refine_planes_into(psi, w, out, 0..planes, mode)
}

/// [`refine_into`] for the (x, y)-planes `planes` of `out` only (the other nodes are left as
/// they are); `psi` needs to be current only where those planes sample it.
pub fn refine_planes_into<const D: usize>(
    psi: &Grid<D>,
    w: &Grid<D>,
    out: &mut Grid<D>,
    planes: std::ops::Range<usize>,
    mode: Refinement,
) -> Result<(), DefoError> {
    check_scalar(psi, "surface")?;
    check_deformation(w, "refinement field")?;
    check_same_box(psi, w, "surface and refinement field")?;
    check_scalar(out, "output")?;
    check_same_grid(psi, out, "surface and the output")?;
    if mode == Refinement::Smooth {
        // the advection the deformations use: w resampled multilinearly row by row
        let mut up = Resampler::new(w.dims(), psi.dims(), D);
        advect_sdf_planes_into(psi, w.data(), &mut up, 1.0, out.data_mut(), planes);
        return Ok(());
    }
    let st = Stencil::of(psi);
    let inv_h: [f32; D] = std::array::from_fn(|a| 1.0 / psi.spacing()[a] as f32);
    let ws = Stencil::of(w);
    let (wd, data) = (w.data(), psi.data());
    let nx = st.dims()[0];
    let nearest = regions(st.dims(), ws.dims());
    // the runs of consecutive x-nodes in one region: (first node, end, region along x)
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    for (i, &k) in nearest[0].iter().enumerate() {
        match runs.last_mut() {
            Some(r) if r.2 == k => r.1 = i + 1,
            _ => runs.push((i, i + 1, k)),
        }
    }
    // one displacement per region, with the sampling terms it shares
    let shifts: Vec<kernels::Shift<D>> = wd
        .par_chunks_exact(D)
        .with_min_len(512)
        .map(|wj| kernels::Shift::new(std::array::from_fn(|a| wj[a] * inv_h[a])))
        .collect();
    let fast = kernels::avx2_fma();
    // (x, y)-planes in parallel, their rows in order
    let ny = if D > 1 { st.dims()[1] } else { 1 };
    out.data_mut()[planes.start * nx * ny..planes.end * nx * ny]
        .par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(plane, o)| {
            let mut idx = st.unlinear((planes.start + plane) * nx * ny);
            // the plane's region χ_j over axes 2..D
            let j_plane: usize = (2..D).map(|a| nearest[a][idx[a]] * ws.strides[a]).sum();
            kernels::maybe_avx2(
                fast,
                #[inline(always)]
                || {
                    if D < 2 {
                        kernels::sample_rows(&st, data, &idx, &runs, &shifts, 0, o);
                        return;
                    }
                    let mut y = 0;
                    while y < ny {
                        // the rows of one region row: each run of them one block of a region
                        // (its weights set up once); the rows whose cells the block does not
                        // take (clamped to the grid) one by one
                        let j_row = j_plane + nearest[1][y] * ws.strides[1];
                        let y_end = (y..ny)
                            .find(|&k| nearest[1][k] != nearest[1][y])
                            .unwrap_or(ny);
                        for run in &runs {
                            let sh = &shifts[j_row + run.2];
                            let (rows, xs) = (y..y_end, run.0..run.1);
                            let done = kernels::sample_block(&st, data, &idx, rows, xs, sh, o);
                            for k in (y..done.start).chain(done.end..y_end) {
                                idx[1] = k;
                                let row = &mut o[k * nx..(k + 1) * nx];
                                let one = std::slice::from_ref(run);
                                kernels::sample_rows(&st, data, &idx, one, &shifts, j_row, row);
                            }
                        }
                        y = y_end;
                    }
                },
            );
        });
    Ok(())
}
