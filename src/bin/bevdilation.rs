//! The bevdilation command line.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

/// When the process started: the time to the first detections is measured from here.
static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();

fn seconds_since_start() -> f64 {
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// Saves the driver's compiled pipelines for the next process (after the first frame, when
/// every pipeline has been created and dispatched); a failure only costs the next start its speed.
fn save_pipeline_cache(gpu: &Gpu) {
    if let Err(e) = gpu.save_pipeline_cache() {
        eprintln!("warning: pipeline cache not saved: {e}");
    }
}

/// One line on the first frame: when its detections were read back, and what it paid the driver.
fn first_frame_line(since_start_s: f64, build_s: f64, first_ms: f64) -> String {
    format!(
        "first detections {since_start_s:.2} s after process start (detector built in {build_s:.2} s, first frame {:.0} ms \
         wall: it includes the driver's compile of each pipeline at its first dispatch)",
        first_ms
    )
}

use bevdilation::bev_png::{self, BevScene};
use bevdilation::camera_png::{self, CameraPng};
use bevdilation::checks::self_checks;
use bevdilation::detections::DetectionsFile;
use bevdilation::eval::results::{keep_top_scores, Results, Submission, SubmissionBox};
use bevdilation::eval::{evaluate_files, split_sample_tokens, DetectionConfig};
use bevdilation::files::{check_output_dir, check_output_file, safe_file_name};
use bevdilation::frame::FrameData;
use bevdilation::model::corruption::{Corruption, DepthNoise, DepthNoiseMode, MisalignNoise, Misalignment};
use bevdilation::model::detector::{Detector, DetectorOptions};
use bevdilation::model::profile::{gemm_gflops, KernelTable, Profile, SyntheticFrame};
use bevdilation::model::weights::{format_table, table};
use bevdilation::model::{Config, Weights};
use bevdilation::nuscenes::{frames, quaternion, NuScenes, Sample};
use bevdilation::ops::matmul::MatmulCore;
use bevdilation::{Error, Gpu, Result};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(version, about = "BEVDilation LiDAR-camera 3D detection on any GPU through wgpu")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per run: the size of the `detect` variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// List the adapters and run every operator against its CPU reference.
    ///
    /// List the GPU adapters, open the preferred one (BEVDILATION_ADAPTER=<name substring> picks
    /// another) and run every operator once against its CPU reference, printing pass/fail and GPU time.
    Devices,
    /// Run a built-in synthetic scene through the built-in trained tiny model.
    ///
    /// The embedded default: a built-in synthetic scene (LiDAR sweeps and camera images ray-cast from
    /// boxes on a ground plane) run through the tiny config on the GPU. Writes OUT/detections.json,
    /// OUT/bev.png (ground truth dashed beside the detections) and the scene as a frame directory
    /// OUT/frame (for `bevdilation detect`). Its weights are built in: the tiny config trained on
    /// synthetic scenes (configs/bevdilation-tiny-synth.safetensors). It prints and draws the detections
    /// scoring at least 0.3 (detections.json holds them all).
    Demo {
        /// The folder to write into (created if needed).
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
        /// Seed of the synthetic scene.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Print a config's weight table, or check a safetensors file against it.
    ///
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
        /// Instead: write deterministic RANDOM weights for the config (`Weights::random`) to this
        /// safetensors file, e.g. to try `detect` or tools/robustness.sh before trained weights exist.
        #[arg(long, value_name = "FILE", conflicts_with = "check")]
        write_random: Option<PathBuf>,
        /// With --write-random: the seed.
        #[arg(long, default_value_t = 0, requires = "write_random")]
        seed: u64,
    },
    /// Detect objects in a frame, a folder of frames or a nuScenes split.
    ///
    /// Run the detector on one frame directory (--frame), on every frame directory under a folder
    /// (--frames) or on every sample of a nuScenes split (--nuscenes) and write the detections as JSON: `{"boxes": [{"label", "label_id", "score",
    /// "center": [x, y, z_bottom], "size": [dx, dy, dz], "yaw", "velocity": [vx, vy]}, ...],
    /// "timing_ms": {...}}`, ego frame, scores descending (docs/frame-format.md holds both the frame and
    /// the detections format; docs/cli.md every flag).
    Detect {
        /// The model configuration (configs/*.json); the frames' cameras must be its `camera.names`.
        #[arg(long)]
        config: PathBuf,
        /// The weights: a safetensors file with the official key names for this config.
        #[arg(long)]
        weights: PathBuf,
        /// Only entries whose key starts with this prefix are weights (stripped before matching),
        /// e.g. `weights/` for the golden files.
        #[arg(long, default_value = "")]
        prefix: String,
        /// One frame directory (frame.json, the points file and one image per camera).
        #[arg(
            long,
            value_name = "DIR",
            required_unless_present_any = ["frames", "nuscenes"],
            conflicts_with_all = ["frames", "nuscenes"]
        )]
        frame: Option<PathBuf>,
        /// A folder of frames: every subdirectory holding a frame.json, processed in sorted order with a
        /// progress bar; needs --out-dir.
        #[arg(long, value_name = "DIR_OF_FRAMES", requires = "out_dir", conflicts_with = "nuscenes")]
        frames: Option<PathBuf>,
        /// A nuScenes dataset root (official layout: the version folder of JSON tables, samples/, sweeps/):
        /// builds every sample of --split as the original pipeline does (the key LiDAR sweep and the --sweeps
        /// earlier ones in the ego frame at the CAM_FRONT timestamp, the cameras with their calibration; see
        /// `nuscenes::frames`), in scene order then time order, with a progress bar; needs --out-dir, which
        /// receives `<sample token>.json` per sample and results_nusc.json.
        #[arg(long, value_name = "ROOT", requires = "out_dir")]
        nuscenes: Option<PathBuf>,
        /// With --nuscenes: the dataset version folder, e.g. v1.0-mini or v1.0-trainval.
        #[arg(long, default_value = "v1.0-trainval", requires = "nuscenes")]
        version: String,
        /// With --nuscenes: the split (train, val, test, mini_train, mini_val, ..., or a custom split of
        /// ROOT/VERSION/splits.json).
        #[arg(long, default_value = "val", requires = "nuscenes")]
        split: String,
        /// With --nuscenes: earlier LiDAR readings joined to each key sweep (the original: 10).
        #[arg(long, default_value_t = 10, requires = "nuscenes")]
        sweeps: usize,
        /// With --frame: the detections file to write (default: print the JSON to stdout).
        #[arg(long, value_name = "FILE", conflicts_with = "frames")]
        out: Option<PathBuf>,
        /// With --frames: the folder (created if needed) receiving one `<frame directory name>.json` per frame,
        /// and `results_nusc.json` (the nuScenes submission format, boxes in the global frame) when every
        /// frame carries a `sample_token` and a frame-level `ego2global`.
        #[arg(long, value_name = "DIR", conflicts_with = "frame")]
        out_dir: Option<PathBuf>,
        /// Room for this many points per frame (default: the largest frame's point count).
        #[arg(long)]
        max_points: Option<usize>,
        /// With --frame: also write every named intermediate (docs/model.md §7) to this safetensors
        /// file (sparse tensors with their valid rows, sorted by coordinates).
        #[arg(long, value_name = "FILE", conflicts_with = "frames")]
        dump: Option<PathBuf>,
        /// With --frame: also draw the bird's-eye view to this PNG: LiDAR points, original voxels,
        /// SVDB-dilated cells and the boxes with headings, coloured by class.
        #[arg(long, value_name = "FILE", conflicts_with = "frames")]
        bev_png: Option<PathBuf>,
        /// Also draw every camera's image with the detections projected on it (12 edges, a cross on the
        /// front face, class colours, the score) to DIR/<camera name>.png, and DIR/mosaic.png (the cameras
        /// in the nuScenes layout beside the bird's-eye view). With --frames or --nuscenes: one sub-folder
        /// DIR/<frame name>/ per frame (the name of its detections file). See docs/visualization.md.
        #[arg(long, value_name = "DIR")]
        camera_png: Option<PathBuf>,
        /// With --camera-png: draw only the detections scoring at least this (the detector keeps every
        /// proposal).
        #[arg(long, default_value_t = 0.3, requires = "camera_png")]
        camera_min_score: f32,
        /// Store the weights of the matrix products (Linear, conv2d, conv_transpose2d, sparse conv) as f16:
        /// half their memory, f32 arithmetic, each weight rounded to 11 significant bits. Biases, norms
        /// and small tensors stay f32.
        #[arg(long)]
        f16_weights: bool,
        #[command(flatten)]
        corruption: CorruptionArgs,
    },
    /// Score detections with the nuScenes detection metric (mAP, NDS, ...).
    ///
    /// Evaluate detections with the official nuScenes detection metric (nuscenes-devkit's `detection_cvpr_2019`
    /// rules): per-class AP at 0.5/1/2/4 m, mATE, mASE, mAOE, mAVE, mAAE and NDS. Prints the table and writes
    /// DIR/metrics_summary.json in the devkit's layout (undefined values as null). Either a results file (the
    /// official submission format) on a nuScenes split (--results, --nuscenes), or synthetic frames
    /// (--frames, --detections): the ground truth of each frame directory's gt.json against
    /// DETECTIONS/<frame directory name>.json as `detect --frames --out-dir` writes it, ego frame (identity
    /// ego poses): class ranges from the ego origin, GT boxes without LiDAR points dropped, at most 500
    /// detections per frame, the same matching, AP, TP errors and NDS. Synthetic GT has no attributes: both
    /// sides get the export's default attribute rule (from class and xy speed), so mAAE is the share of
    /// matches whose speed lies on the other side of 0.2 m/s than the GT's (undefined for cones and barriers).
    Eval {
        /// The results JSON (`{"meta": …, "results": {sample_token: [boxes]}}`).
        #[arg(long, required_unless_present = "frames", requires = "nuscenes", conflicts_with = "frames")]
        results: Option<PathBuf>,
        /// The nuScenes dataset root (holding the version folder of JSON tables).
        #[arg(long, value_name = "ROOT", requires = "results")]
        nuscenes: Option<PathBuf>,
        /// The dataset version folder, e.g. v1.0-mini or v1.0-trainval.
        #[arg(long, default_value = "v1.0-trainval")]
        version: String,
        /// The split: train, val, test, mini_train, mini_val, train_detect, train_track, or a custom split
        /// of ROOT/VERSION/splits.json.
        #[arg(long, default_value = "val")]
        split: String,
        /// A folder of synthetic frame directories (`bevdilation synth`), each with its gt.json.
        #[arg(long, value_name = "DIR", requires = "detections")]
        frames: Option<PathBuf>,
        /// With --frames: the folder of detections files, one `<frame directory name>.json` per frame.
        #[arg(long, value_name = "DIR", requires = "frames")]
        detections: Option<PathBuf>,
        /// Where to write metrics_summary.json (needed with --results; with --frames the default is the
        /// --detections folder).
        #[arg(long, value_name = "DIR", required_unless_present = "frames")]
        out: Option<PathBuf>,
    },
    /// Write synthetic frames with ground truth.
    ///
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
    /// Profile the whole detector: per-stage GPU time, FLOPs, syncs, memory.
    ///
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
        /// Profiled frames after the warm-up frames; 0 builds the detector only (with --memory: where
        /// the memory of the built detector goes, without running a frame).
        #[arg(long, default_value_t = 3)]
        frames: usize,
        /// Unprofiled frames run first (lazy driver work, caches); 0 profiles the very first frame.
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        /// LiDAR points in the synthetic frame.
        #[arg(long, default_value_t = 250_000)]
        points: usize,
        /// Time the depth noise of the robustness protocol too (see `detect --depth-noise`).
        #[arg(long, value_name = "KIND")]
        depth_noise: Option<DepthNoiseArg>,
        /// Also print the storage memory by stage (scope), at the peak, and the 15 largest buffers.
        #[arg(long)]
        memory: bool,
        /// Also print the N kernels (by stage and label) that take the most GPU time: one more frame,
        /// each kernel in its own pass between timestamps.
        #[arg(long, value_name = "N")]
        kernels: Option<usize>,
        /// Skip the same-process GEMM 1024^3 whose rate the "of GEMM" columns divide by.
        #[arg(long)]
        no_gemm: bool,
        /// Store the weights of the matrix products (Linear, conv2d, conv_transpose2d, sparse conv) as f16:
        /// half their memory, f32 arithmetic, each weight rounded to 11 significant bits. Biases, norms
        /// and small tensors stay f32.
        #[arg(long)]
        f16_weights: bool,
    },
}

/// The depth-noise kinds of the robustness protocol.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum DepthNoiseArg {
    /// A one-hot at a random depth bin.
    OneHot,
    /// A random distribution (uniform values over their sum).
    Random,
}

impl DepthNoiseArg {
    fn mode(self) -> DepthNoiseMode {
        match self {
            DepthNoiseArg::OneHot => DepthNoiseMode::OneHot,
            DepthNoiseArg::Random => DepthNoiseMode::Random,
        }
    }
}

/// The robustness protocol of the paper's Table 4 (`model::corruption`; docs/robustness.md).
#[derive(clap::Args, Clone, Debug)]
struct CorruptionArgs {
    /// Corrupt the depth distribution `img.depth_prob` (after the softmax, before the lift-splat): a
    /// pixel's distribution becomes a one-hot at a random bin or a random normalised distribution.
    #[arg(long, value_name = "KIND")]
    depth_noise: Option<DepthNoiseArg>,
    /// With --depth-noise: the share of pixels corrupted, drawn per frame.
    #[arg(long, value_name = "SHARE", default_value_t = 1.0, requires = "depth_noise")]
    depth_noise_fraction: f64,
    /// Spatial misalignment as Dong et al. 2023 (`spatial_alignment_noise`): Gaussian noise on each camera's
    /// camera-to-ego rotation entries (sigma 0.004 x severity) and translation (sigma 0.04 m x severity),
    /// drawn per frame and camera; severity 1-5, 5 when given without a value.
    #[arg(long, value_name = "SEVERITY", num_args = 0..=1, default_missing_value = "5", conflicts_with = "misalign_rigid")]
    misalign: Option<u8>,
    /// Spatial misalignment of an exact size instead: each camera rotated by DEG degrees about a random axis
    /// and shifted by M metres in a random direction, per frame.
    #[arg(long, value_name = "DEG,M", value_parser = parse_rigid, allow_hyphen_values = true)]
    misalign_rigid: Option<(f64, f64)>,
    /// With a misalignment: keep the LiDAR depth maps on the true calibration (default: the misaligned
    /// calibration is used everywhere, depth maps, lift-splat and the head's image sampling).
    #[arg(long)]
    misalign_keep_depth_maps: bool,
    /// The seed of every corruption draw (with the frame's index in the run).
    #[arg(long, value_name = "N", default_value_t = 0)]
    corruption_seed: u64,
}

/// `DEG,M` of --misalign-rigid.
fn parse_rigid(s: &str) -> std::result::Result<(f64, f64), String> {
    let parts: Vec<&str> = s.split(',').collect();
    let num = |p: &str| p.trim().parse::<f64>().map_err(|e| format!("`{p}`: {e}"));
    match parts[..] {
        [a, m] => Ok((num(a)?, num(m)?)),
        _ => Err(format!("`{s}`: want DEG,M (degrees and metres, e.g. 1,0.1)")),
    }
}

impl CorruptionArgs {
    /// The corruption asked for; `None` when clean.
    fn corruption(&self) -> Result<Option<Corruption>> {
        let noise = match (self.misalign, self.misalign_rigid) {
            (Some(severity), _) => Some(MisalignNoise::Benchmark { severity }),
            (None, Some((angle_deg, translation_m))) => Some(MisalignNoise::Rigid { angle_deg, translation_m }),
            (None, None) => None,
        };
        if noise.is_none() && self.misalign_keep_depth_maps {
            return Err(Error::Invalid("--misalign-keep-depth-maps needs --misalign or --misalign-rigid".into()));
        }
        let c = Corruption {
            depth_noise: self.depth_noise.map(|k| DepthNoise { mode: k.mode(), fraction: self.depth_noise_fraction }),
            misalignment: noise.map(|noise| Misalignment { noise, depth_maps: !self.misalign_keep_depth_maps }),
            seed: self.corruption_seed,
        };
        c.validate()?;
        Ok((!c.is_off()).then_some(c))
    }
}

/// What `detect` was asked to do.
struct DetectArgs {
    config: PathBuf,
    weights: PathBuf,
    prefix: String,
    max_points: Option<usize>,
    dump: Option<PathBuf>,
    bev_png: Option<PathBuf>,
    camera_png: Option<CameraPng>,
    f16_weights: bool,
    corruption: Option<Corruption>,
}

/// The loaded model, the detector built for the first frame's rig (later frames with other
/// calibrations rebuild the calibration-dependent parts, see `Detector::set_rig`).
struct Session {
    detector: Detector,
    setup_ms: f64,
    dump: Option<PathBuf>,
    bev_png: Option<PathBuf>,
    camera_png: Option<CameraPng>,
    frames_done: usize,
}

impl Session {
    fn new(args: &DetectArgs, first: &FrameData, max_points: usize) -> Result<Session> {
        let t = Instant::now();
        let cfg = Config::load(&args.config)?;
        let weights = match Weights::inspect(&args.weights, &cfg, &args.prefix) {
            (Some(w), _) => w,
            (None, report) => {
                let why = match (&report.fatal, &report.prefix_hint) {
                    (Some(fatal), _) => fatal.clone(),
                    (None, Some(p)) => format!("the keys sit under `{p}`: pass --prefix {p}"),
                    (None, None) => format!(
                        "{} problems ({} missing, {} misshaped); `bevdilation weights --config {} --check {}` lists them",
                        report.problems(),
                        report.missing.len(),
                        report.misshaped.len(),
                        args.config.display(),
                        args.weights.display()
                    ),
                };
                return Err(Error::Invalid(format!(
                    "{}: not weights for config `{}`: {why}",
                    args.weights.display(),
                    cfg.name
                )));
            }
        };
        let gpu = Arc::new(Gpu::new()?);
        // The first frame's rig; each frame's calibration is compared with the prepared one.
        let first_rig = Detector::rig_for(&cfg, first)?;
        // The debugging outputs read the frame's intermediates back: they need unshared buffers.
        let share_activations = args.dump.is_none() && args.bev_png.is_none();
        let options = DetectorOptions {
            share_activations,
            weights_f16: args.f16_weights,
            max_points: Some(max_points.max(1)),
            ..Default::default()
        };
        let mut detector = Detector::with_rig(gpu, cfg, &weights, first_rig, options)?;
        if let Some(c) = &args.corruption {
            detector.set_corruption(Some(*c))?;
            eprintln!("robustness protocol: {c:?} (frame index = order of the frames in this run)");
        }
        let (dump, bev_png, camera_png) = (args.dump.clone(), args.bev_png.clone(), args.camera_png.clone());
        let setup_ms = t.elapsed().as_secs_f64() * 1e3;
        Ok(Session { detector, setup_ms, dump, bev_png, camera_png, frames_done: 0 })
    }

    /// Runs one frame; `read_ms` is the time its files took to read and decode; `name` names the frame
    /// in a many-frame run (its pictures' sub-folder).
    fn detect(&mut self, frame: &FrameData, read_ms: f64, name: Option<&str>) -> Result<DetectionsFile> {
        let t = Instant::now();
        let (det, timing) = self.detector.detect_raw(frame)?;
        for warning in det.report.warnings() {
            eprintln!("warning: {warning}");
        }
        let mut file = DetectionsFile::from_detections(&det, &self.detector.config().classes)?;
        let total = t.elapsed().as_secs_f64() * 1e3;
        for (k, v) in [
            ("read_frame", read_ms),
            ("rig_rebuild", timing.rig_rebuild_ms),
            ("upload", timing.upload_ms),
            ("gpu_and_readback", timing.gpu_ms),
            ("detect_total", total),
        ] {
            file.timing_ms.insert(k.to_string(), v);
        }
        if self.frames_done == 0 {
            let since_start = seconds_since_start();
            file.timing_ms.insert("first_detections_since_start".to_string(), since_start * 1e3);
            eprintln!("{}", first_frame_line(since_start, self.setup_ms / 1e3, total));
            save_pipeline_cache(self.detector.gpu());
        }
        self.frames_done += 1;
        // The detector still holds this frame's intermediates: the debugging outputs read them back.
        if let Some(path) = &self.dump {
            let names = self.detector.dump_intermediates(path)?;
            eprintln!("{} intermediates -> {}", names.len(), path.display());
        }
        let mut scene = None;
        if let Some(path) = &self.bev_png {
            let s = scene.insert(BevScene::from_detector(&self.detector, &frame.points, &det)?);
            bev_png::write(path, s)?;
            eprintln!("bird's-eye view -> {}", path.display());
        }
        if let Some(pictures) = &self.camera_png {
            let t = Instant::now();
            let scene = scene.unwrap_or_else(|| BevScene::new(self.detector.config(), &frame.points, &det));
            let dir = pictures.write(self.detector.config(), frame, scene, name)?;
            file.timing_ms.insert("camera_png".to_string(), t.elapsed().as_secs_f64() * 1e3);
            if name.is_none() {
                eprintln!("camera pictures -> {}", dir.display());
            }
        }
        Ok(file)
    }
}

fn detect_one(args: &DetectArgs, dir: &Path, out: Option<&Path>) -> Result<bool> {
    let cfg = Config::load(&args.config)?;
    if !dir.is_dir() {
        return Err(Error::Invalid(format!("{}: no such frame directory", dir.display())));
    }
    // Every output is checked writable before the GPU work.
    for path in [out, args.dump.as_deref(), args.bev_png.as_deref()].into_iter().flatten() {
        check_output_file(path)?;
    }
    let t = Instant::now();
    let frame = FrameData::read(dir, &cfg)?;
    let read_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut session = Session::new(args, &frame, args.max_points.unwrap_or(frame.num_points()))?;
    let mut file = session.detect(&frame, read_ms, None)?;
    file.timing_ms.insert("setup".to_string(), session.setup_ms);
    match out {
        Some(path) => {
            file.write(path)?;
            eprintln!("{}: {} boxes -> {}", dir.display(), file.boxes.len(), path.display());
        }
        None => print_stdout(&file.to_json())?,
    }
    Ok(true)
}

/// Every subdirectory of `root` holding a frame.json, sorted by name.
fn frame_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(root).map_err(|e| Error::Invalid(format!("{}: {e}", root.display())))?;
    let mut dirs = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| Error::Invalid(format!("{}: {e}", root.display())))?.path();
        if path.join("frame.json").is_file() {
            dirs.push(path);
        }
    }
    dirs.sort();
    if dirs.is_empty() {
        return Err(Error::Invalid(format!("{}: no subdirectory holds a frame.json", root.display())));
    }
    Ok(dirs)
}

fn detect_many(args: &DetectArgs, root: &Path, out_dir: &Path) -> Result<bool> {
    let cfg = Config::load(&args.config)?;
    let dirs = frame_dirs(root)?;
    // A frame whose files cannot be counted is left out of the sizing: reading it fails the same way,
    // and that frame alone is reported and skipped.
    let max_points = match args.max_points {
        Some(n) => n,
        None => {
            dirs.iter().filter_map(|d| FrameData::count_points(d, cfg.lidar.point_features).ok()).max().unwrap_or(0)
        }
    };
    let sources = dirs
        .iter()
        .map(|dir| FrameSource {
            name: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            what: "frame directory name",
            load: Box::new(|| FrameData::read(dir, &cfg)),
        })
        .collect();
    run_frames(args, &cfg, sources, max_points, out_dir)
}

/// `detect --nuscenes`: every sample of the split, in scene order (as the scenes first appear in the sample
/// table) then time order, built by `nuscenes::frames::build_frame` and run as `--frames` runs its frames.
fn detect_nuscenes(
    args: &DetectArgs,
    root: &Path,
    version: &str,
    split: &str,
    sweeps: usize,
    out_dir: &Path,
) -> Result<bool> {
    let cfg = Config::load(&args.config)?;
    frames::check_sweeps(sweeps)?;
    check_output_dir(out_dir)?;
    let nusc = NuScenes::load(root, version)?;
    let tokens = split_sample_tokens(&nusc, split)?;
    let mut samples: Vec<&Sample> = tokens.iter().filter_map(|t| nusc.sample_by_token(t)).collect();
    let mut scene_rank: Vec<&str> = Vec::new();
    for s in &samples {
        if !scene_rank.contains(&s.scene_token.as_str()) {
            scene_rank.push(&s.scene_token);
        }
    }
    samples.sort_by_key(|s| (scene_rank.iter().position(|t| *t == s.scene_token), s.timestamp));
    // As with --frames: a sample whose files cannot be counted fails alone when it is built.
    let max_points = match args.max_points {
        Some(n) => n,
        None => samples.iter().filter_map(|s| frames::count_points(&nusc, root, s, sweeps).ok()).max().unwrap_or(0),
    };
    let (nusc, cfg_ref) = (&nusc, &cfg);
    let sources = samples
        .iter()
        .map(|&s| FrameSource {
            name: s.token.clone(),
            what: "sample token",
            load: Box::new(move || frames::build_frame(nusc, root, s, cfg_ref, sweeps)),
        })
        .collect();
    eprintln!("{split} of {version}: {} samples", samples.len());
    run_frames(args, &cfg, sources, max_points, out_dir)
}

/// One frame of a many-frame run: the name of its output file (without `.json`), what that name is
/// (for the error when it cannot be a file name) and how to build it.
struct FrameSource<'a> {
    name: String,
    what: &'static str,
    load: Box<dyn Fn() -> Result<FrameData> + 'a>,
}

/// Runs every frame with a progress bar, writing `OUT_DIR/<name>.json` per frame and, when every
/// processed frame carries a nuScenes sample token and a frame-level ego pose, `OUT_DIR/results_nusc.json`
/// (the official submission format). A frame that fails (files, calibration) fails alone; the weights or
/// the GPU failing stops the run. Returns whether every frame succeeded.
fn run_frames(
    args: &DetectArgs,
    cfg: &Config,
    sources: Vec<FrameSource>,
    max_points: usize,
    out_dir: &Path,
) -> Result<bool> {
    check_output_dir(out_dir)?;
    let bar = indicatif::ProgressBar::new(sources.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta} {msg}")
            .expect("a valid template"),
    );
    let mut session: Option<Session> = None;
    let mut failed = Vec::new();
    let mut submission = SubmissionBuilder::default();
    for source in &sources {
        let name = &source.name;
        bar.set_message(name.clone());
        let read = (|| -> Result<(FrameData, f64)> {
            safe_file_name(name, source.what)?;
            let t = Instant::now();
            let frame = (source.load)()?;
            Detector::rig_for(cfg, &frame)?;
            Ok((frame, t.elapsed().as_secs_f64() * 1e3))
        })();
        let done = (|| -> std::result::Result<(), FrameError> {
            let (frame, read_ms) = read?;
            if session.is_none() {
                session = Some(Session::new(args, &frame, max_points).map_err(Fatal)?);
            }
            let s = session.as_mut().expect("set above");
            let file = s.detect(&frame, read_ms, Some(name))?;
            file.write(&out_dir.join(format!("{name}.json")))?;
            submission.add(name, &frame, file)?;
            Ok(())
        })();
        match done {
            Ok(()) => {}
            Err(FrameError::Fatal(e)) => {
                bar.finish_and_clear();
                return Err(e);
            }
            Err(FrameError::Frame(e)) => {
                bar.suspend(|| eprintln!("error: {e}"));
                failed.push(name.clone());
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    submission.finish(out_dir)?;
    eprintln!(
        "{} of {} frames -> {}{}",
        sources.len() - failed.len(),
        sources.len(),
        out_dir.display(),
        if failed.is_empty() { String::new() } else { format!("; failed: {}", failed.join(", ")) }
    );
    Ok(failed.is_empty())
}

/// The nuScenes submission of a many-frame run, gathered frame by frame.
#[derive(Default)]
struct SubmissionBuilder {
    results: Vec<(String, Vec<SubmissionBox>)>,
    /// Processed frames without a sample token or a frame-level ego2global.
    without_token: Vec<String>,
    /// Frames whose boxes were cut to the devkit's per-sample limit.
    capped: usize,
}

impl SubmissionBuilder {
    /// Adds a frame's boxes, moved to the global frame by the frame's `ego2global` (the ego pose its
    /// points are in: CAM_FRONT's for nuScenes frames) through the eval module's export.
    fn add(&mut self, name: &str, frame: &FrameData, file: DetectionsFile) -> Result<()> {
        let (Some(token), Some(pose)) = (&frame.sample_token, &frame.ego2global) else {
            self.without_token.push(name.to_string());
            return Ok(());
        };
        if self.results.iter().any(|(t, _)| t == token) {
            return Err(Error::Invalid(format!("frame {name}: sample token {token} of an earlier frame again")));
        }
        let translation = [pose[0][3], pose[1][3], pose[2][3]];
        let rotation = quaternion::from_rotation_matrix(&std::array::from_fn(|i| [pose[i][0], pose[i][1], pose[i][2]]));
        let mut boxes = file
            .boxes
            .iter()
            .map(|b| {
                let score =
                    b.score.ok_or_else(|| Error::Invalid(format!("frame {name}: a detection without score")))?;
                SubmissionBox::from_ego_box(token, &b.to_array(), score, &b.label, translation, rotation)
            })
            .collect::<Result<Vec<_>>>()?;
        let max = DetectionConfig::cvpr_2019().max_boxes_per_sample;
        let dropped = keep_top_scores(&mut boxes, max);
        if dropped > 0 {
            eprintln!(
                "warning: frame {name}: {} boxes, results_nusc.json keeps the {max} highest-scoring (the devkit's \
                 limit per sample; {dropped} dropped there, all kept in {name}.json)",
                max + dropped
            );
            self.capped += 1;
        }
        self.results.push((token.clone(), boxes));
        Ok(())
    }

    /// Writes `out_dir/results_nusc.json` when every processed frame carried a token and a pose.
    fn finish(self, out_dir: &Path) -> Result<()> {
        if self.results.is_empty() {
            return Ok(());
        }
        if !self.without_token.is_empty() {
            eprintln!(
                "warning: no results_nusc.json: {} frames carry no sample_token or ego2global (e.g. {})",
                self.without_token.len(),
                self.without_token[0]
            );
            return Ok(());
        }
        let submission = Submission {
            meta: serde_json::json!({
                "use_camera": true, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false
            }),
            results: Results(self.results),
        };
        let path = out_dir.join("results_nusc.json");
        submission.write(&path)?;
        eprintln!(
            "nuScenes submission ({} samples{}) -> {}",
            submission.results.0.len(),
            if self.capped > 0 { format!(", {} capped at 500 boxes", self.capped) } else { String::new() },
            path.display()
        );
        Ok(())
    }
}

/// Why a frame of `--frames` failed: alone, or for every frame.
enum FrameError {
    Frame(Error),
    Fatal(Error),
}
use FrameError::Fatal;

impl From<Error> for FrameError {
    fn from(e: Error) -> FrameError {
        FrameError::Frame(e)
    }
}

/// Writes to stdout; a closed pipe (`| head`) is not an error.
fn print_stdout(text: &str) -> Result<()> {
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Error::Invalid(format!("writing stdout: {e}"))),
        _ => Ok(()),
    }
}

fn eval(results: &Path, root: &Path, version: &str, split: &str, out: &Path) -> Result<bool> {
    check_output_dir(out)?;
    let cfg = DetectionConfig::cvpr_2019();
    let (metrics, counts) = evaluate_files(results, root, version, split, &cfg)?;
    println!(
        "{split} of {version}: {} of {} GT boxes and {} of {} predicted boxes kept after the range, points and \
         bike-rack filters\n",
        counts.gt_kept, counts.gt_loaded, counts.pred_kept, counts.pred_loaded
    );
    print_metrics(&metrics, out)
}

fn eval_frames(frames: &Path, detections: &Path, out: &Path) -> Result<bool> {
    check_output_dir(out)?;
    let cfg = DetectionConfig::cvpr_2019();
    let (metrics, counts) = bevdilation::eval::frames::evaluate(frames, detections, &cfg)?;
    println!(
        "{} synthetic frames of {}: {} of {} GT boxes and {} of {} predicted boxes kept after the range and points \
         filters\n",
        metrics.meta["frames"],
        frames.display(),
        counts.gt_kept,
        counts.gt_loaded,
        counts.pred_kept,
        counts.pred_loaded
    );
    print_metrics(&metrics, out)
}

fn print_metrics(metrics: &bevdilation::eval::Metrics, out: &Path) -> Result<bool> {
    print!("{}", metrics.table());
    metrics.write_summary(out)?;
    println!("\nWrote {}", out.join("metrics_summary.json").display());
    Ok(true)
}

fn synth(config: &Path, out: &Path, frames: usize, seed: u64, sweeps: usize, azimuth_steps: usize) -> Result<bool> {
    use bevdilation::synth::{synth_frame, write_frame, LidarParams, SynthParams};
    let cfg = Config::load(config)?;
    let params =
        SynthParams { lidar: LidarParams { sweeps, azimuth_steps, ..LidarParams::default() }, ..Default::default() };
    params.lidar.validate()?;
    check_output_dir(out)?;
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

/// What `bench` measures besides the stage profile.
struct BenchOptions {
    frames: usize,
    warmup: usize,
    points: usize,
    depth_noise: Option<DepthNoiseArg>,
    memory: bool,
    kernels: Option<usize>,
    gemm: bool,
    f16_weights: bool,
}

fn bench(config: &Path, weights: Option<&Path>, opts: &BenchOptions) -> Result<bool> {
    let &BenchOptions { frames, warmup, points, depth_noise, memory, kernels, gemm, f16_weights } = opts;
    let t = std::time::Instant::now();
    let cfg = Config::load(config)?;
    let w = match weights {
        Some(path) => Weights::load(path, &cfg)?,
        None => {
            println!("weights: RANDOM (Weights::random seed 0; no --weights given): timings only, no meaningful boxes");
            Weights::random(&cfg, 0)
        }
    };
    let input = SyntheticFrame::new(&cfg, points, 1)?;
    let gpu = Arc::new(Gpu::new()?);
    let options = DetectorOptions { weights_f16: f16_weights, ..DetectorOptions::SHARED.with_max_points(points) };
    if f16_weights {
        println!("weights: matrix-product weights stored as f16 (--f16-weights)");
    }
    let mut detector = Detector::with_rig(gpu.clone(), cfg, &w, input.rig()?, options)?;
    if let Some(kind) = depth_noise {
        let c = Corruption { depth_noise: Some(DepthNoise::new(kind.mode())), ..Default::default() };
        detector.set_corruption(Some(c))?;
        println!("robustness protocol: depth noise {kind:?} on every pixel (one kernel after the depth softmax)");
    }
    println!(
        "built {} on {} in {:.1} s ({} kernels per frame)",
        detector.config().name,
        gpu.info().name,
        t.elapsed().as_secs_f64(),
        detector.kernels().len()
    );
    let build_s = t.elapsed().as_secs_f64();
    if frames > 0 {
        // The first frame pays the driver's compile of every pipeline (lavapipe compiles at the first
        // dispatch, inside the queue, so GPU timestamps would count it as stage time): it is timed
        // apart, as one of the warm-up frames, and the stage table comes from the frames after it.
        let first_ms = if warmup > 0 {
            let t = Instant::now();
            detector.detect_warped(&input.frame())?;
            Some((seconds_since_start(), t.elapsed().as_secs_f64() * 1e3))
        } else {
            None
        };
        save_pipeline_cache(detector.gpu());
        let mut profile = Profile::measure(&detector, &input.frame(), warmup.saturating_sub(1), frames)?;
        // The denominator of the utilisation columns, measured here so the ratios share one run.
        let gemm_rate = if gemm { Some(gemm_gflops(&gpu, 1024, 5)?) } else { None };
        profile.gemm_gflops = gemm_rate;
        println!("{profile}");
        match first_ms {
            Some((since_start, first_ms)) => println!(
                "{}; a later frame takes {:.0} ms, so about {:.0} ms of the first frame is one-off driver work",
                first_frame_line(since_start, build_s, first_ms),
                profile.wall_ms,
                first_ms - profile.wall_ms
            ),
            None => println!(
                "first frame profiled (--warmup 0): its stage times include the driver's compile of each pipeline"
            ),
        }
        if let Some(n) = kernels {
            let mut table = KernelTable::measure(&detector)?;
            table.gemm_gflops = gemm_rate;
            print!("{}", table.display(n));
        }
    } else {
        save_pipeline_cache(&gpu);
    }
    if memory {
        if let Some(p) = detector.pool_summary() {
            let mib = |b: u64| b as f64 / (1 << 20) as f64;
            println!(
                "activation pool: {} tensors ({:.1} MiB with a buffer each, at most {:.1} MiB live at one kernel) in {} shared buffers ({:.1} MiB); {} pooled tensors on their own buffer",
                p.tensors,
                mib(p.tensor_bytes),
                mib(p.live_bytes),
                p.slots,
                mib(p.slot_bytes),
                p.dedicated
            );
        }
        println!("{}", gpu.memory_report(15));
    }
    Ok(true)
}

fn write_random_weights(config: &Path, out: &Path, seed: u64) -> Result<bool> {
    use bevdilation::model::dump::{write_safetensors, HostTensor};
    let cfg = Config::load(config)?;
    check_output_file(out)?;
    let w = Weights::random(&cfg, seed);
    let mut tensors = Vec::new();
    for spec in table(&cfg).into_iter().filter(|s| !s.training_only()) {
        tensors.push(HostTensor::f32(spec.key.clone(), w.shape(&spec.key)?.to_vec(), w.get(&spec.key)?.to_vec()));
    }
    write_safetensors(out, &tensors)?;
    println!(
        "wrote {} RANDOM tensors for `{}` (Weights::random seed {seed}) to {}",
        tensors.len(),
        cfg.name,
        out.display()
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
    print_stdout(&text)?;
    Ok(ok)
}

/// The demo prints and draws the detections scoring at least this (the detector keeps every proposal).
const DEMO_MIN_SCORE: f32 = 0.3;

fn demo(out: &Path, seed: u64) -> Result<bool> {
    let cfg = bevdilation::tiny::config()?;
    println!(
        "weights: the tiny config trained on synthetic scenes (built in: configs/bevdilation-tiny-synth.safetensors; \
         100 held-out scenes: mAP 0.483, NDS 0.423, see README.md)"
    );
    check_output_dir(out)?;
    let t = Instant::now();
    let (frame, gt) = bevdilation::synth::scene_frame(&cfg, seed)?;
    let synth_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let gpu = Arc::new(Gpu::new()?);
    let weights = bevdilation::tiny::weights(&cfg)?;
    let rig = Detector::rig_for(&cfg, &frame)?;
    // The picture reads the frame's cell layers back: unshared buffers.
    let options = DetectorOptions::DEBUG.with_max_points(frame.num_points());
    let mut detector = Detector::with_rig(gpu, cfg.clone(), &weights, rig, options)?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;
    let (det, timing) = detector.detect_raw(&frame)?;
    let first_line = first_frame_line(seconds_since_start(), setup_ms / 1e3, timing.gpu_ms);
    save_pipeline_cache(detector.gpu());
    for warning in det.report.warnings() {
        println!("frame report: {warning}");
    }

    let frame_dir = out.join("frame");
    bevdilation::synth::write_frame(&frame_dir, &frame, &gt)?;
    let mut file = DetectionsFile::from_detections(&det, &cfg.classes)?;
    for (k, v) in [("synthesise_scene", synth_ms), ("setup", setup_ms), ("gpu_and_readback", timing.gpu_ms)] {
        file.timing_ms.insert(k.to_string(), v);
    }
    file.write(&out.join("detections.json"))?;
    let scene = BevScene::from_detector(&detector, &frame.points, &det)?
        .with_ground_truth(gt.boxes.iter().map(|b| b.to_box3d()).collect())
        .with_min_score(DEMO_MIN_SCORE);
    bev_png::write(&out.join("bev.png"), &scene)?;
    camera_png::write_mosaic(&out.join("mosaic.png"), &frame.cameras, &detector.frame_rig(&frame)?.keyego, &scene)?;

    println!(
        "scene (seed {seed}): {} points, {} ground-truth boxes; {} voxels, {} cells added by the SVDB dilation",
        frame.num_points(),
        gt.boxes.len(),
        det.report.voxels.voxels,
        det.report.dilation.added
    );
    let line = |label: &str, score: Option<f32>, c: [f64; 3], d: [f64; 3], yaw: f64| {
        let score = score.map_or("          ".to_string(), |s| format!("score {s:.3}"));
        println!(
            "  {label:<22} {score}  centre ({:7.2}, {:7.2}, {:5.2})  size ({:.2}, {:.2}, {:.2})  yaw {yaw:+.2}",
            c[0], c[1], c[2], d[0], d[1], d[2]
        );
    };
    let shown: Vec<_> = file.boxes.iter().filter(|b| b.score.is_some_and(|s| s >= DEMO_MIN_SCORE)).collect();
    println!(
        "{} detections scoring at least {DEMO_MIN_SCORE} (of {} proposals kept, all in detections.json):",
        shown.len(),
        file.boxes.len()
    );
    for b in shown {
        line(&b.label, b.score, b.center.map(f64::from), b.size.map(f64::from), b.yaw as f64);
    }
    println!("ground truth ({}/gt.json):", frame_dir.display());
    for g in &gt.boxes {
        line(&g.label, None, g.center, g.size, g.yaw);
    }
    println!("synthesis {synth_ms:.0} ms, setup {setup_ms:.0} ms, GPU frame + readback {:.0} ms", timing.gpu_ms);
    println!("{first_line}");
    println!(
        "wrote {}, {}, {} and the frame directory {}",
        out.join("detections.json").display(),
        out.join("bev.png").display(),
        out.join("mosaic.png").display(),
        frame_dir.display()
    );
    Ok(true)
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
    START.get_or_init(Instant::now);
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Devices => devices(),
        Command::Demo { out, seed } => demo(&out, seed),
        Command::Weights { config, check, prefix, write_random: Some(out), seed } => {
            let _ = (check, prefix);
            write_random_weights(&config, &out, seed)
        }
        Command::Weights { config, check, prefix, .. } => weights(&config, check.as_deref(), &prefix),
        Command::Eval { results, nuscenes, version, split, frames, detections, out } => {
            match (results, nuscenes, frames, detections) {
                (_, _, Some(frames), Some(detections)) => {
                    eval_frames(&frames, &detections, out.as_deref().unwrap_or(&detections))
                }
                (Some(results), Some(root), _, _) => match out {
                    Some(out) => eval(&results, &root, &version, &split, &out),
                    None => Err(Error::Invalid("eval --results needs --out DIR".into())),
                },
                _ => Err(Error::Invalid("give --results R --nuscenes ROOT, or --frames DIR --detections DIR".into())),
            }
        }
        Command::Detect {
            config,
            weights,
            prefix,
            frame,
            frames,
            nuscenes,
            version,
            split,
            sweeps,
            out,
            out_dir,
            max_points,
            dump,
            bev_png,
            camera_png,
            camera_min_score,
            f16_weights,
            corruption,
        } => {
            let corruption = match corruption.corruption() {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let camera_png = camera_png.map(|dir| CameraPng { dir, min_score: camera_min_score });
            let args =
                DetectArgs { config, weights, prefix, max_points, dump, bev_png, camera_png, f16_weights, corruption };
            match (frame, frames, nuscenes, out_dir) {
                (Some(dir), _, _, _) => detect_one(&args, &dir, out.as_deref()),
                (None, Some(root), _, Some(out_dir)) => detect_many(&args, &root, &out_dir),
                (None, None, Some(root), Some(out_dir)) => {
                    detect_nuscenes(&args, &root, &version, &split, sweeps, &out_dir)
                }
                _ => Err(Error::Invalid("give --frame DIR, or --frames DIR or --nuscenes ROOT with --out-dir".into())),
            }
        }
        Command::Synth { config, out, frames, seed, sweeps, azimuth_steps } => {
            synth(&config, &out, frames, seed, sweeps, azimuth_steps)
        }
        Command::Bench {
            config,
            weights,
            frames,
            warmup,
            points,
            depth_noise,
            memory,
            kernels,
            no_gemm,
            f16_weights,
        } => {
            let gemm = !no_gemm;
            let opts = BenchOptions { frames, warmup, points, depth_noise, memory, kernels, gemm, f16_weights };
            bench(&config, weights.as_deref(), &opts)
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
