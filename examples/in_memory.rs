//! In-memory arrays from another sensor stack: points as a `&[f32]`, 8-bit RGB images as the cameras
//! deliver them and each camera's calibration, borrowed into a [`Frame`] without a copy or a file.
//!
//! `cargo run --example in_memory`
//!
//! The "stack" here is a stand-in: its packet is filled from a synthetic scene. Replace
//! [`sensor_packet`] with your driver's buffers; [`detect_packet`] is all the glue there is.

use bevdilation::{
    synth, CameraImage, Config, Detector, DetectorOptions, Frame, FrameOutput, Mat3, Mat4, Result, RgbView,
};

/// One camera's data as a sensor stack hands it over.
pub struct CameraPacket {
    /// `height * width * 3` bytes, RGB.
    pub rgb: Vec<u8>,
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Pinhole intrinsics `K`.
    pub k: Mat3,
    /// Camera to vehicle (ego) frame, row-major 4x4.
    pub camera_to_vehicle: Mat4,
}

/// One synchronised capture: the LiDAR points in the vehicle frame, `x, y, z, intensity, time lag`
/// per point, and the cameras in the model's order.
pub struct SensorPacket {
    /// `[N, 5]` row-major.
    pub points: Vec<f32>,
    /// In the config's `camera.names` order.
    pub cameras: Vec<CameraPacket>,
}

/// A packet for `cfg` (the stand-in for a driver): a synthetic scene's points, images and calibration.
pub fn sensor_packet(cfg: &Config, seed: u64) -> Result<SensorPacket> {
    let (frame, _truth) = synth::scene_frame(cfg, seed)?;
    let cameras = frame
        .cameras
        .into_iter()
        .map(|c| CameraPacket {
            width: c.image.width,
            height: c.image.height,
            rgb: c.image.data,
            k: c.intrinsics,
            camera_to_vehicle: c.sensor2ego,
        })
        .collect();
    Ok(SensorPacket { points: frame.points, cameras })
}

/// Runs the detector on a packet, borrowing its buffers.
pub fn detect_packet(detector: &mut Detector, packet: &SensorPacket) -> Result<FrameOutput> {
    let cameras = packet
        .cameras
        .iter()
        .map(|c| CameraImage {
            name: None,
            intrinsics: c.k,
            sensor2ego: c.camera_to_vehicle,
            ego2global: None,
            image: RgbView { width: c.width, height: c.height, data: &c.rgb },
        })
        .collect();
    detector.detect(Frame { points: &packet.points, point_features: 5, cameras })
}

#[allow(dead_code)]
fn main() -> Result<()> {
    let mut detector = Detector::tiny(DetectorOptions::default())?;
    for seed in 0..3 {
        let packet = sensor_packet(detector.config(), seed)?;
        let out = detect_packet(&mut detector, &packet)?;
        let confident: Vec<String> =
            out.scoring_at_least(0.3).map(|b| format!("{} ({:.2})", b.label, b.score.unwrap_or(0.0))).collect();
        println!(
            "capture {seed}: {} points, {:.0} ms on the GPU, rig rebuilt in {:.0} ms: {}",
            packet.points.len() / 5,
            out.timing.gpu_ms,
            out.timing.rig_rebuild_ms,
            confident.join(", ")
        );
    }
    Ok(())
}
