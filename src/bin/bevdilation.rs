//! The bevdilation command line.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use bevdilation::eval::{evaluate_files, DetectionConfig};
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
    /// Evaluate a detection results file (the official submission format) on a nuScenes split with the
    /// official detection metric (nuscenes-devkit's `detection_cvpr_2019` rules): per-class AP at 0.5/1/2/4 m,
    /// mATE, mASE, mAOE, mAVE, mAAE and NDS. Prints the table and writes DIR/metrics_summary.json in the
    /// devkit's layout (undefined values as null).
    Eval {
        /// The results JSON (`{"meta": …, "results": {sample_token: [boxes]}}`).
        #[arg(long)]
        results: PathBuf,
        /// The nuScenes dataset root (holding the version folder of JSON tables).
        #[arg(long, value_name = "ROOT")]
        nuscenes: PathBuf,
        /// The dataset version folder, e.g. v1.0-mini or v1.0-trainval.
        #[arg(long, default_value = "v1.0-trainval")]
        version: String,
        /// The split: train, val, test, mini_train, mini_val, train_detect, train_track, or a custom split
        /// of ROOT/VERSION/splits.json.
        #[arg(long, default_value = "val")]
        split: String,
        /// Where to write metrics_summary.json.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

fn eval(results: &Path, root: &Path, version: &str, split: &str, out: &Path) -> Result<bool> {
    let cfg = DetectionConfig::cvpr_2019();
    let (metrics, counts) = evaluate_files(results, root, version, split, &cfg)?;
    println!(
        "{split} of {version}: {} of {} GT boxes and {} of {} predicted boxes kept after the range, points and \
         bike-rack filters\n",
        counts.gt_kept, counts.gt_loaded, counts.pred_kept, counts.pred_loaded
    );
    print!("{}", metrics.table());
    metrics.write_summary(out)?;
    println!("\nWrote {}", out.join("metrics_summary.json").display());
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
        Command::Eval { results, nuscenes, version, split, out } => eval(&results, &nuscenes, &version, &split, &out),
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
