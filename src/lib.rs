//! # liquid: deep-learning methods for liquid simulations as a Unix toolchain
//!
//! The library behind the seven tools of this package (`sph-sim`, `sdf-from-particles`,
//! `optical-flow-defo`, `defo-train`, `pc-patch`, `pc-upsample`, `eval-metrics`), which
//! implement the two methods of Prantl's dissertation "Deep Learning Methods for Simulation of
//! Liquids" (TUM 2023): deformation-aware networks for 4D liquid surfaces (paper A) and
//! temporally coherent point-cloud super-resolution (paper B). The tools talk only through
//! files; see `docs/FORMATS.md` for the contracts and `docs/ARCHITECTURE.md` for this map.
//!
//! Modules:
//! - [`io`]: every file format (NPY/NPZ, PLY, VTP/VTI/PVD, sequences); the only module that
//!   touches the file system. All writes are atomic.
//! - [`particles`]: particle frames in 2D and 3D ([`Particles<D>`], [`Cloud`]).
//! - [`grid`]: regular grids in 2, 3 and 4 dimensions ([`Grid<D>`], [`AnyGrid`]) with
//!   multilinear sampling and central-difference gradients.
//! - [`cli`]: what the binaries share: common flags, thread pool, progress, exit codes.
//! - [`par`]: parallel reductions in a fixed order (the same bits for every thread count).
//! - [`http`]: the bounded HTTP/1.1 server behind `defo-train serve`.

pub mod budget;
pub mod cli;
pub mod defo;
pub mod grid;
pub mod http;
pub mod io;
pub mod particles;

pub use grid::{AnyGrid, Grid, Grid2, Grid3, Grid4, GridError};
pub use particles::{Cloud, Particles};
pub mod mesh;
pub mod metrics;
pub mod nn;
pub mod par;
pub mod points;
pub mod sdf;
pub(crate) mod simd;
pub mod spatial;
pub mod sph;
#[doc(hidden)]
pub mod testutil;
pub mod vecn;
