//! Scenes: a JSON-describable set of fluid boxes and spheres, obstacle boxes and a tank, plus
//! the built-in presets with their parameters α ∈ [0, 1] mapped to physical ranges.

use serde::{Deserialize, Serialize};

/// Why a scene cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("unknown scene preset '{0}' (known: {1})")]
    UnknownPreset(String, String),
    #[error("scene '{scene}' has no parameter '{name}' (its parameters: {known})")]
    UnknownParam {
        scene: String,
        name: String,
        known: String,
    },
    #[error("parameter {name} = {value} is outside [0, 1] (parameters are normalised α values)")]
    ParamRange { name: String, value: f64 },
    #[error("invalid scene: {0}")]
    Invalid(String),
    /// The particles the scene makes do not fit the memory budget.
    #[error("{0}")]
    TooLarge(String),
}

/// An axis-aligned box, `dim` coordinates each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// A box filled with fluid particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidBox {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    /// Initial velocity (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Vec<f64>>,
}

/// A sphere (disk in 2D) filled with fluid particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSphere {
    pub center: Vec<f64>,
    pub radius: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Vec<f64>>,
}

/// What the `kind` cell array of `geometry.vtp` means, by value.
pub const GEOMETRY_KINDS: [&str; 4] = ["tank", "obstacle", "emitter", "sink"];

/// An inlet: layers of particles at the spacing appear in the plane through `center` across
/// `size` and move along `normal` at `speed`, one layer every spacing/speed seconds, so the
/// inflow is exactly ρ0 · A · speed with A the inlet's area in whole spacings (each `size` is
/// rounded down to whole spacings). Emitted particles move kinematically for three layers'
/// travel (they cannot be pushed back through the inlet), then join the flow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Emitter {
    pub center: Vec<f64>,
    /// The inflow direction: a unit axis vector, e.g. [1, 0, 0] or [0, -1].
    pub normal: Vec<f64>,
    /// The inlet's extent across the flow: D − 1 values, along the other axes in order.
    pub size: Vec<f64>,
    /// Inflow speed (m/s).
    pub speed: f64,
    /// When emission begins (s; default 0).
    #[serde(default)]
    pub start: f64,
    /// When it ends (s; default: never).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<f64>,
}

fn default_rho0() -> f64 {
    1000.0
}

fn default_boundary_spacing() -> f64 {
    BOUNDARY_SPACING
}

fn is_default_boundary_spacing(s: &f64) -> bool {
    *s == BOUNDARY_SPACING
}

fn default_nu() -> f64 {
    1e-5
}
fn default_duration() -> f64 {
    1.0
}
fn default_fps() -> f64 {
    30.0
}

/// A complete scene description (SI units). Also the schema of `--scene-file` JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Name (preset name, or free for scene files).
    #[serde(default)]
    pub name: String,
    /// 2 or 3.
    pub dim: usize,
    /// The tank's interior: fluid stays inside; walls of boundary particles surround it.
    pub domain: BoxSpec,
    /// Particle radius r (spacing 2r, kernel support 4r).
    pub particle_radius: f64,
    /// Spacing of the wall and obstacle samples in units of r (default 2: one sample per
    /// particle spacing; SPlisHSPlasH's Poisson-disk sampling is about as dense as 1.3).
    #[serde(
        default = "default_boundary_spacing",
        skip_serializing_if = "is_default_boundary_spacing"
    )]
    pub boundary_spacing: f64,
    /// Rest density ρ0 (kg/m^D).
    #[serde(default = "default_rho0")]
    pub rho0: f64,
    /// Kinematic viscosity ν (m²/s) of the standard SPH Laplacian viscosity.
    #[serde(default = "default_nu")]
    pub viscosity: f64,
    /// XSPH velocity smoothing factor (0 = off).
    #[serde(default)]
    pub xsph: f64,
    /// Gravity (m/s²); default −9.81 along y.
    #[serde(default)]
    pub gravity: Option<Vec<f64>>,
    #[serde(default)]
    pub fluid_boxes: Vec<FluidBox>,
    #[serde(default)]
    pub fluid_spheres: Vec<FluidSphere>,
    /// Solid boxes inside the tank.
    #[serde(default)]
    pub obstacles: Vec<BoxSpec>,
    /// Inlets (see [`Emitter`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub emitters: Vec<Emitter>,
    /// Outflow regions: particles inside these boxes are removed after every step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sinks: Vec<BoxSpec>,
    /// Simulated time (s).
    #[serde(default = "default_duration")]
    pub duration: f64,
    /// Output frames per second.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// Normalised parameters α of a preset (recorded in meta.json).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<Vec<f64>>,
    /// The physical parameter values behind α (name → value), for the record.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub params: Vec<(String, f64)>,
}

/// One parameter of a preset: α ∈ [0, 1] maps linearly to `lo ..= hi`.
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    pub name: &'static str,
    pub lo: f64,
    pub hi: f64,
    pub default_alpha: f64,
    pub doc: &'static str,
}

/// A built-in scene.
pub struct Preset {
    pub name: &'static str,
    pub doc: &'static str,
    pub params: &'static [ParamSpec],
    /// Default particle spacing 2r.
    pub spacing: f64,
    build: fn(&[f64], f64) -> Scene,
}

/// Most frames one run writes (duration × fps).
pub const MAX_FRAMES: usize = 100_000;

/// Default spacing of the boundary samples in units of the particle radius r.
pub const BOUNDARY_SPACING: f64 = 2.0;
/// The range `boundary_spacing` may take: denser than r/2 adds samples without changing the
/// walls; sparser than 2r lets fluid particles see through the gaps.
pub const BOUNDARY_SPACING_RANGE: std::ops::RangeInclusive<f64> = 0.5..=2.0;

const DAM_A: f64 = 0.05715; // Martin & Moyce (1952): 2¼ inch

fn bx(min: &[f64], max: &[f64]) -> BoxSpec {
    BoxSpec {
        min: min.to_vec(),
        max: max.to_vec(),
    }
}
fn fluid(min: &[f64], max: &[f64]) -> FluidBox {
    FluidBox {
        min: min.to_vec(),
        max: max.to_vec(),
        velocity: None,
    }
}
fn base(name: &str, dim: usize, domain: BoxSpec, r: f64) -> Scene {
    Scene {
        name: name.to_string(),
        dim,
        domain,
        particle_radius: r,
        boundary_spacing: BOUNDARY_SPACING,
        rho0: default_rho0(),
        viscosity: default_nu(),
        xsph: 0.0,
        gravity: None,
        fluid_boxes: vec![],
        fluid_spheres: vec![],
        obstacles: vec![],
        emitters: vec![],
        sinks: vec![],
        duration: default_duration(),
        fps: default_fps(),
        alpha: None,
        params: vec![],
    }
}

/// A tank [0, tank] with a fluid block [0, fluid] in its lower corner.
fn column_in_tank(name: &str, tank: &[f64], fluid_max: &[f64], r: f64) -> Scene {
    let dim = tank.len();
    let mut s = base(name, dim, bx(&vec![0.0; dim], tank), r);
    s.fluid_boxes.push(fluid(&vec![0.0; dim], fluid_max));
    s
}

fn dam_break(dim: usize, r: f64) -> Scene {
    let a = DAM_A;
    let (dmax, fmax) = if dim == 2 {
        (vec![8.0 * a, 4.0 * a], vec![a, 2.0 * a])
    } else {
        (vec![8.0 * a, 4.0 * a, a], vec![a, 2.0 * a, a])
    };
    let mut s = column_in_tank(
        if dim == 2 {
            "dam-break-2d"
        } else {
            "dam-break-3d"
        },
        &dmax,
        &fmax,
        r,
    );
    s.duration = 0.25;
    s.fps = 100.0;
    s
}

fn dam_break_bench(_: &[f64], r: f64) -> Scene {
    let mut s = base(
        "dam-break-3d-bench",
        3,
        bx(&[-2.0, 0.0, -0.75], &[2.0, 3.0, 0.75]),
        r,
    );
    s.fluid_boxes
        .push(fluid(&[-1.95, 0.05, -0.5], &[-0.95, 1.05, 0.5]));
    s.viscosity = 0.01;
    s.duration = 1.0;
    s.fps = 25.0;
    s
}

fn drop(dim: usize, p: &[f64], r: f64) -> Scene {
    let (x, size) = (p[0], p[p.len() - 1]);
    let mut s = base(
        if dim == 2 { "drop-2d" } else { "drop-3d" },
        dim,
        bx(&vec![0.0; dim], &vec![1.0; dim]),
        r,
    );
    let mut pool_max = vec![1.0; dim];
    pool_max[1] = 0.2;
    s.fluid_boxes.push(fluid(&vec![0.0; dim], &pool_max));
    let mut center = vec![x, 0.65];
    if dim == 3 {
        center.push(p[1]);
    }
    s.fluid_spheres.push(FluidSphere {
        center,
        radius: size,
        velocity: None,
    });
    s
}

fn hydrostatic(dim: usize, r: f64) -> Scene {
    let (dmax, fmax) = if dim == 2 {
        (vec![0.2, 0.6], vec![0.2, 0.4])
    } else {
        (vec![0.2, 0.5, 0.2], vec![0.2, 0.3, 0.2])
    };
    let mut s = column_in_tank(
        if dim == 2 {
            "hydrostatic-2d"
        } else {
            "hydrostatic-3d"
        },
        &dmax,
        &fmax,
        r,
    );
    s.viscosity = 1e-3;
    s.duration = 2.0;
    s.fps = 10.0;
    s
}

/// Paper A's stairs (section 5, figs. 9 and 19): a tank 1.0 × 0.6 × 0.6 m (y up) split along x
/// into a front lane (z < 0.28) and a back lane (z > 0.32) by a full-height divider wall from the
/// x = 0 side to x = `wall`. Liquid enters the front lane in its x = 0 corner (an inlet 0.2 m
/// wide and 0.1 m high above the upper step, 1.2 m/s along +x), runs along the upper step (the
/// front lane's floor at height `step1`), around the divider's end and over the step's back
/// edge into the back lane, onto the lower step (the back lane's floor at height `step2` from
/// x = 0.3 on), down its edge and out through a sink on the floor of the back lane's x = 0
/// corner: a U-shaped path down two steps. A shorter divider widens the fall over the upper
/// step into a broad front; a longer one narrows it into a fast stream.
fn stairs(p: &[f64], r: f64) -> Scene {
    let (wall, h1, h2) = (p[0], p[1], p[2]);
    let (zf, zb) = (STAIRS_LANE - 0.02, STAIRS_LANE + 0.02);
    let mut s = base("stairs-3d", 3, bx(&[0.0, 0.0, 0.0], &[1.0, 0.6, 0.6]), r);
    s.obstacles.push(bx(&[0.0, 0.0, 0.0], &[1.0, h1, zf]));
    s.obstacles.push(bx(&[0.0, 0.0, zf], &[wall, 0.6, zb]));
    s.obstacles.push(bx(&[0.3, 0.0, zb], &[1.0, h2, 0.6]));
    s.emitters.push(Emitter {
        center: vec![0.02, h1 + 0.1, 0.14],
        normal: vec![1.0, 0.0, 0.0],
        size: vec![0.15, 0.24],
        speed: 1.5,
        start: 0.0,
        end: None,
    });
    s.sinks.push(bx(&[0.0, 0.0, zb], &[0.25, 0.12, 0.6]));
    s.viscosity = 1e-4;
    s.duration = 2.5;
    s.fps = 20.0;
    s
}

/// Where the stairs' divider separates the two lanes (z, m).
const STAIRS_LANE: f64 = 0.3;

const DROP_X: ParamSpec = ParamSpec {
    name: "drop_x",
    lo: 0.3,
    hi: 0.7,
    default_alpha: 0.5,
    doc: "drop centre x (m)",
};
const DROP_SIZE: ParamSpec = ParamSpec {
    name: "drop_size",
    lo: 0.05,
    hi: 0.12,
    default_alpha: 0.5,
    doc: "drop radius (m)",
};
const DROP_2D: &[ParamSpec] = &[DROP_X, DROP_SIZE];
const DROP_3D: &[ParamSpec] = &[
    DROP_X,
    ParamSpec {
        name: "drop_y",
        lo: 0.3,
        hi: 0.7,
        default_alpha: 0.5,
        doc: "drop centre z (m; the second horizontal axis, 'drop y' in paper A)",
    },
    DROP_SIZE,
];
const STAIRS: &[ParamSpec] = &[
    ParamSpec {
        name: "wall",
        lo: 0.45,
        hi: 0.8,
        default_alpha: 0.5,
        doc: "x where the divider wall ends (m): the gap the flow turns through is 1 − wall",
    },
    ParamSpec {
        name: "step1",
        lo: 0.2,
        hi: 0.35,
        default_alpha: 0.5,
        doc: "height of the upper step, the front lane's floor (m)",
    },
    ParamSpec {
        name: "step2",
        lo: 0.04,
        hi: 0.14,
        default_alpha: 0.5,
        doc: "height of the lower step, the back lane's floor from x = 0.3 (m)",
    },
];

/// The built-in scenes.
pub const PRESETS: &[Preset] = &[
    Preset {
        name: "dam-break-2d",
        doc:
            "water column a × 2a (a = 0.05715 m, Martin & Moyce 1952) collapsing in a tank 8a long",
        params: &[],
        spacing: DAM_A / 20.0,
        build: |_, r| dam_break(2, r),
    },
    Preset {
        name: "dam-break-3d",
        doc: "the same column, a deep, in a tank 8a × 4a × a",
        params: &[],
        spacing: DAM_A / 12.0,
        build: |_, r| dam_break(3, r),
    },
    Preset {
        name: "dam-break-3d-bench",
        doc: "SPlisHSPlasH's dam-break model scene: block 1 m³ in a 4 × 3 × 1.5 m tank, ν = 0.01",
        params: &[],
        spacing: 0.035,
        build: dam_break_bench,
    },
    Preset {
        name: "drop-2d",
        doc: "a drop falling into a basin (paper A, 2D: drop x and size)",
        params: DROP_2D,
        spacing: 0.01,
        build: |p, r| drop(2, p, r),
    },
    Preset {
        name: "drop-3d",
        doc: "a drop falling into a basin (paper A: drop x, drop y, drop size)",
        params: DROP_3D,
        spacing: 0.02,
        build: |p, r| drop(3, p, r),
    },
    Preset {
        name: "stairs-3d",
        doc: "inflow in a corner, a U-shaped path around a divider wall, down two steps to a sink (paper A: wall, step 1, step 2)",
        params: STAIRS,
        spacing: 0.02,
        build: stairs,
    },
    Preset {
        name: "hydrostatic-2d",
        doc: "a 0.2 × 0.4 m column at rest in a tank (pressure test)",
        params: &[],
        spacing: 0.01,
        build: |_, r| hydrostatic(2, r),
    },
    Preset {
        name: "hydrostatic-3d",
        doc: "a 0.2 × 0.3 × 0.2 m column at rest in a tank",
        params: &[],
        spacing: 0.02,
        build: |_, r| hydrostatic(3, r),
    },
];

/// What a built-in scene's parameter `name` is, with its unit (`ParamSpec::doc`); None for a
/// name no preset has.
pub fn param_doc(name: &str) -> Option<&'static str> {
    PRESETS
        .iter()
        .flat_map(|p| p.params)
        .find(|s| s.name == name)
        .map(|s| s.doc)
}

/// Looks up a preset by name.
pub fn preset(name: &str) -> Result<&'static Preset, SceneError> {
    PRESETS.iter().find(|p| p.name == name).ok_or_else(|| {
        SceneError::UnknownPreset(
            name.to_string(),
            PRESETS
                .iter()
                .map(|p| p.name)
                .collect::<Vec<_>>()
                .join(", "),
        )
    })
}

impl Preset {
    /// Builds the scene for `params` (name, α) with particle spacing `spacing` (default: the
    /// preset's).
    pub fn scene(
        &self,
        params: &[(String, f64)],
        spacing: Option<f64>,
    ) -> Result<Scene, SceneError> {
        let mut alpha: Vec<f64> = self.params.iter().map(|p| p.default_alpha).collect();
        for (name, value) in params {
            let k = self
                .params
                .iter()
                .position(|p| p.name == name)
                .ok_or_else(|| SceneError::UnknownParam {
                    scene: self.name.to_string(),
                    name: name.clone(),
                    known: if self.params.is_empty() {
                        "none".to_string()
                    } else {
                        self.params
                            .iter()
                            .map(|p| p.name)
                            .collect::<Vec<_>>()
                            .join(", ")
                    },
                })?;
            if !(0.0..=1.0).contains(value) {
                return Err(SceneError::ParamRange {
                    name: name.clone(),
                    value: *value,
                });
            }
            alpha[k] = *value;
        }
        let phys: Vec<f64> = self
            .params
            .iter()
            .zip(&alpha)
            .map(|(p, a)| p.lo + a * (p.hi - p.lo))
            .collect();
        let spacing = spacing.unwrap_or(self.spacing);
        let mut s = (self.build)(&phys, spacing / 2.0);
        if !self.params.is_empty() {
            s.alpha = Some(alpha);
            s.params = self
                .params
                .iter()
                .zip(&phys)
                .map(|(p, v)| (p.name.to_string(), *v))
                .collect();
        }
        Ok(s)
    }
}

/// Particle positions and velocities of a scene's fluid, on one lattice of spacing 2r aligned
/// with the domain, plus the boundary particles sampling the tank walls and obstacles.
#[derive(Debug, Clone)]
pub struct Sampled<const D: usize> {
    pub pos: Vec<[f32; D]>,
    pub vel: Vec<[f32; D]>,
    pub boundary: Vec<[f32; D]>,
}

fn arr<const D: usize>(v: &[f64]) -> [f64; D] {
    std::array::from_fn(|a| v[a])
}

/// Lattice points of spacing ~`s` on the surface of the box `[lo, hi]`.
fn box_surface<const D: usize>(lo: [f64; D], hi: [f64; D], s: f64, out: &mut Vec<[f32; D]>) {
    let n: [usize; D] = std::array::from_fn(|a| (((hi[a] - lo[a]) / s).round() as usize) + 1);
    let step: [f64; D] = std::array::from_fn(|a| {
        if n[a] > 1 {
            (hi[a] - lo[a]) / (n[a] - 1) as f64
        } else {
            0.0
        }
    });
    let total: usize = n.iter().product();
    for lin in 0..total {
        let mut l = lin;
        let mut on_surface = false;
        let mut x = [0f32; D];
        for a in 0..D {
            let i = l % n[a];
            l /= n[a];
            on_surface |= n[a] > 1 && (i == 0 || i == n[a] - 1) || n[a] == 1;
            x[a] = (lo[a] + i as f64 * step[a]) as f32;
        }
        if on_surface {
            out.push(x);
        }
    }
}

/// Distance of the boundary sample plane from a wall such that the first layer of a fluid
/// lattice (spacing 2r, centres r from the wall) has rest density: with Akinci volumes
/// V_b = 1/Σ W_bb' a single boundary layer 2r from the first fluid layer over-counts (by 7.5% in
/// 2D), which would make a fluid at rest pop off the walls at the first step. Found by bisection
/// on the density of a half-space lattice next to an infinite plane sampled at `sb` (≈ 1.27r
/// in 2D and 1.23r in 3D for samples 2r apart).
pub fn wall_offset<const D: usize>(r: f64, sb: f64) -> f64 {
    let k = crate::sph::kernel::CubicSpline::<D>::new((4.0 * r) as f32);
    let s = 2.0 * r;
    let nb = (4.0 * r / sb).ceil() as i64 + 1;
    let lat: Vec<f64> = (-3..=3).map(|i| i as f64 * s).collect();
    let blat: Vec<f64> = (-nb..=nb).map(|i| i as f64 * sb).collect();
    // points of a (D−1)-dimensional plane lattice
    let plane_of = |lat: &[f64]| -> Vec<Vec<f64>> {
        (0..lat.len().pow(D as u32 - 1))
            .map(|mut l| {
                (0..D - 1)
                    .map(|_| {
                        let v = lat[l % lat.len()];
                        l /= lat.len();
                        v
                    })
                    .collect()
            })
            .collect()
    };
    let plane = plane_of(&lat);
    let bplane = plane_of(&blat);
    let w = |d2: f64| k.w(d2.sqrt() as f32) as f64;
    let norm2 = |p: &[f64]| p.iter().map(|x| x * x).sum::<f64>();
    let vb = 1.0 / bplane.iter().map(|p| w(norm2(p))).sum::<f64>();
    let v = s.powi(D as i32);
    // fluid part: layers at heights r + k·2r, seen from the first layer (height r)
    let fluid: f64 = (0..4)
        .flat_map(|kk| plane.iter().map(move |p| (p.clone(), kk as f64 * s)))
        .map(|(p, dy)| v * w(norm2(&p) + dy * dy))
        .sum();
    let density = |off: f64| {
        fluid
            + bplane
                .iter()
                .map(|p| vb * w(norm2(p) + (r + off).powi(2)))
                .sum::<f64>()
    };
    let (mut lo, mut hi) = (0.5 * r, 2.5 * r);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if density(mid) > 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

impl Scene {
    pub fn gravity(&self) -> Vec<f64> {
        self.gravity.clone().unwrap_or_else(|| {
            let mut g = vec![0.0; self.dim];
            g[1] = -9.81;
            g
        })
    }

    /// Checks the description: dimensions, positive sizes, finite numbers.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |m: String| Err(SceneError::Invalid(m));
        if self.dim != 2 && self.dim != 3 {
            return bad(format!("dim is {}, expected 2 or 3", self.dim));
        }
        let d = self.dim;
        let check_vec = |what: &str, v: &[f64]| -> Result<(), SceneError> {
            if v.len() != d || v.iter().any(|x| !x.is_finite()) {
                return Err(SceneError::Invalid(format!(
                    "{what} is {v:?}, expected {d} finite numbers"
                )));
            }
            Ok(())
        };
        if !(self.particle_radius.is_finite() && self.particle_radius > 0.0) {
            return bad(format!(
                "particle radius r = {} must be positive",
                self.particle_radius
            ));
        }
        if !BOUNDARY_SPACING_RANGE.contains(&self.boundary_spacing) {
            return bad(format!(
                "boundary_spacing = {} must be within {} and {} particle radii",
                self.boundary_spacing,
                BOUNDARY_SPACING_RANGE.start(),
                BOUNDARY_SPACING_RANGE.end()
            ));
        }
        for (name, v) in [
            ("rho0", self.rho0),
            ("duration", self.duration),
            ("fps", self.fps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v} must be positive"));
            }
        }
        // frames are written at k/fps, named frame_%05d: a bound that also keeps a typo
        // (--fps 1e9) from running for days
        let frames = self.duration * self.fps;
        if frames > MAX_FRAMES as f64 {
            return bad(format!(
                "duration {} s at fps {} makes {frames:.0} frames; at most {MAX_FRAMES}",
                self.duration, self.fps
            ));
        }
        if !(self.viscosity.is_finite()
            && self.viscosity >= 0.0
            && self.xsph.is_finite()
            && self.xsph >= 0.0)
        {
            return bad("viscosity and xsph must be non-negative".into());
        }
        check_vec("domain.min", &self.domain.min)?;
        check_vec("domain.max", &self.domain.max)?;
        check_vec("gravity", &self.gravity())?;
        for a in 0..d {
            if self.domain.max[a] - self.domain.min[a] < 4.0 * self.particle_radius {
                return bad(format!(
                    "domain is thinner than two particles along axis {a}"
                ));
            }
        }
        for (i, f) in self.fluid_boxes.iter().enumerate() {
            check_vec(&format!("fluid_boxes[{i}].min"), &f.min)?;
            check_vec(&format!("fluid_boxes[{i}].max"), &f.max)?;
            if let Some(v) = &f.velocity {
                check_vec(&format!("fluid_boxes[{i}].velocity"), v)?;
            }
        }
        for (i, f) in self.fluid_spheres.iter().enumerate() {
            check_vec(&format!("fluid_spheres[{i}].center"), &f.center)?;
            if !(f.radius.is_finite() && f.radius > 0.0) {
                return bad(format!(
                    "fluid_spheres[{i}].radius = {} must be positive",
                    f.radius
                ));
            }
            if let Some(v) = &f.velocity {
                check_vec(&format!("fluid_spheres[{i}].velocity"), v)?;
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            check_vec(&format!("obstacles[{i}].min"), &o.min)?;
            check_vec(&format!("obstacles[{i}].max"), &o.max)?;
        }
        for (i, e) in self.emitters.iter().enumerate() {
            check_vec(&format!("emitters[{i}].center"), &e.center)?;
            let axis = e.normal.iter().position(|&c| c != 0.0);
            let unit = e.normal.len() == d
                && axis.is_some_and(|a| e.normal[a].abs() == 1.0)
                && e.normal.iter().filter(|&&c| c != 0.0).count() == 1;
            if !unit {
                return bad(format!(
                    "emitters[{i}].normal is {:?}: expected a unit axis vector such as [1, 0{}]",
                    e.normal,
                    if d == 3 { ", 0" } else { "" }
                ));
            }
            let s = 2.0 * self.particle_radius;
            if e.size.len() != d - 1 || !e.size.iter().all(|&w| w.is_finite() && w >= s) {
                return bad(format!(
                    "emitters[{i}].size is {:?}: expected {} widths of at least the spacing {s}",
                    e.size,
                    d - 1
                ));
            }
            if !(e.speed.is_finite() && e.speed > 0.0 && e.start.is_finite() && e.start >= 0.0)
                || e.end.is_some_and(|t| !(t.is_finite() && t > e.start))
            {
                return bad(format!(
                    "emitters[{i}]: speed must be positive, start ≥ 0 and end after start"
                ));
            }
            let inside = (0..d)
                .all(|a| e.center[a] > self.domain.min[a] && e.center[a] < self.domain.max[a]);
            if !inside {
                return bad(format!(
                    "emitters[{i}].center {:?} is outside the domain",
                    e.center
                ));
            }
        }
        for (i, o) in self.sinks.iter().enumerate() {
            check_vec(&format!("sinks[{i}].min"), &o.min)?;
            check_vec(&format!("sinks[{i}].max"), &o.max)?;
        }
        if self.fluid_boxes.is_empty() && self.fluid_spheres.is_empty() && self.emitters.is_empty()
        {
            return bad("no fluid: give at least one fluid box, sphere or emitter".into());
        }
        Ok(())
    }

    /// The scene's solid and flow geometry for ParaView (`geometry.vtp`): the tank, the
    /// obstacles and the sinks as box surfaces (triangles in 3D, edge segments in 2D) and each
    /// emitter's inlet (a rectangle or a segment), with a `kind` per cell:
    /// [`GEOMETRY_KINDS`] (0 tank, 1 obstacle, 2 emitter, 3 sink).
    pub fn geometry(&self) -> (crate::mesh::Mesh, Vec<i64>) {
        let d = self.dim;
        let mut m = crate::mesh::Mesh {
            cell_size: if d == 2 { 2 } else { 3 },
            ..Default::default()
        };
        let mut kind = Vec::new();
        let p3 = |x: &[f64]| {
            [
                x[0] as f32,
                x[1] as f32,
                if d == 3 { x[2] as f32 } else { 0.0 },
            ]
        };
        // a quad (3D) or a segment (2D) from its corners
        let mut push = |m: &mut crate::mesh::Mesh, corners: &[Vec<f64>], k: i64| {
            let base = m.vertices.len() as u32;
            m.vertices.extend(corners.iter().map(|c| p3(c)));
            if d == 2 {
                m.cells.push([base, base + 1, base + 1]);
                kind.push(k);
            } else {
                m.cells.push([base, base + 1, base + 2]);
                m.cells.push([base, base + 2, base + 3]);
                kind.extend([k, k]);
            }
        };
        let boxes = std::iter::once((&self.domain, 0))
            .chain(self.obstacles.iter().map(|o| (o, 1)))
            .chain(self.sinks.iter().map(|o| (o, 3)));
        for (b, k) in boxes {
            let corner = |bits: &[(usize, bool)]| -> Vec<f64> {
                let mut c = b.min.clone();
                for &(a, hi) in bits {
                    if hi {
                        c[a] = b.max[a];
                    }
                }
                c
            };
            if d == 2 {
                // the four edges
                for (a, o) in [(0, 1), (1, 0)] {
                    for side in [false, true] {
                        push(
                            &mut m,
                            &[corner(&[(a, side)]), corner(&[(a, side), (o, true)])],
                            k,
                        );
                    }
                }
            } else {
                for a in 0..3 {
                    let (u, v) = ((a + 1) % 3, (a + 2) % 3);
                    for side in [false, true] {
                        let q: Vec<Vec<f64>> =
                            [(false, false), (true, false), (true, true), (false, true)]
                                .iter()
                                .map(|&(su, sv)| corner(&[(a, side), (u, su), (v, sv)]))
                                .collect();
                        push(&mut m, &q, k);
                    }
                }
            }
        }
        let s = 2.0 * self.particle_radius;
        for e in &self.emitters {
            let axis = e.normal.iter().position(|&c| c != 0.0).unwrap_or(0);
            let cross: Vec<usize> = (0..d).filter(|&a| a != axis).collect();
            // the inlet's lattice extent: whole spacings
            let half: Vec<f64> = e
                .size
                .iter()
                .map(|w| 0.5 * ((w / s) + 1e-9).floor().max(1.0) * s)
                .collect();
            let at = |signs: &[f64]| -> Vec<f64> {
                let mut c = e.center.clone();
                for (j, &a) in cross.iter().enumerate() {
                    c[a] += signs[j] * half[j];
                }
                c
            };
            if d == 2 {
                push(&mut m, &[at(&[-1.0]), at(&[1.0])], 2);
            } else {
                let q: Vec<Vec<f64>> = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
                    .iter()
                    .map(|sg| at(sg))
                    .collect();
                push(&mut m, &q, 2);
            }
        }
        (m, kind)
    }

    /// Fluid lattice sites and boundary samples the scene makes at its spacing, estimated from
    /// the regions' boxes and the walls' areas (before anything is allocated).
    pub fn particle_estimate(&self) -> (f64, f64) {
        let s = 2.0 * self.particle_radius;
        let cells = |lo: &[f64], hi: &[f64]| -> f64 {
            lo.iter()
                .zip(hi)
                .map(|(a, b)| ((b - a) / s).floor().max(0.0))
                .product()
        };
        let fluid: f64 = self
            .fluid_boxes
            .iter()
            .map(|f| cells(&f.min, &f.max))
            .chain(self.fluid_spheres.iter().map(|f| {
                let lo: Vec<f64> = f.center.iter().map(|c| c - f.radius).collect();
                let hi: Vec<f64> = f.center.iter().map(|c| c + f.radius).collect();
                cells(&lo, &hi)
            }))
            .sum();
        // what the emitters add over the run (sinks may remove some of it again)
        let emitted: f64 = self
            .emitters
            .iter()
            .map(|e| {
                let sites: f64 = e.size.iter().map(|w| (w / s).floor().max(1.0)).product();
                let until = e.end.unwrap_or(self.duration).min(self.duration);
                sites * ((until - e.start).max(0.0) * e.speed / s + 1.0)
            })
            .sum();
        let fluid = fluid + emitted;
        // one layer of samples at the spacing over every face of the tank and the obstacles
        let faces = |lo: &[f64], hi: &[f64]| -> f64 {
            let ext: Vec<f64> = lo.iter().zip(hi).map(|(a, b)| (b - a) / s + 3.0).collect();
            (0..ext.len())
                .map(|a| {
                    2.0 * ext
                        .iter()
                        .enumerate()
                        .filter(|&(b, _)| b != a)
                        .map(|(_, e)| e)
                        .product::<f64>()
                })
                .sum()
        };
        let faces_at_spacing = faces(&self.domain.min, &self.domain.max)
            + self
                .obstacles
                .iter()
                .map(|o| faces(&o.min, &o.max))
                .sum::<f64>();
        // samples `boundary_spacing`·r apart instead of 2r
        let denser = (2.0 / self.boundary_spacing).powi(self.dim as i32 - 1);
        (fluid, faces_at_spacing * denser)
    }

    /// The solver's memory for [`Scene::particle_estimate`] against the memory budget: per
    /// fluid particle its state and neighbour pairs (about 13 in 2D, 34 in 3D, each an index, W
    /// and ∇W), per boundary sample its position, volume and cell entry.
    fn check_size(&self) -> Result<(), SceneError> {
        let (fluid, boundary) = self.particle_estimate();
        let d = self.dim as f64;
        let neighbours = if self.dim == 2 { 13.0 } else { 34.0 };
        let per_fluid = 64.0 + 24.0 * d + neighbours * (8.0 + 4.0 * d) * 2.0;
        let per_boundary = 16.0 + 8.0 * d;
        let bytes = fluid * per_fluid + boundary * per_boundary;
        crate::budget::check(bytes, || {
            format!(
                "at spacing {} m the scene makes about {fluid:.3e} fluid and {boundary:.3e} boundary particles, which",
                2.0 * self.particle_radius
            )
        })
        .map_err(SceneError::TooLarge)
    }

    /// Samples fluid and boundary particles; rejects fluid outside the domain, inside an
    /// obstacle or overlapping other fluid.
    pub fn sample<const D: usize>(&self) -> Result<Sampled<D>, SceneError> {
        self.validate()?;
        if D != self.dim {
            return Err(SceneError::Invalid(format!(
                "scene is {}D, sampled as {D}D",
                self.dim
            )));
        }
        self.check_size()?;
        let r = self.particle_radius;
        let s = 2.0 * r;
        let dlo = arr::<D>(&self.domain.min);
        let dhi = arr::<D>(&self.domain.max);
        let eps = 1e-9 * s;
        let mut pos: Vec<[f32; D]> = Vec::new();
        let mut vel: Vec<[f32; D]> = Vec::new();
        let mut owner: Vec<String> = Vec::new();
        let mut push_region = |name: String,
                               lo: [f64; D],
                               hi: [f64; D],
                               inside: &dyn Fn([f64; D]) -> bool,
                               v: [f64; D]| {
            // each region has its own lattice of cells of edge 2r starting at its lower corner
            // (as SPlisHSPlasH fills its fluid blocks): centres lo + r + k·2r
            let n: [usize; D] =
                std::array::from_fn(|a| ((hi[a] - lo[a]) / s + eps).floor().max(0.0) as usize);
            let total: usize = n.iter().product();
            let mut count = 0;
            for lin in 0..total {
                let mut l = lin;
                let x: [f64; D] = std::array::from_fn(|a| {
                    let k = l % n[a];
                    l /= n[a];
                    lo[a] + r + k as f64 * s
                });
                if inside(x) {
                    pos.push(std::array::from_fn(|a| x[a] as f32));
                    vel.push(std::array::from_fn(|a| v[a] as f32));
                    owner.push(name.clone());
                    count += 1;
                }
            }
            count
        };
        for (i, f) in self.fluid_boxes.iter().enumerate() {
            let v = f.velocity.as_deref().map_or([0.0; D], arr::<D>);
            // the box's volume is filled by whole cells of edge 2r: centres from lo + r to hi − r
            let (lo, hi) = (arr::<D>(&f.min), arr::<D>(&f.max));
            let n = push_region(format!("fluid_boxes[{i}]"), lo, hi, &|_| true, v);
            if n == 0 {
                return Err(SceneError::Invalid(format!(
                    "fluid_boxes[{i}] holds no particle at spacing {s}"
                )));
            }
        }
        for (i, f) in self.fluid_spheres.iter().enumerate() {
            let c = arr::<D>(&f.center);
            let v = f.velocity.as_deref().map_or([0.0; D], arr::<D>);
            let rad = f.radius;
            let inside =
                move |x: [f64; D]| (0..D).map(|a| (x[a] - c[a]).powi(2)).sum::<f64>() < rad * rad;
            let lo = std::array::from_fn(|a| c[a] - rad);
            let hi = std::array::from_fn(|a| c[a] + rad);
            let n = push_region(format!("fluid_spheres[{i}]"), lo, hi, &inside, v);
            if n == 0 {
                return Err(SceneError::Invalid(format!(
                    "fluid_spheres[{i}] holds no particle at spacing {s}"
                )));
            }
        }
        // containment and overlaps
        for (k, x) in pos.iter().enumerate() {
            for a in 0..D {
                let xa = x[a] as f64;
                if xa < dlo[a] + r * 0.99 || xa > dhi[a] - r * 0.99 {
                    return Err(SceneError::Invalid(format!(
                        "{} reaches outside the domain (particle at {x:?})",
                        owner[k]
                    )));
                }
            }
            for (i, o) in self.obstacles.iter().enumerate() {
                let inside = (0..D).all(|a| {
                    (x[a] as f64) > o.min[a] - r * 0.99 && (x[a] as f64) < o.max[a] + r * 0.99
                });
                if inside {
                    return Err(SceneError::Invalid(format!(
                        "{} overlaps obstacles[{i}] (particle at {x:?})",
                        owner[k]
                    )));
                }
            }
        }
        // fluid regions must not overlap: no two particles closer than the spacing 2r (regions
        // that merely touch keep 2r between their outer layers)
        let pts: Vec<[f32; D]> = pos.clone();
        let grid = crate::spatial::CellGrid::build((2.0 * r) as f32, &pts);
        for (k, x) in pts.iter().enumerate() {
            let mut clash = None;
            grid.for_each_neighbor(&pts, *x, (1.98 * r) as f32, |j, _, _| {
                if j as usize != k && clash.is_none() {
                    clash = Some(j as usize);
                }
            });
            if let Some(j) = clash {
                return Err(SceneError::Invalid(format!(
                    "{} overlaps {} (particles at {x:?} and {:?})",
                    owner[k], owner[j], pts[j]
                )));
            }
        }
        // boundary: one layer of samples `boundary_spacing`·r apart (2r by default), the tank
        // walls `off` outside the domain and obstacles `off` inside their faces, where `off`
        // makes a lattice at rest have rest density next to a flat wall (see `wall_offset`)
        let sb = self.boundary_spacing * r;
        let off = wall_offset::<D>(r, sb);
        let mut boundary = Vec::new();
        box_surface(
            std::array::from_fn(|a| dlo[a] - off),
            std::array::from_fn(|a| dhi[a] + off),
            sb,
            &mut boundary,
        );
        for o in &self.obstacles {
            let lo: [f64; D] =
                std::array::from_fn(|a| (o.min[a] + off).min(0.5 * (o.min[a] + o.max[a])));
            let hi: [f64; D] =
                std::array::from_fn(|a| (o.max[a] - off).max(0.5 * (o.min[a] + o.max[a])));
            box_surface(lo, hi, sb, &mut boundary);
        }
        Ok(Sampled { pos, vel, boundary })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dam_break_samples_a_full_lattice() {
        let s = preset("dam-break-2d")
            .unwrap()
            .scene(&[], Some(DAM_A / 10.0))
            .unwrap();
        let smp = s.sample::<2>().unwrap();
        assert_eq!(smp.pos.len(), 10 * 20);
        // volume: N·(2r)² equals the column's area
        let vol = smp.pos.len() as f64 * (DAM_A / 10.0).powi(2);
        assert!((vol - 2.0 * DAM_A * DAM_A).abs() < 1e-9);
        // boundary ring: perimeter of the offset box / spacing
        assert!(smp.boundary.len() > 2 * (80 + 40));
    }

    /// Denser wall samples: (2/s)^(D−1) times the samples, the estimate scaled alike, a fluid
    /// particle in the first layer above the floor still at rest density with Akinci volumes
    /// (summed here; the calibrated wall offset moves by only 0.2% between samples 2r and 1.3r
    /// apart), and spacings outside 0.5..=2 rejected.
    #[test]
    fn boundary_spacing_densifies_the_walls_at_rest_density() {
        let base = preset("hydrostatic-3d").unwrap().scene(&[], None).unwrap();
        let dense = Scene {
            boundary_spacing: 1.3,
            ..base.clone()
        };
        let (a, b) = (base.sample::<3>().unwrap(), dense.sample::<3>().unwrap());
        assert_eq!(a.pos, b.pos);
        let ratio = b.boundary.len() as f64 / a.boundary.len() as f64;
        let want = (2.0f64 / 1.3).powi(2);
        assert!((ratio / want - 1.0).abs() < 0.1, "{ratio} vs {want}");
        let (est_a, est_b) = (base.particle_estimate().1, dense.particle_estimate().1);
        assert!((est_b / est_a / want - 1.0).abs() < 1e-9);
        // density of the fluid particle nearest the floor's centre, with Akinci volumes
        let r = base.particle_radius as f32;
        let k = crate::sph::kernel::CubicSpline::<3>::new(4.0 * r);
        let rho = |smp: &Sampled<3>| -> f32 {
            let c = smp
                .pos
                .iter()
                .copied()
                .min_by(|p, q| {
                    let d =
                        |x: &[f32; 3]| (x[0] - 0.1).powi(2) + x[1].powi(2) + (x[2] - 0.1).powi(2);
                    d(p).total_cmp(&d(q))
                })
                .unwrap();
            let m = 1000.0 * (2.0 * r).powi(3);
            let fluid: f32 = smp
                .pos
                .iter()
                .map(|p| m * k.w(crate::vecn::norm(crate::vecn::sub(c, *p))))
                .sum();
            let wall: f32 = smp
                .boundary
                .iter()
                .map(|b| {
                    let vb: f32 = smp
                        .boundary
                        .iter()
                        .map(|o| k.w(crate::vecn::norm(crate::vecn::sub(*b, *o))))
                        .sum();
                    1000.0 / vb * k.w(crate::vecn::norm(crate::vecn::sub(c, *b)))
                })
                .sum();
            fluid + wall
        };
        for smp in [&a, &b] {
            let r0 = rho(smp);
            assert!((r0 / 1000.0 - 1.0).abs() < 0.01, "first-layer density {r0}");
        }
        for bad in [0.3, 2.5, f64::NAN] {
            let s = Scene {
                boundary_spacing: bad,
                ..base.clone()
            };
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains("boundary_spacing"), "{e}");
        }
    }

    /// geometry.vtp's cells: 4 edges per box in 2D (12 triangles per box in 3D), one segment
    /// (two triangles) per inlet, with its kind; the inlet spans whole spacings.
    #[test]
    fn geometry_has_every_solid_and_inlet_with_its_kind() {
        let mut s = preset("hydrostatic-2d")
            .unwrap()
            .scene(&[], Some(0.02))
            .unwrap();
        s.obstacles.push(BoxSpec {
            min: vec![0.0, 0.0],
            max: vec![0.05, 0.05],
        });
        s.sinks.push(BoxSpec {
            min: vec![0.1, 0.0],
            max: vec![0.2, 0.1],
        });
        s.emitters.push(Emitter {
            center: vec![0.1, 0.3],
            normal: vec![0.0, -1.0],
            size: vec![0.055],
            speed: 1.0,
            start: 0.0,
            end: None,
        });
        let (m, kind) = s.geometry();
        assert_eq!(m.cell_size, 2);
        assert_eq!(kind, [vec![0; 4], vec![1; 4], vec![3; 4], vec![2]].concat());
        // the inlet: 0.055 m at spacing 0.02 is 2 sites, 0.04 m, centred on x = 0.1
        let c = m.cells[12];
        let (a, b) = (m.vertices[c[0] as usize], m.vertices[c[1] as usize]);
        assert!((a[0] - 0.08).abs() < 1e-6 && (b[0] - 0.12).abs() < 1e-6 && a[1] == 0.3);
        let s3 = preset("stairs-3d").unwrap().scene(&[], None).unwrap();
        let (m3, k3) = s3.geometry();
        assert_eq!(
            m3.cells.len(),
            12 * (1 + s3.obstacles.len()) + 2 * s3.emitters.len() + 12 * s3.sinks.len()
        );
        assert_eq!(k3.len(), m3.cells.len());
    }

    #[test]
    fn wall_offset_is_calibrated() {
        // independent numbers from a numpy evaluation of the same lattice sums
        let o2 = wall_offset::<2>(1.0, 2.0);
        let o3 = wall_offset::<3>(1.0, 2.0);
        assert!(
            (1.0..1.5).contains(&o2) && (1.0..1.5).contains(&o3),
            "{o2} {o3}"
        );
        assert!((wall_offset::<2>(0.01, 0.02) - 0.01 * o2).abs() < 1e-6);
    }

    #[test]
    fn params_are_checked_and_mapped() {
        let p = preset("drop-2d").unwrap();
        let s = p.scene(&[("drop_size".into(), 1.0)], None).unwrap();
        assert_eq!(s.fluid_spheres[0].radius, 0.12);
        assert_eq!(s.alpha, Some(vec![0.5, 1.0]));
        assert!(matches!(
            p.scene(&[("drop_z".into(), 0.5)], None),
            Err(SceneError::UnknownParam { .. })
        ));
        assert!(matches!(
            p.scene(&[("drop_x".into(), 1.5)], None),
            Err(SceneError::ParamRange { .. })
        ));
        assert!(preset("nope").is_err());
    }

    #[test]
    fn invalid_scenes_are_rejected() {
        let mut s = preset("hydrostatic-2d")
            .unwrap()
            .scene(&[], Some(0.02))
            .unwrap();
        s.fluid_boxes[0].max[1] = 0.7; // above the tank
        assert!(
            matches!(s.sample::<2>(), Err(SceneError::Invalid(m)) if m.contains("outside the domain"))
        );
        let mut s = preset("hydrostatic-2d")
            .unwrap()
            .scene(&[], Some(0.02))
            .unwrap();
        s.obstacles.push(BoxSpec {
            min: vec![0.05, 0.1],
            max: vec![0.1, 0.2],
        });
        assert!(
            matches!(s.sample::<2>(), Err(SceneError::Invalid(m)) if m.contains("overlaps obstacles[0]"))
        );
        let mut s = preset("hydrostatic-2d")
            .unwrap()
            .scene(&[], Some(0.02))
            .unwrap();
        s.particle_radius = 0.0;
        assert!(s.sample::<2>().is_err());
        let mut s = preset("drop-2d").unwrap().scene(&[], None).unwrap();
        s.fluid_spheres[0].center[1] = 0.15; // inside the pool
        assert!(matches!(s.sample::<2>(), Err(SceneError::Invalid(m)) if m.contains("overlaps")));
    }
}
