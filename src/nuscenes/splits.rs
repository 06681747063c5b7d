//! The official nuScenes splits (scene names per split), as the devkit's `create_splits_scenes` defines them,
//! and which dataset version each split belongs to.

use crate::error::{Error, Result};

#[rustfmt::skip]
#[path = "splits_data.rs"]
mod splits_data;
use splits_data::*;

/// The predefined split names, in the devkit's order.
pub const SPLITS: [&str; 7] = ["train", "val", "test", "mini_train", "mini_val", "train_detect", "train_track"];

/// Whether `split` is one of the devkit's predefined splits (otherwise it may be a custom split of
/// `v1.0-*/splits.json`).
pub fn is_predefined(split: &str) -> bool {
    SPLITS.contains(&split)
}

/// The scene numbers of a predefined split (`scene-0103` is 103), or `None` for an unknown name.
pub fn scene_numbers(split: &str) -> Option<Vec<u16>> {
    Some(match split {
        "train" => TRAIN_DETECT.iter().chain(TRAIN_TRACK.iter()).copied().collect(),
        "val" => VAL.to_vec(),
        "test" => TEST.to_vec(),
        "mini_train" => MINI_TRAIN.to_vec(),
        "mini_val" => MINI_VAL.to_vec(),
        "train_detect" => TRAIN_DETECT.to_vec(),
        "train_track" => TRAIN_TRACK.to_vec(),
        _ => return None,
    })
}

/// The scene names of a predefined split, e.g. `["scene-0103", "scene-0916"]` for `mini_val`.
pub fn scene_names(split: &str) -> Option<Vec<String>> {
    scene_numbers(split).map(|n| n.iter().map(|n| format!("scene-{n:04}")).collect())
}

/// Checks that a predefined split belongs to a dataset version as the devkit's `load_gt` does
/// (`train`/`val`/`train_detect`/`train_track` need `*trainval`, `mini_*` need `*mini`, `test` needs `*test`).
pub fn check_version(split: &str, version: &str) -> Result<()> {
    let suffix = match split {
        "train" | "val" | "train_detect" | "train_track" => "trainval",
        "mini_train" | "mini_val" => "mini",
        "test" => "test",
        _ => return Err(Error::Invalid(format!("`{split}` is not a predefined nuScenes split (one of {SPLITS:?})"))),
    };
    if version.ends_with(suffix) {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "split `{split}` belongs to a `*{suffix}` dataset version, not to `{version}` (use e.g. v1.0-{suffix})"
        )))
    }
}

/// Every predefined split that lists the scene `name`.
pub fn splits_of_scene(name: &str) -> Vec<&'static str> {
    let Some(n) = name.strip_prefix("scene-").and_then(|n| n.parse::<u16>().ok()) else { return vec![] };
    SPLITS.iter().copied().filter(|s| scene_numbers(s).is_some_and(|v| v.contains(&n))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_sizes_and_membership() {
        let sizes: Vec<usize> = SPLITS.iter().map(|s| scene_numbers(s).unwrap().len()).collect();
        assert_eq!(sizes, [700, 150, 150, 8, 2, 350, 350]);
        assert_eq!(scene_names("mini_val").unwrap(), ["scene-0103", "scene-0916"]);
        let mut all: Vec<u16> = ["train", "val", "test"].iter().flat_map(|s| scene_numbers(s).unwrap()).collect();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 1000, "train, val and test are disjoint and cover 1000 scenes");
        assert_eq!(splits_of_scene("scene-0061"), ["train", "mini_train", "train_detect"]);
        assert!(check_version("mini_val", "v1.0-mini").is_ok());
        assert!(check_version("val", "v1.0-mini").is_err());
        assert!(check_version("nonsense", "v1.0-mini").is_err());
    }
}
