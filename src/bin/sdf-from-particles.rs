//! `sdf-from-particles`: signed distance fields of liquid surfaces from particles.

use clap::Parser;
use liquid::cli::{self, CommonArgs, VtkArgs};
use liquid::sdf::mesh::VertexPlacement;
use liquid::sdf::run::{self as sdfrun, RunError, SdfOptions};
use std::path::PathBuf;

const TOOL: &str = "sdf-from-particles";

/// Signed distance fields (negative inside the liquid, world units) from particle frames.
///
/// A Zhu & Bridson (2005) particle level set (kernel-weighted mean position, calibrated particle
/// radius), redistanced to the exact distance to its zero level set. INPUT is a frame (.npz,
/// .npy, .ply; OUT is a grid .npz), a sequence directory (OUT is a directory of sdf_%05d.npz, or
/// with --stack one space-time grid with time as the last axis), or a directory of sequences
/// such as a sweep's run_%05d (one output per run, in parallel). The grid covers --bounds, else
/// the sequence's meta.json domain, else the particles' bounds plus two spacings.
#[derive(Debug, Parser)]
#[command(name = "sdf-from-particles", version, after_help = EXAMPLES)]
struct Args {
    /// A particle frame, a sequence directory, or a directory of sequences.
    input: PathBuf,
    /// Output grid (.npz; .vdb: OpenVDB level sets only) or directory.
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    /// Cells along the longest axis (default 64 unless --dx is given).
    #[arg(long, value_name = "N", conflicts_with = "dx", help_heading = "Grid")]
    res: Option<usize>,
    /// Grid spacing in world units.
    #[arg(long, value_name = "H", help_heading = "Grid")]
    dx: Option<f64>,
    /// Grid bounds: x0,y0[,z0],x1,y1[,z1].
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        allow_hyphen_values = true,
        help_heading = "Grid"
    )]
    bounds: Option<Vec<f64>>,
    /// Clamp distances to ±W (world units).
    #[arg(long, value_name = "W", help_heading = "Grid")]
    band: Option<f64>,
    /// Store only a narrow band of 4 cells around the surface, in blocks of 4^D nodes (single
    /// frames; docs/FORMATS.md "Sparse grid"): the level set is evaluated only where the
    /// surface can be, so time and memory follow the surface's area, not the grid's volume.
    /// Nodes beyond the band hold ±4 cells (or ±W with a smaller --band).
    #[arg(long, help_heading = "Grid", conflicts_with_all = ["stack", "supersample"])]
    sparse: bool,
    /// Compute at K times the resolution and down-sample with a tent filter.
    #[arg(long, value_name = "K", default_value_t = 1, help_heading = "Grid")]
    supersample: usize,
    /// Particle spacing (default: meta.json's, else the median nearest-neighbour distance).
    #[arg(long, value_name = "S", help_heading = "Surface")]
    spacing: Option<f64>,
    /// Scale of the calibrated particle radius (>1 thickens the liquid).
    #[arg(
        long,
        value_name = "F",
        default_value_t = 1.0,
        help_heading = "Surface"
    )]
    radius_scale: f64,
    /// Kernel radius of the weighted averages, in particle spacings, 1 to 16 (Zhu & Bridson
    /// use 2; 3 gives a smoother surface whose distance field has |∇φ| within 5% of 1).
    #[arg(
        long,
        value_name = "R",
        default_value_t = 3.0,
        help_heading = "Surface"
    )]
    kernel_radius: f64,
    /// Stack a sequence's frames into one grid with time as the last axis.
    #[arg(long, help_heading = "Space-time")]
    stack: bool,
    /// Frames A:B:S of a sequence (B exclusive; default all).
    #[arg(long, value_name = "A:B:S", value_parser = cli::parse_frames, help_heading = "Space-time")]
    frames: Option<(usize, Option<usize>, usize)>,
    /// Time nodes of the stacked grid (resampled with a tent filter).
    #[arg(
        long,
        value_name = "N",
        requires = "stack",
        help_heading = "Space-time"
    )]
    res_t: Option<usize>,
    /// Also extract the zero level set of a single frame (surface nets) to .ply or .vtp.
    #[arg(long, value_name = "FILE", help_heading = "Output")]
    mesh: Option<PathBuf>,
    /// Where --mesh puts each crossed cell's vertex: `sharp` at the least-squares meeting point
    /// of the tangent planes at the cell's edge crossings (dual contouring's error function, kept
    /// in the cell: the level set's edges and corners stay sharp), `mean` at the crossings' mean
    /// (naive surface nets, which rounds edges by up to half a cell).
    #[arg(
        long,
        value_name = "HOW",
        value_enum,
        default_value_t = VertexPlacement::Mean,
        requires = "mesh",
        help_heading = "Output"
    )]
    mesh_vertices: VertexPlacement,
    /// Also write OpenVDB level sets (grid "surface", what Houdini, Blender and Maya read): a 3D
    /// grid to FILE.vdb; a space-time grid (--stack) or a sequence's frames as FILE.0001.vdb, …
    /// (one per time node or frame). 2D grids have no .vdb form.
    #[arg(long, value_name = "FILE.vdb", help_heading = "Output")]
    vdb: Option<PathBuf>,
    #[command(flatten)]
    vtk: VtkArgs,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  sdf-from-particles frame.npz -o sdf.npz --res 64 --bounds 0,0,0,1,1,1 --vtk
  sdf-from-particles runs/drop -o sdfs/drop              # a sequence: one grid per frame
  sdf-from-particles runs/drop --stack -o drop4d.npz     # one space-time grid
  sdf-from-particles runs/sweep --stack --res 40 --res-t 40 -o sdfs   # every run of a sweep
  sdf-from-particles frame.npz -o sdf.npz --mesh surface.ply
  sdf-from-particles runs/drop -o sdfs/drop --vdb vdb/drop.vdb   # vdb/drop.0001.vdb, … for Houdini
  sdf-from-particles frame.npz -o band.npz --sparse --dx 0.005 --mesh surface.ply   # narrow band";

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    let mut outs = vec![("-o", args.output.as_path())];
    outs.extend(args.mesh.as_deref().map(|m| ("--mesh", m)));
    outs.extend(args.vdb.as_deref().map(|v| ("--vdb", v)));
    cli::vdb_name(args.vdb.as_deref())?;
    cli::check_outputs(&[&args.input], &outs)?;
    cli::side_outputs_need_a_name(&args.output, &[("--vtk", args.vtk.vtk)])?;
    if args.spacing.is_some_and(|s| !(s > 0.0 && s.is_finite()))
        || args.dx.is_some_and(|h| !(h > 0.0 && h.is_finite()))
    {
        return Err(cli::usage("--spacing and --dx must be positive numbers"));
    }
    if args.band.is_some_and(|w| !(w > 0.0 && w.is_finite())) {
        return Err(cli::usage(
            "--band must be a positive width (distances are clamped to ±W)",
        ));
    }
    // the work per particle grows with the kernel radius cubed: 16 spacings is 150× the default
    if args.supersample == 0
        || !(args.radius_scale > 0.0 && args.radius_scale.is_finite())
        || !(1.0..=16.0).contains(&args.kernel_radius)
    {
        return Err(cli::usage(
            "--supersample must be ≥ 1, --radius-scale a positive number and --kernel-radius \
             in [1, 16] particle spacings",
        ));
    }
    let opts = SdfOptions {
        res: args.res,
        dx: args.dx,
        bounds: args.bounds,
        spacing: args.spacing,
        radius_scale: args.radius_scale,
        kernel_radius: args.kernel_radius,
        band: args.band,
        supersample: args.supersample,
        sparse: args.sparse,
        stack: args.stack,
        frames: args.frames.unwrap_or((0, None, 1)),
        res_t: args.res_t,
        vtk: args.vtk.vtk,
        vdb: args.vdb,
        mesh: args.mesh,
        mesh_vertices: args.mesh_vertices,
    };
    let clock = std::time::Instant::now();
    let s = sdfrun::run(&args.input, &args.output, &opts).map_err(|e| match e {
        RunError::Usage(m) => cli::usage(m),
        other => other.into(),
    })?;
    log::info!(
        "{} grid(s) of {:?} nodes in {:.2} s -> {}",
        s.grids,
        s.dims,
        clock.elapsed().as_secs_f64(),
        args.output.display()
    );
    Ok(())
}

// a failed command leaves none of its new files (a grid written, its mesh failed: neither)
liquid::tool_main!(TOOL, Args, run, all_or_nothing);
