//! Implicit incompressible SPH (Ihmsen et al. 2014, "Implicit Incompressible SPH", IEEE TVCG)
//! with Akinci et al. 2012 boundary particles, in 2D and 3D from one implementation.
//!
//! Per step: neighbour lists on a cell grid (with W and ∇W stored per pair), density by
//! summation over fluid and boundary neighbours, non-pressure accelerations (gravity and the
//! standard SPH Laplacian viscosity), an adaptive CFL time step, the predicted advection
//! (v_adv, ρ_adv, d_ii, a_ii), relaxed Jacobi on the pressure Poisson equation
//! `Σ_j m_j (dt²a^p_i − dt²a^p_j)·∇W_ij + Σ_b Ψ_b dt²a^p_i·∇W_ib = ρ0 − ρ_adv_i` with ω = 0.5,
//! pressures clamped at 0 and warm-started from half the previous step's, then symplectic
//! Euler with the pressure accelerations.
//!
//! [`Method::Dfsph`] steps the same pairs with divergence-free SPH (Bender & Koschier): a
//! divergence solve on the last step's velocities before the non-pressure forces, and a
//! constant-density solve on v_adv, both updating per-particle stiffnesses k = p/ρ² with the
//! factor 1/D_i (docs/sph-sim.md).

#[cfg(target_arch = "x86_64")]
use super::kernel::w_grad_m256;
use super::kernel::CubicSpline;
use crate::spatial::CellGrid;
use crate::vecn::{axpy, dot, norm, norm2, scale, sub};
use rayon::prelude::*;

/// The pressure solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Method {
    /// Implicit incompressible SPH (Ihmsen et al. 2014): relaxed Jacobi on the pressure
    /// Poisson equation.
    #[default]
    Iisph,
    /// Divergence-free SPH (Bender & Koschier 2015/2017): a velocity-divergence solve at the
    /// start of each step and a constant-density solve, both on per-particle stiffnesses.
    Dfsph,
}

/// Solver settings (SI units).
#[derive(Debug, Clone)]
pub struct SolverParams<const D: usize> {
    /// Which pressure solver steps the fluid.
    pub method: Method,
    /// Particle radius r; spacing 2r, kernel support h = 4r.
    pub r: f32,
    pub rho0: f32,
    /// Kinematic viscosity ν (m²/s).
    pub nu: f32,
    /// XSPH factor (0 = off).
    pub xsph: f32,
    pub gravity: [f32; D],
    /// Stop iterating when the mean compression is below this fraction of ρ0 (0.001 = 0.1%).
    pub max_density_error: f32,
    pub min_iterations: usize,
    pub max_iterations: usize,
    /// Relaxation factor ω of the Jacobi iteration.
    pub omega: f32,
    /// CFL factor λ: Δt = λ·2r/v_max.
    pub cfl: f32,
    pub dt_min: f32,
    pub dt_max: f32,
    /// A speed no particle may exceed (a blow-up bound).
    pub v_limit: f32,
    /// Domain (fluid stays inside, with a tolerance of one kernel support).
    pub domain: ([f32; D], [f32; D]),
}

/// Why a simulation stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    #[error("simulation blew up at t = {time:.5} s: particle {id} has a non-finite position or velocity")]
    NonFinite { time: f64, id: i64 },
    #[error("simulation blew up at t = {time:.5} s: particle {id} moves at {speed:.3} m/s, above the limit of {limit} m/s")]
    TooFast {
        time: f64,
        id: i64,
        speed: f32,
        limit: f32,
    },
    #[error("pressure solve did not converge at t = {time:.5} s: density error {error:.3}% after {iterations} iterations")]
    Diverged {
        time: f64,
        error: f32,
        iterations: usize,
    },
    #[error("particle {id} left the tank at t = {time:.5} s (position {pos:?})")]
    Escaped { time: f64, id: i64, pos: Vec<f32> },
}

/// Neighbour pairs in compressed rows: the neighbours of particle i are `start[i]..start[i+1]`.
#[derive(Debug, Clone, Default)]
struct Pairs<const D: usize> {
    start: Vec<u32>,
    j: Vec<u32>,
    w: Vec<f32>,
    grad: Vec<[f32; D]>,
    count: Vec<u32>,
}

const BLOCK: usize = 256;
/// Fraction of the previous step's pressure the Jacobi iteration starts from.
const WARM_START: f32 = 0.5;
/// Boundary pressure by mirroring (p_b = p_i, ρ_b = ρ_i): the boundary term of a^p_i is
/// −Ψ_b (p_i/ρ_i² + p_b/ρ_b²) ∇W_ib = −2 Ψ_b p_i/ρ_i² ∇W_ib.
const MIRROR: f32 = 1.0;
/// The iteration also continues while any particle's compression exceeds this multiple of the
/// mean-error target (the mean alone lets a few particles stay compressed step after step).
const MAX_ERROR_FACTOR: f32 = 10.0;
/// λ_a of the acceleration time-step bound Δt ≤ λ_a·sqrt(2r/a_max). Measured on the
/// hydrostatic column: stable at 0.063, unstable at 0.157 (in units of sqrt(2r/g)).
const ACCEL_CFL: f32 = 0.08;

impl<const D: usize> Pairs<D> {
    fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.start[i] as usize..self.start[i + 1] as usize
    }

    /// Rebuilds the pairs of every query point with the points binned in `grid` (`skip_self`:
    /// the queries are those points, and a point is not its own neighbour).
    fn build(
        &mut self,
        queries: &[[f32; D]],
        grid: &CellGrid<D>,
        k: &CubicSpline<D>,
        skip_self: bool,
    ) {
        let n = queries.len();
        let h = k.support();
        self.count.resize(n, 0);
        self.count.par_iter_mut().enumerate().for_each(|(i, c)| {
            // a query that is a binned point finds itself (distance 0)
            *c = (grid.count_neighbors(queries[i], h) - skip_self as usize) as u32;
        });
        self.start.resize(n + 1, 0);
        self.start[0] = 0;
        for i in 0..n {
            self.start[i + 1] = self.start[i] + self.count[i];
        }
        let total = self.start[n] as usize;
        self.j.resize(total, 0);
        self.w.resize(total, 0.0);
        self.grad.resize(total, [0.0; D]);
        // split the pair arrays into one slice per block of particles, then fill in parallel
        let mut blocks = Vec::with_capacity(n.div_ceil(BLOCK));
        let (mut js, mut ws, mut gs) = (&mut self.j[..], &mut self.w[..], &mut self.grad[..]);
        for b in 0..n.div_ceil(BLOCK) {
            let (i0, i1) = (b * BLOCK, ((b + 1) * BLOCK).min(n));
            let len = (self.start[i1] - self.start[i0]) as usize;
            let (j0, j1) = std::mem::take(&mut js).split_at_mut(len);
            let (w0, w1) = std::mem::take(&mut ws).split_at_mut(len);
            let (g0, g1) = std::mem::take(&mut gs).split_at_mut(len);
            blocks.push((i0, i1, j0, w0, g0));
            (js, ws, gs) = (j1, w1, g1);
        }
        let (coords, index) = (grid.binned_coords(), grid.binned_index());
        let nb = index.len();
        let r2 = h * h;
        blocks.into_par_iter().for_each(|(i0, i1, js, ws, gs)| {
            let mut m = 0;
            for i in i0..i1 {
                let x = queries[i];
                let me = if skip_self { i as u32 } else { u32::MAX };
                grid.for_each_run(x, h, |s, e| {
                    let mut put = |j: u32, w: f32, g: [f32; D]| {
                        if j != me {
                            js[m] = j;
                            ws[m] = w;
                            gs[m] = g;
                            m += 1;
                        }
                    };
                    let mut p = s;
                    #[cfg(target_arch = "x86_64")]
                    if e - s >= 8 && crate::simd::avx2_fma() {
                        // SAFETY: the CPU has AVX2 (checked just above); chunks lie in s..e ≤ nb
                        p = unsafe { pairs_avx2(coords, index, nb, s, e, x, r2, k, &mut put) };
                    }
                    while p < e {
                        let (d, d2) = crate::spatial::offset(coords, nb, p, x);
                        if d2 < r2 {
                            let r = d2.sqrt();
                            put(index[p], k.w(r), k.grad(d, r));
                        }
                        p += 1;
                    }
                });
            }
            debug_assert_eq!(m, js.len());
        });
    }
}

/// The full chunks of 8 of one run of binned positions `s..e`: `put(j, W, ∇W)` for each within
/// √r2 of `x`, in order, with the scalar kernel's values bit for bit; returns where the scalar
/// tail starts.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn pairs_avx2<const D: usize>(
    coords: &[f32],
    index: &[u32],
    nb: usize,
    s: usize,
    e: usize,
    x: [f32; D],
    r2: f32,
    k: &CubicSpline<D>,
    put: &mut impl FnMut(u32, f32, [f32; D]),
) -> usize {
    use std::arch::x86_64::*;
    let xv: [__m256; D] = std::array::from_fn(|a| _mm256_set1_ps(x[a]));
    let limit = _mm256_set1_ps(r2);
    let mut p = s;
    while p + 8 <= e {
        let (dv, d2) = crate::spatial::chunk_offsets(coords, nb, p, &xv);
        let mut bits = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(d2, limit)) as u32;
        if bits != 0 {
            let (wv, gv) = w_grad_m256(k, &dv, d2);
            let mut w = [0f32; 8];
            let mut g = [[0f32; 8]; D];
            _mm256_storeu_ps(w.as_mut_ptr(), wv);
            for a in 0..D {
                _mm256_storeu_ps(g[a].as_mut_ptr(), gv[a]);
            }
            while bits != 0 {
                let l = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                put(index[p + l], w[l], std::array::from_fn(|a| g[a][l]));
            }
        }
        p += 8;
    }
    p
}

/// What one step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    pub dt: f64,
    /// Iterations of the density (pressure) solve.
    pub iterations: usize,
    /// Iterations of DFSPH's divergence solve (0 for IISPH).
    pub divergence_iterations: usize,
    /// Mean compression of the last iteration, as a fraction of ρ0.
    pub density_error: f32,
}

/// The IISPH solver state.
pub struct Iisph<const D: usize> {
    prm: SolverParams<D>,
    kernel: CubicSpline<D>,
    mass: f32,
    /// Fluid state (in the solver's internal, z-sorted order).
    pos: Vec<[f32; D]>,
    vel: Vec<[f32; D]>,
    id: Vec<i64>,
    press: Vec<f32>,
    rho: Vec<f32>,
    /// Boundary particles and their Ψ_b = ρ0·V_b.
    bpos: Vec<[f32; D]>,
    bpsi: Vec<f32>,
    bgrid: CellGrid<D>,
    grid: CellGrid<D>,
    ff: Pairs<D>,
    fb: Pairs<D>,
    vadv: Vec<[f32; D]>,
    dii: Vec<[f32; D]>,
    aii: Vec<f32>,
    rho_adv: Vec<f32>,
    disp: Vec<[f32; D]>,
    err_buf: Vec<f64>,
    /// DFSPH: 1 / (|Σ_j m∇W_ij + Σ_b Ψ_b∇W_ib|² + Σ_j |m∇W_ij|²) per particle, and the stiffness
    /// increments of the current iteration (κ/ρ, i.e. p/ρ²).
    dfac: Vec<f32>,
    dk: Vec<f32>,
    time: f64,
    steps: u64,
}

/// Deterministic sum (fixed parts, independent of the thread count).
fn det_sum(v: &[f64]) -> f64 {
    crate::par::sum_f64(v.par_iter(), |&x| x)
}

impl<const D: usize> Iisph<D> {
    /// A solver for fluid particles `pos`, `vel` with ids `id` (pressures `press` for a warm
    /// start, or zeros) and static boundary particles `boundary`, at time `time`.
    pub fn new(
        prm: SolverParams<D>,
        pos: Vec<[f32; D]>,
        vel: Vec<[f32; D]>,
        id: Vec<i64>,
        press: Vec<f32>,
        boundary: Vec<[f32; D]>,
        time: f64,
    ) -> Self {
        let h = 4.0 * prm.r;
        let kernel = CubicSpline::<D>::new(h);
        let mass = prm.rho0 * (2.0 * prm.r).powi(D as i32);
        let bgrid = CellGrid::build(h, &boundary);
        // Akinci et al. 2012: V_b = 1 / Σ_b' W_bb' (self included)
        let bpsi: Vec<f32> = boundary
            .par_iter()
            .map(|&x| {
                let mut s = 0.0;
                bgrid.for_each_neighbor(&boundary, x, h, |_, _, d2| s += kernel.w(d2.sqrt()));
                prm.rho0 / s.max(kernel.w_zero())
            })
            .collect();
        let n = pos.len();
        Iisph {
            kernel,
            mass,
            pos,
            vel,
            id,
            press,
            rho: vec![prm.rho0; n],
            bpos: boundary,
            bpsi,
            bgrid,
            grid: CellGrid::new(h),
            ff: Pairs::default(),
            fb: Pairs::default(),
            vadv: vec![[0.0; D]; n],
            dii: vec![[0.0; D]; n],
            aii: vec![0.0; n],
            rho_adv: vec![0.0; n],
            disp: vec![[0.0; D]; n],
            err_buf: Vec::new(),
            dfac: vec![0.0; n],
            dk: vec![0.0; n],
            time,
            steps: 0,
            prm,
        }
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Steps taken (with the start's count; they schedule the z-order sorts).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The ids in the solver's internal order.
    pub fn ids(&self) -> &[i64] {
        &self.id
    }

    /// Fluid positions in the internal order.
    pub fn positions(&self) -> &[[f32; D]] {
        &self.pos
    }

    /// Adds fluid particles (emitters) with zero pressure.
    pub fn push_particles(&mut self, pos: &[[f32; D]], vel: &[[f32; D]], id: &[i64]) {
        self.pos.extend_from_slice(pos);
        self.vel.extend_from_slice(vel);
        self.id.extend_from_slice(id);
        self.press.resize(self.pos.len(), 0.0);
        self.fit_scratch();
    }

    /// Keeps the particles for which `keep(position, id)` holds (sinks); returns how many
    /// were removed.
    pub fn retain(&mut self, keep: impl Fn(&[f32; D], i64) -> bool) -> usize {
        let n = self.pos.len();
        let mut w = 0;
        for i in 0..n {
            if keep(&self.pos[i], self.id[i]) {
                self.pos[w] = self.pos[i];
                self.vel[w] = self.vel[i];
                self.id[w] = self.id[i];
                self.press[w] = self.press[i];
                w += 1;
            }
        }
        for v in [&mut self.pos, &mut self.vel] {
            v.truncate(w);
        }
        self.id.truncate(w);
        self.press.truncate(w);
        self.fit_scratch();
        n - w
    }

    /// Sets position and velocity of every particle for which `f(id)` gives them (the
    /// kinematic particles of an inlet).
    pub fn prescribe(&mut self, f: impl Fn(i64) -> Option<([f32; D], [f32; D])>) {
        for i in 0..self.pos.len() {
            if let Some((x, v)) = f(self.id[i]) {
                self.pos[i] = x;
                self.vel[i] = v;
            }
        }
    }

    /// Per-particle work arrays sized to the particle count (it changes with emitters and
    /// sinks).
    fn fit_scratch(&mut self) {
        let n = self.pos.len();
        self.rho.resize(n, self.prm.rho0);
        self.vadv.resize(n, [0.0; D]);
        self.dii.resize(n, [0.0; D]);
        self.aii.resize(n, 0.0);
        self.rho_adv.resize(n, 0.0);
        self.disp.resize(n, [0.0; D]);
        self.dfac.resize(n, 0.0);
        self.dk.resize(n, 0.0);
    }

    /// Continues a run that had taken `steps` steps (resume: the next z-order sort comes when
    /// it would have come in the uninterrupted run).
    pub fn with_steps(mut self, steps: u64) -> Self {
        self.steps = steps;
        self
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    pub fn num_boundary(&self) -> usize {
        self.bpos.len()
    }

    /// Reorders the fluid arrays along a z-order curve for memory locality.
    fn z_sort(&mut self) {
        let perm = crate::spatial::z_order(&self.pos, self.kernel.support());
        fn apply<T: Copy + Send + Sync>(v: &mut Vec<T>, perm: &[u32]) {
            *v = perm.par_iter().map(|&i| v[i as usize]).collect();
        }
        apply(&mut self.pos, &perm);
        apply(&mut self.vel, &perm);
        apply(&mut self.id, &perm);
        apply(&mut self.press, &perm);
    }

    fn neighbours(&mut self) {
        self.grid.rebuild(&self.pos);
        self.ff.build(&self.pos, &self.grid, &self.kernel, true);
        self.fb.build(&self.pos, &self.bgrid, &self.kernel, false);
    }

    fn density(&mut self) {
        let (ff, fb, m, w0, bpsi) = (
            &self.ff,
            &self.fb,
            self.mass,
            self.kernel.w_zero(),
            &self.bpsi,
        );
        self.rho.par_iter_mut().enumerate().for_each(|(i, rho)| {
            let mut s = m * w0;
            for k in ff.range(i) {
                s += m * ff.w[k];
            }
            for k in fb.range(i) {
                s += bpsi[fb.j[k] as usize] * fb.w[k];
            }
            *rho = s;
        });
    }

    /// One time step of at most `dt_limit` seconds.
    pub fn step(&mut self, dt_limit: f64) -> Result<StepStats, SolverError> {
        if self.steps.is_multiple_of(16) {
            self.z_sort();
        }
        self.steps += 1;
        self.neighbours();
        self.density();
        let h = self.kernel.support();
        let m = self.mass;
        let prm = self.prm.clone();
        let mut divergence_iterations = 0;
        if prm.method == Method::Dfsph {
            self.dfsph_factors();
            // measured over the step the current velocities allow (the solve's velocity change
            // does not depend on Δt, only its stopping rule; the state alone sets it, so a
            // resumed run repeats it)
            divergence_iterations = self.divergence_solve(self.cfl_dt());
        }

        // non-pressure accelerations (gravity, viscosity)
        {
            let (pos, vel, rho, ff) = (&self.pos, &self.vel, &self.rho, &self.ff);
            let visc = 2.0 * (D as f32 + 2.0) * prm.nu;
            let eta2 = 0.01 * h * h;
            let g = prm.gravity;
            self.vadv.par_iter_mut().enumerate().for_each(|(i, acc)| {
                let mut a = g;
                if visc > 0.0 {
                    for k in ff.range(i) {
                        let j = ff.j[k] as usize;
                        let xij = sub(pos[i], pos[j]);
                        let vij = sub(vel[i], vel[j]);
                        let f = visc * (m / rho[j]) * dot(vij, xij) / (norm2(xij) + eta2);
                        a = axpy(a, f, ff.grad[k]);
                    }
                }
                *acc = a;
            });
        }
        // time step: CFL on the speeds, Δt ≤ λ·2r/v_max, and on the body force,
        // Δt ≤ λ_a·sqrt(2r/|g|) (IISPH's linearised density prediction goes unstable when
        // gravity moves particles too far per step relative to the spacing; viscous
        // accelerations are not counted: they act on relative speeds, which the speed bound
        // holds, and counting them took 1.3× the steps of a dam break for no measured gain),
        // aligned with the output time
        let dt_cfl = self.cfl_dt() as f64;
        let dt = if dt_cfl >= dt_limit {
            dt_limit
        } else if 2.0 * dt_cfl > dt_limit {
            0.5 * dt_limit
        } else {
            dt_cfl
        };
        let dtf = dt as f32;
        {
            let vel = &self.vel;
            self.vadv
                .par_iter_mut()
                .enumerate()
                .for_each(|(i, va)| *va = axpy(vel[i], dtf, *va));
        }
        let (iterations, error) = match prm.method {
            Method::Iisph => self.iisph_solve(dtf)?,
            Method::Dfsph => self.density_solve(dtf)?,
        };
        // the solve left the end-of-step velocities in vadv (rewritten whole next step)
        std::mem::swap(&mut self.vel, &mut self.vadv);
        // particles never leave the tank: a centre the boundary pressure did not stop within
        // the step is put back on the wall plane, its velocity into the wall removed (a few
        // fluid particles of the demo's high-res dam break reached 0.4 mm below the floor)
        let (lo, hi) = prm.domain;
        self.pos
            .par_iter_mut()
            .zip(self.vel.par_iter_mut())
            .for_each(|(x, v)| {
                *x = axpy(*x, dtf, *v);
                for a in 0..D {
                    if x[a] < lo[a] {
                        x[a] = lo[a];
                        v[a] = v[a].max(0.0);
                    } else if x[a] > hi[a] {
                        x[a] = hi[a];
                        v[a] = v[a].min(0.0);
                    }
                }
            });
        if prm.xsph > 0.0 {
            self.apply_xsph();
        }
        self.time += dt;
        self.check()?;
        Ok(StepStats {
            dt,
            iterations,
            divergence_iterations,
            density_error: error,
        })
    }

    /// The time-step bound of the current velocities: min(λ·2r/v_max, λ_a·sqrt(2r/|g|)) clamped
    /// to [dt_min, dt_max] (before the split that aligns steps with output times).
    fn cfl_dt(&self) -> f32 {
        let prm = &self.prm;
        let vmax = self
            .vel
            .par_iter()
            .map(|v| norm(*v))
            .reduce(|| 0.0, f32::max);
        let dt_v = prm.cfl * 2.0 * prm.r / vmax.max(1e-6);
        let dt_a = ACCEL_CFL * (2.0 * prm.r / norm(prm.gravity).max(1e-6)).sqrt();
        dt_v.min(dt_a).clamp(prm.dt_min, prm.dt_max)
    }

    /// The mean of the per-particle compressions `err` and whether a density solve stops after
    /// `iterations`: at least `min_iterations`, the mean within the tolerance and no particle
    /// above MAX_ERROR_FACTOR times it, or the iteration limit.
    fn density_converged(&self, err: &[f64], iterations: usize) -> (f32, bool) {
        let prm = &self.prm;
        let mean = if err.is_empty() {
            0.0
        } else {
            (det_sum(err) / err.len() as f64) as f32
        };
        let emax = err.par_iter().cloned().reduce(|| 0.0, f64::max) as f32;
        let done = (iterations >= prm.min_iterations
            && mean <= prm.max_density_error
            && emax <= MAX_ERROR_FACTOR * prm.max_density_error)
            || iterations >= prm.max_iterations;
        (mean, done)
    }

    /// A pressure solve that ended at the iteration limit far above the tolerance is an error.
    fn converged(&self, iterations: usize, error: f32) -> Result<(), SolverError> {
        let prm = &self.prm;
        if iterations >= prm.max_iterations && error > 10.0 * prm.max_density_error {
            return Err(SolverError::Diverged {
                time: self.time,
                error: 100.0 * error,
                iterations,
            });
        }
        Ok(())
    }

    /// IISPH's pressure solve for a step of `dtf`: relaxed Jacobi from half the last step's
    /// pressures; leaves the end-of-step velocities in `vadv`. Returns (iterations, error).
    fn iisph_solve(&mut self, dtf: f32) -> Result<(usize, f32), SolverError> {
        let m = self.mass;
        let prm = self.prm.clone();
        self.predict(dtf);
        // relaxed Jacobi, warm-started
        self.press.par_iter_mut().for_each(|p| *p *= WARM_START);
        let rho0 = prm.rho0;
        let n = self.pos.len();
        // per-particle compression of the current iteration (buffer kept between steps)
        let mut err_buf = std::mem::take(&mut self.err_buf);
        err_buf.resize(n, 0.0);
        let mut iterations = 0;
        let mut error;
        loop {
            self.pressure_displacements(dtf);
            {
                let (ff, fb, bpsi, disp, aii, rho_adv) = (
                    &self.ff,
                    &self.fb,
                    &self.bpsi,
                    &self.disp,
                    &self.aii,
                    &self.rho_adv,
                );
                let omega = prm.omega;
                self.press
                    .par_iter_mut()
                    .zip(err_buf.par_iter_mut())
                    .enumerate()
                    .for_each(|(i, (p, e))| {
                        let mut ap = 0.0;
                        for k in ff.range(i) {
                            ap += m * dot(sub(disp[i], disp[ff.j[k] as usize]), ff.grad[k]);
                        }
                        for k in fb.range(i) {
                            ap += bpsi[fb.j[k] as usize] * dot(disp[i], fb.grad[k]);
                        }
                        let s = rho0 - rho_adv[i];
                        // predicted density minus ρ0 with the current pressures
                        *e = ((ap - s) / rho0).max(0.0) as f64;
                        let a = aii[i];
                        *p = if a.abs() > 1e-9 {
                            (*p + omega * (s - ap) / a).max(0.0)
                        } else {
                            0.0
                        };
                    });
            }
            iterations += 1;
            let done;
            (error, done) = self.density_converged(&err_buf, iterations);
            if done {
                break;
            }
        }
        self.err_buf = err_buf;
        self.converged(iterations, error)?;
        // the end-of-step velocities with the final pressures (symplectic Euler)
        self.pressure_displacements(dtf);
        {
            let disp = &self.disp;
            self.vadv
                .par_iter_mut()
                .enumerate()
                .for_each(|(i, va)| *va = axpy(*va, 1.0 / dtf, disp[i]));
        }
        Ok((iterations, error))
    }

    /// DFSPH's factors 1/D_i with D_i = (G_f + MIRROR·G_b)·(G_f + G_b) + Σ_j |m∇W_ij|², G_f =
    /// Σ_j m∇W_ij, G_b = Σ_b Ψ_b∇W_ib: a stiffness k_i (= p_i/ρ_i²) alone changes Dρ_i/Dt by
    /// −Δt·k_i·D_i (0 for a particle without neighbours).
    fn dfsph_factors(&mut self) {
        let (ff, fb, bpsi, m) = (&self.ff, &self.fb, &self.bpsi, self.mass);
        self.dfac.par_iter_mut().enumerate().for_each(|(i, f)| {
            let (mut gf, mut gb, mut sq) = ([0.0; D], [0.0; D], 0.0);
            for k in ff.range(i) {
                let g = scale(ff.grad[k], m);
                gf = axpy(gf, 1.0, g);
                sq += norm2(g);
            }
            for k in fb.range(i) {
                gb = axpy(gb, bpsi[fb.j[k] as usize], fb.grad[k]);
            }
            let d = dot(axpy(gf, MIRROR, gb), axpy(gf, 1.0, gb)) + sq;
            *f = if d > 1e-9 { 1.0 / d } else { 0.0 };
        });
    }

    /// Dρ_i/Dt = Σ_j m (v_i − v_j)·∇W_ij + Σ_b Ψ_b v_i·∇W_ib of velocities `vel` into `out`.
    fn density_rate(&self, vel: &[[f32; D]], out: &mut [f32]) {
        let (ff, fb, bpsi, m) = (&self.ff, &self.fb, &self.bpsi, self.mass);
        out.par_iter_mut().enumerate().for_each(|(i, o)| {
            let mut s = 0.0;
            for k in ff.range(i) {
                s += m * dot(sub(vel[i], vel[ff.j[k] as usize]), ff.grad[k]);
            }
            for k in fb.range(i) {
                s += bpsi[fb.j[k] as usize] * dot(vel[i], fb.grad[k]);
            }
            *o = s;
        });
    }

    /// v_i −= Δt [Σ_j m (k_i + k_j) ∇W_ij + Σ_b MIRROR Ψ_b k_i ∇W_ib] for stiffnesses `k`
    /// (p/ρ²): the pressure accelerations of pressures k ρ² for one step of `dt`.
    fn apply_stiffness(
        ff: &Pairs<D>,
        fb: &Pairs<D>,
        bpsi: &[f32],
        m: f32,
        k: &[f32],
        dt: f32,
        vel: &mut [[f32; D]],
    ) {
        vel.par_iter_mut().enumerate().for_each(|(i, v)| {
            let mut a = [0.0; D];
            for p in ff.range(i) {
                a = axpy(a, m * (k[i] + k[ff.j[p] as usize]), ff.grad[p]);
            }
            for p in fb.range(i) {
                a = axpy(a, MIRROR * bpsi[fb.j[p] as usize] * k[i], fb.grad[p]);
            }
            *v = axpy(*v, -dt, a);
        });
    }

    /// DFSPH's divergence solve on the current velocities (before the step's non-pressure
    /// forces): Jacobi-style stiffness updates k_i = max(Dρ_i/Dt, 0)/(Δt D_i) until the mean
    /// predicted compression over a step, Δt·Dρ/Dt/ρ0, is below the density tolerance (none
    /// when it already is; particles with fewer neighbours than about 60% of a full shell are
    /// left alone, as at the free surface their velocities are not to be made divergence-free).
    /// Returns the iterations.
    fn divergence_solve(&mut self, dt: f32) -> usize {
        let n = self.pos.len();
        if n == 0 {
            return 0;
        }
        let prm = &self.prm;
        let few = if D == 3 { 20 } else { 7 };
        let mut rate = std::mem::take(&mut self.rho_adv);
        let mut dk = std::mem::take(&mut self.dk);
        let mut err_buf = std::mem::take(&mut self.err_buf);
        err_buf.resize(n, 0.0);
        let mut iterations = 0;
        loop {
            self.density_rate(&self.vel, &mut rate);
            {
                let (ff, fb, dfac) = (&self.ff, &self.fb, &self.dfac);
                dk.par_iter_mut()
                    .zip(err_buf.par_iter_mut())
                    .enumerate()
                    .for_each(|(i, (k, e))| {
                        let full = ff.range(i).len() + fb.range(i).len() >= few;
                        let r = if full { rate[i].max(0.0) } else { 0.0 };
                        *e = (dt * r / prm.rho0) as f64;
                        *k = r / dt * dfac[i];
                    });
            }
            let error = (det_sum(&err_buf) / n as f64) as f32;
            if error <= prm.max_density_error || iterations >= prm.max_iterations {
                break;
            }
            Self::apply_stiffness(
                &self.ff,
                &self.fb,
                &self.bpsi,
                self.mass,
                &dk,
                dt,
                &mut self.vel,
            );
            iterations += 1;
        }
        self.rho_adv = rate;
        self.dk = dk;
        self.err_buf = err_buf;
        iterations
    }

    /// DFSPH's constant-density solve on `vadv` for a step of `dtf`, warm-started with half
    /// the last step's stiffnesses: k_i = max(ρ*_i − ρ0, 0)/(Δt² D_i) with the predicted density
    /// ρ*_i = ρ_i + Δt Dρ_i/Dt(vadv), accumulated into `press` (as p = k ρ²), until the mean
    /// compression is below the tolerance and no particle's exceeds MAX_ERROR_FACTOR times it
    /// (the stopping rule of the IISPH solve), at least `min_iterations`. Returns (iterations,
    /// error); `vadv` holds the end-of-step velocities.
    fn density_solve(&mut self, dtf: f32) -> Result<(usize, f32), SolverError> {
        let n = self.pos.len();
        let prm = self.prm.clone();
        let mut dk = std::mem::take(&mut self.dk);
        let mut rate = std::mem::take(&mut self.rho_adv);
        let mut err_buf = std::mem::take(&mut self.err_buf);
        err_buf.resize(n, 0.0);
        // warm start: half the last step's stiffnesses, applied before iterating
        {
            let (press, rho) = (&mut self.press, &self.rho);
            dk.par_iter_mut()
                .zip(press.par_iter_mut())
                .enumerate()
                .for_each(|(i, (k, p))| {
                    *k = WARM_START * *p / (rho[i] * rho[i]);
                    *p = *k;
                });
        }
        Self::apply_stiffness(
            &self.ff,
            &self.fb,
            &self.bpsi,
            self.mass,
            &dk,
            dtf,
            &mut self.vadv,
        );
        let mut iterations = 0;
        let mut error;
        loop {
            self.density_rate(&self.vadv, &mut rate);
            {
                let (rho, dfac, press) = (&self.rho, &self.dfac, &mut self.press);
                let rho0 = prm.rho0;
                dk.par_iter_mut()
                    .zip(err_buf.par_iter_mut())
                    .zip(press.par_iter_mut())
                    .enumerate()
                    .for_each(|(i, ((k, e), p))| {
                        let excess = (rho[i] + dtf * rate[i] - rho0).max(0.0);
                        *e = (excess / rho0) as f64;
                        *k = excess / (dtf * dtf) * dfac[i];
                        *p += *k;
                    });
            }
            let done;
            (error, done) = self.density_converged(&err_buf, iterations);
            if done {
                // this iteration's increments were not applied
                self.press
                    .par_iter_mut()
                    .zip(dk.par_iter())
                    .for_each(|(p, k)| *p -= *k);
                break;
            }
            Self::apply_stiffness(
                &self.ff,
                &self.fb,
                &self.bpsi,
                self.mass,
                &dk,
                dtf,
                &mut self.vadv,
            );
            iterations += 1;
        }
        // stiffness p/ρ² back to pressure
        {
            let rho = &self.rho;
            self.press
                .par_iter_mut()
                .enumerate()
                .for_each(|(i, p)| *p *= rho[i] * rho[i]);
        }
        self.dk = dk;
        self.rho_adv = rate;
        self.err_buf = err_buf;
        self.converged(iterations, error)?;
        Ok((iterations, error))
    }

    /// d_ii, ρ_adv and a_ii for a step of `dtf` (IISPH's predict-advection stage).
    fn predict(&mut self, dtf: f32) {
        let m = self.mass;
        {
            let (rho, vadv, ff, fb, bpsi) = (&self.rho, &self.vadv, &self.ff, &self.fb, &self.bpsi);
            let dt2 = dtf * dtf;
            self.dii
                .par_iter_mut()
                .zip(self.rho_adv.par_iter_mut())
                .zip(self.aii.par_iter_mut())
                .enumerate()
                .for_each(|(i, ((dii, rho_adv), aii))| {
                    let ri2 = rho[i] * rho[i];
                    let mut sgrad = [0.0; D];
                    let mut div = 0.0;
                    for k in ff.range(i) {
                        let j = ff.j[k] as usize;
                        sgrad = axpy(sgrad, m, ff.grad[k]);
                        div += m * dot(sub(vadv[i], vadv[j]), ff.grad[k]);
                    }
                    for k in fb.range(i) {
                        let psi = bpsi[fb.j[k] as usize];
                        sgrad = axpy(sgrad, MIRROR * psi, fb.grad[k]);
                        div += psi * dot(vadv[i], fb.grad[k]);
                    }
                    let d = scale(sgrad, -dt2 / ri2);
                    *dii = d;
                    *rho_adv = rho[i] + dtf * div;
                    let mut a = 0.0;
                    for k in ff.range(i) {
                        let dji = scale(ff.grad[k], dt2 * m / ri2);
                        a += m * dot(sub(d, dji), ff.grad[k]);
                    }
                    for k in fb.range(i) {
                        a += bpsi[fb.j[k] as usize] * dot(d, fb.grad[k]);
                    }
                    *aii = a;
                });
        }
    }

    #[cfg(test)]
    fn step_prepare_for_test(&mut self, dt: f32) {
        self.vadv = self.vel.clone();
        self.predict(dt);
    }

    /// disp_i = dt²·a^p_i = −dt² Σ_j m (p_i/ρ_i² + p_j/ρ_j²) ∇W_ij − dt² Σ_b Ψ_b (p_i/ρ_i²) ∇W_ib
    fn pressure_displacements(&mut self, dt: f32) {
        let (ff, fb, bpsi, press, rho, m) = (
            &self.ff,
            &self.fb,
            &self.bpsi,
            &self.press,
            &self.rho,
            self.mass,
        );
        let dt2 = dt * dt;
        self.disp.par_iter_mut().enumerate().for_each(|(i, d)| {
            let pi = press[i] / (rho[i] * rho[i]);
            let mut a = [0.0; D];
            for k in ff.range(i) {
                let j = ff.j[k] as usize;
                let pj = press[j] / (rho[j] * rho[j]);
                a = axpy(a, -m * (pi + pj), ff.grad[k]);
            }
            for k in fb.range(i) {
                a = axpy(a, -MIRROR * bpsi[fb.j[k] as usize] * pi, fb.grad[k]);
            }
            *d = scale(a, dt2);
        });
    }

    fn apply_xsph(&mut self) {
        let (ff, vel, rho, m, eps) = (&self.ff, &self.vel, &self.rho, self.mass, self.prm.xsph);
        let smoothed: Vec<[f32; D]> = (0..vel.len())
            .into_par_iter()
            .map(|i| {
                let mut dv = [0.0; D];
                for k in ff.range(i) {
                    let j = ff.j[k] as usize;
                    dv = axpy(dv, m / rho[j] * ff.w[k], sub(vel[j], vel[i]));
                }
                axpy(vel[i], eps, dv)
            })
            .collect();
        self.vel = smoothed;
    }

    fn check(&self) -> Result<(), SolverError> {
        let (lo, hi) = self.prm.domain;
        let tol = self.kernel.support();
        let bad = self
            .pos
            .par_iter()
            .zip(self.vel.par_iter())
            .enumerate()
            .find_first(|(_, (x, v))| {
                let finite = x.iter().chain(v.iter()).all(|c| c.is_finite());
                let inside = (0..D).all(|a| x[a] >= lo[a] - tol && x[a] <= hi[a] + tol);
                !finite || !inside || norm(**v) > self.prm.v_limit
            });
        if let Some((i, (x, v))) = bad {
            let id = self.id[i];
            let time = self.time;
            if !x.iter().chain(v.iter()).all(|c| c.is_finite()) {
                return Err(SolverError::NonFinite { time, id });
            }
            if norm(*v) > self.prm.v_limit {
                return Err(SolverError::TooFast {
                    time,
                    id,
                    speed: norm(*v),
                    limit: self.prm.v_limit,
                });
            }
            return Err(SolverError::Escaped {
                time,
                id,
                pos: x.to_vec(),
            });
        }
        Ok(())
    }

    /// The current state as a frame in id order, with density recomputed at the current
    /// positions and the last pressures.
    pub fn frame(&mut self) -> crate::particles::Particles<D> {
        self.neighbours();
        self.density();
        let mut order: Vec<usize> = (0..self.pos.len()).collect();
        order.sort_unstable_by_key(|&i| self.id[i]);
        crate::particles::Particles {
            pos: order.iter().map(|&i| self.pos[i]).collect(),
            vel: order.iter().map(|&i| self.vel[i]).collect(),
            rho: Some(order.iter().map(|&i| self.rho[i]).collect()),
            p: Some(order.iter().map(|&i| self.press[i]).collect()),
            id: Some(order.iter().map(|&i| self.id[i]).collect()),
            source: None,
            branch: None,
            patch: None,
        }
    }

    /// Mean of max(0, ρ_i/ρ0 − 1) over the fluid at the current positions (summation density).
    pub fn mean_compression(&mut self) -> f32 {
        self.neighbours();
        self.density();
        let rho0 = self.prm.rho0;
        let v: Vec<f64> = self
            .rho
            .iter()
            .map(|r| ((r / rho0 - 1.0).max(0.0)) as f64)
            .collect();
        (det_sum(&v) / v.len().max(1) as f64) as f32
    }

    /// Positions of the boundary particles (for inspection).
    pub fn boundary(&self) -> &[[f32; D]] {
        &self.bpos
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solver() -> Iisph<2> {
        let r = 0.01f32;
        let mut pos = Vec::new();
        for i in 0..8 {
            for j in 0..6 {
                let jit = ((i * 7 + j * 3) % 5) as f32 * 0.1 * r;
                pos.push([
                    r + 2.0 * r * i as f32 + jit,
                    r + 2.0 * r * j as f32 - 0.5 * jit,
                ]);
            }
        }
        let boundary: Vec<[f32; 2]> = (0..40)
            .map(|i| [-0.01 + 0.5 * r * i as f32, -1.2 * r])
            .collect();
        let n = pos.len();
        // the solver settings of a real scene (defaults of SimOptions), r = 0.01
        let scene = crate::sph::preset("hydrostatic-2d")
            .unwrap()
            .scene(&[], Some(2.0 * r as f64))
            .unwrap();
        let prm = crate::sph::solver_params::<2>(&scene, &crate::sph::SimOptions::default());
        Iisph::new(
            prm,
            pos,
            vec![[0.0; 2]; n],
            (0..n as i64).collect(),
            vec![0.0; n],
            boundary,
            0.0,
        )
    }

    /// (Ap)_i for the current pressures, through the same code as the solver.
    fn apply(s: &mut Iisph<2>, dt: f32) -> Vec<f32> {
        s.pressure_displacements(dt);
        (0..s.len())
            .map(|i| {
                let mut ap = 0.0;
                for k in s.ff.range(i) {
                    ap += s.mass * dot(sub(s.disp[i], s.disp[s.ff.j[k] as usize]), s.ff.grad[k]);
                }
                for k in s.fb.range(i) {
                    ap += s.bpsi[s.fb.j[k] as usize] * dot(s.disp[i], s.fb.grad[k]);
                }
                ap
            })
            .collect()
    }

    /// The pair lists (8-lane scans and kernels where the CPU has AVX2) hold exactly the pairs
    /// closer than h, each once, with the scalar kernel's W and ∇W bit for bit: fluid–fluid
    /// without self pairs, and against a separate set of targets.
    #[test]
    fn pairs_equal_brute_force_with_scalar_kernel_values() {
        let mut rng = crate::testutil::Lcg(11);
        let h = 0.04f32;
        let k = CubicSpline::<3>::new(h);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| std::array::from_fn(|_| rng.next_f32() * 0.3))
            .collect();
        let other: Vec<[f32; 3]> = (0..1500)
            .map(|_| std::array::from_fn(|_| rng.next_f32() * 0.3))
            .collect();
        for (targets, skip_self) in [(&pts, true), (&other, false)] {
            let grid = CellGrid::build(h, targets);
            let mut pairs = Pairs::<3>::default();
            pairs.build(&pts, &grid, &k, skip_self);
            for (i, x) in pts.iter().enumerate() {
                let mut got: Vec<(u32, u32, [u32; 3])> = pairs
                    .range(i)
                    .map(|t| {
                        (
                            pairs.j[t],
                            pairs.w[t].to_bits(),
                            pairs.grad[t].map(f32::to_bits),
                        )
                    })
                    .collect();
                got.sort();
                let want: Vec<(u32, u32, [u32; 3])> = (0..targets.len())
                    .filter(|&j| !(skip_self && j == i))
                    .filter_map(|j| {
                        let d = sub(*x, targets[j]);
                        let d2 = norm2(d);
                        (d2 < h * h).then(|| {
                            let r = d2.sqrt();
                            (j as u32, k.w(r).to_bits(), k.grad(d, r).map(f32::to_bits))
                        })
                    })
                    .collect();
                assert_eq!(got, want, "particle {i} (self skipped: {skip_self})");
            }
        }
    }

    #[test]
    fn diagonal_matches_the_operator() {
        let mut s = solver();
        s.step(1e-3).unwrap(); // fills neighbours, rho, a_ii for dt = 1e-3
        let dt = 1e-3f32;
        // the step moved the particles; rebuild pairs and a_ii at the current state
        s.neighbours();
        s.density();
        let aii_step = {
            // recompute a_ii exactly as step() does
            let mut t = solver();
            t.pos = s.pos.clone();
            t.neighbours();
            t.density();
            t.step_prepare_for_test(dt);
            t.aii.clone()
        };
        for i in [0usize, 5, 17, 30, 47] {
            let mut p = vec![0.0; s.len()];
            p[i] = 1000.0;
            s.press = p;
            let ap = apply(&mut s, dt);
            let want = aii_step[i] * 1000.0;
            assert!(
                (ap[i] - want).abs() <= 1e-3 * want.abs(),
                "particle {i}: (Ap)_i = {} vs a_ii·p_i = {want}",
                ap[i]
            );
        }
    }

    /// DFSPH's factor: a stiffness k at one particle alone (velocities zero otherwise) changes
    /// that particle's density rate by exactly −Δt·k·D_i, through the solver's own velocity
    /// update and rate (the identity the factor is derived from).
    #[test]
    fn dfsph_factor_predicts_a_lone_stiffness() {
        let mut s = solver();
        s.neighbours();
        s.density();
        s.dfsph_factors();
        let (n, dt) = (s.len(), 1e-3f32);
        for i in [0usize, 5, 17, 30, 47] {
            let mut k = vec![0.0; n];
            k[i] = 2.0;
            let mut vel = vec![[0.0; 2]; n];
            Iisph::apply_stiffness(&s.ff, &s.fb, &s.bpsi, s.mass, &k, dt, &mut vel);
            let mut rate = vec![0.0; n];
            s.density_rate(&vel, &mut rate);
            let want = -dt * 2.0 / s.dfac[i];
            assert!(
                (rate[i] - want).abs() <= 1e-4 * want.abs(),
                "particle {i}: Dρ/Dt = {} vs −Δt k D_i = {want}",
                rate[i]
            );
        }
    }

    /// The divergence solve takes a converging flow (every particle moving towards the block's
    /// centre: compression everywhere inside) down to the density tolerance over a step, and
    /// leaves an expanding one alone.
    #[test]
    fn divergence_solve_removes_compression() {
        let dt = 1e-3f32;
        let rate_error = |s: &Iisph<2>| {
            let mut rate = vec![0.0; s.len()];
            s.density_rate(&s.vel, &mut rate);
            rate.iter()
                .enumerate()
                .filter(|&(i, _)| s.ff.range(i).len() + s.fb.range(i).len() >= 7)
                .map(|(_, r)| (dt * r.max(0.0) / s.prm.rho0) as f64)
                .sum::<f64>()
                / s.len() as f64
        };
        for sign in [-1.0f32, 1.0] {
            let mut s = solver();
            s.neighbours();
            s.density();
            s.dfsph_factors();
            let c = [0.08f32, -0.05]; // below the wall: an expanding flow leaves it
            s.vel = s
                .pos
                .iter()
                .map(|x| scale(sub(*x, c), sign * 20.0))
                .collect();
            let before = rate_error(&s);
            let v0 = s.vel.clone();
            let it = s.divergence_solve(dt);
            let after = rate_error(&s);
            if sign < 0.0 {
                assert!(before > 10.0 * s.prm.max_density_error as f64, "{before}");
                assert!(it >= 1 && it < s.prm.max_iterations, "{it} iterations");
                assert!(
                    after <= s.prm.max_density_error as f64,
                    "{before} -> {after}"
                );
            } else {
                assert_eq!(before, 0.0);
                assert_eq!((it, &s.vel), (0, &v0));
            }
        }
    }
}
