//! eval-metrics over files: frames or sequences in, rows of numbers out as a table, JSON or CSV.

use super::{
    point_metrics, sdf_metrics, sim_frame, PointMetrics, SdfMetrics, SimContext, SimFrame,
};
use crate::grid::AnyGrid;
use crate::io::{self, sequence::Sequence, IoError};
use crate::particles::Cloud;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}")]
    Mismatch(String),
}

/// A frame file or each frame of a sequence directory.
fn frame_list(p: &Path) -> Result<Vec<PathBuf>, ReportError> {
    if p.is_dir() {
        Ok(io::sequence::list_frames(p)?)
    } else {
        Ok(vec![p.to_path_buf()])
    }
}

/// Point metrics of A against B, frame by frame.
pub fn points(a: &Path, b: &Path, eps_rel: f64) -> Result<Vec<PointMetrics>, ReportError> {
    let (fa, fb) = (frame_list(a)?, frame_list(b)?);
    if fa.len() != fb.len() {
        return Err(ReportError::Mismatch(format!(
            "{} has {} frames but {} has {}",
            a.display(),
            fa.len(),
            b.display(),
            fb.len()
        )));
    }
    fa.iter()
        .zip(&fb)
        .map(
            |(pa, pb)| match (io::frame::read_frame(pa)?, io::frame::read_frame(pb)?) {
                (Cloud::D2(x), Cloud::D2(y)) => Ok(point_metrics(&x.pos, &y.pos, eps_rel)),
                (Cloud::D3(x), Cloud::D3(y)) => Ok(point_metrics(&x.pos, &y.pos, eps_rel)),
                (x, y) => Err(ReportError::Mismatch(format!(
                    "{} is {}D but {} is {}D",
                    pa.display(),
                    x.dim(),
                    pb.display(),
                    y.dim()
                ))),
            },
        )
        .collect()
}

/// SDF metrics of grid A against reference B (optionally relative to a baseline C).
pub fn sdf(
    a: &Path,
    b: &Path,
    baseline: Option<&Path>,
    tanh_width: f64,
) -> Result<SdfMetrics, ReportError> {
    let (ga, gb) = (io::grid::read_grid(a)?.grid, io::grid::read_grid(b)?.grid);
    let gc = baseline
        .map(io::grid::read_grid)
        .transpose()?
        .map(|g| g.grid);
    let same = |x: &AnyGrid, y: &AnyGrid| -> bool {
        crate::with_grid!(x, gx => crate::with_grid!(y, gy => gx.dims().to_vec() == gy.dims().to_vec()
            && gx.origin().to_vec() == gy.origin().to_vec()
            && gx.spacing().to_vec() == gy.spacing().to_vec()
            && gx.ncomp() == 1 && gy.ncomp() == 1))
    };
    let names = [Some(a), Some(b), baseline];
    for (g, p) in [Some(&ga), gc.as_ref()]
        .into_iter()
        .zip([names[0], names[2]])
    {
        if let (Some(g), Some(p)) = (g, p) {
            if !same(g, &gb) {
                return Err(ReportError::Mismatch(format!(
                    "{} and {} are not scalar grids of the same placement",
                    p.display(),
                    b.display()
                )));
            }
        }
    }
    Ok(match (&ga, &gb, &gc) {
        (AnyGrid::D2(x), AnyGrid::D2(y), c) => sdf_metrics(
            x,
            y,
            c.as_ref().and_then(|c| {
                if let AnyGrid::D2(c) = c {
                    Some(c)
                } else {
                    None
                }
            }),
            tanh_width,
        ),
        (AnyGrid::D3(x), AnyGrid::D3(y), c) => sdf_metrics(
            x,
            y,
            c.as_ref().and_then(|c| {
                if let AnyGrid::D3(c) = c {
                    Some(c)
                } else {
                    None
                }
            }),
            tanh_width,
        ),
        (AnyGrid::D4(x), AnyGrid::D4(y), c) => sdf_metrics(
            x,
            y,
            c.as_ref().and_then(|c| {
                if let AnyGrid::D4(c) = c {
                    Some(c)
                } else {
                    None
                }
            }),
            tanh_width,
        ),
        _ => unreachable!("placements checked"),
    })
}

/// Per-frame simulation statistics of a sequence.
pub fn sim(dir: &Path) -> Result<Vec<SimFrame>, ReportError> {
    let seq = Sequence::open(dir)?;
    let meta = seq.meta();
    let scene = meta.scene.get("scene");
    let num = |k: &str| scene.and_then(|s| s.get(k)).and_then(|v| v.as_f64());
    let gravity = scene
        .and_then(|s| s.get("gravity"))
        .and_then(|g| g.as_array())
        .map(|g| {
            g.iter()
                .filter_map(|x| x.as_f64())
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        })
        .unwrap_or(9.81);
    let name = scene
        .and_then(|s| s.get("name"))
        .and_then(|n| n.as_str())
        .unwrap_or("");
    let dam_width = if name.starts_with("dam-break") {
        scene
            .and_then(|s| s.get("fluid_boxes"))
            .and_then(|b| b.get(0))
            .and_then(|b| Some(b.get("max")?.get(0)?.as_f64()? - b.get("min")?.get(0)?.as_f64()?))
    } else {
        None
    };
    let ctx = SimContext {
        rho0: num("rho0").unwrap_or(1000.0),
        spacing: meta.spacing,
        gravity,
        floor: meta.domain_min[1],
        domain_min_x: meta.domain_min[0],
        dam_width,
    };
    (0..seq.len())
        .map(|k| {
            let t = k as f64 * meta.dt_frame;
            Ok(match seq.read(k)? {
                Cloud::D2(p) => sim_frame(k, t, &p, &ctx),
                Cloud::D3(p) => sim_frame(k, t, &p, &ctx),
            })
        })
        .collect()
}

/// A number with 6 significant digits (integers as they are).
fn fmt_num(v: &serde_json::Value) -> String {
    match v.as_f64() {
        Some(x) if !(v.is_i64() || v.is_u64()) => {
            if x == 0.0 {
                "0".into()
            } else if x.abs() >= 1e-3 && x.abs() < 1e6 {
                let digits = (5 - x.abs().log10().floor() as i32).max(0) as usize;
                format!("{x:.digits$}")
            } else {
                format!("{x:.5e}")
            }
        }
        _ => v.to_string(),
    }
}

/// Rows as flat (name, value) lists, for the table and CSV.
pub fn flatten<T: Serialize>(row: &T) -> Vec<(String, String)> {
    let v = serde_json::to_value(row).expect("rows serialise");
    let mut out = Vec::new();
    if let serde_json::Value::Object(m) = v {
        for (k, x) in m {
            let s = match x {
                serde_json::Value::Array(a) => a.iter().map(fmt_num).collect::<Vec<_>>().join(" "),
                serde_json::Value::Number(_) => fmt_num(&x),
                serde_json::Value::String(s) => s,
                serde_json::Value::Null => String::new(),
                other => other.to_string(),
            };
            out.push((k, s));
        }
    }
    out
}

/// A readable fixed-width table of rows.
pub fn table<T: Serialize>(rows: &[T]) -> String {
    let flat: Vec<Vec<(String, String)>> = rows.iter().map(flatten).collect();
    let Some(first) = flat.first() else {
        return String::new();
    };
    let heads: Vec<&String> = first.iter().map(|(k, _)| k).collect();
    let width: Vec<usize> = (0..heads.len())
        .map(|c| {
            flat.iter()
                .map(|r| r[c].1.len())
                .chain([heads[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut s = String::new();
    for (c, h) in heads.iter().enumerate() {
        s.push_str(&format!("{:>w$}  ", h, w = width[c]));
    }
    s.push('\n');
    for r in &flat {
        for (c, (_, v)) in r.iter().enumerate() {
            s.push_str(&format!("{:>w$}  ", v, w = width[c]));
        }
        s.push('\n');
    }
    s
}

/// CSV text of rows (header line, one line per row).
pub fn csv<T: Serialize>(rows: &[T]) -> String {
    let flat: Vec<Vec<(String, String)>> = rows.iter().map(flatten).collect();
    let Some(first) = flat.first() else {
        return String::new();
    };
    let mut s = first
        .iter()
        .map(|(k, _)| k.clone())
        .collect::<Vec<_>>()
        .join(",");
    s.push('\n');
    for r in &flat {
        s.push_str(
            &r.iter()
                .map(|(_, v)| {
                    if v.contains(',') {
                        format!("\"{v}\"")
                    } else {
                        v.clone()
                    }
                })
                .collect::<Vec<_>>()
                .join(","),
        );
        s.push('\n');
    }
    s
}

/// Mean over rows of every numeric field.
pub fn mean_of<T: Serialize>(rows: &[T]) -> serde_json::Map<String, serde_json::Value> {
    let mut sums: Vec<(String, f64, usize)> = Vec::new();
    for r in rows {
        if let serde_json::Value::Object(m) = serde_json::to_value(r).expect("rows serialise") {
            for (k, v) in m {
                if let Some(x) = v.as_f64() {
                    match sums.iter_mut().find(|(n, _, _)| *n == k) {
                        Some(e) => {
                            e.1 += x;
                            e.2 += 1;
                        }
                        None => sums.push((k, x, 1)),
                    }
                }
            }
        }
    }
    sums.into_iter()
        .map(|(k, s, n)| (k, serde_json::json!(s / n as f64)))
        .collect()
}
