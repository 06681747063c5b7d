//! The detections file (`detections::DetectionsFile`): built from detector output (sorted by score,
//! named by class), written and read back bit for bit, and its errors. No GPU needed.

use bevdilation::detections::DetectionsFile;
use bevdilation::ops::box_decode::Detections;

fn classes() -> Vec<String> {
    ["car", "truck", "pedestrian"].iter().map(|s| s.to_string()).collect()
}

fn sample() -> Detections {
    let mut d = Detections::default();
    for (i, (&score, &label)) in [0.25f32, 0.9, 0.25, 1e-7].iter().zip(&[2u32, 0, 1, 1]).enumerate() {
        let f = i as f32;
        d.boxes.push([f + 0.1, -f - 0.2, 0.3, 4.0, 1.7, 1.5, -3.1 + f, 0.01 * f, -1.0 / 3.0]);
        d.scores.push(score);
        d.labels.push(label);
    }
    d
}

#[test]
fn sorted_named_and_round_trips() {
    let det = sample();
    let mut file = DetectionsFile::from_detections(&det, &classes()).unwrap();
    let order: Vec<u32> = file.boxes.iter().map(|b| b.label_id).collect();
    // Scores 0.9 (box 1), 0.25 (box 0, then box 2: ties keep the detector's order), 1e-7 (box 3).
    assert_eq!(order, [0, 2, 1, 1]);
    assert_eq!(file.boxes[1].center, [0.1, -0.2, 0.3]);
    assert_eq!(file.boxes[1].label, "pedestrian");
    let b = &file.boxes[0];
    assert_eq!((b.label.as_str(), b.size, b.yaw, b.velocity), ("car", [4.0, 1.7, 1.5], -3.1 + 1.0, [0.01, -1.0 / 3.0]));
    file.timing_ms.insert("gpu".into(), 12.5);

    let dir = std::env::temp_dir().join(format!("bevdilation-detections-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("d.json");
    file.write(&path).unwrap();
    let back = DetectionsFile::read(&path).unwrap();
    assert_eq!(back, file, "bit-exact round trip (shortest f32 form)");
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().filter(|l| l.contains("\"label\"")).count(), 4, "one box per line:\n{text}");
    assert!(!dir.join(".d.json.partial").exists(), "no temporary left behind");

    let empty = DetectionsFile::from_detections(&Detections::default(), &classes()).unwrap();
    empty.write(&path).unwrap();
    assert_eq!(DetectionsFile::read(&path).unwrap(), empty);

    std::fs::write(&path, "{\"boxes\": [{\"label\": \"car\"}]}").unwrap();
    let e = DetectionsFile::read(&path).unwrap_err().to_string();
    assert!(e.contains("d.json") && e.contains("missing field"), "{e}");
    let unscored = r#"{"boxes": [{"label": "car", "label_id": 0, "center": [0, 0, 0], "size": [1, 1, 1], "yaw": 0,
        "velocity": [0, 0]}]}"#;
    std::fs::write(&path, unscored).unwrap();
    let e = DetectionsFile::read(&path).unwrap_err().to_string();
    assert!(e.contains("d.json") && e.contains("boxes[0] has no score"), "{e}");
    let e = DetectionsFile::read(&dir.join("absent.json")).unwrap_err().to_string();
    assert!(e.contains("absent.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_detections() {
    let mut det = sample();
    det.labels[3] = 7;
    let e = DetectionsFile::from_detections(&det, &classes()).unwrap_err().to_string();
    assert!(e.contains("label 7") && e.contains("3 classes"), "{e}");
    let mut det = sample();
    det.boxes[2][4] = f32::NAN;
    assert!(DetectionsFile::from_detections(&det, &classes()).unwrap_err().to_string().contains("non-finite"));
    let mut det = sample();
    det.scores.pop();
    assert!(DetectionsFile::from_detections(&det, &classes()).is_err());
}
