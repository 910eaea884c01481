//! Parameter sweeps: `sweep.json` names a preset and a grid of α values; entry `I` of the
//! Cartesian product (first parameter slowest) is one run, addressable by `--index I`.
//!
//! ```json
//! { "scene": "drop-2d", "spacing": 0.01, "duration": 1.0, "fps": 30,
//!   "params": [ { "name": "drop_x", "steps": 5 }, { "name": "drop_size", "values": [0, 0.5, 1] } ] }
//! ```
//! `steps: n` means n evenly spaced values from 0 to 1 (n = 1: 0.5). These are the run's α, as
//! recorded in its metadata and used for learning. `"range": [a, b]` maps α to the scene's own
//! normalised parameter a + α·(b − a) (default [0, 1]): `[1, 0]` reverses a parameter (paper A's
//! 4D ψ0 at α = 0 is the largest drop), `[0.2, 0.6]` samples part of its physical range.

use super::scene::{preset, Scene, SceneError};
use crate::io::sequence::Meta;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepParam {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// The scene's normalised values at α = 0 and α = 1 (default [0, 1]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// Preset name.
    pub scene: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    pub params: Vec<SweepParam>,
}

/// Entries a sweep may have (a bound that turns a typo such as `"steps": 1e12` into an error
/// instead of a run that never ends; paper A's largest sweep has 1331).
pub const MAX_ENTRIES: usize = 1_000_000;

impl SweepParam {
    /// The number of α values (without materialising them: `steps` may be huge).
    fn len(&self) -> Result<usize, SceneError> {
        let bad = |m: String| {
            Err(SceneError::Invalid(format!(
                "sweep parameter '{}': {m}",
                self.name
            )))
        };
        match (&self.values, self.steps) {
            (Some(v), None) if !v.is_empty() => Ok(v.len()),
            (None, Some(n)) if n >= 1 => Ok(n),
            (Some(_), Some(_)) => bad("give either 'values' or 'steps', not both".into()),
            _ => bad("needs a non-empty 'values' list or 'steps' ≥ 1".into()),
        }
    }

    /// The `i`-th α value (`i` below [`SweepParam::len`]).
    fn at(&self, i: usize) -> f64 {
        match (&self.values, self.steps) {
            (Some(v), _) => v[i],
            (None, Some(n)) if n > 1 => i as f64 / (n - 1) as f64,
            _ => 0.5,
        }
    }
}

impl Sweep {
    /// Number of entries (runs).
    pub fn count(&self) -> Result<usize, SceneError> {
        for (k, p) in self.params.iter().enumerate() {
            if self.params[..k].iter().any(|q| q.name == p.name) {
                return Err(SceneError::Invalid(format!(
                    "sweep parameter '{}' is listed twice",
                    p.name
                )));
            }
        }
        let mut n = 1usize;
        for p in &self.params {
            n = n.saturating_mul(p.len()?);
        }
        if n > MAX_ENTRIES {
            let sizes: Vec<String> = self
                .params
                .iter()
                .map(|p| p.len().map_or(String::new(), |l| l.to_string()))
                .collect();
            let count = if n == usize::MAX {
                "more entries than can be counted".to_string()
            } else {
                format!("{n} entries")
            };
            return Err(SceneError::Invalid(format!(
                "the sweep has {count} ({}); at most {MAX_ENTRIES}",
                sizes.join(" × ")
            )));
        }
        Ok(n)
    }

    /// The (name, α) values of entry `index`.
    pub fn entry(&self, index: usize) -> Result<Vec<(String, f64)>, SceneError> {
        let n = self.count()?;
        if index >= n {
            return Err(SceneError::Invalid(format!(
                "sweep index {index} is out of range: the sweep has {n} entries (0 to {})",
                n - 1
            )));
        }
        let mut rest = index;
        let mut out = vec![(String::new(), 0.0); self.params.len()];
        for (k, p) in self.params.iter().enumerate().rev() {
            let len = p.len()?;
            out[k] = (p.name.clone(), p.at(rest % len));
            rest /= len;
        }
        Ok(out)
    }

    /// The scene of entry `index`: each α mapped through its parameter's `range`; the scene's
    /// recorded α are the sweep's (equal to the scene's own where no range is given).
    pub fn scene(&self, index: usize) -> Result<Scene, SceneError> {
        let entry = self.entry(index)?;
        let mut mapped = Vec::with_capacity(entry.len());
        for ((name, a), p) in entry.iter().zip(&self.params) {
            let [lo, hi] = p.range.unwrap_or([0.0, 1.0]);
            if ![lo, hi].iter().all(|v| (0.0..=1.0).contains(v)) {
                return Err(SceneError::Invalid(format!(
                    "sweep parameter '{name}': 'range' [{lo}, {hi}] must lie in [0, 1]"
                )));
            }
            mapped.push((name.clone(), lo + a * (hi - lo)));
        }
        let pre = preset(&self.scene)?;
        let mut s = pre.scene(&mapped, self.spacing)?;
        if let Some(alpha) = s.alpha.as_mut() {
            for (name, a) in &entry {
                if let Some(k) = pre.params.iter().position(|q| q.name == name) {
                    alpha[k] = *a;
                }
            }
        }
        if let Some(d) = self.duration {
            s.duration = d;
        }
        if let Some(f) = self.fps {
            s.fps = f;
        }
        Ok(s)
    }

    /// Directory name of entry `index` inside the sweep's output directory.
    pub fn run_name(index: usize) -> String {
        format!("run_{index:05}")
    }
}

/// One parameter of a sweep as a learned model sees it: its name and the physical values at
/// α = 0 and α = 1 (linear in between, as a sweep's `range` and a preset's `lo`/`hi` make them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamAxis {
    pub name: String,
    pub at_0: f64,
    pub at_1: f64,
}

/// An axis-aligned box of the scene (world units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolidBox {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// What a directory of grids made from a sweep's runs knows about the sweep
/// (`parameters.json`, docs/FORMATS.md): the parameters' names and physical ranges, the tank,
/// and the obstacles when every run has the same ones. `sdf-from-particles` writes it beside
/// the grids of a sweep, `defo-train fit` copies it into model.json, `defo-train serve` names
/// its sliders and draws the tank from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepInfo {
    pub params: Vec<ParamAxis>,
    pub domain_min: Vec<f64>,
    pub domain_max: Vec<f64>,
    #[serde(default)]
    pub obstacles: Vec<SolidBox>,
}

impl SweepInfo {
    /// Its file name inside a grid directory.
    pub const FILE: &'static str = "parameters.json";

    /// Recovered from the runs' metadata: α and the physical values (`scene.scene.params`,
    /// name → value) of each run, each parameter's line v = v0 + α·(v1 − v0) fitted by least
    /// squares (exact for sph-sim's sweeps). None when a run lacks α or the values, or the runs
    /// disagree on the parameters.
    pub fn from_runs(metas: &[Meta]) -> Option<SweepInfo> {
        let first = metas.first()?;
        let n = first.alpha.as_ref()?.len();
        let values = |m: &Meta| -> Option<Vec<(String, f64)>> {
            let list = m.scene.get("scene")?.get("params")?.as_array()?;
            list.iter()
                .map(|pair| {
                    let pair = pair.as_array()?;
                    Some((pair.first()?.as_str()?.to_string(), pair.get(1)?.as_f64()?))
                })
                .collect()
        };
        let names: Vec<String> = values(first)?.into_iter().map(|(k, _)| k).collect();
        if names.len() != n || n == 0 {
            return None;
        }
        let mut rows = Vec::with_capacity(metas.len());
        for m in metas {
            let a = m.alpha.as_ref().filter(|a| a.len() == n)?;
            let v = values(m)?;
            if v.iter().map(|(k, _)| k).ne(names.iter()) {
                return None;
            }
            rows.push((a.clone(), v.into_iter().map(|(_, x)| x).collect::<Vec<_>>()));
        }
        let params = names
            .into_iter()
            .enumerate()
            .map(|(k, name)| {
                let pts: Vec<(f64, f64)> = rows.iter().map(|(a, v)| (a[k], v[k])).collect();
                let (v0, slope) = line_fit(&pts);
                ParamAxis {
                    name,
                    at_0: round12(v0),
                    at_1: round12(v0 + slope),
                }
            })
            .collect();
        let boxes = |m: &Meta| -> Vec<SolidBox> {
            m.obstacles()
                .into_iter()
                .map(|(min, max)| SolidBox { min, max })
                .collect()
        };
        let obstacles = boxes(first);
        let same = metas.iter().all(|m| boxes(m) == obstacles);
        Some(SweepInfo {
            params,
            domain_min: first.domain_min.clone(),
            domain_max: first.domain_max.clone(),
            obstacles: if same { obstacles } else { vec![] },
        })
    }
}

/// `x` to 12 significant digits (the fit's rounding noise, 0.2999999999999998, is not data).
fn round12(x: f64) -> f64 {
    format!("{x:.11e}").parse().unwrap_or(x)
}

/// Least-squares line v = c0 + c1·a through the points (c1 = 0 when every a is equal).
fn line_fit(pts: &[(f64, f64)]) -> (f64, f64) {
    let n = pts.len() as f64;
    let ma = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let mv = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let saa: f64 = pts.iter().map(|p| (p.0 - ma).powi(2)).sum();
    let sav: f64 = pts.iter().map(|p| (p.0 - ma) * (p.1 - mv)).sum();
    let slope = if saa > 1e-12 { sav / saa } else { 0.0 };
    (mv - slope * ma, slope)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_parameter_listed_twice_is_an_error() {
        let sw: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 2}, {"name": "drop_x", "steps": 3}]}"#,
        )
        .unwrap();
        let e = sw.count().unwrap_err().to_string();
        assert!(
            e.contains("sweep parameter 'drop_x' is listed twice"),
            "{e}"
        );
        assert!(sw.entry(0).is_err());
    }

    use super::*;

    #[test]
    fn entries_enumerate_the_product_first_parameter_slowest() {
        let s: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 3}, {"name": "drop_size", "values": [0.0, 1.0]}]}"#,
        )
        .unwrap();
        assert_eq!(s.count().unwrap(), 6);
        assert_eq!(
            s.entry(0).unwrap(),
            vec![("drop_x".into(), 0.0), ("drop_size".into(), 0.0)]
        );
        assert_eq!(
            s.entry(1).unwrap(),
            vec![("drop_x".into(), 0.0), ("drop_size".into(), 1.0)]
        );
        assert_eq!(
            s.entry(4).unwrap(),
            vec![("drop_x".into(), 1.0), ("drop_size".into(), 0.0)]
        );
        assert!(s.entry(6).is_err());
        assert_eq!(s.scene(5).unwrap().alpha, Some(vec![1.0, 1.0]));
        assert_eq!(Sweep::run_name(17), "run_00017");
    }

    #[test]
    fn a_range_maps_alpha_to_the_scene_and_keeps_alpha_recorded() {
        let s: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_size", "steps": 3, "range": [1, 0.5]}]}"#,
        )
        .unwrap();
        let plain = preset("drop-2d").unwrap();
        for (i, scene_alpha) in [(0, 1.0), (1, 0.75), (2, 0.5)] {
            let sc = s.scene(i).unwrap();
            // drop_x keeps its default α; drop_size is recorded as the sweep's α
            assert_eq!(sc.alpha, Some(vec![0.5, i as f64 / 2.0]));
            let direct = plain
                .scene(&[("drop_size".into(), scene_alpha)], None)
                .unwrap();
            assert_eq!(sc.params, direct.params, "entry {i}");
        }
        let bad: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_size", "steps": 2, "range": [0, 2]}]}"#,
        )
        .unwrap();
        assert!(bad.scene(0).unwrap_err().to_string().contains("'range'"));
    }

    #[test]
    fn sweep_info_recovers_the_physical_ranges_from_the_runs() {
        // drop_size reversed and narrowed by the sweep's range: α = 0 is the preset's α 0.8
        let s: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 3}, {"name": "drop_size", "steps": 2, "range": [0.8, 0.2]}]}"#,
        )
        .unwrap();
        let metas: Vec<Meta> = (0..s.count().unwrap())
            .map(|i| {
                let sc = s.scene(i).unwrap();
                let mut m = Meta::new("sph-sim", 2, 0.05, 0.02, vec![0.0; 2], vec![1.0; 2]);
                m.alpha = sc.alpha.clone();
                m.scene
                    .insert("scene".into(), serde_json::to_value(&sc).unwrap());
                m
            })
            .collect();
        let info = SweepInfo::from_runs(&metas).unwrap();
        let (x, r) = (&info.params[0], &info.params[1]);
        assert_eq!((x.name.as_str(), r.name.as_str()), ("drop_x", "drop_size"));
        // the preset maps drop_x to 0.3..0.7 and drop_size to 0.05..0.12 (m)
        assert!(
            (x.at_0 - 0.3).abs() < 1e-12 && (x.at_1 - 0.7).abs() < 1e-12,
            "{x:?}"
        );
        let size = |a: f64| 0.05 + a * (0.12 - 0.05);
        assert!((r.at_0 - size(0.8)).abs() < 1e-12, "{r:?}");
        assert!((r.at_1 - size(0.2)).abs() < 1e-12, "{r:?}");
        assert_eq!(info.domain_max, vec![1.0, 1.0]);
        // a run without α: no description
        let mut broken = metas.clone();
        broken[3].alpha = None;
        assert!(SweepInfo::from_runs(&broken).is_none());
    }
}
