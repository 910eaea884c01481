//! Parameter sweeps: `sweep.json` names a preset and a grid of α values; entry `I` of the
//! Cartesian product (first parameter slowest) is one run, addressable by `--index I`.
//!
//! ```json
//! { "scene": "drop-2d", "spacing": 0.01, "duration": 1.0, "fps": 30,
//!   "params": [ { "name": "drop_x", "steps": 5 }, { "name": "drop_size", "values": [0, 0.5, 1] } ] }
//! ```
//! `steps: n` means n evenly spaced values from 0 to 1 (n = 1: 0.5).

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
    pub fn len(&self) -> Result<usize, SceneError> {
        let mut n = 1usize;
        for p in &self.params {
            n *= p.grid()?.len();
        }
        Ok(n)
    }

    /// The (name, α) values of entry `index`.
    pub fn entry(&self, index: usize) -> Result<Vec<(String, f64)>, SceneError> {
        let n = self.len()?;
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

    /// The scene of entry `index`.
    pub fn scene(&self, index: usize) -> Result<Scene, SceneError> {
        let mut s = preset(&self.scene)?.scene(&self.entry(index)?, self.spacing)?;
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
    use super::*;

    #[test]
    fn entries_enumerate_the_product_first_parameter_slowest() {
        let s: Sweep = serde_json::from_str(
            r#"{"scene": "drop-2d", "params": [{"name": "drop_x", "steps": 3}, {"name": "drop_size", "values": [0.0, 1.0]}]}"#,
        )
        .unwrap();
        assert_eq!(s.len().unwrap(), 6);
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
}
