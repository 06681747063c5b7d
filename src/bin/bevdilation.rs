//! The bevdilation command line.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
    /// Write synthetic frames: random nuScenes-class boxes on a ground plane (z = 0 in the ego frame),
    /// seen by a 32-beam spinning LiDAR over several sweeps and by the config's cameras in a
    /// nuScenes-like rig. Frame i goes to OUT/<i as 6 digits>/ (frame.json, points.bin, one PNG per
    /// camera, gt.json with the boxes and their key-sweep LiDAR point counts) and uses seed SEED + i,
    /// so disjoint seed ranges give disjoint frames.
    Synth {
        /// The model configuration (configs/*.json): classes, point-cloud range, cameras and image size.
        #[arg(long)]
        config: PathBuf,
        /// The directory to write the frames into (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// How many frames to write.
        #[arg(long, default_value_t = 1)]
        frames: usize,
        /// Seed of the first frame.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// LiDAR sweeps per frame (the key sweep and earlier ones, 0.05 s apart).
        #[arg(long, default_value_t = 10)]
        sweeps: usize,
        /// LiDAR azimuth steps per revolution.
        #[arg(long, default_value_t = 1080)]
        azimuth_steps: usize,
    },
}

fn synth(config: &Path, out: &Path, frames: usize, seed: u64, sweeps: usize, azimuth_steps: usize) -> Result<bool> {
    use bevdilation::synth::{synth_frame, write_frame, LidarParams, SynthParams};
    let cfg = Config::load(config)?;
    let params =
        SynthParams { lidar: LidarParams { sweeps, azimuth_steps, ..LidarParams::default() }, ..Default::default() };
    let start = std::time::Instant::now();
    let (mut points, mut boxes) = (0, 0);
    for i in 0..frames {
        let (frame, gt) = synth_frame(&cfg, &params, seed.wrapping_add(i as u64))?;
        points += frame.num_points();
        boxes += gt.boxes.len();
        write_frame(&out.join(format!("{i:06}")), &frame, &gt)?;
    }
    println!(
        "wrote {frames} synthetic frames for `{}` to {} ({} points and {} boxes per frame on average, {:.2} s per frame)",
        cfg.name,
        out.display(),
        points / frames.max(1),
        boxes / frames.max(1),
        start.elapsed().as_secs_f64() / frames.max(1) as f64
    );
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
        Command::Synth { config, out, frames, seed, sweeps, azimuth_steps } => {
            synth(&config, &out, frames, seed, sweeps, azimuth_steps)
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
