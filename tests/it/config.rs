//! The model configuration: both shipped configs load with the sizes of docs/model.md §0, and
//! inconsistent configs fail with one error naming every offending field.

use bevdilation::model::Config;
use bevdilation::Error;
use serde_json::{json, Value};

const TINY: &str = include_str!("../../configs/bevdilation-tiny.json");
const NUSCENES: &str = include_str!("../../configs/bevdilation-nuscenes.json");

/// The tiny config with `edit` applied to its JSON.
fn edited(edit: impl FnOnce(&mut Value)) -> String {
    let mut v: Value = serde_json::from_str(TINY).unwrap();
    edit(&mut v);
    serde_json::to_string_pretty(&v).unwrap()
}

/// The config error message for `text`, which must fail.
fn config_error(text: &str) -> String {
    match Config::from_json(text) {
        Ok(_) => panic!("the config was accepted"),
        Err(Error::Config(msg)) => msg,
        Err(e) => panic!("expected a config error, got {e}"),
    }
}

fn assert_names(msg: &str, fields: &[&str]) {
    for f in fields {
        assert!(msg.contains(f), "the error does not name `{f}`:\n{msg}");
    }
}

#[test]
fn nuscenes_derived_sizes() {
    let c = Config::from_json(NUSCENES).unwrap();
    let d = &c.derived;
    assert_eq!(d.lidar_grid_xyz, [1440, 1440, 40]);
    assert_eq!(d.sparse_shape, [41, 1440, 1440]);
    let z: Vec<usize> = d.encoder.iter().map(|s| s.zyx[0]).collect();
    assert_eq!(z, [41, 21, 11, 5]);
    let xy: Vec<usize> = d.encoder.iter().map(|s| s.zyx[2]).collect();
    assert_eq!(xy, [1440, 720, 360, 180]);
    assert_eq!(d.conv_out_zyx, [2, 180, 180]);
    assert_eq!(d.bev_zyx, [1, 180, 180]);
    assert_eq!((d.bev_x, d.bev_y, d.bev_downsample), (180, 180, 8));
    assert_eq!(d.camera_grid_xyz, [180, 180, 1]);
    assert_eq!(d.depth_bins, 118);
    assert_eq!((d.feat_h, d.feat_w), (56, 100));
    assert_eq!(d.hilbert_rank, 8);
    assert_eq!(d.resized_wh, [864, 486]);
    assert_eq!(d.crop_xy, [32, 38]);
    assert!((d.resize_scale - 0.54).abs() < 1e-12);
    assert_eq!(d.fpn_in, [512, 1024, 2048]);
    assert_eq!((d.depth_net_in, d.depth_net_out), (320, 150));
    assert_eq!((d.mamba.d_inner, d.mamba.dt_rank, d.mamba.x_proj_out), (384, 12, 44));
    assert_eq!((d.fg_in, d.fg_hidden), (224, 112));
    assert_eq!(d.sbdb_layers.len(), 4);
    assert!(d.sbdb_layers[0].projection && !d.sbdb_layers[1].projection);
    assert_eq!(d.sbdb_layers[0].level_hw, [[180, 180], [90, 90], [45, 45]]);
    assert_eq!((d.dcn.group_channels, d.dcn.offset_out, d.dcn.mask_out, d.dcn.fusion_in), (16, 288, 144, 288));
    assert_eq!((d.head.dense_in, d.head.fuse_in), (288, 544));
    let stride: Vec<usize> = d.resnet.iter().map(|s| s.out_stride).collect();
    assert_eq!(stride, [4, 8, 16, 32]);
}

#[test]
fn tiny_derived_sizes() {
    let c = Config::from_json(TINY).unwrap();
    let d = &c.derived;
    assert_eq!(d.lidar_grid_xyz, [128, 128, 40]);
    assert_eq!(d.sparse_shape, [41, 128, 128]);
    assert_eq!(d.bev_zyx, [1, 16, 16]);
    assert_eq!(d.camera_grid_xyz, [16, 16, 1]);
    assert_eq!(d.depth_bins, 12);
    assert_eq!((d.feat_h, d.feat_w), (8, 20));
    assert_eq!(d.hilbert_rank, 4);
    // s = 160/320 + 0.04 = 0.54: int(320 s) = 172, int(120 s) = 64; x0 = int(12 / 2) = 6, y0 = 0.
    assert_eq!(d.resized_wh, [172, 64]);
    assert_eq!(d.crop_xy, [6, 0]);
    assert_eq!((d.mamba.d_inner, d.mamba.dt_rank, d.mamba.x_proj_out), (48, 2, 10));
    assert_eq!((d.fg_in, d.fg_hidden), (32, 16));
    assert_eq!(d.head.fuse_in, 56);
}

#[test]
fn depth_bins_count_like_torch_arange() {
    // torch.arange(1.0, 60.0, 0.5) has 118 elements; (60 - 1) / 0.7 = 84.28... gives 85; and, as
    // PyTorch's documentation warns, arange(1.0, 1.3, 0.1) has 4: (1.3 - 1) / 0.1 = 3.0000000000000004
    // in double.
    for (bins, want) in [([1.0, 60.0, 0.5], 118), ([1.0, 60.0, 0.7], 85), ([1.0, 1.3, 0.1], 4), ([1.0, 13.0, 1.0], 12)]
    {
        let c = Config::from_json(&edited(|v| v["camera"]["depth_bins"] = json!(bins))).unwrap();
        assert_eq!(c.derived.depth_bins, want, "arange{bins:?}");
    }
}

#[test]
fn load_reads_files_and_names_the_path() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let c = Config::load(dir.join("bevdilation-tiny.json")).unwrap();
    assert_eq!(c.name, "bevdilation-tiny");
    let err = Config::load(dir.join("no-such-config.json")).unwrap_err().to_string();
    assert!(err.contains("no-such-config.json"), "{err}");
}

#[test]
fn camera_bev_grid_must_match_lidar_bev() {
    let msg = config_error(&edited(|v| v["camera"]["bev_grid"]["x"] = json!([-12.8, 12.8, 0.8])));
    assert_names(&msg, &["camera.bev_grid.x", "lidar.point_cloud_range", "32 cells", "16"]);
    // Same size but shifted: the grids would not line up.
    let msg = config_error(&edited(|v| v["camera"]["bev_grid"]["y"] = json!([-11.2, 14.4, 1.6])));
    assert_names(&msg, &["camera.bev_grid.y", "lidar.point_cloud_range"]);
    let msg = config_error(&edited(|v| v["camera"]["bev_grid"]["x"] = json!([-12.8, 12.8, 1.5])));
    assert_names(&msg, &["camera.bev_grid.x", "whole number"]);
    let msg = config_error(&edited(|v| v["camera"]["bev_grid"]["z"] = json!([-3.0, 5.0, 4.0])));
    assert_names(&msg, &["camera.bev_grid.z", "one cell"]);
}

#[test]
fn dcn_channels_must_split_into_groups() {
    let msg = config_error(&edited(|v| v["sbdb"]["dcn_groups"] = json!(5)));
    assert_names(&msg, &["sbdb.channels, sbdb.dcn_groups", "32", "5"]);
}

#[test]
fn sparse_encoder_must_reach_z_1() {
    // z voxel 0.1 m: 81 -> 41 -> 21 -> 10 -> conv_out 4 -> 3, not 1.
    let msg = config_error(&edited(|v| v["lidar"]["voxel_size"] = json!([0.2, 0.2, 0.1])));
    assert_names(&msg, &["down_padding_zyx", "lidar.voxel_size", "z = 1", "81 -> 41 -> 21 -> 10"]);
}

#[test]
fn input_size_must_divide_by_the_strides() {
    let msg = config_error(&edited(|v| v["camera"]["input_size_hw"] = json!([72, 160])));
    assert_names(&msg, &["camera.input_size_hw", "72", "32"]);
    let msg = config_error(&edited(|v| v["camera"]["feature_downsample"] = json!(16)));
    assert_names(&msg, &["camera.feature_downsample", "out_stages"]);
    // A crop larger than the resized image.
    let msg = config_error(&edited(|v| v["camera"]["resize_test"] = json!(-0.1)));
    assert_names(&msg, &["camera.resize_test", "smaller than the input"]);
}

#[test]
fn zero_sizes_are_rejected() {
    let msg = config_error(&edited(|v| {
        v["sbdb"]["channels"] = json!(0);
        v["head"]["head_conv"] = json!(0);
        v["lidar"]["max_voxels"] = json!(0);
    }));
    assert_names(&msg, &["sbdb.channels: must be positive", "head.head_conv", "lidar.max_voxels"]);
    let msg = config_error(&edited(|v| v["lidar"]["voxel_size"] = json!([0.0, 0.2, 0.2])));
    assert_names(&msg, &["lidar.voxel_size", "x must be positive"]);
}

#[test]
fn negative_and_fractional_sizes_name_their_field() {
    let msg = config_error(&edited(|v| v["lidar"]["encoder"]["stages"][1]["channels"] = json!(-16)));
    assert_names(&msg, &["lidar.encoder.stages[1].channels", "-16"]);
    let msg = config_error(&edited(|v| v["head"]["num_proposals"] = json!(20.5)));
    assert_names(&msg, &["head.num_proposals", "20.5"]);
    let msg = config_error(&edited(|v| v["camera"]["input_size_hw"] = json!([64, -160])));
    assert_names(&msg, &["camera.input_size_hw[1]", "-160"]);
}

#[test]
fn unknown_and_missing_fields_are_rejected() {
    let msg = config_error(&edited(|v| v["lidar"]["encoder"]["strides"] = json!([2])));
    assert_names(&msg, &["lidar.encoder", "unknown field `strides`"]);
    let msg = config_error(&edited(|v| {
        v["svdb"]["mamba"].as_object_mut().unwrap().remove("d_state");
    }));
    assert_names(&msg, &["svdb.mamba", "missing field `d_state`"]);
}

#[test]
fn channel_bookkeeping_is_checked() {
    let msg = config_error(&edited(|v| v["lidar"]["encoder"]["stages"][1]["channels"] = json!(12)));
    assert_names(&msg, &["lidar.encoder.stages[1].channels, lidar.encoder.stages[0].down_channels"]);
    let msg = config_error(&edited(|v| v["lidar"]["encoder"]["output_channels"] = json!(32)));
    assert_names(&msg, &["lidar.encoder.stages[3].channels, lidar.encoder.output_channels"]);
    let msg = config_error(&edited(|v| {
        v["lidar"]["encoder"]["stages"][3]["down_channels"] = json!(24);
    }));
    assert_names(&msg, &["lidar.encoder.stages[3].down_channels", "last stage"]);
}

#[test]
fn level_lists_are_checked() {
    let msg = config_error(&edited(|v| v["sbdb"]["blocks"] = json!([1, 1])));
    assert_names(&msg, &["sbdb.blocks, sbdb.strides", "same length"]);
    let msg = config_error(&edited(|v| v["svdb"]["img_encoder_strides"] = json!([1, 2, 32])));
    assert_names(&msg, &["svdb.img_encoder_strides[2]", "not divisible"]);
    let msg = config_error(&edited(|v| v["sbdb"]["strides"] = json!([2, 2, 2])));
    assert_names(&msg, &["sbdb.strides[0]", "stride 1"]);
    let msg = config_error(&edited(|v| v["head"]["nms_skip_classes"] = json!([8, 10])));
    assert_names(&msg, &["head.nms_skip_classes[1]", "class 10"]);
    let msg = config_error(&edited(|v| v["head"]["out_size_factor"] = json!(4)));
    assert_names(&msg, &["head.out_size_factor", "8"]);
}

#[test]
fn every_problem_is_reported_at_once() {
    let msg = config_error(&edited(|v| {
        v["sbdb"]["dcn_groups"] = json!(3);
        v["camera"]["input_size_hw"] = json!([64, 168]);
        v["svdb"]["fg_threshold"] = json!(1.5);
    }));
    assert!(msg.starts_with("3 problems"), "{msg}");
    assert_names(&msg, &["sbdb.dcn_groups", "camera.input_size_hw", "svdb.fg_threshold"]);
}
