//! Separable linear resampling between two grids of the same box (deformations live on a
//! coarser grid than the SDF).

use super::*;

/// Separable linear resampling between two node grids that span the same box (node 0 and node
/// n−1 of every axis at the same world positions). Keeps its scratch buffers between calls.
#[derive(Debug, Clone)]
pub struct Resampler<const D: usize> {
    pub(super) from: [usize; D],
    pub(super) to: [usize; D],
    pub(super) ncomp: usize,
    pub(super) tables: Vec<Vec<(usize, f32)>>,
    pub(super) scratch: [Vec<f32>; 2],
}

impl<const D: usize> Resampler<D> {
    pub fn new(from: [usize; D], to: [usize; D], ncomp: usize) -> Self {
        let tables = (0..D)
            .map(|a| {
                let (ni, no) = (from[a], to[a]);
                (0..no)
                    .map(|i| {
                        if ni == 1 || no == 1 {
                            return (0, 0.0);
                        }
                        let x = i as f64 * (ni - 1) as f64 / (no - 1) as f64;
                        let i0 = (x.floor() as usize).min(ni - 2);
                        (i0, (x - i0 as f64) as f32)
                    })
                    .collect()
            })
            .collect();
        Resampler {
            from,
            to,
            ncomp,
            tables,
            scratch: [Vec::new(), Vec::new()],
        }
    }

    /// One row of the resampled field along axis 0, at the target node `idx` (idx[0] ignored):
    /// `line` (from[0]·ncomp) receives the source x-line blended over the other axes, `out`
    /// (to[0]·ncomp) the row.
    pub fn row(&self, src: &[f32], idx: &[usize; D], line: &mut [f32], out: &mut [f32]) {
        let len = self.from[0] * self.ncomp;
        self.blend_from(src, idx, 1, len, line);
        self.lerp_x(line, out);
    }

    /// `dst` (one block of `len` values) = the blocks of `src` blended over axes `first..D` at
    /// the target node `idx`, `src` holding one block per source node of those axes (axis
    /// `first` fastest).
    #[inline]
    pub(super) fn blend_from(
        &self,
        src: &[f32],
        idx: &[usize; D],
        first: usize,
        len: usize,
        dst: &mut [f32],
    ) {
        dst.iter_mut().for_each(|v| *v = 0.0);
        for corner in 0..(1usize << (D - first)) {
            let mut w = 1.0f32;
            let mut off = 0usize;
            let mut stride = 1;
            for a in first..D {
                let (i0, f) = self.tables[a][idx[a]];
                let up = (corner >> (a - first)) & 1 == 1;
                let i = if up && self.from[a] > 1 { i0 + 1 } else { i0 };
                w *= if up { f } else { 1.0 - f };
                off += i * stride;
                stride *= self.from[a];
            }
            if w == 0.0 {
                continue;
            }
            for (l, &x) in dst.iter_mut().zip(&src[off * len..off * len + len]) {
                *l += w * x;
            }
        }
    }

    /// The target row `out` (to[0]·ncomp) from a source x-line (from[0]·ncomp).
    #[inline]
    pub(super) fn lerp_x(&self, line: &[f32], out: &mut [f32]) {
        // a compile-time component count makes each node one vector lerp
        match self.ncomp {
            1 => self.lerp_x_n::<1>(line, out),
            2 => self.lerp_x_n::<2>(line, out),
            3 => self.lerp_x_n::<3>(line, out),
            4 => self.lerp_x_n::<4>(line, out),
            _ => self.lerp_x_any(line, out),
        }
    }

    #[inline(always)]
    pub(super) fn lerp_x_n<const NC: usize>(&self, line: &[f32], out: &mut [f32]) {
        if self.from[0] == 1 {
            return self.lerp_x_any(line, out);
        }
        for (o, &(i0, f)) in out.chunks_exact_mut(NC).zip(&self.tables[0]) {
            let a: &[f32; NC] = line[i0 * NC..i0 * NC + NC].try_into().unwrap();
            let b: &[f32; NC] = line[(i0 + 1) * NC..(i0 + 2) * NC].try_into().unwrap();
            for k in 0..NC {
                o[k] = a[k] + f * (b[k] - a[k]);
            }
        }
    }

    #[inline]
    pub(super) fn lerp_x_any(&self, line: &[f32], out: &mut [f32]) {
        let nc = self.ncomp;
        for (i, o) in out.chunks_exact_mut(nc).enumerate() {
            let (i0, f) = self.tables[0][i];
            let a = &line[i0 * nc..i0 * nc + nc];
            if self.from[0] == 1 {
                o.copy_from_slice(a);
                continue;
            }
            let b = &line[(i0 + 1) * nc..(i0 + 2) * nc];
            for k in 0..nc {
                o[k] = a[k] + f * (b[k] - a[k]);
            }
        }
    }

    /// Every source x-row resampled along x, component-major: `rows` receives, per source row
    /// (nodes along axes 1..D, axis 1 fastest), ncomp rows of to[0] values, component k scaled
    /// by `scale[k]` — what [`Self::plane_of_rows`] blends.
    pub fn x_rows(&self, src: &[f32], scale: &[f32], rows: &mut Vec<f32>) {
        let (nc, ni, no) = (self.ncomp, self.from[0], self.to[0]);
        assert_eq!(scale.len(), nc, "one scale per component");
        let n_rows: usize = self.from[1..].iter().product();
        assert_eq!(src.len(), n_rows * ni * nc, "source field");
        rows.resize(n_rows * nc * no, 0.0);
        // the lower source node and the fraction of every target node (the upper node is the
        // next one, or the same on an axis of one node)
        let (lo, frac): (Vec<u32>, Vec<f32>) =
            self.tables[0].iter().map(|&(i, f)| (i as u32, f)).unzip();
        let step = (ni > 1) as usize;
        rows.par_chunks_mut(nc * no)
            .zip(src.par_chunks(ni * nc))
            .with_min_len(64)
            .for_each_init(
                || vec![0f32; ni * nc],
                |line, (o, s)| {
                    // the source row component-major, then one target row per component
                    for (j, v) in s.chunks_exact(nc).enumerate() {
                        for (k, &x) in v.iter().enumerate() {
                            line[k * ni + j] = x;
                        }
                    }
                    for ((ok, lk), &sk) in
                        o.chunks_exact_mut(no).zip(line.chunks_exact(ni)).zip(scale)
                    {
                        kernels::lerp_row(lk, &lo, &frac, step, sk, ok);
                    }
                },
            );
    }

    /// The x-rows of [`Self::x_rows`] blended over axes 2..D at the target node `idx` (idx[0],
    /// idx[1] ignored): `plane` receives from[1] rows of ncomp·to[0] values, from which
    /// [`Self::row_of_plane`] makes every target row of that (x, y) plane. Per target plane
    /// this blends 2^(D−2) source planes once instead of 2^(D−1) lines per row.
    #[inline]
    pub fn plane_of_rows(&self, rows: &[f32], idx: &[usize; D], plane: &mut [f32]) {
        assert!(D >= 3, "planes of grids with 3 or more axes");
        let len = self.from[1] * self.ncomp * self.to[0];
        self.blend_from(rows, idx, 2, len, plane);
    }

    /// Target row `iy` of a plane from [`Self::plane_of_rows`], blended along y: `out`
    /// receives ncomp component rows of to[0] values.
    #[inline]
    pub fn row_of_plane(&self, plane: &[f32], iy: usize, out: &mut [f32]) {
        let lx = self.ncomp * self.to[0];
        let (i0, f) = self.tables[1][iy];
        let a = &plane[i0 * lx..(i0 + 1) * lx];
        if self.from[1] == 1 {
            out.copy_from_slice(a);
        } else {
            let b = &plane[(i0 + 1) * lx..(i0 + 2) * lx];
            for ((l, &p), &q) in out.iter_mut().zip(a).zip(b) {
                *l = p + f * (q - p);
            }
        }
    }

    /// Resamples `src` (dims `from`) into `dst` (dims `to`).
    pub fn run(&mut self, src: &[f32], dst: &mut [f32]) {
        let nc = self.ncomp;
        debug_assert_eq!(src.len(), self.from.iter().product::<usize>() * nc);
        debug_assert_eq!(dst.len(), self.to.iter().product::<usize>() * nc);
        let axes: Vec<usize> = (0..D).filter(|&a| self.from[a] != self.to[a]).collect();
        if axes.is_empty() {
            dst.copy_from_slice(src);
            return;
        }
        let mut cur = self.from;
        let [mut s0, mut s1] = std::mem::take(&mut self.scratch);
        for (k, &a) in axes.iter().enumerate() {
            let last = k + 1 == axes.len();
            let mut next = cur;
            next[a] = self.to[a];
            let len = next.iter().product::<usize>() * nc;
            let input: &[f32] = if k == 0 { src } else { &s0 };
            if !last {
                s1.resize(len, 0.0);
            }
            let output: &mut [f32] = if last { &mut *dst } else { &mut s1[..len] };
            let inner = cur[..a].iter().product::<usize>() * nc;
            let (ni, no) = (cur[a], next[a]);
            let table = &self.tables[a];
            output
                .par_chunks_mut(inner)
                .with_min_len((4096 / inner).max(1))
                .enumerate()
                .for_each(|(j, out)| {
                    let (o, i) = (j / no, j % no);
                    let (i0, f) = table[i];
                    let a0 = (o * ni + i0) * inner;
                    if ni == 1 {
                        out.copy_from_slice(&input[a0..a0 + inner]);
                        return;
                    }
                    let (x0, x1) = (&input[a0..a0 + inner], &input[a0 + inner..a0 + 2 * inner]);
                    for ((y, &p), &q) in out.iter_mut().zip(x0).zip(x1) {
                        *y = p + f * (q - p);
                    }
                });
            if !last {
                std::mem::swap(&mut s0, &mut s1);
            }
            cur = next;
        }
        self.scratch = [s0, s1];
    }
}
