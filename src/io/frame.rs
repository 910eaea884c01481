//! Particle frames: NPZ (`pos`, `vel`, optional `rho`, `p`, `id`, `source`), a bare NPY of
//! positions, PLY, and VTP on output. The format is chosen by the file extension.

use super::npy::{check_shape, AnyArray, NpzIn, NpzOut};
use super::{extension, IoError, Result};
use crate::particles::{Cloud, Particles};
use ndarray::{Array1, Array2, ArrayD};
use std::path::Path;

const POS_SHAPE: &str = "[N, 2] or [N, 3]";

/// Reads a particle frame (`.npz`, `.npy` or `.ply`). Rejects empty clouds, NaN/infinity in
/// positions and velocities, and per-particle arrays whose length differs from `pos`.
pub fn read_frame(path: &Path) -> Result<Cloud> {
    let cloud = match super::input_kind(path)?.as_str() {
        "npz" => read_npz_frame(path)?,
        "npy" => read_npy_frame(path)?,
        "ply" => super::ply::read_ply(path)?,
        _ if super::is_stdio(path) => {
            return Err(IoError::format(
                path,
                "standard input is not a particle frame (expected NPZ, NPY or PLY bytes)",
            ))
        }
        other => {
            return Err(IoError::format(
                path,
                format!("unknown particle file type '.{other}' (expected .npz, .npy or .ply)"),
            ))
        }
    };
    if cloud.is_empty() {
        return Err(IoError::format(path, "frame has no particles"));
    }
    crate::with_cloud!(&cloud, p => p.check().map_err(|m| IoError::format(path, m)))?;
    Ok(cloud)
}

/// Writes a particle frame as `.npz`, `.ply` (binary) or `.vtp`, chosen by extension.
pub fn write_frame<const D: usize>(path: &Path, p: &Particles<D>) -> Result<()> {
    p.check().map_err(|m| {
        IoError::format(
            path,
            format!("refusing to write an inconsistent frame: {m}"),
        )
    })?;
    match extension(path).as_str() {
        "npz" => write_npz_frame(path, p),
        "ply" => super::ply::write_ply(path, p, false),
        "vtp" => super::vtk::write_particles_vtp(path, p),
        other => Err(IoError::format(
            path,
            format!("unknown particle output type '.{other}' (expected .npz, .ply or .vtp)"),
        )),
    }
}

/// Writes a frame whose dimension is known at run time.
pub fn write_cloud(path: &Path, cloud: &Cloud) -> Result<()> {
    crate::with_cloud!(cloud, p => write_frame(path, p))
}

/// `[N, D]` values as N rows of D, reusing the allocation when possible (no copy).
fn rows<const D: usize>(a: ArrayD<f32>) -> Vec<[f32; D]> {
    let flat = super::npy::into_flat(a);
    match bytemuck::allocation::try_cast_vec::<f32, [f32; D]>(flat) {
        Ok(v) => v,
        Err((_, flat)) => flat
            .chunks_exact(D)
            .map(|c| std::array::from_fn(|i| c[i]))
            .collect(),
    }
}

fn vectors_as<const D: usize>(
    path: &Path,
    name: &str,
    a: ArrayD<f32>,
    n: usize,
) -> Result<Vec<[f32; D]>> {
    check_shape(
        path,
        name,
        a.shape(),
        &[Some(n), Some(D)],
        &format!("[{n}, {D}] like 'pos'"),
    )?;
    Ok(rows::<D>(a))
}

fn per_particle<T: Clone>(path: &Path, name: &str, a: ArrayD<T>, n: usize) -> Result<Vec<T>> {
    check_shape(
        path,
        name,
        a.shape(),
        &[Some(n)],
        &format!("[{n}] (one value per particle)"),
    )?;
    Ok(super::npy::into_flat(a))
}

fn read_npz_frame(path: &Path) -> Result<Cloud> {
    let z = NpzIn::open(path)?;
    if !z.has("pos") {
        z.read("pos")?; // the missing-array error, listing what the file has
    }
    // decode all per-particle arrays in parallel; finiteness is checked once on the result
    let mut arrays = z
        .read_many(&["pos", "vel", "rho", "p", "id", "source", "branch", "patch"])?
        .into_iter();
    let mut next = || arrays.next().flatten();
    let pos = next().expect("pos present");
    check_shape(path, "pos", pos.shape(), &[None, None], POS_SHAPE)?;
    let (n, d) = (pos.shape()[0], pos.shape()[1]);
    let (vel, rho, p, id, source) = (next(), next(), next(), next(), next());
    let (branch, patch) = (next(), next());
    fn build<const D: usize>(
        path: &Path,
        n: usize,
        a: [Option<AnyArray>; 8],
    ) -> Result<Particles<D>> {
        let [pos, vel, rho, p, id, source, branch, patch] = a;
        let pos = rows::<D>(pos.expect("pos present").into_f32());
        let vel = match vel {
            Some(v) => vectors_as::<D>(path, "vel", v.into_f32(), n)?,
            None => vec![[0.0; D]; n],
        };
        let scalar = |name: &str, a: Option<AnyArray>| -> Result<Option<Vec<f32>>> {
            a.map(|a| {
                super::npy::check_finite(path, name, &a)?;
                per_particle(path, name, a.into_f32(), n)
            })
            .transpose()
        };
        let index = |name: &str, a: Option<AnyArray>| -> Result<Option<Vec<i64>>> {
            a.map(|a| per_particle(path, name, super::npy::integer_i64(path, name, a)?, n))
                .transpose()
        };
        Ok(Particles {
            pos,
            vel,
            rho: scalar("rho", rho)?,
            p: scalar("p", p)?,
            id: index("id", id)?,
            source: index("source", source)?,
            branch: index("branch", branch)?,
            patch: index("patch", patch)?,
        })
    }
    let all = [Some(pos), vel, rho, p, id, source, branch, patch];
    match d {
        2 => Ok(Cloud::D2(build::<2>(path, n, all)?)),
        3 => Ok(Cloud::D3(build::<3>(path, n, all)?)),
        _ => Err(pos_shape_error(path, &[n, d])),
    }
}

fn read_npy_frame(path: &Path) -> Result<Cloud> {
    let a = super::npy::read_npy(path)?;
    super::npy::check_finite(path, "pos", &a)?;
    let shape = a.shape().to_vec();
    let pos = a.into_f32();
    match shape.as_slice() {
        [_, 2] => Ok(Cloud::D2(Particles::at_rest(rows::<2>(pos)))),
        [_, 3] => Ok(Cloud::D3(Particles::at_rest(rows::<3>(pos)))),
        _ => Err(pos_shape_error(path, &shape)),
    }
}

fn pos_shape_error(path: &Path, shape: &[usize]) -> IoError {
    IoError::Shape {
        path: path.to_path_buf(),
        name: "pos".into(),
        found: shape.to_vec(),
        expected: POS_SHAPE.into(),
    }
}

fn flat<const D: usize>(v: &[[f32; D]]) -> Array2<f32> {
    Array2::from_shape_vec((v.len(), D), v.iter().flatten().copied().collect()).expect("rows of D")
}

fn write_npz_frame<const D: usize>(path: &Path, p: &Particles<D>) -> Result<()> {
    p.check().map_err(|m| {
        IoError::format(
            path,
            format!("refusing to write an inconsistent frame: {m}"),
        )
    })?;
    let mut z = NpzOut::create(path, false)?;
    z.add_f32("pos", &flat(&p.pos))?;
    z.add_f32("vel", &flat(&p.vel))?;
    for (name, v) in [("rho", &p.rho), ("p", &p.p)] {
        if let Some(v) = v {
            z.add_f32(name, &Array1::from(v.clone()))?;
        }
    }
    for (name, v) in [
        ("id", &p.id),
        ("source", &p.source),
        ("branch", &p.branch),
        ("patch", &p.patch),
    ] {
        if let Some(v) = v {
            z.add(name, &AnyArray::I64(Array1::from(v.clone()).into_dyn()))?;
        }
    }
    z.finish()
}
