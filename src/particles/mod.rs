//! Particle frames in 2 and 3 dimensions: one generic type, [`Particles<D>`], and [`Cloud`] for
//! a frame whose dimension is known only at run time (read from a file).

pub mod decomposition;

/// One frame of particles in `D` dimensions. All per-particle vectors have the same length; use
/// [`Particles::check`] after building one by hand.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Particles<const D: usize> {
    /// Positions (world units).
    pub pos: Vec<[f32; D]>,
    /// Velocities (world units per second); zeros where a file had none.
    pub vel: Vec<[f32; D]>,
    /// Density, if known.
    pub rho: Option<Vec<f32>>,
    /// Pressure, if known.
    pub p: Option<Vec<f32>>,
    /// Stable particle id (the same particle keeps it over time), if known.
    pub id: Option<Vec<i64>>,
    /// In generated (upsampled) frames: the input point each point came from.
    pub source: Option<Vec<i64>>,
    /// In generated frames: which of the network's r outputs of its source point it is
    /// (0..r); with `source`, a point's identity over time.
    pub branch: Option<Vec<i64>>,
    /// In generated frames: the persistent id of the patch that contributed most to the point
    /// (−1: none, the point passed through).
    pub patch: Option<Vec<i64>>,
}

/// A frame whose dimension is decided by the data.
#[derive(Debug, Clone, PartialEq)]
pub enum Cloud {
    D2(Particles<2>),
    D3(Particles<3>),
}

/// Runs `$body` with `$p` bound to the `Particles<D>` inside a [`Cloud`], for either dimension.
#[macro_export]
macro_rules! with_cloud {
    ($cloud:expr, $p:ident => $body:expr) => {
        match $cloud {
            $crate::particles::Cloud::D2($p) => $body,
            $crate::particles::Cloud::D3($p) => $body,
        }
    };
}

impl<const D: usize> Particles<D> {
    /// Particles at `pos` with zero velocity.
    pub fn at_rest(pos: Vec<[f32; D]>) -> Self {
        let vel = vec![[0.0; D]; pos.len()];
        Particles {
            pos,
            vel,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Checks the invariants: equal lengths, finite positions and velocities.
    pub fn check(&self) -> Result<(), String> {
        let n = self.pos.len();
        let lens = [
            ("vel", Some(self.vel.len())),
            ("rho", self.rho.as_ref().map(Vec::len)),
            ("p", self.p.as_ref().map(Vec::len)),
            ("id", self.id.as_ref().map(Vec::len)),
            ("source", self.source.as_ref().map(Vec::len)),
            ("branch", self.branch.as_ref().map(Vec::len)),
            ("patch", self.patch.as_ref().map(Vec::len)),
        ];
        for (name, len) in lens {
            if let Some(len) = len {
                if len != n {
                    return Err(format!("'{name}' has {len} entries but 'pos' has {n}"));
                }
            }
        }
        for (name, v) in [("pos", &self.pos), ("vel", &self.vel)] {
            if let Some(i) = v.iter().position(|x| x.iter().any(|c| !c.is_finite())) {
                return Err(format!(
                    "'{name}' of particle {i} is not finite: {:?}",
                    v[i]
                ));
            }
            if let Some(i) = v.iter().position(|x| x.iter().any(|c| c.abs() > MAX_COORD)) {
                return Err(format!(
                    "'{name}' of particle {i} is {:?}, beyond ±{MAX_COORD:e} (squared distances \
                     would overflow single precision: damaged or not in metres?)",
                    v[i]
                ));
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds of the positions, `None` when empty.
    pub fn bounds(&self) -> Option<([f32; D], [f32; D])> {
        let first = *self.pos.first()?;
        Some(self.pos.iter().fold((first, first), |(mut lo, mut hi), x| {
            for a in 0..D {
                lo[a] = lo[a].min(x[a]);
                hi[a] = hi[a].max(x[a]);
            }
            (lo, hi)
        }))
    }
}

/// The largest coordinate (and velocity component) a frame may hold: the squared distance of
/// two such points in 3D, 1.2e31, stays far inside single precision (3.4e38).
pub const MAX_COORD: f32 = 1e15;

impl Cloud {
    /// Wraps particles of a dimension known only as a const parameter (2 or 3).
    pub fn from_dim<const D: usize>(p: Particles<D>) -> Cloud {
        let b: Box<dyn std::any::Any> = Box::new(p);
        match D {
            2 => Cloud::D2(*b.downcast().expect("D = 2")),
            3 => Cloud::D3(*b.downcast().expect("D = 3")),
            _ => panic!("clouds have 2 or 3 dimensions, not {D}"),
        }
    }

    /// The particles as `Particles<D>` if the cloud has dimension D.
    pub fn into_dim<const D: usize>(self) -> Option<Particles<D>> {
        let b: Box<dyn std::any::Any> = match self {
            Cloud::D2(p) => Box::new(p),
            Cloud::D3(p) => Box::new(p),
        };
        b.downcast::<Particles<D>>().ok().map(|p| *p)
    }

    pub fn dim(&self) -> usize {
        match self {
            Cloud::D2(_) => 2,
            Cloud::D3(_) => 3,
        }
    }

    pub fn len(&self) -> usize {
        with_cloud!(self, p => p.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<Particles<2>> for Cloud {
    fn from(p: Particles<2>) -> Self {
        Cloud::D2(p)
    }
}

impl From<Particles<3>> for Cloud {
    fn from(p: Particles<3>) -> Self {
        Cloud::D3(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dimension_generic_wrapping() {
        let p = Particles::<2>::at_rest(vec![[1.0, 2.0]]);
        let c = Cloud::from_dim(p.clone());
        assert_eq!(c.dim(), 2);
        assert!(c.clone().into_dim::<3>().is_none());
        assert_eq!(c.into_dim::<2>(), Some(p));
    }

    #[test]
    fn check_finds_length_mismatch_and_nan() {
        let mut p = Particles::<2>::at_rest(vec![[0.0, 1.0], [2.0, -1.0]]);
        assert!(p.check().is_ok());
        assert_eq!(p.bounds(), Some(([0.0, -1.0], [2.0, 1.0])));
        p.rho = Some(vec![1000.0]);
        assert_eq!(
            p.check().unwrap_err(),
            "'rho' has 1 entries but 'pos' has 2"
        );
        p.rho = None;
        p.vel[1][0] = f32::INFINITY;
        assert!(p
            .check()
            .unwrap_err()
            .starts_with("'vel' of particle 1 is not finite"));
    }
}
