//! The bevdilation command line.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use bevdilation::model::detector::Detector;
use bevdilation::model::profile::{Profile, SyntheticFrame};
use bevdilation::model::weights::{format_table, table};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::matmul::MatmulCore;
use bevdilation::ops::self_checks;
use bevdilation::{Error, Gpu, Result};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(version, about = "BEVDilation LiDAR-camera 3D detection on any GPU through wgpu")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the GPU adapters, open the preferred one (BEVDILATION_ADAPTER=<name substring> picks
    /// another) and run every operator once against its CPU reference, printing pass/fail and GPU time.
    Devices,
    /// Print the table of every weight tensor the model reads for a config (key, shape, dtype,
    /// layout), or check a safetensors file against it (--check): lists what is missing,
    /// unexpected, misshaped, of an unsupported dtype or truncated; exits non-zero on any problem.
    Weights {
        /// The model configuration (configs/*.json).
        #[arg(long)]
        config: PathBuf,
        /// A safetensors file to check instead of printing the table.
        #[arg(long, value_name = "WEIGHTS")]
        check: Option<PathBuf>,
        /// Only entries whose key starts with this prefix are weights (stripped before matching),
        /// e.g. `weights/` for the golden files.
        #[arg(long, default_value = "")]
        prefix: String,
    },
    /// Profile the whole detector on a synthetic frame (a structured LiDAR sweep, random images on a
    /// nuScenes-like camera ring): a warm-up frame, then --frames frames; prints per stage the GPU
    /// milliseconds (timestamps inside the frame's one submission where the adapter has them), share,
    /// FLOPs and GFLOP/s, then wall time per frame, frames/s, host<->device syncs per frame, peak GPU
    /// memory and anything dropped for want of room.
    Bench {
        /// The model configuration (configs/*.json).
        #[arg(long)]
        config: PathBuf,
        /// Trained weights (safetensors); without it the detector runs on deterministic random
        /// weights (`Weights::random`, seed 0), which the output says.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Profiled frames after the warm-up frames.
        #[arg(long, default_value_t = 3)]
        frames: usize,
        /// Unprofiled frames run first (lazy driver work, caches); 0 profiles the very first frame.
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        /// LiDAR points in the synthetic frame.
        #[arg(long, default_value_t = 250_000)]
        points: usize,
    },
}

fn bench(config: &Path, weights: Option<&Path>, frames: usize, warmup: usize, points: usize) -> Result<bool> {
    let t = std::time::Instant::now();
    let cfg = Config::load(config)?;
    let w = match weights {
        Some(path) => Weights::load(path, &cfg)?,
        None => {
            println!("weights: RANDOM (Weights::random seed 0; no --weights given): timings only, no meaningful boxes");
            Weights::random(&cfg, 0)
        }
    };
    let input = SyntheticFrame::new(&cfg, points, 1);
    let gpu = Gpu::new()?;
    let detector = Detector::new(&gpu, cfg, &w, input.rig()?, points)?;
    println!(
        "built {} on {} in {:.1} s ({} kernels per frame)",
        detector.config().name,
        gpu.info().name,
        t.elapsed().as_secs_f64(),
        detector.kernels().len()
    );
    let profile = Profile::measure(&gpu, &detector, &input.frame(), warmup, frames)?;
    println!("{profile}");
    Ok(true)
}

fn weights(config: &Path, check: Option<&Path>, prefix: &str) -> Result<bool> {
    let cfg = Config::load(config)?;
    let (text, ok) = match check {
        None => (format_table(&table(&cfg)), true),
        Some(path) => match Weights::inspect(path, &cfg, prefix) {
            (Some(w), report) => {
                let mut t = format!("{}: OK, {} tensors for `{}`\n", path.display(), w.len(), cfg.name);
                if !report.ignored.is_empty() {
                    t += &format!("{}\n", report.ignored_summary());
                }
                (t, true)
            }
            (None, report) => (format!("{report}\n"), false),
        },
    };
    // A closed pipe (`| head`) is not an error.
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Error::Invalid(format!("writing stdout: {e}"))),
        _ => Ok(ok),
    }
}

fn devices() -> Result<bool> {
    println!("Adapters (in preference order):");
    for info in Gpu::adapters() {
        println!(
            "  {} ({:?}, {:?}, driver {} {})",
            info.name, info.device_type, info.backend, info.driver, info.driver_info
        );
    }
    let gpu = Gpu::new()?;
    let l = gpu.limits();
    println!(
        "\nUsing {} — subgroup size {:?}, timestamps {}, f16 {}, max storage binding {} MiB, max workgroups/dim {}",
        gpu.info().name,
        gpu.subgroup_size(),
        gpu.has_timestamps(),
        gpu.features().contains(wgpu::Features::SHADER_F16),
        l.max_storage_buffer_binding_size >> 20,
        l.max_compute_workgroups_per_dimension,
    );
    println!("Matmul core: {:?}\n", MatmulCore::for_gpu(&gpu));
    println!(
        "{:<52} {:>6} {:>12} {:>20} {:>10}",
        "operator check", "result", "max |err|", "tolerance abs/rel", "GPU ms"
    );
    let mut all_ok = true;
    for check in self_checks() {
        match check(&gpu) {
            Ok(c) => {
                all_ok &= c.passed;
                println!(
                    "{:<52} {:>6} {:>12.3e} {:>20} {:>10.3}",
                    c.op,
                    if c.passed { "pass" } else { "FAIL" },
                    c.max_abs_err,
                    format!("{:.0e}/{:.0e}", c.tol.abs, c.tol.rel),
                    c.gpu_ms
                );
            }
            Err(e) => {
                all_ok = false;
                println!("{:<52} {:>6} {e}", "(check failed to run)", "FAIL");
            }
        }
    }
    println!("\n{}", if all_ok { "All operators match their CPU references." } else { "Some operators FAILED." });
    Ok(all_ok)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Devices => devices(),
        Command::Weights { config, check, prefix } => weights(&config, check.as_deref(), &prefix),
        Command::Bench { config, weights, frames, warmup, points } => {
            bench(&config, weights.as_deref(), frames, warmup, points)
        }
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
