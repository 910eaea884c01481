//! `defo-train`: the parameter and deformation networks of paper A.

use clap::{Parser, Subcommand};
use liquid::cli::{self, CommonArgs, VtkArgs};
use liquid::defo::learn::BetaGradient;
use liquid::defo::run::RunError;
use liquid::defo::train::{self, FitOptions};
use liquid::defo::{Advection, Refinement};
use std::path::PathBuf;

const TOOL: &str = "defo-train";

/// Generation and training allocate 40^4-node grids per step; mimalloc keeps those pages instead
/// of returning them to the kernel and faulting them in again (generate: 100 → 96 ms,
/// BENCHMARKS.md, defo-train).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The networks of paper A (Prantl et al., "Generating liquid simulations with
/// deformation-aware neural networks"): a parameter network f_p(α) = β weighting the aligned
/// end-point deformations, and a deformation network f_d(α) = w refining the result, trained
/// with the deformation-aware losses of Eq. 12–22; SDFs for new α; the ablation of fig. 4.
///
/// DATA_DIR holds SDF grids (docs/FORMATS.md), each with its 'alpha' in [0, 1]^N, all of ψ0's
/// shape; the aligned deformations come from `optical-flow-defo align`.
#[derive(Debug, Parser)]
#[command(name = "defo-train", version, after_help = EXAMPLES)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    common: CommonArgs,
}

const EXAMPLES: &str = "Examples:
  defo-train fit sdfs/ --psi0 sdfs/run_00000.npz --aligned aligned/ -o model/ --steps-param 2000
  # a new SDF and its surface for one α (new.npz, new.vti, new_surface.vtp)
  defo-train generate --model model/ --alpha 0.3,0.7 -o new.npz --vtk --mesh
  defo-train generate --model model/ --alphas alphas.txt -o generated/     # one α per line
  defo-train eval --model model/ test-sdfs/ --json
  # the interactive page: open the printed URL in a browser
  defo-train serve --model model/ --port 8470
  defo-train serve --model drop-4d                # the shipped 4D drop model
  # also β fitted per grid: the parameter network's ceiling
  defo-train eval --model model/ sdfs/ --fit-beta 40
  # the same model at a quarter of the size (int16 grids, compressed)
  defo-train pack --model model/ -o model-packed/";

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Train f_p, then f_d, with Adam; validation loss, checkpoints, --resume.
    Fit {
        /// Directory of training SDFs with 'alpha'.
        data: PathBuf,
        /// The initial surface ψ0 (usually α = 0).
        #[arg(long, value_name = "FILE")]
        psi0: PathBuf,
        /// Aligned deformations (optical-flow-defo align), one per parameter.
        #[arg(long, value_name = "DIR")]
        aligned: PathBuf,
        /// Model directory (model.safetensors, model.json, psi0.npz, ustar_*.npz).
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Training steps of the parameter network.
        #[arg(long, value_name = "N", default_value_t = 2000)]
        steps_param: usize,
        /// Training steps of the deformation network (0: parameter network only).
        #[arg(long, value_name = "N", default_value_t = 1000)]
        steps_defo: usize,
        /// Samples per step.
        #[arg(long, value_name = "B", default_value_t = 4, value_parser = cli::at_least_one)]
        batch: usize,
        /// Adam learning rate.
        #[arg(long, value_name = "LR", default_value_t = 1e-3)]
        lr: f64,
        /// Weight decay γ1 of the deformation network (Eq. 5).
        #[arg(long, value_name = "G", default_value_t = 1e-4)]
        gamma1: f64,
        /// Weight γ2 of the ‖w‖² regularisation (Eq. 5).
        #[arg(long, value_name = "G", default_value_t = 1e-3)]
        gamma2: f64,
        /// Width w of tanh(φ/w) in the loss, world units (default: 3 SDF cells).
        #[arg(long, value_name = "W")]
        tanh_width: Option<f64>,
        /// Hidden units of the parameter network.
        #[arg(long, value_name = "N", default_value_t = 64)]
        hidden: usize,
        /// Hidden units of the deformation network's fully connected layers.
        #[arg(long, value_name = "N", default_value_t = 64)]
        hidden_defo: usize,
        /// Refinement-field nodes along the longest axis (default: a quarter of the SDF's;
        /// rounded up to the network's coarse grid × 2^layers).
        #[arg(long, value_name = "N")]
        defo_res: Option<usize>,
        /// Channels of the coarse grid and after each transposed convolution but the last
        /// (which has D).
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            default_value = "32,16"
        )]
        channels: Vec<usize>,
        /// How ∂v_fin/∂β is computed.
        #[arg(long, value_enum, default_value = "forward")]
        gradient: BetaGradient,
        /// How the refinement field w is read between its nodes: smooth (multilinear; no steps
        /// in the surface; lower held-out loss) or constant over each node's region (Eq. 21,
        /// the paper's; faster generation). Generation uses the model's. Default: smooth, or
        /// the resumed model's
        #[arg(long, value_enum, value_name = "MODE")]
        refinement: Option<Refinement>,
        /// How the advection by v_fin and the refinement compose: two-pass (ψ̃ = ψ0(x − v_fin)
        /// on ψ0's nodes, then ψ̃(x − w); the paper's) or fused (ψ0 sampled once at
        /// x − w − v_fin(x − w); the same held-out loss, no faster here, slower to train).
        /// Training and generation use the model's. Default: two-pass, or the resumed model's
        #[arg(long, value_enum, value_name = "FORM")]
        advection: Option<Advection>,
        /// Fraction of DATA_DIR held out for validation (by α, seeded).
        #[arg(long, value_name = "F", default_value_t = 0.1)]
        val_fraction: f64,
        /// Validation every N steps.
        #[arg(long, value_name = "N", default_value_t = 100)]
        val_every: usize,
        /// Save the model every N steps (0: only at the end).
        #[arg(long, value_name = "N", default_value_t = 500)]
        checkpoint_every: usize,
        /// Continue the model in OUTPUT (its split, settings and steps done).
        #[arg(long)]
        resume: bool,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// A new SDF for α (networks, deformation assembly, advection, refinement).
    Generate {
        /// The model directory, or a shipped model's name (drop-4d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// α_1, …, α_N in [0, 1] (comma-separated).
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            required_unless_present = "alphas",
            conflicts_with = "alphas",
            allow_hyphen_values = true
        )]
        alpha: Vec<f64>,
        /// A file with one α per line (comma- or space-separated); OUTPUT is then a directory
        /// of sdf_%05d.npz.
        #[arg(long, value_name = "FILE")]
        alphas: Option<PathBuf>,
        /// Output grid (.npz), or directory with --alphas.
        #[arg(short, long, value_name = "OUT")]
        output: PathBuf,
        /// Also write the zero level set for ParaView next to each output: OUT_surface.vtp
        /// (2D contour lines, 3D triangles) or, for 4D, one surface per time node and
        /// OUT_surface.pvd.
        #[arg(long)]
        mesh: bool,
        /// Also write OpenVDB level sets (grid "surface", for Houdini, Blender, Maya): a 3D SDF
        /// to FILE.vdb, a space-time SDF as FILE.0001.vdb, … (one per time node). An OUT ending
        /// in .vdb writes only that.
        #[arg(long, value_name = "FILE.vdb", conflicts_with = "alphas")]
        vdb: Option<PathBuf>,
        /// Generate in this form instead of the model's (fused or two-pass; for comparisons:
        /// a model generates best in the form it was trained in).
        #[arg(long, value_enum, value_name = "FORM")]
        advection: Option<Advection>,
        // only generate writes files ParaView opens: --vtk is not a flag of the others
        #[command(flatten)]
        vtk: VtkArgs,
    },
    /// The interactive page: sliders for α and time, the generated surface drawn in the
    /// browser (WebGL2), the training samples and ψ0 as overlays. Prints the page's URL on
    /// stdout, then one line per report the page posts (its benchmark, screenshots); runs
    /// until interrupted.
    Serve {
        /// The model directory, or a shipped model's name (drop-4d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// Port (0: any free one; the URL printed says which).
        #[arg(long, value_name = "P", default_value_t = 8470)]
        port: u16,
        /// Address to listen on; the default serves this machine only (0.0.0.0: every
        /// interface, anyone who can reach it can use the model).
        #[arg(long, value_name = "ADDR", default_value = "127.0.0.1")]
        bind: String,
    },
    /// A smaller copy of a model: ψ0 and the aligned deformations quantised to int16 in
    /// compressed archives (docs/FORMATS.md, "Packed grid"; a quarter of the size or less),
    /// checked by generating α = (0.5, …) with both models. Every command reads it as it reads
    /// the original.
    Pack {
        /// The model directory, or a shipped model's name (drop-4d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// The packed model's directory.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Print the summary as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The ablation of paper A, fig. 4, on the grids of TEST_DIR the model was not trained on.
    Eval {
        /// The model directory, or a shipped model's name (drop-4d).
        #[arg(long, value_name = "DIR|NAME", value_parser = cli::model_dir)]
        model: PathBuf,
        /// Directory of SDFs with 'alpha'.
        test: PathBuf,
        /// Also evaluate grids the model was trained on.
        #[arg(long)]
        include_training: bool,
        /// Also fit β to each sample by K Adam steps on the loss alone, starting from the
        /// parameter network's β: the lowest loss the deformations allow, the network's ceiling.
        #[arg(long, value_name = "K", default_value_t = 0)]
        fit_beta: usize,
        /// JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
}

/// The α of an `--alphas` file, one per line (comma- or space-separated; `#` comments), with
/// their line numbers.
fn read_alphas(path: &std::path::Path) -> anyhow::Result<Vec<(usize, Vec<f64>)>> {
    let text = liquid::io::read_to_string(path)?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| {
            let a = l
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|s| !s.is_empty())
                .map(|s| {
                    s.parse::<f64>().map_err(|_| {
                        anyhow::anyhow!("{}: line {}: '{s}' is not a number", path.display(), i + 1)
                    })
                })
                .collect::<anyhow::Result<_>>()?;
            Ok((i + 1, a))
        })
        .collect()
}

fn run(args: Args) -> anyhow::Result<()> {
    cli::setup(TOOL, &args.common)?;
    // generate and eval write their files all or nothing; fit keeps its checkpoints
    let whole = matches!(args.cmd, Cmd::Generate { .. } | Cmd::Eval { .. });
    let outputs = whole.then(liquid::io::OutputGroup::begin);
    let usage = |e: RunError| match e {
        RunError::Usage(m) => cli::usage(m),
        other => other.into(),
    };
    match args.cmd {
        Cmd::Fit {
            data,
            psi0,
            aligned,
            output,
            steps_param,
            steps_defo,
            batch,
            lr,
            gamma1,
            gamma2,
            tanh_width,
            hidden,
            hidden_defo,
            defo_res,
            channels,
            gradient,
            refinement,
            advection,
            val_fraction,
            val_every,
            checkpoint_every,
            resume,
            json,
        } => {
            cli::check_outputs(&[&data, &psi0, &aligned], &[("-o", &output)])?;
            if tanh_width.is_some_and(|w| !(w > 0.0))
                || hidden == 0
                || hidden_defo == 0
                || channels.contains(&0)
            {
                return Err(cli::usage(
                    "--tanh-width, --hidden, --hidden-defo and --channels must be positive",
                ));
            }
            let o = FitOptions {
                steps_param,
                steps_defo,
                batch,
                lr,
                gamma1,
                gamma2,
                tanh_width,
                hidden_param: hidden,
                hidden_defo,
                defo_res,
                channels,
                gradient,
                refinement,
                advection,
                val_fraction,
                val_every,
                checkpoint_every,
                resume,
                seed: args.common.seed,
            };
            let s = train::fit(&data, &psi0, &aligned, &output, &o).map_err(usage)?;
            log::info!(
                "{} training and {} validation samples, {} + {} steps in {:.1} s, final loss {}, validation {} -> {}",
                s.train,
                s.validation,
                s.steps_param,
                s.steps_defo,
                s.seconds,
                s.final_loss.map_or("-".into(), |l| format!("{l:.4e}")),
                s.final_val_loss.map_or("-".into(), |l| format!("{l:.4e}")),
                output.display()
            );
            if json {
                println!("{}", serde_json::to_string(&s)?);
            }
        }
        Cmd::Generate {
            vtk,
            model,
            alpha,
            alphas,
            output,
            mesh,
            vdb,
            advection,
        } => {
            let mut inputs = vec![model.as_path()];
            inputs.extend(alphas.as_deref());
            let mut outs = vec![("-o", output.as_path())];
            outs.extend(vdb.as_deref().map(|v| ("--vdb", v)));
            cli::check_outputs(&inputs, &outs)?;
            cli::vdb_name(vdb.as_deref())?;
            cli::side_outputs_need_a_name(&output, &[("--vtk", vtk.vtk), ("--mesh", mesh)])?;
            let (list, outs, dir) = match alphas {
                Some(f) => {
                    let lines = read_alphas(&f)?;
                    let mj: train::ModelJson =
                        liquid::io::read_model_json(&model.join(train::MODEL_JSON), "defo-train")?;
                    // each α against the model, naming the file and line
                    for (line, a) in &lines {
                        train::check_alpha(a, mj.net.n).map_err(|m| {
                            cli::usage(format!("{}: line {line}: {m}", f.display()))
                        })?;
                    }
                    let list: Vec<Vec<f64>> = lines.into_iter().map(|(_, a)| a).collect();
                    if list.is_empty() {
                        return Err(cli::usage(format!("{}: lists no alpha", f.display())));
                    }
                    let outs = (0..list.len())
                        .map(|i| output.join(format!("sdf_{i:05}.npz")))
                        .collect();
                    (list, outs, Some(output.as_path()))
                }
                None => (vec![alpha], vec![output.clone()], None),
            };
            let secs = train::generate(
                &model,
                &list,
                &outs,
                dir,
                vtk.vtk,
                mesh,
                vdb.as_deref(),
                advection,
            )
            .map_err(usage)?;
            log::info!(
                "{} SDF(s), {:.1} ms each (networks + deformation) -> {}",
                list.len(),
                1e3 * secs,
                output.display()
            );
        }
        Cmd::Serve { model, port, bind } => {
            let o = liquid::defo::serve::ServeOptions {
                bind,
                port,
                connections: 64,
            };
            liquid::defo::serve::serve(&model, &o, |url| {
                println!("{url}");
                log::info!("serving {} at {url} (Ctrl-C ends it)", model.display());
            })
            .map_err(usage)?;
        }
        Cmd::Pack {
            model,
            output,
            json,
        } => {
            cli::check_outputs(&[&model], &[("-o", &output)])?;
            let s = train::pack(&model, &output).map_err(usage)?;
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                let mb = |b: u64| b as f64 / 1e6;
                println!(
                    "{}: {:.1} MB -> {:.1} MB; generated SDF at alpha = 0.5 differs by at most {:.2e} ({:.4} cells)",
                    output.display(),
                    mb(s.bytes_before),
                    mb(s.bytes_after),
                    s.generated_max_diff,
                    s.generated_max_diff_cells
                );
                for g in &s.grids {
                    println!(
                        "  {}: quantisation error at most {:.2e}",
                        g.file, g.max_error
                    );
                }
            }
        }
        Cmd::Eval {
            model,
            test,
            include_training,
            fit_beta,
            json,
        } => {
            let r = train::eval(&model, &test, include_training, fit_beta).map_err(usage)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                let pct =
                    |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v));
                let num = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
                println!(
                    "paper A, fig. 4 ablation on {} held-out SDFs (tanh width {}):",
                    r.samples, r.tanh_width
                );
                println!(
                    "{:<34} {:>12} {:>12}",
                    "method", "mean loss", "of undeformed"
                );
                println!(
                    "{:<34} {:>12.4} {:>12}",
                    "undeformed psi0", r.undeformed, "100.0%"
                );
                println!(
                    "{:<34} {:>12.4} {:>12}",
                    "parameter network",
                    r.parameter_network,
                    pct(Some(r.parameter_network_fraction))
                );
                println!(
                    "{:<34} {:>12.4} {:>12}",
                    "full (parameter + deformation)",
                    r.full,
                    pct(Some(r.full_fraction))
                );
                if r.fitted_beta.is_some() {
                    println!(
                        "{:<34} {:>12} {:>12}",
                        "beta fitted per sample (ceiling)",
                        num(r.fitted_beta),
                        pct(r.fitted_beta_fraction)
                    );
                }
                println!(
                    "{:<34} {:>12} {:>12}",
                    "PCA, mean + 4 eigenvectors",
                    num(r.pca),
                    pct(r.pca_fraction)
                );
                println!(
                    "{:<34} {:>12} {:>12}",
                    "interpolation of the corner SDFs",
                    num(r.interpolation),
                    pct(r.interpolation_fraction)
                );
            }
        }
    }
    if let Some(g) = outputs {
        g.commit()?;
    }
    Ok(())
}

liquid::tool_main!(TOOL, Args, run);
