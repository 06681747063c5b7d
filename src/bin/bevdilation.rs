//! The bevdilation command line.

use std::process::ExitCode;

use bevdilation::ops::matmul::MatmulCore;
use bevdilation::ops::self_checks;
use bevdilation::{Gpu, Result};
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
