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

impl SweepParam {
    fn grid(&self) -> Result<Vec<f64>, SceneError> {
        let bad = |m: String| {
            Err(SceneError::Invalid(format!(
                "sweep parameter '{}': {m}",
                self.name
            )))
        };
        match (&self.values, self.steps) {
            (Some(v), None) if !v.is_empty() => Ok(v.clone()),
            (None, Some(n)) if n >= 1 => Ok(if n == 1 {
                vec![0.5]
            } else {
                (0..n).map(|i| i as f64 / (n - 1) as f64).collect()
            }),
            (Some(_), Some(_)) => bad("give either 'values' or 'steps', not both".into()),
            _ => bad("needs a non-empty 'values' list or 'steps' ≥ 1".into()),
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
            n = n.checked_mul(p.grid()?.len()).ok_or_else(|| {
                SceneError::Invalid("the sweep has more entries than can be counted".into())
            })?;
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
            let g = p.grid()?;
            out[k] = (p.name.clone(), g[rest % g.len()]);
            rest /= g.len();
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
}
