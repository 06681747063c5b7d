//! A frame directory to detections.
//!
//! `cargo run --example frame_dir -- [FRAME_DIR [CONFIG WEIGHTS]]`
//!
//! Reads a frame directory (`frame.json`, the points file and one image per camera, the format
//! `bevdilation synth` writes) and prints the detections scoring at least 0.3. With CONFIG and WEIGHTS
//! it runs that model; without, the tiny model built into the crate. Without any argument it first
//! writes a synthetic frame for the tiny model into a temporary folder and reads that.

use std::path::PathBuf;

use bevdilation::{synth, Detector, DetectorOptions, Error, FrameData, Result};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut detector = match &args[..] {
        [] | [_] => Detector::tiny(DetectorOptions::default())?,
        [_, config, weights] => Detector::from_files(config, weights, DetectorOptions::default())?,
        _ => return Err(Error::Invalid("usage: frame_dir [FRAME_DIR [CONFIG WEIGHTS]]".into())),
    };
    let dir = match args.first() {
        Some(dir) => PathBuf::from(dir),
        None => {
            let dir = std::env::temp_dir().join("bevdilation-example-frame");
            let (frame, truth) = synth::scene_frame(detector.config(), 0)?;
            synth::write_frame(&dir, &frame, &truth)?;
            println!("wrote a synthetic frame with {} objects to {}", truth.boxes.len(), dir.display());
            dir
        }
    };

    let frame = FrameData::read(&dir, detector.config())?;
    let out = detector.detect(&frame)?;
    for warning in out.report.warnings() {
        eprintln!("warning: {warning}");
    }
    println!("{}: {} points, {} boxes kept; scoring at least 0.3:", dir.display(), frame.num_points(), out.boxes.len());
    for b in out.scoring_at_least(0.3) {
        let [x, y, z] = b.center;
        let [dx, dy, dz] = b.size;
        println!(
            "  {:<20} {:.2}  centre ({x:6.2}, {y:6.2}, {z:5.2})  size ({dx:.2}, {dy:.2}, {dz:.2})  yaw {:+.2}",
            b.label,
            b.score.unwrap_or(0.0),
            b.yaw
        );
    }
    println!("GPU frame and readback: {:.0} ms", out.timing.gpu_ms);
    Ok(())
}
