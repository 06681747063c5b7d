//! The golden cases in `tests/data`: the independent one (`golden/tiny-seed100.safetensors`, see
//! `tests/data/golden/README.md`) and the ones our PyTorch reference generated ([`Golden::open_data`]),
//! with a minimal safetensors reader for the few tensors a test needs. A missing file fails the test.
#![allow(dead_code)]

use std::path::PathBuf;

pub struct Golden {
    pub path: PathBuf,
    bytes: Vec<u8>,
    header: String,
}

impl Golden {
    /// The independent golden case, `tests/data/golden/tiny-seed100.safetensors`.
    pub fn open() -> Golden {
        Golden::open_data("golden/tiny-seed100.safetensors")
    }

    /// A case in `tests/data` (e.g. `tiny-seed7-ego.safetensors`).
    pub fn open_data(name: &str) -> Golden {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "golden case {}: {e} (it is committed to the repository: restore it with `git checkout -- tests/data`)",
                path.display()
            )
        });
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header = String::from_utf8(bytes[8..8 + n].to_vec()).unwrap();
        Golden { path, bytes, header }
    }

    fn entry(&self, name: &str) -> (String, Vec<usize>, &[u8]) {
        let key = format!("\"{name}\":");
        let at = self.header.find(&key).unwrap_or_else(|| panic!("golden tensor {name} missing")) + key.len();
        let body = &self.header[at..at + self.header[at..].find('}').unwrap()];
        let field = |f: &str| {
            let s = &body[body.find(&format!("\"{f}\"")).unwrap() + f.len() + 2..];
            let s = &s[s.find(['"', '[']).unwrap()..];
            let end = match s.strip_prefix('"') {
                Some(rest) => rest.find('"').unwrap() + 2,
                None => s.find(']').unwrap() + 1,
            };
            s[..end].trim_matches(|c| c == '"' || c == '[' || c == ']').to_string()
        };
        let nums = |s: String| -> Vec<usize> {
            s.split(',').filter(|v| !v.trim().is_empty()).map(|v| v.trim().parse().unwrap()).collect()
        };
        let (dtype, shape, offs) = (field("dtype"), nums(field("shape")), nums(field("data_offsets")));
        let base = 8 + self.header.len();
        (dtype, shape, &self.bytes[base + offs[0]..base + offs[1]])
    }

    /// A float32 tensor and its shape.
    pub fn f32(&self, name: &str) -> (Vec<f32>, Vec<usize>) {
        let (dtype, shape, data) = self.entry(name);
        assert_eq!(dtype, "F32", "{name}");
        (data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect(), shape)
    }

    /// An int32 tensor and its shape.
    pub fn i32(&self, name: &str) -> (Vec<i32>, Vec<usize>) {
        let (dtype, shape, data) = self.entry(name);
        assert_eq!(dtype, "I32", "{name}");
        (data.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap())).collect(), shape)
    }

    /// A uint8 tensor (e.g. a mask) and its shape.
    pub fn u8(&self, name: &str) -> (Vec<u8>, Vec<usize>) {
        let (dtype, shape, data) = self.entry(name);
        assert_eq!(dtype, "U8", "{name}");
        (data.to_vec(), shape)
    }

    /// `inputs/ego2global` per camera, float64.
    pub fn ego2global(&self) -> Vec<bevdilation::calib::Mat4> {
        let (e, s) = self.f32("inputs/ego2global");
        (0..s[0]).map(|i| std::array::from_fn(|r| std::array::from_fn(|c| e[16 * i + 4 * r + c] as f64))).collect()
    }

    /// The golden cameras (`inputs/intrinsics`, `sensor2ego`, `post_rot`, `post_tran`; identity ego poses).
    pub fn cameras(&self) -> Vec<bevdilation::calib::CameraCalib> {
        let (k, s) = self.f32("inputs/intrinsics");
        let (e, _) = self.f32("inputs/sensor2ego");
        let (r, _) = self.f32("inputs/post_rot");
        let (t, _) = self.f32("inputs/post_tran");
        (0..s[0])
            .map(|i| {
                bevdilation::calib::CameraCalib::from_f32(
                    &k[9 * i..][..9],
                    &e[16 * i..][..16],
                    &r[9 * i..][..9],
                    &t[3 * i..][..3],
                )
                .unwrap()
            })
            .collect()
    }

    /// The golden cameras with `sensor2keyego` (through the per-camera `inputs/ego2global`) in place of
    /// `sensor2ego`: what the lift-splat and the head's image sampling use.
    pub fn cameras_keyego(&self) -> Vec<bevdilation::calib::CameraCalib> {
        bevdilation::model::camera::CameraRig::new(&self.cameras(), Some(&self.ego2global())).unwrap().keyego
    }

    /// The case as a frame read from disk would be: `inputs/points`, the 8-bit source images
    /// (`inputs/src_images`), cameras named `names` (the config's order) with the per-camera ego poses
    /// `poses` (none: the frame carries no ego2global).
    pub fn frame_data(
        &self,
        names: &[String],
        poses: Option<&[bevdilation::calib::Mat4]>,
    ) -> bevdilation::frame::FrameData {
        use bevdilation::frame::{CameraView, FrameData, RgbImage};
        let (points, ps) = self.f32("inputs/points");
        let (src, ss) = self.f32("inputs/src_images");
        let (ncam, h, w) = (ss[0], ss[2], ss[3]);
        assert_eq!(ncam, names.len());
        let cameras = self
            .cameras()
            .into_iter()
            .enumerate()
            .map(|(c, cam)| {
                let data = (0..h * w)
                    .flat_map(|i| (0..3).map(move |k| (c, k, i)))
                    .map(|(c, k, i)| src[(c * 3 + k) * h * w + i] as u8)
                    .collect();
                CameraView {
                    name: names[c].clone(),
                    intrinsics: cam.intrinsics,
                    sensor2ego: cam.sensor2ego,
                    ego2global: poses.map(|p| p[c]),
                    image: RgbImage { width: w, height: h, data },
                }
            })
            .collect();
        FrameData { points, point_features: ps[1], cameras, ego2global: None, sample_token: None }
    }
}
