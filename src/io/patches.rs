//! Patch files of paper B: training batches (docs/FORMATS.md "Patch batches") and the per-frame
//! patch decompositions of `pc-patch decompose`.

use super::npy::{check_shape, into_flat, NpzIn, NpzOut};
use super::{IoError, Result};
use crate::particles::decomposition::{Decomposition, PAD};
use ndarray::{Array0, Array1, ArrayD, IxDyn};
use std::path::Path;

/// A batch of B patches over T frames, flat in C order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PatchBatch {
    pub dim: usize,
    /// T, frames per patch.
    pub frames: usize,
    pub k_max: usize,
    pub n_max: usize,
    /// F, input features per point (position and velocity: 2·dim).
    pub features: usize,
    /// [B, T, k_max, F]
    pub x: Vec<f32>,
    /// [B, T]
    pub k: Vec<i32>,
    /// [B, T, n_max, dim]
    pub y: Vec<f32>,
    /// [B, T]
    pub n: Vec<i32>,
    /// [B, T, dim]: the centre (world) of each patch and frame.
    pub center: Vec<f32>,
    /// [B, T, dim]: the centre particle's velocity (world units per second).
    pub center_vel: Vec<f32>,
    /// [B]
    pub radius: Vec<f32>,
    /// [B]: the centre frame t of each patch.
    pub frame: Vec<i32>,
    /// Frame interval Δt of the velocity normalisation (v − v_c)·Δt/R.
    pub dt: f32,
    /// The input (low-res) particle spacing the patches were cut from (None: not recorded,
    /// or files of different spacings appended).
    pub spacing: Option<f32>,
    /// [B, T, n_max]: in generated batches, the input point each output came from.
    pub source: Option<Vec<i64>>,
}

impl PatchBatch {
    pub fn len(&self) -> usize {
        self.radius.len()
    }

    pub fn is_empty(&self) -> bool {
        self.radius.is_empty()
    }

    /// Appends the patches of `o`, which must have the same layout (dimension, frames, k_max,
    /// n_max, features), frame interval and `source` presence; otherwise says what differs.
    pub fn append(&mut self, o: PatchBatch) -> std::result::Result<(), String> {
        let layout = |b: &PatchBatch| (b.dim, b.frames, b.k_max, b.n_max, b.features);
        if layout(self) != layout(&o) {
            let (d, t, k, n, f) = layout(&o);
            let (d0, t0, k0, n0, f0) = layout(self);
            return Err(format!(
                "{d}D patches of {t} frames, k_max {k}, n_max {n}, {f} features; \
                 the first file's are {d0}D, {t0} frames, k_max {k0}, n_max {n0}, {f0} features"
            ));
        }
        if o.dt != self.dt {
            return Err(format!(
                "frame interval dt {} (the first file's is {}): the velocity features would \
                 mean different things",
                o.dt, self.dt
            ));
        }
        if o.spacing != self.spacing {
            self.spacing = None;
        }
        match (&mut self.source, o.source) {
            (Some(a), Some(b)) => a.extend(b),
            (None, None) => {}
            _ => return Err("'source' in one file and not in the other".into()),
        }
        self.x.extend(o.x);
        self.k.extend(o.k);
        self.y.extend(o.y);
        self.n.extend(o.n);
        self.center.extend(o.center);
        self.center_vel.extend(o.center_vel);
        self.radius.extend(o.radius);
        self.frame.extend(o.frame);
        Ok(())
    }
}

fn arr<T: Clone>(shape: &[usize], data: &[T]) -> ArrayD<T> {
    ArrayD::from_shape_vec(IxDyn(shape), data.to_vec()).expect("batch layout")
}

/// Writes a patch batch atomically.
pub fn write_patch_batch(path: &Path, b: &PatchBatch) -> Result<()> {
    let (nb, t, d) = (b.len(), b.frames, b.dim);
    let mut z = NpzOut::create(path, false)?;
    z.add_f32("x", &arr(&[nb, t, b.k_max, b.features], &b.x))?;
    z.add_i32("k", &arr(&[nb, t], &b.k))?;
    z.add_f32("y", &arr(&[nb, t, b.n_max, d], &b.y))?;
    z.add_i32("n", &arr(&[nb, t], &b.n))?;
    z.add_f32("center", &arr(&[nb, t, d], &b.center))?;
    z.add_f32("center_vel", &arr(&[nb, t, d], &b.center_vel))?;
    z.add_f32("radius", &Array1::from(b.radius.clone()))?;
    z.add_i32("frame", &Array1::from(b.frame.clone()))?;
    z.add_f32("dt", &Array0::from_elem((), b.dt))?;
    if let Some(s) = b.spacing {
        z.add_f32("spacing", &Array0::from_elem((), s))?;
    }
    if let Some(s) = &b.source {
        z.add_i64("source", &arr(&[nb, t, b.n_max], s))?;
    }
    z.finish()
}

/// Reads several patch batches as one, in order ([`PatchBatch::append`]; a file whose layout
/// differs from the first's is an error naming it).
pub fn read_patch_batches(paths: &[std::path::PathBuf]) -> Result<PatchBatch> {
    let Some((first, rest)) = paths.split_first() else {
        return Err(IoError::format(Path::new("-"), "no patch batch given"));
    };
    let mut all = read_patch_batch(first)?;
    for p in rest {
        all.append(read_patch_batch(p)?)
            .map_err(|e| IoError::format(p, e))?;
    }
    Ok(all)
}

/// Reads a patch batch, checking shapes, counts and that padding rows hold −2.
pub fn read_patch_batch(path: &Path) -> Result<PatchBatch> {
    let z = NpzIn::open(path)?;
    let x = z.read_f32_finite("x")?;
    check_shape(path, "x", x.shape(), &[None; 4], "[B, T, k_max, F]")?;
    let (nb, t, k_max, features) = (x.shape()[0], x.shape()[1], x.shape()[2], x.shape()[3]);
    let y = z.read_f32_finite("y")?;
    check_shape(
        path,
        "y",
        y.shape(),
        &[Some(nb), Some(t), None, None],
        "[B, T, n_max, D] with B, T as in 'x'",
    )?;
    let (n_max, dim) = (y.shape()[2], y.shape()[3]);
    if !(2..=3).contains(&dim) || features < dim {
        return Err(IoError::format(
            path,
            format!("'y' has {dim} coordinates and 'x' {features} features: expected D = 2 or 3 and F ≥ D"),
        ));
    }
    let counts = |name: &str, max: usize| -> Result<Vec<i32>> {
        let c = z.read_i64(name)?;
        check_shape(path, name, c.shape(), &[Some(nb), Some(t)], "[B, T]")?;
        let c = into_flat(c);
        check_counts(path, name, &c, t, max)?;
        Ok(c.into_iter().map(|v| v as i32).collect())
    };
    let k = counts("k", k_max)?;
    let n = counts("n", n_max)?;
    let vecs = |name: &str| -> Result<Vec<f32>> {
        let a = z.read_f32_finite(name)?;
        check_shape(
            path,
            name,
            a.shape(),
            &[Some(nb), Some(t), Some(dim)],
            "[B, T, D]",
        )?;
        Ok(into_flat(a))
    };
    let center = vecs("center")?;
    let center_vel = match z.has("center_vel") {
        true => vecs("center_vel")?,
        false => vec![0.0; nb * t * dim],
    };
    let radius = z.read_f32_finite("radius")?;
    check_shape(path, "radius", radius.shape(), &[Some(nb)], "[B]")?;
    let radius = into_flat(radius);
    if let Some(r) = radius.iter().find(|&&r| !(r > 0.0)) {
        return Err(IoError::format(
            path,
            format!("patch radius {r} is not positive"),
        ));
    }
    let frame = match z.has("frame") {
        true => {
            let f = z.read_i64("frame")?;
            check_shape(path, "frame", f.shape(), &[Some(nb)], "[B]")?;
            into_flat(f).into_iter().map(|v| v as i32).collect()
        }
        false => vec![0; nb],
    };
    let dt = match z.has("dt") {
        true => into_flat(z.read_f32_finite("dt")?)
            .first()
            .copied()
            .unwrap_or(0.0),
        false => 0.0,
    };
    let spacing = match z.has("spacing") {
        true => match into_flat(z.read_f32_finite("spacing")?)[..] {
            [s] if s > 0.0 => Some(s),
            _ => {
                return Err(IoError::format(
                    path,
                    "'spacing': expected one positive number",
                ))
            }
        },
        false => None,
    };
    let source = match z.has("source") {
        true => {
            let s = z.read_i64("source")?;
            check_shape(
                path,
                "source",
                s.shape(),
                &[Some(nb), Some(t), Some(n_max)],
                "[B, T, n_max]",
            )?;
            let s = into_flat(s);
            let n64: Vec<i64> = n.iter().map(|&v| v as i64).collect();
            check_sources(path, &s, &n64, t, n_max)?;
            Some(s)
        }
        false => None,
    };
    let x = into_flat(x);
    for (bt, &kk) in k.iter().enumerate() {
        let rows = &x[(bt * k_max + kk as usize) * features..(bt + 1) * k_max * features];
        if rows.iter().any(|&v| v != PAD) {
            return Err(IoError::format(
                path,
                format!(
                    "patch {} frame {}: rows beyond k = {kk} are not padding (-2)",
                    bt / t,
                    bt % t
                ),
            ));
        }
    }
    Ok(PatchBatch {
        dim,
        frames: t,
        k_max,
        n_max,
        features,
        x,
        k,
        y: into_flat(y),
        n,
        center,
        center_vel,
        radius,
        frame,
        dt,
        spacing,
        source,
    })
}

/// The invariants of a patch file's counts `c` ([B, T] flat, `name` 'k' or 'n'), checked by
/// every reader of patch files: each in 0..=max, and equal over a patch's T frames (its rows
/// are the same points in every frame; a count that differs made the losses index past a
/// frame's points).
pub fn check_counts(path: &Path, name: &str, c: &[i64], t: usize, max: usize) -> Result<()> {
    if let Some(bad) = c.iter().find(|&&v| v < 0 || v as usize > max) {
        return Err(IoError::format(
            path,
            format!("count {bad} in '{name}' is outside 0..={max}"),
        ));
    }
    if let Some((b, row)) = c
        .chunks(t.max(1))
        .enumerate()
        .find(|(_, r)| r.iter().any(|&v| v != r[0]))
    {
        return Err(IoError::format(
            path,
            format!(
                "patch {b}: '{name}' differs between its frames ({row:?}); the rows of a patch \
                 are the same points in every frame, so the counts must be equal"
            ),
        ));
    }
    Ok(())
}

/// A generated batch's `source` ([B, T, n_max] flat) against its counts `n` ([B, T]): a real
/// row's source is an input point of its patch, 0 ≤ source < n_max (padded rows are free).
pub fn check_sources(path: &Path, source: &[i64], n: &[i64], t: usize, n_max: usize) -> Result<()> {
    for (bt, &count) in n.iter().enumerate() {
        let rows = &source[bt * n_max..bt * n_max + count as usize];
        if let Some(&bad) = rows.iter().find(|&&v| v < 0 || v as usize >= n_max) {
            return Err(IoError::format(
                path,
                format!(
                    "'source' {bad} of patch {}, frame {} is outside 0..{n_max}",
                    bt / t.max(1),
                    bt % t.max(1)
                ),
            ));
        }
    }
    Ok(())
}

/// Writes one frame's patch decomposition atomically.
pub fn write_decomposition<const D: usize>(
    path: &Path,
    d: &Decomposition<D>,
    radius: f32,
) -> Result<()> {
    let p = d.centers.len();
    let mut z = NpzOut::create(path, false)?;
    let flat: Vec<f32> = d.centers.iter().flatten().copied().collect();
    z.add_f32("center", &arr(&[p, D], &flat))?;
    z.add_f32("radius", &Array1::from_elem(p, radius))?;
    z.add_i64("patch_id", &Array1::from(d.patch_ids.clone()))?;
    z.add_i64("anchor", &Array1::from(d.anchors.clone()))?;
    z.add_i32("kind", &Array1::from(d.kinds.clone()))?;
    z.add_i64("offsets", &Array1::from(d.offsets.clone()))?;
    z.add_i64("members", &Array1::from(d.members.clone()))?;
    z.add_i64("owner", &Array1::from(d.owner.clone()))?;
    // beyond the search cutoff the distance is unknown (infinite): stored as -1
    let sd: Vec<f32> = d
        .surface_distance
        .iter()
        .map(|&x| if x.is_finite() { x } else { -1.0 })
        .collect();
    z.add_f32("surface_distance", &Array1::from(sd))?;
    z.finish()
}

/// Reads a patch decomposition of a `D`-dimensional frame with `points` points; returns it and
/// the patch radius.
/// The persistent patch ids of one frame's decomposition file (its `patch_id` only).
pub fn read_patch_ids(path: &Path) -> Result<Vec<i64>> {
    let z = NpzIn::open(path)?;
    let a = z.read_i64("patch_id")?;
    check_shape(path, "patch_id", a.shape(), &[None], "[P]")?;
    Ok(into_flat(a))
}

pub fn read_decomposition<const D: usize>(
    path: &Path,
    points: usize,
) -> Result<(Decomposition<D>, f32)> {
    let z = NpzIn::open(path)?;
    let c = z.read_f32_finite("center")?;
    check_shape(
        path,
        "center",
        c.shape(),
        &[None, Some(D)],
        &format!("[P, {D}]"),
    )?;
    let p = c.shape()[0];
    let ints = |name: &str, len: Option<usize>| -> Result<Vec<i64>> {
        let a = z.read_i64(name)?;
        check_shape(path, name, a.shape(), &[len], "a vector")?;
        Ok(into_flat(a))
    };
    let offsets = ints("offsets", Some(p + 1))?;
    let members = ints("members", None)?;
    let owner = ints("owner", Some(points))?;
    let ok = offsets.first() == Some(&0)
        && offsets.windows(2).all(|w| w[0] <= w[1])
        && offsets.last().copied() == Some(members.len() as i64)
        && members.iter().all(|&m| m >= 0 && (m as usize) < points)
        && owner.iter().all(|&o| o >= -1 && o < p as i64);
    if !ok {
        return Err(IoError::format(
            path,
            format!("inconsistent patch indices for a frame of {points} points and {p} patches"),
        ));
    }
    let radius = into_flat(z.read_f32_finite("radius")?);
    let r = radius.first().copied().unwrap_or(1.0);
    let centers = into_flat(c)
        .chunks_exact(D)
        .map(|v| std::array::from_fn(|a| v[a]))
        .collect();
    let kinds = into_flat(z.read_i64("kind")?)
        .into_iter()
        .map(|v| v as i32)
        .collect();
    let surface_distance = into_flat(z.read_f32_finite("surface_distance")?)
        .into_iter()
        .map(|x| if x < 0.0 { f32::INFINITY } else { x })
        .collect();
    Ok((
        Decomposition {
            centers,
            patch_ids: ints("patch_id", Some(p))?,
            anchors: ints("anchor", Some(p))?,
            kinds,
            offsets,
            members,
            owner,
            surface_distance,
            persisted: 0,
            previous: 0,
        },
        r,
    ))
}
