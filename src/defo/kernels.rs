//! The inner loops of the advections and the alignment, eight nodes at a time with AVX2 and FMA
//! (checked at run time; the build itself targets baseline x86-64):
//! - [`sample_sdf_row`]: a signed distance field sampled multilinearly along one x-row of its
//!   own grid, at positions displaced from the row's nodes (gathers, or permutations of
//!   plain loads where eight positions share their rows);
//! - [`sample_vec_at`]: a 4-component deformation sampled at arbitrary positions (each x-pair
//!   of corners is one 8-float load);
//! - [`sample_sdf_shifted`]: a run of consecutive nodes of an x-row all displaced by one vector
//!   (the refinement's regions): shared weights and plain loads, no gathers;
//! - [`sample_rows`]: the same for the runs of one x-row, with nodes just outside the grid in
//!   the vector path too;
//! - [`sample_block`]: one run over the rows of a region in an (x, y)-plane, its weights set up
//!   once (four nodes of two rows per vector in short runs).
//!
//! Elsewhere, and for grids too large for 32-bit indices, the scalar [`Stencil`] samplers run.
//! Both give the same values up to the rounding of fused multiply-adds.

use super::Stencil;

pub(crate) use crate::simd::{avx2_fma, avx512, maybe_avx2};

/// `out[i] = ψ(q_i)` for the nodes `i = 0..out.len()` of the x-row at `idx` (idx[0] ignored),
/// with q_i = (i − disp[0][i], idx_1 − disp[1][i], …) in index units, ψ extrapolated outside
/// the grid with slope ±1 ([`Stencil::sample_sdf`]). `disp` holds `D` component rows of
/// `out.len()` values each (component-major).
pub(crate) fn sample_sdf_row<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
) {
    let nx = out.len();
    assert_eq!(disp.len(), nx * D, "displacement rows do not match the row");
    assert_eq!(
        data.len(),
        st.num_nodes(),
        "field does not match the stencil"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if data.len() < i32::MAX as usize && avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA, and AVX-512F/VL for `row_avx512` (checked);
            // lengths are asserted above and every index stays inside the grid (see `row_body`).
            let done = unsafe {
                if avx512() {
                    row16_avx512(st, data, idx, disp, out)
                } else {
                    row_avx2::<D, { Window::Avx2 as u8 }>(st, data, idx, disp, out)
                }
            };
            scalar(st, data, idx, disp, out, done.nodes);
            return;
        }
    }
    scalar(st, data, idx, disp, out, 0);
}

fn scalar<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
    from: usize,
) {
    let nx = out.len();
    for i in from..nx {
        let q: [f32; D] = std::array::from_fn(|a| {
            let at = if a == 0 { i } else { idx[a] };
            at as f32 - disp[a * nx + i]
        });
        out[i] = st.sample_sdf(data, &q);
    }
}

/// Eight positions `q` along axis `a` (index units): clamped to the grid (returned, for the
/// distance outside it), the cell index clamped to 0..=n−2 and added to `base` times the axis
/// stride, and the fraction within the cell (returned), as in [`Stencil::sample`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn locate_axis<const D: usize>(
    st: &Stencil<D>,
    a: usize,
    q: std::arch::x86_64::__m256,
    base: &mut std::arch::x86_64::__m256i,
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    let x = _mm256_min_ps(
        _mm256_max_ps(q, _mm256_setzero_ps()),
        _mm256_set1_ps(st.hi[a]),
    );
    let i = _mm256_min_epi32(_mm256_cvttps_epi32(x), _mm256_set1_epi32(st.imax[a] as i32));
    *base = _mm256_add_epi32(
        *base,
        _mm256_mullo_epi32(i, _mm256_set1_epi32(st.strides[a] as i32)),
    );
    (x, _mm256_sub_ps(x, _mm256_cvtepi32_ps(i)))
}

/// The multilinear weights of the 2^(D−1) x-pairs of corners over axes 1..D, eight positions
/// per register (bit a − 1 of the pair number selects the upper node on axis a).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn pair_weights<const D: usize>(
    frac: &[std::arch::x86_64::__m256; D],
) -> [std::arch::x86_64::__m256; 8] {
    use std::arch::x86_64::*;
    let mut w = [_mm256_setzero_ps(); 8];
    w[0] = _mm256_set1_ps(1.0);
    let mut len = 1;
    for f in frac.iter().skip(1) {
        for c in 0..len {
            w[c + len] = _mm256_mul_ps(w[c], *f);
            w[c] = _mm256_sub_ps(w[c], w[c + len]);
        }
        len *= 2;
    }
    w
}

/// [`row_body`] with AVX2 and FMA enabled and the window path `WINDOW`: [`Window::Avx2`] (two
/// 8-float permutations and a blend) for generation, [`Window::Off`] (gathers only) as the
/// tests' reference for the windows.
///
/// # Safety
/// As [`row_body`]; the CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2<const D: usize, const WINDOW: u8>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
) -> RowDone {
    row_body::<D, WINDOW>(st, data, idx, disp, out)
}

/// How [`blend8`] reads a chunk whose positions share their rows: not at all (gathers), by
/// AVX2 permutations, or by AVX-512VL two-register permutations (a const parameter, as `u8`).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum Window {
    #[cfg_attr(not(test), allow(dead_code))]
    Off,
    Avx2,
    Avx512,
}

/// What a row kernel did: the nodes (from the row's start), and of its chunks counted in
/// eights, how many in all and how many by the window path.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
struct RowDone {
    nodes: usize,
    eights: usize,
    windows: usize,
}

/// Eight nodes at a time; does all the nodes, or a multiple of 8 in rows shorter than 8.
///
/// The corners are gathered, each x-pair as one 64-bit element — except, unless `WINDOW` is
/// [`Window::Off`], in chunks whose eight positions share their cells on axes 1..D (the same
/// 2^(D−1) rows of the grid, common where the displacement is smooth: 63% of the chunks of a
/// trained 4D drop model) and whose x-cells lie within 15 of the first lane's: then each row's
/// 16 floats from that cell on are two plain loads, and both corners of every lane are picked
/// from them by one two-register permutation each (AVX-512VL `vpermt2ps`), or on AVX2 by two
/// `vpermps` and a blend ([`pick16`]; a third less time for the advection of a 40^4 SDF than
/// the gathers on an AVX2-only Zen 3). Same arithmetic, same values.
///
/// # Safety
/// Needs AVX2 and FMA (with [`Window::Avx512`], AVX-512F and VL), `data.len() == st.num_nodes() <
/// i32::MAX` and `disp.len() == D·out.len()`. Every cell index is clamped to 0..=n−2 on axes
/// with n ≥ 2 (0 otherwise), as in [`Stencil::sample_sdf`], so base + corner offset + x step is
/// a node of the grid; a window is read only where all its 16 floats are inside `data`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn row_body<const D: usize, const WINDOW: u8>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
) -> RowDone {
    let nx = out.len();
    let lanes = nx / 8 * 8;
    // chunks of eight from the row's start, and one more ending at the row's end where it
    // does not end on a chunk (overlapping the last: the same values again)
    let tail = (lanes < nx && nx >= 8).then_some(nx - 8);
    let mut done = RowDone {
        nodes: if tail.is_some() { nx } else { lanes },
        eights: 0,
        windows: 0,
    };
    for i0 in (0..lanes).step_by(8).chain(tail) {
        done.windows += chunk8::<D, WINDOW>(st, data, idx, disp, out, i0) as usize;
        done.eights += 1;
    }
    done
}

/// [`row_body`] sixteen nodes at a time (AVX-512): chunks whose 16 positions share their rows
/// on axes 1..D and whose x-cells lie within 30 of the first lane's blend from a 32-float
/// window of each row (two loads, `vpermt2ps` on 512-bit registers), so the per-chunk work
/// of locating and weighting serves twice the nodes; any other chunk is done as two chunks of
/// eight ([`chunk8`]). Same arithmetic, same values. Rows shorter than 16 take [`row_body`].
///
/// # Safety
/// As [`row_body`]; the CPU must have AVX2, FMA, AVX-512F and AVX-512VL.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
unsafe fn row16_avx512<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
) -> RowDone {
    use std::arch::x86_64::*;
    let nx = out.len();
    if nx < 16 || st.dims[0] < 2 {
        return row_body::<D, { Window::Avx512 as u8 }>(st, data, idx, disp, out);
    }
    let half = 1usize << (D - 1);
    let iota = _mm512_setr_ps(
        0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0,
    );
    let zero = _mm512_setzero_ps();
    let ptr = data.as_ptr();
    let window_end = st.offsets[(half - 1) << 1] + 32;
    let lanes = nx / 16 * 16;
    let tail = (lanes < nx).then_some(nx - 16);
    let lane0 = |v: __m512i| _mm512_broadcastd_epi32(_mm512_castsi512_si128(v));
    let mut done = RowDone {
        nodes: nx,
        eights: 0,
        windows: 0,
    };
    for i0 in (0..lanes).step_by(16).chain(tail) {
        done.eights += 2;
        let mut base = _mm512_setzero_si512();
        let mut d2 = zero;
        let mut frac = [zero; D];
        let mut ix = _mm512_setzero_si512();
        for a in 0..D {
            let at = if a == 0 {
                _mm512_add_ps(_mm512_set1_ps(i0 as f32), iota)
            } else {
                _mm512_set1_ps(idx[a] as f32)
            };
            let q = _mm512_sub_ps(at, _mm512_loadu_ps(disp.as_ptr().add(a * nx + i0)));
            // as `locate_axis`
            let x = _mm512_min_ps(_mm512_max_ps(q, zero), _mm512_set1_ps(st.hi[a]));
            let i = _mm512_min_epi32(_mm512_cvttps_epi32(x), _mm512_set1_epi32(st.imax[a] as i32));
            base = _mm512_add_epi32(
                base,
                _mm512_mullo_epi32(i, _mm512_set1_epi32(st.strides[a] as i32)),
            );
            frac[a] = _mm512_sub_ps(x, _mm512_cvtepi32_ps(i));
            if a == 0 {
                ix = i;
            }
            let e = _mm512_mul_ps(_mm512_sub_ps(q, x), _mm512_set1_ps(st.spacing[a]));
            d2 = _mm512_fmadd_ps(e, e, d2);
        }
        let first = _mm_cvtsi128_si32(_mm512_castsi512_si128(base)) as usize;
        let dx = _mm512_sub_epi32(ix, lane0(ix));
        let rows = _mm512_sub_epi32(base, ix);
        let ok = _mm512_cmpeq_epi32_mask(rows, lane0(rows)) == 0xffff
            && _mm512_cmple_epu32_mask(dx, _mm512_set1_epi32(30)) == 0xffff
            && first + window_end <= data.len();
        if !ok {
            // as two chunks of eight, from the positions located here
            for (h, i) in [(0, i0), (1, i0 + 8)] {
                let (lo256, hi256) = (
                    |v: __m512| _mm512_castps512_ps256(v),
                    |v: __m512| _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v))),
                );
                let (lo_i, hi_i) = (
                    |v: __m512i| _mm512_castsi512_si256(v),
                    |v: __m512i| _mm512_extracti64x4_epi64::<1>(v),
                );
                let cells = if h == 0 {
                    Cells8 {
                        base: lo_i(base),
                        ix: lo_i(ix),
                        frac: frac.map(lo256),
                        d2: lo256(d2),
                    }
                } else {
                    Cells8 {
                        base: hi_i(base),
                        ix: hi_i(ix),
                        frac: frac.map(hi256),
                        d2: hi256(d2),
                    }
                };
                done.windows +=
                    blend8::<D, { Window::Avx512 as u8 }>(st, data, cells, out, i) as usize;
            }
            continue;
        }
        // the multilinear weights of the x-pairs, as `pair_weights`
        let mut w = [zero; 8];
        w[0] = _mm512_set1_ps(1.0);
        let mut len = 1;
        for f in frac.iter().skip(1) {
            for c in 0..len {
                w[c + len] = _mm512_mul_ps(w[c], *f);
                w[c] = _mm512_sub_ps(w[c], w[c + len]);
            }
            len *= 2;
        }
        let dx1 = _mm512_add_epi32(dx, _mm512_set1_epi32(1));
        let mut acc = zero;
        for (c, wc) in w.iter().enumerate().take(half) {
            let row = ptr.add(first + st.offsets[c << 1]);
            let (lo, hi) = (_mm512_loadu_ps(row), _mm512_loadu_ps(row.add(16)));
            let p0 = _mm512_permutex2var_ps(lo, dx, hi);
            let p1 = _mm512_permutex2var_ps(lo, dx1, hi);
            let v = _mm512_fmadd_ps(frac[0], _mm512_sub_ps(p1, p0), p0);
            acc = _mm512_fmadd_ps(*wc, v, acc);
        }
        // ψ + sign(ψ)·distance to the box (0 inside)
        let dist = _mm512_sqrt_ps(d2);
        let sign = _mm512_and_si512(_mm512_castps_si512(acc), _mm512_set1_epi32(i32::MIN));
        let signed = _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(dist), sign));
        _mm512_storeu_ps(out.as_mut_ptr().add(i0), _mm512_add_ps(acc, signed));
        done.windows += 2;
    }
    done
}

/// Nodes `i0..i0 + 8` of [`row_body`]'s row; returns whether it took the window path.
///
/// # Safety
/// As [`row_body`], and `i0 + 8 ≤ out.len()`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn chunk8<const D: usize, const WINDOW: u8>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    disp: &[f32],
    out: &mut [f32],
    i0: usize,
) -> bool {
    use std::arch::x86_64::*;
    let nx = out.len();
    let iota = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let zero = _mm256_setzero_ps();
    let mut base = _mm256_setzero_si256();
    let mut d2 = zero;
    let mut frac = [zero; D];
    let mut ix = _mm256_setzero_si256();
    for a in 0..D {
        let at = if a == 0 {
            _mm256_add_ps(_mm256_set1_ps(i0 as f32), iota)
        } else {
            _mm256_set1_ps(idx[a] as f32)
        };
        let q = _mm256_sub_ps(at, _mm256_loadu_ps(disp.as_ptr().add(a * nx + i0)));
        let (x, f) = locate_axis(st, a, q, &mut base);
        if a == 0 {
            ix = _mm256_cvtps_epi32(_mm256_sub_ps(x, f));
        }
        frac[a] = f;
        let e = _mm256_mul_ps(_mm256_sub_ps(q, x), _mm256_set1_ps(st.spacing[a]));
        d2 = _mm256_fmadd_ps(e, e, d2);
    }
    blend8::<D, WINDOW>(st, data, Cells8 { base, ix, frac, d2 }, out, i0)
}

/// Eight located positions: the floor nodes' linear indices and x-cells, the fractions, and
/// the squared distance outside the grid.
#[cfg(target_arch = "x86_64")]
struct Cells8<const D: usize> {
    base: std::arch::x86_64::__m256i,
    ix: std::arch::x86_64::__m256i,
    frac: [std::arch::x86_64::__m256; D],
    d2: std::arch::x86_64::__m256,
}

/// The blend and store of [`chunk8`] for located positions; returns whether it took the
/// window path.
///
/// # Safety
/// As [`chunk8`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn blend8<const D: usize, const WINDOW: u8>(
    st: &Stencil<D>,
    data: &[f32],
    cells: Cells8<D>,
    out: &mut [f32],
    i0: usize,
) -> bool {
    use std::arch::x86_64::*;
    let Cells8 { base, ix, frac, d2 } = cells;
    let half = 1usize << (D - 1);
    let step = _mm256_set1_epi32((st.dims[0] > 1) as i32);
    let zero = _mm256_setzero_ps();
    let sign = _mm256_set1_ps(-0.0);
    // x-neighbours are adjacent floats when x has two nodes or more
    let paired = st.dims[0] > 1;
    let order = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
    let ptr = data.as_ptr();
    // the window path reads 16 floats from each row's first corner on
    let window_end = st.offsets[(half - 1) << 1] + 16;
    let w = pair_weights(&frac);
    let mut acc = zero;
    // the window path: every lane's cells on axes 1..D those of lane 0, its x-cell 0..=14
    // cells after lane 0's, and the 16 floats of each row inside the grid
    let window = if WINDOW != Window::Off as u8 && paired {
        let first = _mm256_cvtsi256_si32(base) as usize;
        let dx = _mm256_sub_epi32(ix, _mm256_broadcastd_epi32(_mm256_castsi256_si128(ix)));
        let rows = _mm256_sub_epi32(base, ix);
        let same = _mm256_cmpeq_epi32(rows, _mm256_broadcastd_epi32(_mm256_castsi256_si128(rows)));
        let near = _mm256_andnot_si256(
            _mm256_cmpgt_epi32(dx, _mm256_set1_epi32(14)),
            _mm256_cmpgt_epi32(dx, _mm256_set1_epi32(-1)),
        );
        let ok = _mm256_movemask_epi8(_mm256_and_si256(same, near)) == -1
            && first + window_end <= data.len();
        ok.then_some((first, dx))
    } else {
        None
    };
    if let Some((first, dx)) = window {
        let dx1 = _mm256_add_epi32(dx, _mm256_set1_epi32(1));
        // lanes whose corner lies in the window's upper eight floats (the AVX2 form)
        let seven = _mm256_set1_epi32(7);
        let upper = _mm256_castsi256_ps(_mm256_cmpgt_epi32(dx, seven));
        let upper1 = _mm256_castsi256_ps(_mm256_cmpgt_epi32(dx1, seven));
        for (c, wc) in w.iter().enumerate().take(half) {
            let row = ptr.add(first + st.offsets[c << 1]);
            let (lo, hi) = (_mm256_loadu_ps(row), _mm256_loadu_ps(row.add(8)));
            let (p0, p1) = if WINDOW == Window::Avx512 as u8 {
                (
                    _mm256_permutex2var_ps(lo, dx, hi),
                    _mm256_permutex2var_ps(lo, dx1, hi),
                )
            } else {
                (pick16(lo, hi, dx, upper), pick16(lo, hi, dx1, upper1))
            };
            let v = _mm256_fmadd_ps(frac[0], _mm256_sub_ps(p1, p0), p0);
            acc = _mm256_fmadd_ps(*wc, v, acc);
        }
    } else if paired {
        // each x-pair (p0, p1) is gathered as one 64-bit element, four lanes per gather (half
        // the loads of two 8-lane gathers); de-interleaving leaves the lanes in the order
        // 0 1 4 5 2 3 6 7, so the fractions and weights are put in that order too and the
        // result is put back (the order is its own inverse)
        let fx = _mm256_permutevar8x32_ps(frac[0], order);
        for (c, wc) in w.iter().enumerate().take(half) {
            let at = _mm256_add_epi32(base, _mm256_set1_epi32(st.offsets[c << 1] as i32));
            let lo = _mm256_i32gather_pd::<4>(ptr.cast(), _mm256_castsi256_si128(at));
            let hi = _mm256_i32gather_pd::<4>(ptr.cast(), _mm256_extracti128_si256::<1>(at));
            let (lo, hi) = (_mm256_castpd_ps(lo), _mm256_castpd_ps(hi));
            let p0 = _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi);
            let p1 = _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi);
            let v = _mm256_fmadd_ps(fx, _mm256_sub_ps(p1, p0), p0);
            acc = _mm256_fmadd_ps(_mm256_permutevar8x32_ps(*wc, order), v, acc);
        }
        acc = _mm256_permutevar8x32_ps(acc, order);
    } else {
        for (c, wc) in w.iter().enumerate().take(half) {
            let at = _mm256_add_epi32(base, _mm256_set1_epi32(st.offsets[c << 1] as i32));
            let p0 = _mm256_i32gather_ps::<4>(ptr, at);
            let p1 = _mm256_i32gather_ps::<4>(ptr, _mm256_add_epi32(at, step));
            let v = _mm256_fmadd_ps(frac[0], _mm256_sub_ps(p1, p0), p0);
            acc = _mm256_fmadd_ps(*wc, v, acc);
        }
    }
    // ψ + sign(ψ)·distance to the box (0 inside)
    let dist = _mm256_sqrt_ps(d2);
    let signed = _mm256_or_ps(dist, _mm256_and_ps(acc, sign));
    _mm256_storeu_ps(out.as_mut_ptr().add(i0), _mm256_add_ps(acc, signed));
    window.is_some()
}

/// The floats `idx` (0..=15, per lane) of the sixteen in `lo` then `hi`, on AVX2: each
/// register permuted by the index's low three bits, and the lanes with `upper` (index > 7) taken
/// from `hi` — what AVX-512VL's `vpermt2ps` does in one instruction, and the same values.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn pick16(
    lo: std::arch::x86_64::__m256,
    hi: std::arch::x86_64::__m256,
    idx: std::arch::x86_64::__m256i,
    upper: std::arch::x86_64::__m256,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    _mm256_blendv_ps(
        _mm256_permutevar8x32_ps(lo, idx),
        _mm256_permutevar8x32_ps(hi, idx),
        upper,
    )
}

/// `out[j·D..(j+1)·D] = u(q_j)` for the `n = out.len() / D` positions `q_j` (index units,
/// component-major in `q`: `q[a·n + j]`), `u` a `D`-component field (components innermost),
/// multilinear and constant outside the grid ([`Stencil::sample_vec`]). In 4D on AVX2+FMA the
/// 16 corners are read as 8 x-pairs of 8 contiguous values, eight positions at a time;
/// elsewhere, and for grids too large for 32-bit indices, the scalar path runs.
pub(crate) fn sample_vec_at<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    q: &[f32],
    out: &mut [f32],
) {
    let n = out.len() / D;
    assert_eq!(out.len(), n * D, "output is not whole nodes");
    assert_eq!(q.len(), n * D, "positions do not match the output");
    assert_eq!(
        data.len(),
        st.num_nodes() * D,
        "field does not match the stencil"
    );
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    {
        if D == 4 && st.dims[0] > 1 && data.len() < i32::MAX as usize && avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA, D = 4, x has two nodes or more, and the lengths
            // are asserted above (see `vec4_avx2`).
            done = unsafe { vec4_avx2(st, data, q, out) };
            if done < n && n >= 8 {
                // the last eight positions again (overlapping those done) instead of a scalar
                // tail: a 67-node row otherwise spends a third of its time on three nodes
                let mut tq = [0f32; 32];
                for a in 0..4 {
                    tq[a * 8..a * 8 + 8].copy_from_slice(&q[a * n + n - 8..a * n + n]);
                }
                // SAFETY: as above, for eight positions and their 32 outputs.
                unsafe { vec4_avx2(st, data, &tq, &mut out[(n - 8) * 4..]) };
                done = n;
            }
        }
    }
    for j in done..n {
        let p: [f32; D] = std::array::from_fn(|a| q[a * n + j]);
        out[j * D..(j + 1) * D].copy_from_slice(&st.sample_vec(data, &p));
    }
}

/// Eight positions at a time of [`sample_vec_at`] for D = 4; returns how many it did.
///
/// # Safety
/// Needs AVX2 and FMA, `D == 4`, `st.dims[0] ≥ 2`, `data.len() == 4·st.num_nodes() < i32::MAX`,
/// `q.len() == out.len()`. Cell indices are clamped to 0..=n−2 on axes with n ≥ 2 (0 otherwise),
/// so the x-pair at base + corner offset is two nodes of the grid: 8 values in bounds.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vec4_avx2<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    q: &[f32],
    out: &mut [f32],
) -> usize {
    use std::arch::x86_64::*;
    let n = out.len() / D;
    let lanes = n / 8 * 8;
    let zero = _mm256_setzero_ps();
    let ptr = data.as_ptr();
    let mut base = [0i32; 8];
    let mut fx = [0f32; 8];
    let mut wk = [[0f32; 8]; 8];
    let mut j0 = 0;
    while j0 < lanes {
        let mut b = _mm256_setzero_si256();
        let mut frac = [zero; D];
        for a in 0..D {
            let qa = _mm256_loadu_ps(q.as_ptr().add(a * n + j0));
            frac[a] = locate_axis(st, a, qa, &mut b).1;
        }
        let w = pair_weights(&frac);
        _mm256_storeu_si256(base.as_mut_ptr().cast(), b);
        _mm256_storeu_ps(fx.as_mut_ptr(), frac[0]);
        for (k, wv) in w.iter().enumerate() {
            _mm256_storeu_ps(wk[k].as_mut_ptr(), *wv);
        }
        for l in 0..8 {
            // one x-pair = the 4 components of the lower node, then of the upper node
            let mut acc = zero;
            for (k, wrow) in wk.iter().enumerate() {
                let at = (base[l] as usize + st.offsets[k << 1]) * 4;
                let pair = _mm256_loadu_ps(ptr.add(at));
                acc = _mm256_fmadd_ps(_mm256_set1_ps(wrow[l]), pair, acc);
            }
            let f = _mm256_set1_ps(fx[l]);
            let lo = _mm256_castps256_ps128(acc);
            let hi = _mm256_extractf128_ps::<1>(acc);
            // (1 − fx)·lo + fx·hi
            let r = _mm_fmadd_ps(_mm256_castps256_ps128(f), _mm_sub_ps(hi, lo), lo);
            _mm_storeu_ps(out.as_mut_ptr().add((j0 + l) * 4), r);
        }
        j0 += 8;
    }
    lanes
}

/// The sampling terms one displacement `disp` (index units) shares across every node it moves:
/// per axis the cell shift s_a = ⌊−disp_a⌋ and fraction f_a = −disp_a − s_a (node i lies in
/// cell i + s_a at fraction f_a), and the 2^D multilinear weights, split by the x-corner.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shift<const D: usize> {
    disp: [f32; D],
    s: [i64; D],
    f: [f32; D],
    /// the weights over axes 1..D, and those times 1 − f_0 and f_0
    w: [f32; 8],
    lo: [f32; 8],
    hi: [f32; 8],
}

/// The 2^(D−1) multilinear weights over axes 1..D for fractions `frac` (frac[0] unused): the
/// even corners of [`Stencil::weights`] with no fraction along x.
#[inline(always)]
fn yzt_weights<const D: usize>(frac: &[f32; D]) -> [f32; 8] {
    let mut f = *frac;
    f[0] = 0.0;
    let w = Stencil::<D>::weights(&f);
    std::array::from_fn(|c| if c < 1 << (D - 1) { w[c << 1] } else { 0.0 })
}

impl<const D: usize> Shift<D> {
    pub(crate) fn new(disp: [f32; D]) -> Self {
        let s: [f32; D] = std::array::from_fn(|a| (-disp[a]).floor());
        let f: [f32; D] = std::array::from_fn(|a| -disp[a] - s[a]);
        let w = yzt_weights(&f);
        Shift {
            disp,
            s: std::array::from_fn(|a| s[a] as i64),
            f,
            w,
            lo: std::array::from_fn(|c| w[c] * (1.0 - f[0])),
            hi: std::array::from_fn(|c| w[c] * f[0]),
        }
    }
}

/// `row[i] = ψ(q)` for the nodes i in `run` of the x-row at `idx` (idx[0] ignored), every node
/// displaced by the same vector `sh` (index units): q = (i − disp_0, idx_1 − disp_1, …), ψ
/// extrapolated outside the grid as in [`Stencil::sample_sdf`]. With one displacement the cell
/// fractions are the same for all nodes and the corners of consecutive nodes are consecutive in
/// memory, so the blend runs eight nodes at a time on plain loads with the shared weights of
/// `sh`. A row whose cells on axes 1..D are clamped to the grid recomputes those weights; nodes
/// whose x-position leaves the grid's cells, and grids one node wide along x, take the scalar
/// sampler. Eight nodes are stored at a time, so up to seven values of `row` after the run are
/// overwritten: call it for the runs of a row in increasing order. Call it inside
/// [`maybe_avx2`] for 256-bit vectors.
#[inline(always)]
pub(crate) fn sample_sdf_shifted<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    sh: &Shift<D>,
    row: &mut [f32],
    run: std::ops::Range<usize>,
) {
    assert_eq!(
        data.len(),
        st.num_nodes(),
        "field does not match the stencil"
    );
    let disp = &sh.disp;
    let at = |i: usize| -> [f32; D] {
        std::array::from_fn(|a| (if a == 0 { i } else { idx[a] }) as f32 - disp[a])
    };
    if st.dims[0] < 2 {
        for i in run {
            row[i] = st.sample_sdf(data, &at(i));
        }
        return;
    }
    // axes 1..D: the shared cells and weights where the row's cells are inner ones
    let mut base = 0usize;
    let mut inner = true;
    for a in 1..D {
        let c = idx[a] as i64 + sh.s[a];
        if st.dims[a] < 2 || c < 0 || c > st.imax[a] as i64 {
            inner = false;
            break;
        }
        base += c as usize * st.strides[a];
    }
    if inner {
        return blend_x(st, data, base, 0.0, sh.s[0], &sh.lo, &sh.hi, row, run, at);
    }
    // else located over axes 1..D (x at node 0, which adds nothing), the same for every node
    // of the run
    let mut q = at(0);
    q[0] = 0.0;
    let (base, frac, d2) = st.locate_outside(&q);
    let w = yzt_weights(&frac);
    let fx = -disp[0] - sh.s[0] as f32;
    let lo: [f32; 8] = std::array::from_fn(|c| w[c] * (1.0 - fx));
    let hi: [f32; 8] = std::array::from_fn(|c| w[c] * fx);
    blend_x(st, data, base, d2.sqrt(), sh.s[0], &lo, &hi, row, run, at);
}

/// Where one row of a run samples over axes 1..D: the linear index of its cell's first node
/// over those axes, the 2^(D−1) multilinear weights, and the squared world distance from the
/// row's position to the grid box along them (0 inside).
#[derive(Debug, Clone, Copy)]
struct RowCell {
    base: usize,
    w: [f32; 8],
    d2: f32,
}

/// [`RowCell`] of the row at `idx` displaced by `sh`: the shift's own cells and weights on the
/// axes where its cell is an inner one, else clamped to the grid as in
/// [`Stencil::sample_sdf`] (which then also measures the distance outside).
#[inline(always)]
fn locate_row<const D: usize>(st: &Stencil<D>, idx: &[usize; D], sh: &Shift<D>) -> RowCell {
    let (mut base, mut d2, mut clamped) = (0usize, 0f32, false);
    let mut frac = [0f32; D];
    for a in 1..D {
        let c = idx[a] as i64 + sh.s[a];
        if st.dims[a] >= 2 && c >= 0 && c <= st.imax[a] as i64 {
            base += c as usize * st.strides[a];
            frac[a] = sh.f[a];
        } else {
            clamped = true;
            let (i, f, e) = st.locate_on(a, idx[a] as f32 - sh.disp[a]);
            d2 += e * e;
            frac[a] = f;
            base += i * st.strides[a];
        }
    }
    let w = if clamped { yzt_weights(&frac) } else { sh.w };
    RowCell { base, w, d2 }
}

/// The regions' runs along one x-row (at `idx`): `runs` (first node, end, region k along x),
/// `shifts[j_row + k]` the displacement of region k (index units), ψ extrapolated outside the
/// grid as in [`Stencil::sample_sdf`]. Where the CPU has AVX2 and FMA, one vector holds eight
/// nodes of the row and the run's 2^D weights serve the whole vector, on plain loads. Nodes
/// whose x-position lies up to one cell outside the grid's cells, and rows clamped to the grid
/// on axes 1..D, stay in the vector path (per-lane x weights, the distance outside added); only
/// runs reaching further out, and grids one node wide along x, take [`sample_sdf_shifted`].
/// Up to seven values after a run may be overwritten: call it for the runs of a row in
/// increasing order ([`sample_block`] does the rows of a region at once where they are inner).
pub(crate) fn sample_rows<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    runs: &[(usize, usize, usize)],
    shifts: &[Shift<D>],
    j_row: usize,
    row: &mut [f32],
) {
    let nx = st.dims[0];
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() && nx >= 2 && data.len() == st.num_nodes() && row.len() == nx {
        // SAFETY: AVX2 and FMA are there (checked); `rows_avx2` checks every run's loads
        // against the grid and stores only into the row, whose length is checked above.
        unsafe { rows_avx2(st, data, idx, runs, shifts, j_row, row) };
        return;
    }
    for &(i0, i1, k) in runs {
        sample_sdf_shifted(st, data, idx, &shifts[j_row + k], row, i0..i1);
    }
}

/// [`sample_rows`] with AVX2 and FMA.
///
/// # Safety
/// Needs AVX2 and FMA, `data.len() == st.num_nodes()` and a row of the grid's x-length (≥ 2).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_avx2<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    runs: &[(usize, usize, usize)],
    shifts: &[Shift<D>],
    j_row: usize,
    row: &mut [f32],
) {
    let nx = st.dims[0] as i64;
    for &(i0, i1, k) in runs {
        let sh = &shifts[j_row + k];
        let (j0, j1) = (i0 as i64 + sh.s[0], i1 as i64 - 1 + sh.s[0]);
        // cells up to one node outside along x stay in the vector path
        let x_ok = j0 >= -1 && j1 < nx;
        if !(x_ok && run_avx2(st, data, &locate_row(st, idx, sh), sh, i0, i1, row)) {
            sample_sdf_shifted(st, data, idx, sh, row, i0..i1);
        }
    }
}

/// One run of [`rows_avx2`], eight nodes per vector. Returns false, having stored nothing,
/// where the run's loads would leave the grid's data.
///
/// # Safety
/// As [`rows_avx2`]; the run's x-cells within −1..=n−1.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn run_avx2<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    cell: &RowCell,
    sh: &Shift<D>,
    i0: usize,
    i1: usize,
    row: &mut [f32],
) -> bool {
    use std::arch::x86_64::*;
    let half = 1usize << (D - 1);
    let nx = st.dims[0];
    let far = st.offsets[(half - 1) << 1];
    let offs: [usize; 8] = std::array::from_fn(|c| if c < half { st.offsets[c << 1] } else { 0 });
    let j0 = i0 as i64 + sh.s[0];
    let p = cell.base as i64 + j0;
    // the last chunk's loads reach p + span + far
    let span = (i1 - i0).div_ceil(8) * 8;
    if p < 0 || p as usize + far + span + 1 > data.len() {
        return false;
    }
    let p = p as usize;
    let src = data.as_ptr();
    let fx = sh.f[0];
    // nodes outside the cells along x, or a row outside along axes 1..D: per-lane terms
    let edge = j0 < 0 || i1 as i64 - 1 + sh.s[0] > nx as i64 - 2 || cell.d2 > 0.0;
    let iota = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let lx = (_mm256_set1_ps(1.0 - fx), _mm256_set1_ps(fx));
    let w: [__m256; 8] = std::array::from_fn(|c| _mm256_set1_ps(cell.w[c]));
    let mut i = i0;
    while i < i1 {
        let a = corner_sums::<D, false>(src.add(p + (i - i0)), &offs, 0, &w);
        let jf = (j0 + (i - i0) as i64) as f32;
        let v = blend_lanes(st, edge, jf, iota, a, lx, cell.d2);
        if i + 8 <= nx {
            _mm256_storeu_ps(row[i..i + 8].as_mut_ptr(), v);
        } else {
            let mut t = [0f32; 8];
            _mm256_storeu_ps(t.as_mut_ptr(), v);
            row[i..].copy_from_slice(&t[..nx - i]);
        }
        i += 8;
    }
    true
}

/// The x-blend of [`corner_sums`]' lower and upper sums `a`, `(1 − f_x, f_x)` in `lx`; with
/// `edge`, per lane: lane cells j = `jf` + `iota` below 0 take node 0 (the upper corner), above
/// n − 2 node n − 1 (the lower one), each with its distance along x, and then `d2` (the
/// squared distance outside along axes 1..D) is added as in [`Stencil::sample_sdf`].
///
/// # Safety
/// AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn blend_lanes<const D: usize>(
    st: &Stencil<D>,
    edge: bool,
    jf: f32,
    iota: std::arch::x86_64::__m256,
    a: (std::arch::x86_64::__m256, std::arch::x86_64::__m256),
    lx: (std::arch::x86_64::__m256, std::arch::x86_64::__m256),
    d2: f32,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let ((a0, a1), (lo_in, hi_in)) = (a, lx);
    if !edge {
        return _mm256_fmadd_ps(hi_in, a1, _mm256_mul_ps(lo_in, a0));
    }
    let j = _mm256_add_ps(_mm256_set1_ps(jf), iota);
    let left = _mm256_cmp_ps::<_CMP_LT_OQ>(j, _mm256_setzero_ps());
    let right = _mm256_cmp_ps::<_CMP_GT_OQ>(j, _mm256_set1_ps(st.dims[0] as f32 - 2.0));
    let one = _mm256_set1_ps(1.0);
    let zero = _mm256_setzero_ps();
    let lo = _mm256_blendv_ps(_mm256_blendv_ps(lo_in, zero, left), one, right);
    let hi = _mm256_blendv_ps(_mm256_blendv_ps(hi_in, one, left), zero, right);
    let v = _mm256_fmadd_ps(hi, a1, _mm256_mul_ps(lo, a0));
    let x = _mm256_add_ps(j, hi_in);
    let xc = _mm256_min_ps(_mm256_max_ps(x, zero), _mm256_set1_ps(st.hi[0]));
    let e = _mm256_mul_ps(_mm256_sub_ps(x, xc), _mm256_set1_ps(st.spacing[0]));
    let dist = _mm256_sqrt_ps(_mm256_fmadd_ps(e, e, _mm256_set1_ps(d2)));
    let sign = _mm256_and_ps(v, _mm256_set1_ps(-0.0));
    _mm256_add_ps(v, _mm256_or_ps(dist, sign))
}

/// The blend over axes 1..D of the corner rows from `r` on (`offs`: the 2^(D−1) rows' offsets,
/// `w` their weights): eight consecutive floats of each row and the eight after them (the
/// lower and upper x-corners), or (`PAIR`) four of each row and the four `dy` further. Four
/// chains of sums (even and odd corner rows, lower and upper x-node), so that a run's few
/// chunks do not wait on one long chain of dependent multiply-adds.
///
/// # Safety
/// AVX2 and FMA; every row's 9 floats (`PAIR`: 5 floats at 0 and at `dy`) from `r` readable.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn corner_sums<const D: usize, const PAIR: bool>(
    r0: *const f32,
    offs: &[usize; 8],
    dy: usize,
    w: &[std::arch::x86_64::__m256; 8],
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_setzero_ps(); 4];
    for c in 0..1usize << (D - 1) {
        let r = r0.add(offs[c]);
        let (v0, v1) = if PAIR {
            (
                _mm256_loadu2_m128(r.add(dy), r),
                _mm256_loadu2_m128(r.add(dy + 1), r.add(1)),
            )
        } else {
            (_mm256_loadu_ps(r), _mm256_loadu_ps(r.add(1)))
        };
        let k = 2 * (c & 1);
        acc[k] = _mm256_fmadd_ps(w[c], v0, acc[k]);
        acc[k + 1] = _mm256_fmadd_ps(w[c], v1, acc[k + 1]);
    }
    (_mm256_add_ps(acc[0], acc[2]), _mm256_add_ps(acc[1], acc[3]))
}

/// The nodes `run` of the rows `rows` of the (x, y)-plane at `idx` (idx[0] and idx[1]
/// ignored; `plane` its nx·ny values), every node displaced by the same vector `sh` (index
/// units), as [`sample_rows`] gives them, for the rows whose cells on axes 1..D are inner ones
/// (no clamping there): returns those rows (a sub-range, perhaps empty, in which case nothing
/// is stored; always empty without AVX2 and FMA, or where x-cells reach beyond one node
/// outside the grid). One block of a refinement region in a plane: its weights are set up once
/// for all its rows (runs are 4–5 nodes long at the paper's refinement size, so a per-row
/// set-up costs as much as the blend), four nodes of two rows per vector in runs up to four
/// long, eight of one row otherwise. Up to seven values of a row after the run may be
/// overwritten: call it for the runs of a row in increasing order.
#[inline(always)]
pub(crate) fn sample_block<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    idx: &[usize; D],
    rows: std::ops::Range<usize>,
    run: std::ops::Range<usize>,
    sh: &Shift<D>,
    plane: &mut [f32],
) -> std::ops::Range<usize> {
    let none = rows.start..rows.start;
    #[cfg(target_arch = "x86_64")]
    {
        if D < 2 || rows.is_empty() || run.is_empty() || !avx2_fma() {
            return none;
        }
        let (nx, ny) = (st.dims[0], st.dims[1]);
        let fits = data.len() == st.num_nodes() && plane.len() == nx * ny;
        if !fits || rows.end > ny || run.end > nx || nx < 2 || ny < 2 {
            return none;
        }
        let cell = |a: usize, i: usize| i as i64 + sh.s[a];
        // axes 2..D: the plane's cell inner; y: the rows whose cells are; x: within −1..=n−1
        let inner =
            |a: usize| st.dims[a] >= 2 && (0..=st.imax[a] as i64).contains(&cell(a, idx[a]));
        let ys = rows.start.max((-sh.s[1]).max(0) as usize)
            ..rows
                .end
                .min((st.imax[1] as i64 - sh.s[1] + 1).max(0) as usize);
        let (j0, j1) = (cell(0, run.start), cell(0, run.end - 1));
        if ys.is_empty() || !(2..D).all(inner) || j0 < -1 || j1 > nx as i64 - 1 {
            return none;
        }
        let mut lin = j0 + cell(1, ys.start) * st.strides[1] as i64;
        for a in 2..D {
            lin += cell(a, idx[a]) * st.strides[a] as i64;
        }
        // the last row's loads reach its eight-lane chunks' end, one node and the far corner on
        let span = run.len().div_ceil(8) * 8;
        let far = st.offsets[((1usize << (D - 1)) - 1) << 1];
        let last = lin + ((ys.len() - 1) * st.strides[1]) as i64;
        if lin < 0 || last as usize + span + far + 1 > data.len() {
            return none;
        }
        let edge = j0 < 0 || j1 > nx as i64 - 2;
        // SAFETY: AVX2 and FMA are there, every load is inside `data` (checked above: the
        // loads grow with the row and the lane) and the stores stay in the plane's rows.
        unsafe { block_avx2(st, data, lin as usize, ys.clone(), run, j0, edge, sh, plane) };
        return ys;
    }
    #[allow(unreachable_code)]
    none
}

/// [`sample_block`] once checked: `base` the linear index of the first row's first cell, `j0`
/// the run's first x-cell, `edge` whether some x-cells are outside 0..=n−2.
///
/// # Safety
/// As [`sample_block`] checks.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn block_avx2<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    base: usize,
    rows: std::ops::Range<usize>,
    run: std::ops::Range<usize>,
    j0: i64,
    edge: bool,
    sh: &Shift<D>,
    plane: &mut [f32],
) {
    use std::arch::x86_64::*;
    let half = 1usize << (D - 1);
    let nx = st.dims[0];
    let sy = st.strides[1];
    let offs: [usize; 8] = std::array::from_fn(|c| if c < half { st.offsets[c << 1] } else { 0 });
    let w: [__m256; 8] = std::array::from_fn(|c| _mm256_set1_ps(sh.w[c]));
    let fx = sh.f[0];
    let lx = (_mm256_set1_ps(1.0 - fx), _mm256_set1_ps(fx));
    let iota8 = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let iota4 = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0, 3.0);
    let src = data.as_ptr();
    let (i0, len) = (run.start, run.len());
    let out = plane.as_mut_ptr();
    let mut y = rows.start;
    let mut row_base = base;
    while y < rows.end {
        if len <= 4 && y + 1 < rows.end {
            // four nodes of rows y and y + 1
            let a = corner_sums::<D, true>(src.add(row_base), &offs, sy, &w);
            let v = blend_lanes(st, edge, j0 as f32, iota4, a, lx, 0.0);
            let at = y * nx + i0;
            if i0 + 4 <= nx {
                _mm_storeu_ps(out.add(at), _mm256_castps256_ps128(v));
                _mm_storeu_ps(out.add(at + nx), _mm256_extractf128_ps::<1>(v));
            } else {
                let mut t = [0f32; 8];
                _mm256_storeu_ps(t.as_mut_ptr(), v);
                plane[at..at + len].copy_from_slice(&t[..len]);
                plane[at + nx..at + nx + len].copy_from_slice(&t[4..4 + len]);
            }
            y += 2;
            row_base += 2 * sy;
            continue;
        }
        let mut i = 0;
        while i < len {
            let a = corner_sums::<D, false>(src.add(row_base + i), &offs, 0, &w);
            let v = blend_lanes(st, edge, (j0 + i as i64) as f32, iota8, a, lx, 0.0);
            let at = y * nx + i0 + i;
            if i0 + i + 8 <= nx {
                _mm256_storeu_ps(out.add(at), v);
            } else {
                let mut t = [0f32; 8];
                _mm256_storeu_ps(t.as_mut_ptr(), v);
                let m = nx - (i0 + i);
                plane[at..at + m].copy_from_slice(&t[..m]);
            }
            i += 8;
        }
        y += 1;
        row_base += sy;
    }
}

/// The x-part of [`sample_sdf_shifted`]: node i blends the corner rows at `base` from cell
/// i + s with the weights `lo` and `hi`, plus the distance `out_d` outside the grid along axes
/// 1..D; nodes whose cell leaves 0..=n−2 take the scalar sampler at `at(i)`, after the vector
/// chunks (whose stores may reach past them).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn blend_x<const D: usize>(
    st: &Stencil<D>,
    data: &[f32],
    base: usize,
    out_d: f32,
    s: i64,
    lo: &[f32; 8],
    hi: &[f32; 8],
    row: &mut [f32],
    run: std::ops::Range<usize>,
    at: impl Fn(usize) -> [f32; D],
) {
    let half = 1usize << (D - 1);
    let offs: [usize; 8] = std::array::from_fn(|c| if c < half { st.offsets[c << 1] } else { 0 });
    let (start, end) = (run.start, run.end);
    // nodes with 0 ≤ i + s ≤ nx − 2
    let f0 = (-s).clamp(start as i64, end as i64) as usize;
    let f1 = (st.dims[0] as i64 - 1 - s).clamp(f0 as i64, end as i64) as usize;
    let mut i = f0;
    while i < f1 {
        let m = (f1 - i).min(8);
        let p = base + (i as i64 + s) as usize;
        if p + offs[half - 1] + 9 <= data.len() {
            let mut acc = [0f32; 8];
            for c in 0..half {
                let r = &data[p + offs[c]..][..9];
                let (a, b) = (lo[c], hi[c]);
                for l in 0..8 {
                    acc[l] += a * r[l] + b * r[l + 1];
                }
            }
            if out_d > 0.0 {
                for v in &mut acc {
                    *v += out_d.copysign(*v);
                }
            }
            if i + 8 <= row.len() {
                // one 8-wide store; the lanes past the run are rewritten by what follows
                row[i..i + 8].copy_from_slice(&acc);
            } else {
                row[i..i + m].copy_from_slice(&acc[..m]);
            }
        } else {
            for k in i..i + m {
                row[k] = st.sample_sdf(data, &at(k));
            }
        }
        i += m;
    }
    for i in (start..f0).chain(f1..end) {
        row[i] = st.sample_sdf(data, &at(i));
    }
}

/// `out[i] = scale · (t[lo_i] + frac_i · (t[lo_i + step] − t[lo_i]))`: one component row of a
/// linear resampling from the source row `t` ([`super::Resampler::x_rows`]). Sixteen outputs
/// per two-table permutation where the CPU has AVX-512F and `t` has at most 32 values,
/// otherwise one at a time; the same arithmetic (unfused) and values either way.
#[inline(always)]
pub(crate) fn lerp_row(
    t: &[f32],
    lo: &[u32],
    frac: &[f32],
    step: usize,
    scale: f32,
    out: &mut [f32],
) {
    let n = out.len();
    assert!(
        lo.len() >= n && frac.len() >= n,
        "a source node per target node"
    );
    assert!(
        lo[..n].iter().all(|&i| (i as usize) + step < t.len()),
        "source nodes inside the row"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if t.len() <= 32 && avx512() {
            // SAFETY: the CPU has AVX-512F (checked); the lengths and indices are asserted above
            unsafe { lerp_row_avx512(t, lo, frac, step, scale, out) };
            return;
        }
    }
    for ((y, &i0), &f) in out.iter_mut().zip(lo).zip(frac) {
        let (p, q) = (t[i0 as usize], t[i0 as usize + step]);
        *y = scale * (p + f * (q - p));
    }
}

/// # Safety
/// The CPU must have AVX-512F; `t.len() ≤ 32`, `lo` and `frac` at least `out.len()` long, and
/// every `lo_i + step` inside `t`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn lerp_row_avx512(
    t: &[f32],
    lo: &[u32],
    frac: &[f32],
    step: usize,
    scale: f32,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let mut table = [0f32; 32];
    table[..t.len()].copy_from_slice(t);
    let (t0, t1) = (
        _mm512_loadu_ps(table.as_ptr()),
        _mm512_loadu_ps(table.as_ptr().add(16)),
    );
    let (s, st) = (_mm512_set1_ps(scale), _mm512_set1_epi32(step as i32));
    let n = out.len();
    let mut i = 0;
    while i < n {
        let m: __mmask16 = if n - i >= 16 {
            0xffff
        } else {
            (1u16 << (n - i)) - 1
        };
        let i0 = _mm512_maskz_loadu_epi32(m, lo.as_ptr().add(i).cast());
        let f = _mm512_maskz_loadu_ps(m, frac.as_ptr().add(i));
        let p = _mm512_permutex2var_ps(t0, i0, t1);
        let q = _mm512_permutex2var_ps(t0, _mm512_add_epi32(i0, st), t1);
        // not fused, as the scalar loop: the same values on CPUs without AVX-512
        let y = _mm512_mul_ps(s, _mm512_add_ps(p, _mm512_mul_ps(f, _mm512_sub_ps(q, p))));
        _mm512_mask_storeu_ps(out.as_mut_ptr().add(i), m, y);
        i += 16;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    /// A sphere's SDF with a ripple along x, spacing 0.1.
    fn wavy_sphere<const D: usize>(dims: [usize; D]) -> Grid<D> {
        Grid::<D>::from_fn(dims, [0.0; D], [0.1; D], |p| {
            let r: f64 = p.iter().map(|x| (x - 0.4) * (x - 0.4)).sum::<f64>().sqrt();
            (r - 0.3 + 0.05 * (7.0 * p[0]).sin()) as f32
        })
        .unwrap()
    }

    /// The vector path against the scalar one on rows with displacements reaching outside the
    /// grid, in 2D, 3D and 4D, for row lengths that leave a scalar tail.
    fn agrees<const D: usize>(dims: [usize; D]) {
        let g = wavy_sphere(dims);
        let st = Stencil::of(&g);
        let nx = dims[0];
        let mut worst = 0f32;
        for row in 0..g.num_nodes() / nx {
            let idx = st.unlinear(row * nx);
            let disp: Vec<f32> = (0..D * nx)
                .map(|k| 3.0 * ((k * 37 + row * 11) as f32 * 0.37).sin())
                .collect();
            let mut fast = vec![0f32; nx];
            let mut slow = vec![0f32; nx];
            sample_sdf_row(&st, g.data(), &idx, &disp, &mut fast);
            scalar(&st, g.data(), &idx, &disp, &mut slow, 0);
            for (a, b) in fast.iter().zip(&slow) {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst < 2e-6, "{dims:?}: {worst}");
    }

    /// The 4D vector sampler against [`Stencil::sample_vec`] at positions inside and outside
    /// the grid, with a partial last eight (an overlapping chunk); 2D and 3D take the scalar path.
    fn vec_agrees<const D: usize>(dims: [usize; D]) {
        let g = Grid::<D>::from_fn_comps(dims, [0.0; D], [0.1; D], D, |p, o| {
            for (k, v) in o.iter_mut().enumerate() {
                *v = ((k + 1) as f64 * p[0] + (3.0 * p[D - 1]).sin() - p[1] * p[1]) as f32;
            }
        })
        .unwrap();
        let st = Stencil::of(&g);
        let n = 203;
        let q: Vec<f32> = (0..D * n)
            .map(|k| {
                let a = k / n;
                (dims[a] as f32 + 2.0) * (0.5 + 0.6 * ((k * 31) as f32 * 0.13).sin()) - 1.0
            })
            .collect();
        let mut fast = vec![0f32; n * D];
        sample_vec_at(&st, g.data(), &q, &mut fast);
        let mut worst = 0f32;
        for j in 0..n {
            let p: [f32; D] = std::array::from_fn(|a| q[a * n + j]);
            let slow = st.sample_vec(g.data(), &p);
            for k in 0..D {
                worst = worst.max((fast[j * D + k] - slow[k]).abs());
            }
        }
        assert!(worst < 2e-6, "{dims:?}: {worst}");
    }

    #[test]
    fn vector_fields_match_the_scalar_sampler() {
        vec_agrees([7, 5, 4, 6]);
        vec_agrees([2, 3, 1, 4]);
        vec_agrees([9, 5, 4]);
        vec_agrees([9, 5]);
    }

    /// The window paths (AVX2: eight lanes; AVX-512: sixteen, eight in rows shorter than 16
    /// and where a sixteen fails) against the gathers and the scalar sampler on smooth
    /// displacements, where most chunks share their rows, and on rough ones near the grid's
    /// end, where some cannot: the same values bit for bit, and both kinds of chunk seen.
    fn windows_agree<const D: usize>(dims: [usize; D]) -> (usize, usize) {
        let g = wavy_sphere(dims);
        let st = Stencil::of(&g);
        let nx = dims[0];
        let (mut windows, mut chunks) = (0, 0);
        for row in 0..g.num_nodes() / nx {
            let idx = st.unlinear(row * nx);
            let smooth = row % 3 != 0;
            let disp: Vec<f32> = (0..D * nx)
                .map(|k| {
                    let (a, i) = (k / nx, k % nx);
                    if smooth {
                        0.7 * (a as f32 + 1.0) + 0.03 * i as f32 + 0.2 * (row as f32 * 0.3).sin()
                    } else {
                        -2.0 + 2.5 * ((k * 37 + row * 11) as f32 * 0.37).sin()
                    }
                })
                .collect();
            let (mut a, mut b, mut c) = (vec![0f32; nx], vec![0f32; nx], vec![0f32; nx]);
            let mut slow = vec![0f32; nx];
            // SAFETY: AVX2 and FMA checked by the caller; lengths as `sample_sdf_row` asserts
            let db = unsafe {
                row_avx2::<D, { Window::Avx2 as u8 }>(&st, g.data(), &idx, &disp, &mut b)
            };
            // the same chunks with gathers only
            let dc =
                unsafe { row_avx2::<D, { Window::Off as u8 }>(&st, g.data(), &idx, &disp, &mut c) };
            assert_eq!((dc.nodes, dc.windows), (db.nodes, 0));
            scalar(&st, g.data(), &idx, &disp, &mut slow, 0);
            let da = if avx512() {
                // SAFETY: AVX-512F/VL checked
                Some(unsafe { row16_avx512(&st, g.data(), &idx, &disp, &mut a) })
            } else {
                None
            };
            for i in 0..db.nodes {
                let at = format!("{dims:?} row {row} node {i}");
                assert_eq!(b[i].to_bits(), c[i].to_bits(), "{at}");
                if da.is_some() {
                    assert_eq!(a[i].to_bits(), b[i].to_bits(), "{at}");
                }
                assert!((b[i] - slow[i]).abs() < 2e-6, "{at}");
            }
            windows += db.windows + da.map_or(0, |d| d.windows);
            chunks += db.eights + da.map_or(0, |d| d.eights);
        }
        (windows, chunks)
    }

    #[test]
    fn window_path_matches_the_gathers() {
        if !avx2_fma() {
            eprintln!("no AVX2/FMA on this CPU: the vector paths do not run here");
            return;
        }
        for (w, c) in [
            windows_agree([21, 5]),
            windows_agree([19, 6, 4]),
            windows_agree([16, 5, 4, 3]),
            windows_agree([13, 4, 3, 5]),
            windows_agree([37, 4, 3]),
            windows_agree([41, 3, 3, 3]),
            windows_agree([32, 3, 2, 2]),
        ] {
            assert!(w > 0 && w < c, "windows in {w} of {c} chunks");
        }
    }

    /// [`lerp_row`] against its formula, for source rows the permutation path takes (up to 32
    /// values) and one it does not, with target rows that end inside a vector.
    #[test]
    fn lerp_rows_match_the_formula() {
        for (ni, no) in [(20usize, 41usize), (32, 63), (33, 40), (2, 5), (1, 7)] {
            let t: Vec<f32> = (0..ni).map(|i| (i as f32 * 0.7).sin()).collect();
            let step = (ni > 1) as usize;
            let (lo, frac): (Vec<u32>, Vec<f32>) = (0..no)
                .map(|i| {
                    let x = if no > 1 && ni > 1 {
                        i as f64 * (ni - 1) as f64 / (no - 1) as f64
                    } else {
                        0.0
                    };
                    let i0 = (x.floor() as usize).min(ni.saturating_sub(2));
                    (i0 as u32, (x - i0 as f64) as f32)
                })
                .unzip();
            let mut out = vec![f32::NAN; no];
            lerp_row(&t, &lo, &frac, step, 1.5, &mut out);
            for i in 0..no {
                let (p, q) = (t[lo[i] as usize], t[lo[i] as usize + step]);
                let want = 1.5 * (p + frac[i] * (q - p));
                assert_eq!(out[i].to_bits(), want.to_bits(), "{ni}→{no} node {i}");
            }
        }
    }

    #[test]
    fn vector_rows_match_the_scalar_sampler() {
        agrees([21, 5]);
        agrees([19, 6, 4]);
        agrees([16, 5, 4, 3]);
        agrees([11, 4, 1, 3]);
    }

    /// Runs of nodes sharing one displacement against the scalar sampler, with displacements
    /// that reach outside the grid on every axis, integer displacements, and run lengths that
    /// are and are not multiples of eight.
    fn shifted_agrees<const D: usize>(dims: [usize; D]) {
        let g = wavy_sphere(dims);
        let st = Stencil::of(&g);
        let nx = dims[0];
        let (mut worst, mut runs) = (0f32, 0);
        for row in 0..g.num_nodes() / nx {
            let idx = st.unlinear(row * nx);
            // the whole row, run after run (each run's eight-wide stores may reach into the
            // next), then checked node by node
            let mut fast = vec![0f32; nx];
            let mut slow = vec![0f32; nx];
            let mut start = 0;
            let mut k = row;
            while start < nx {
                let len = (1 + (k * 7) % 11).min(nx - start);
                let disp: [f32; D] = std::array::from_fn(|a| {
                    let v = 2.5 * ((k * 13 + a * 5) as f32 * 0.71).sin();
                    if k % 5 == 0 {
                        v.round()
                    } else {
                        v
                    }
                });
                maybe_avx2(avx2_fma(), || {
                    let run = start..start + len;
                    sample_sdf_shifted(&st, g.data(), &idx, &Shift::new(disp), &mut fast, run)
                });
                for (j, s) in slow[start..start + len].iter_mut().enumerate() {
                    let q: [f32; D] = std::array::from_fn(|a| {
                        (if a == 0 { start + j } else { idx[a] }) as f32 - disp[a]
                    });
                    *s = st.sample_sdf(g.data(), &q);
                }
                start += len;
                k += 1;
                runs += 1;
            }
            for (f, s) in fast.iter().zip(&slow) {
                worst = worst.max((f - s).abs());
            }
        }
        assert!(nx == 1 || runs > 2 * g.num_nodes() / nx, "{runs} runs");
        assert!(worst < 2e-6, "{dims:?}: {worst}");
    }

    #[test]
    fn shifted_runs_match_the_scalar_sampler() {
        shifted_agrees([23, 5]);
        shifted_agrees([19, 6, 4]);
        shifted_agrees([16, 5, 4, 3]);
        shifted_agrees([11, 4, 1, 3]);
        shifted_agrees([1, 5, 6]);
    }
}
