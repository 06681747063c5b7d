//! The cost of `detect --camera-png` per nuScenes-size frame (6 cameras of 1600x900): a synthetic
//! scene for the nuScenes config, its ground-truth boxes drawn as detections and as ground truth, the
//! six pictures and the mosaic rendered and written through the path the CLI takes
//! (`camera_png::CameraPng::write`), timed over a few repetitions. No GPU.
//!
//! `cargo bench --bench camera_png_cost -- [-- OUT_DIR]` (docs/visualization.md).
use std::time::Instant;

use bevdilation::bev_png::BevScene;
use bevdilation::camera_png::CameraPng;
use bevdilation::model::Config;
use bevdilation::ops::box_decode::Detections;
use bevdilation::Box3d;

fn main() -> bevdilation::Result<()> {
    let out = std::env::args()
        .skip(1)
        .find(|a| a != "--bench")
        .unwrap_or_else(|| std::env::temp_dir().join("camera_png_cost").display().to_string());
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-nuscenes.json"))?;
    let (frame, gt) = bevdilation::synth::scene_frame(&cfg, 1)?;
    let boxes: Vec<Box3d> = gt.boxes.iter().map(|b| Box3d { score: Some(0.9), ..b.to_box3d() }).collect();
    let mut scene = BevScene::new(&cfg, &frame.points, &Detections::default());
    scene.detections = boxes.clone();
    scene.ground_truth = boxes;
    let pictures = CameraPng { dir: out.into(), min_score: 0.3 };
    println!(
        "{} cameras of {}x{}, {} points, {} boxes (each drawn as a detection and as ground truth)",
        frame.cameras.len(),
        cfg.camera.src_size_hw[1],
        cfg.camera.src_size_hw[0],
        frame.num_points(),
        scene.detections.len()
    );
    let (mut times, mut render) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        // Drawing alone (no PNG encoding), then the whole CLI path (drawing, encoding, writing).
        let t = Instant::now();
        let rig = bevdilation::model::detector::Detector::rig_for(&cfg, &frame)?;
        let scene = scene.clone().with_min_score(pictures.min_score);
        bevdilation::camera_png::render_pictures(&frame.cameras, &rig.keyego, &scene)?;
        render.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let dir = pictures.write(&cfg, &frame, scene, None)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        println!(
            "drawing {:.0} ms; drawing + PNG encoding + writing {:.0} ms -> {}",
            render.last().unwrap(),
            times.last().unwrap(),
            dir.display()
        );
    }
    for v in [&mut times, &mut render] {
        v.sort_by(f64::total_cmp);
    }
    println!("median: drawing {:.0} ms, all {:.0} ms", render[render.len() / 2], times[times.len() / 2]);
    Ok(())
}
