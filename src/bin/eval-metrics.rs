//! `eval-metrics`: the numbers the papers report, for any pair of outputs.

use clap::{Parser, Subcommand};
use liquid::cli::{self, CommonArgs};
use liquid::metrics::report;
use serde::Serialize;
use std::io::Write;
use std::path::PathBuf;

const TOOL: &str = "eval-metrics";

/// Metrics of the papers for frames, sequences, SDF grids and simulations.
///
/// `points A B`: EMD (mean squared distance under the optimal bijection; exact up to 1,000
/// points, auction above with a certified lower bound), Chamfer (plain and squared), Hausdorff, L_N = (n_b − n_a)². `sdf A B`:
/// paper A's L2 loss (Eq. 2) with and without tanh compression, relative to a baseline, inside
/// volumes, IoU and the distance between the zero level sets. `sim SEQ`: per-frame density
/// error, energies, bounds, and for dam breaks the front and column height against Martin &
/// Moyce's dimensionless time. A or B may be a frame or a sequence directory (one row per frame
/// plus the mean). Output: a table on stdout, or --json; --csv FILE writes one row per frame.
///
/// `temporal GEN GT`: paper B's Table 1 on patch batches; `surface GEN GT`: its Table 2 on whole
/// sequences; `latent DUMP`: the latent-space temporal frequency (a dump from `pc-upsample
/// latent`). --plot draws the per-frame values of a sequence comparison into a PNG (latent: the
/// spectra).
#[derive(Debug, Parser)]
#[command(name = "eval-metrics", version, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    /// Print JSON (one object) instead of the table.
    #[arg(long, global = true)]
    json: bool,
    /// Also write the rows as CSV to this file.
    #[arg(long, global = true, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Also draw the per-frame curves of a sequence into this PNG (latent: the spectra f(x)).
    #[arg(long, global = true, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  eval-metrics points generated.npz truth.npz --json
  eval-metrics points runs/up runs/hires --csv per_frame.csv
  eval-metrics sdf generated.npz truth.npz --baseline psi0.npz
  eval-metrics sim runs/db2d --csv per_frame.csv
  eval-metrics temporal generated_patches.npz truth_patches.npz --json
  eval-metrics latent latent.npy";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Point-cloud metrics of A against B (frames or sequences).
    Points {
        /// The generated points: a frame (.npz/.npy/.ply) or a sequence directory.
        a: PathBuf,
        /// The reference points, of the same kind as A.
        b: PathBuf,
        /// Accuracy of the auction EMD (relative ε; the gap is at most ε·diameter²/n).
        #[arg(long, default_value_t = 1e-3)]
        eps: f64,
    },
    /// SDF metrics of a generated grid A against the reference B.
    Sdf {
        /// The generated SDF grid (.npz).
        a: PathBuf,
        /// The reference SDF grid (.npz), on the same grid as A.
        b: PathBuf,
        /// A baseline grid (e.g. ψ0) for the relative losses of paper A, fig. 4.
        #[arg(long)]
        baseline: Option<PathBuf>,
        /// Width w of the tanh(φ/w) compression (world units).
        #[arg(long, default_value_t = 0.05)]
        tanh_width: f64,
    },
    /// Per-frame statistics of a simulation sequence.
    Sim {
        /// A simulation sequence directory (frame_%05d.npz + meta.json).
        seq: PathBuf,
    },
    /// Paper B's Table 1 (L_S, L_N, L_M, L_2V, L_2A, L_EV, L_EA) on generated vs ground-truth
    /// patch batches (y [B, T, n, D], n [B, T], optional source [B, T, n] for L_M).
    Temporal {
        /// Generated patch batches (.npz: y, n, optional source), e.g. `pc-upsample eval --save`.
        generated: PathBuf,
        /// Ground-truth patch batches (.npz), e.g. `pc-patch pairs` output.
        truth: PathBuf,
    },
    /// Paper B's Table 2 on whole sequences: generated frames against dense ground-truth
    /// samples (index-aligned over time), by nearest-neighbour assignment.
    Surface {
        /// The generated sequence directory (e.g. `pc-upsample run` output).
        generated: PathBuf,
        /// The dense ground-truth sequence directory, index-aligned with GENERATED over time.
        truth: PathBuf,
    },
    /// Jitter and patch hand-overs of an upsampled sequence: each output point's motion against
    /// its source input point's, in output spacings (median, p95, p99), the fraction that jump
    /// (> 0.5 spacings), whose owning patch changed, and the jumps split by owner kept /
    /// changed; per frame and pooled (docs/eval-metrics.md).
    Jitter {
        /// The upsampled sequence (`pc-upsample run` output, with source, branch and patch).
        upsampled: PathBuf,
        /// The input sequence it was made from.
        input: PathBuf,
    },
    /// Points outside the tank or inside obstacles (meta.json's domain and scene.obstacles) and
    /// clumping (fraction of points within 0.25 spacings of another), per frame.
    Clean {
        /// A sequence directory.
        seq: PathBuf,
    },
    /// Latent-space temporal frequency ∫ x·f(x) dx of latent dumps [S, T, D] (.npy), one row
    /// each with a 5–95% bootstrap interval over sequences; --plot draws their spectra f(x) on
    /// one pair of axes (paper B, fig. 7b).
    Latent {
        /// Latent dumps [S, T, D] (.npy), e.g. `pc-upsample latent` output.
        #[arg(required = true)]
        dumps: Vec<PathBuf>,
        /// How appendix C is read: paper (the components averaged over the sequences into one
        /// series, normalised by its maximum, the unnormalised ∫x·f(x)) or per-dimension (a
        /// mean frequency of the per-dimension spectra).
        #[arg(long, value_enum, default_value = "paper")]
        reading: report::LatentReading,
    },
}

struct Out<'a> {
    json: bool,
    csv: &'a Option<PathBuf>,
    plot: &'a Option<PathBuf>,
    title: String,
}

/// The --plot of per-frame rows.
fn emit_plot<T: Serialize>(rows: &[T], o: &Out) -> anyhow::Result<()> {
    let Some(path) = o.plot else { return Ok(()) };
    let (x, series) = report::curves(rows);
    if series.is_empty() {
        return Err(cli::usage(
            "--plot needs a sequence with per-frame values that change",
        ));
    }
    let img = liquid::metrics::plot::curves(&o.title, "frame", &x, &series)
        .map_err(|e| anyhow::anyhow!("{}: cannot draw the plot: {e}", path.display()))?;
    liquid::io::write_png(path, img.width, img.height, &img.rgb)?;
    Ok(())
}

fn emit<T: Serialize>(rows: &[T], o: &Out) -> anyhow::Result<()> {
    let (json, csv) = (o.json, o.csv);
    if let Some(path) = csv {
        liquid::io::write_atomic(path, |w| w.write_all(report::csv(rows).as_bytes()))?;
    }
    emit_plot(rows, o)?;
    if csv.as_deref().is_some_and(liquid::io::is_stdio) {
        return Ok(()); // `--csv -`: the CSV is the output
    }
    let mut out = std::io::stdout().lock();
    if json {
        let v = if rows.len() == 1 {
            serde_json::to_value(&rows[0])?
        } else {
            serde_json::json!({ "frames": rows, "mean": report::mean_of(rows) })
        };
        writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        write!(out, "{}", report::table(rows))?;
        if rows.len() > 1 {
            let mean = report::mean_of(rows);
            let line: Vec<String> = mean
                .iter()
                .map(|(k, v)| {
                    format!(
                        "{k}={}",
                        v.as_f64().map_or(String::new(), |x| format!("{x:.6}"))
                    )
                })
                .collect();
            writeln!(out, "mean: {}", line.join(" "))?;
        }
    }
    Ok(())
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    let o = Out {
        json: args.json,
        csv: &args.csv,
        plot: &args.plot,
        title: format!(
            "eval-metrics {}",
            std::env::args()
                .skip(1)
                .take(3)
                .collect::<Vec<_>>()
                .join(" ")
        ),
    };
    let inputs: Vec<&std::path::Path> = match &args.cmd {
        Cmd::Points { a, b, .. } => vec![a, b],
        Cmd::Sdf { a, b, baseline, .. } => {
            let mut v = vec![a.as_path(), b.as_path()];
            v.extend(baseline.as_deref());
            v
        }
        Cmd::Sim { seq } | Cmd::Clean { seq } => vec![seq],
        Cmd::Temporal { generated, truth } | Cmd::Surface { generated, truth } => {
            vec![generated, truth]
        }
        Cmd::Latent { dumps, .. } => dumps.iter().map(|p| p.as_path()).collect(),
        Cmd::Jitter { upsampled, input } => vec![upsampled, input],
    };
    let outs: Vec<(&str, &std::path::Path)> = [("--csv", &args.csv), ("--plot", &args.plot)]
        .into_iter()
        .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
        .collect();
    cli::check_outputs(&inputs, &outs)?;
    match &args.cmd {
        Cmd::Points { a, b, eps } => {
            if !(*eps > 0.0) {
                return Err(cli::usage("--eps must be positive"));
            }
            emit(&report::points(a, b, *eps)?, &o)
        }
        Cmd::Sdf {
            a,
            b,
            baseline,
            tanh_width,
        } => {
            if !(*tanh_width > 0.0) {
                return Err(cli::usage("--tanh-width must be positive"));
            }
            emit(&[report::sdf(a, b, baseline.as_deref(), *tanh_width)?], &o)
        }
        Cmd::Sim { seq } => {
            let rows = report::sim(seq)?;
            // a dam break's plot: its front against T with Martin & Moyce's measurements
            if let (Some(path), Some(curves)) = (&args.plot, report::dam_break_curves(&rows)) {
                let img = liquid::metrics::plot::overlay(
                    &o.title,
                    "T = t sqrt(2g/a)",
                    "x/a, y/a",
                    &curves,
                )
                .map_err(|e| anyhow::anyhow!("{}: cannot draw the plot: {e}", path.display()))?;
                liquid::io::write_png(path, img.width, img.height, &img.rgb)?;
                return emit(&rows, &Out { plot: &None, ..o });
            }
            emit(&rows, &o)
        }
        Cmd::Clean { seq } => emit(&report::clean(seq)?, &o),
        Cmd::Jitter { upsampled, input } => {
            let (rows, all) = report::jitter(upsampled, input)?;
            // the per-frame rows as the other sequences' (plot, CSV); the pooled row is what a
            // reader wants first
            let quiet = Out { json: false, ..o };
            if args.json {
                let v = serde_json::json!({ "frames": rows, "overall": all });
                if let Some(path) = &args.csv {
                    liquid::io::write_atomic(path, |w| w.write_all(report::csv(&rows).as_bytes()))?;
                }
                if args.plot.is_some() {
                    emit_plot(&rows, &quiet)?;
                }
                println!("{}", serde_json::to_string_pretty(&v)?);
                return Ok(());
            }
            if let Some(path) = &args.csv {
                liquid::io::write_atomic(path, |w| w.write_all(report::csv(&rows).as_bytes()))?;
                if liquid::io::is_stdio(path) {
                    return Ok(());
                }
            }
            if args.plot.is_some() {
                emit_plot(&rows, &quiet)?;
            }
            println!(
                "jitter of {} against its input, in output spacings per frame (jump: > 0.5):",
                upsampled.display()
            );
            print!("{}", report::table(&rows));
            println!("overall ({} frame pairs):", all.frame);
            print!("{}", report::table(&[all]));
            Ok(())
        }
        Cmd::Temporal { generated, truth } => emit(&[report::table1(generated, truth)?], &o),
        Cmd::Surface { generated, truth } => emit(&[report::surface(generated, truth)?], &o),
        Cmd::Latent { dumps, reading } => {
            let rows = dumps
                .iter()
                .map(|d| report::latent(d, *reading))
                .collect::<Result<Vec<_>, _>>()?;
            if let Some(path) = &args.plot {
                let img = liquid::metrics::plot::overlay(
                    "latent-space temporal frequency (paper B, fig. 7b)",
                    "frequency (cycles per sequence)",
                    "f(x)",
                    &report::latent_curves(&rows),
                )
                .map_err(|e| anyhow::anyhow!("{}: cannot draw the plot: {e}", path.display()))?;
                liquid::io::write_png(path, img.width, img.height, &img.rgb)?;
            }
            if let Some(path) = &args.csv {
                liquid::io::write_atomic(path, |w| w.write_all(report::csv(&rows).as_bytes()))?;
                if liquid::io::is_stdio(path) {
                    return Ok(());
                }
            }
            // JSON: one dump an object (as before), several an array; no mean over dumps
            let text = match (args.json, rows.len()) {
                (true, 1) => serde_json::to_string_pretty(&rows[0])? + "\n",
                (true, _) => serde_json::to_string_pretty(&rows)? + "\n",
                _ => report::table(&rows),
            };
            write!(std::io::stdout().lock(), "{text}")?;
            Ok(())
        }
    }
}

// a failed command leaves none of its new files (a grid written, its mesh failed: neither)
liquid::tool_main!(TOOL, Args, run, all_or_nothing);
