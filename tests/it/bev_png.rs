//! The BEV picture's geometry on a hand-made scene (no GPU): size, orientation (x right, y up), cell
//! placement, the class colour and the heading of a box, the dashed ground truth, and the PNG
//! round trip through `frame::read_image`.
use bevdilation::bev_png::{class_colour, render_bev, BevScene, BACKGROUND, DILATED, LEGEND_WIDTH, POINT, VOXEL};
use bevdilation::frame::{read_image, RgbImage};
use bevdilation::Box3d;

/// A box of class `label_id` (the picture draws by id; the name is the legend's business).
fn bx(b: [f32; 9], label_id: u32, score: Option<f32>) -> Box3d {
    Box3d::from_array(&b, format!("class {label_id}"), label_id, score)
}

fn px(img: &RgbImage, x: usize, y: usize) -> [u8; 3] {
    img.data[3 * (y * img.width + x)..][..3].try_into().unwrap()
}

/// `c` at pixel `(x, y)` or next to it (lines on exact pixel boundaries may land one pixel over).
fn near(img: &RgbImage, x: usize, y: usize, c: [u8; 3]) -> bool {
    (y - 1..=y + 1).any(|y| (x - 1..=x + 1).any(|x| px(img, x, y) == c))
}

/// A 20 m x 10 m range at 40 px/m (800 x 400 map), a 10 x 5 cell grid of 2 m cells.
fn scene() -> BevScene {
    BevScene {
        range: [-10.0, -5.0, -3.0, 10.0, 5.0, 5.0],
        bev_hw: [5, 10],
        points: vec![[5.0, 2.5], [-20.0, 0.0]],
        voxels: vec![[0, 0]],
        dilated: vec![[4, 9]],
        // A car 4 m x 2 m at (5, -2.5) heading +y (yaw pi/2); a pedestrian box further left.
        detections: vec![
            bx([5.0, -2.5, 0.0, 4.0, 2.0, 1.5, std::f32::consts::FRAC_PI_2, 0.0, 0.0], 0, Some(0.9)),
            bx([-5.0, 0.0, 0.0, 1.0, 1.0, 1.8, 0.0, 0.0, 0.0], 8, Some(0.6)),
        ],
        min_score: 0.0,
        ground_truth: vec![bx([0.0, 3.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0], 1, None)],
        classes: ["car", "truck", "c", "b", "t", "barrier", "m", "bicycle", "pedestrian", "cone"]
            .map(String::from)
            .to_vec(),
    }
}

#[test]
fn geometry_and_colours() {
    let img = render_bev(&scene(), 800);
    assert_eq!((img.width, img.height), (800 + LEGEND_WIDTH, 400));
    // Cell (y 0, x 0) is the bottom-left 2 m square: columns 0..80, rows 320..400; cell (4, 9) top-right.
    assert_eq!(px(&img, 40, 395), VOXEL);
    assert_eq!(px(&img, 760, 5), DILATED);
    assert_eq!(px(&img, 40, 5), BACKGROUND, "no cell at the top-left");
    // The point at (5, 2.5) m: column 600, row 100 (x right, y up); the one outside is not drawn.
    assert_eq!(px(&img, 600, 100), POINT);
    // The car heading +y: its long sides are vertical, x = 4 and 6 m (columns 200 px apart: 560, 640),
    // y from -4.5 to -0.5 m (rows 380..220); the heading tick runs from the centre (600, 300) up to
    // the front edge at row 220.
    let car = class_colour(0);
    assert!(near(&img, 560, 300, car), "left side");
    assert!(near(&img, 640, 300, car), "right side");
    assert!(near(&img, 580, 220, car), "front edge");
    assert!(near(&img, 600, 260, car), "heading tick (towards +y = up)");
    assert_eq!(px(&img, 600, 340), BACKGROUND, "no tick behind the centre");
    assert_eq!(px(&img, 610, 260), BACKGROUND, "inside the box");
    assert!(near(&img, 580, 380, car), "back edge");
    // The dashed truck (ground truth) along its top edge y = 4 m
    // (row 40) from x = -2 to 2 m: some pixels on, some off.
    // The pedestrian (1 m square at (-5, 0): columns 180..220, rows 180..220) in its own colour.
    assert!(near(&img, 200, 180, class_colour(8)) && near(&img, 210, 200, class_colour(8)));
    let edge: Vec<bool> = (330..470).map(|x| px(&img, x, 40) == class_colour(1)).collect();
    assert!(edge.iter().any(|&on| on) && edge.iter().any(|&on| !on), "dashed");
    // The legend panel holds the layer swatches and the classes present.
    let legend = |c: [u8; 3]| (800..img.width).any(|x| (0..img.height).any(|y| px(&img, x, y) == c));
    for c in [VOXEL, DILATED, car, class_colour(1), class_colour(8)] {
        assert!(legend(c), "{c:?} in the legend");
    }
    assert!(!legend(class_colour(5)), "absent classes are not listed");

    let path = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bev-synthetic.png");
    bevdilation::bev_png::write(&path, &scene()).unwrap();
    assert_eq!(read_image(&path, None).unwrap(), render_bev(&scene(), bevdilation::bev_png::DEFAULT_MAP_SIZE));
}

#[test]
fn boxes_beyond_the_range_stay_off_the_legend() {
    // A barrier (a class not otherwise present) centred 14 m right of a map that ends at 10 m, long
    // enough to cross the map's right edge: only its part inside the map is drawn.
    let mut s = scene();
    s.detections = vec![bx([13.0, 0.0, 0.0, 8.0, 1.0, 1.0, 0.0, 0.0, 0.0], 5, Some(1.0))];
    let img = render_bev(&s, 800);
    let barrier = class_colour(5);
    let drawn = |xs: std::ops::Range<usize>| xs.clone().any(|x| (0..img.height).any(|y| px(&img, x, y) == barrier));
    assert!(drawn(760..800), "the part inside the map is drawn");
    // The legend lists the barrier in a swatch 14 px wide at x 812..826; nothing else of it beyond.
    assert!(!drawn(826..img.width), "the box's outside part does not reach into the legend panel");
}

#[test]
fn detections_below_min_score_are_not_drawn() {
    // The pedestrian scores 0.6: a cut at 0.7 removes its box and its legend entry, the car (0.9) stays.
    let img = render_bev(&scene().with_min_score(0.7), 800);
    let legend = |c: [u8; 3]| (800..img.width).any(|x| (0..img.height).any(|y| px(&img, x, y) == c));
    assert!(!near(&img, 200, 180, class_colour(8)), "the pedestrian's box is not drawn");
    assert!(!legend(class_colour(8)), "nor listed");
    assert!(near(&img, 560, 300, class_colour(0)) && legend(class_colour(0)), "the car is");
    // The map (left of the legend, whose text names the cut) at a cut of exactly 0.6 is the uncut map.
    let map = |img: &RgbImage| -> Vec<[u8; 3]> {
        (0..img.height).flat_map(|y| (0..800).map(move |x| (x, y))).map(|(x, y)| px(img, x, y)).collect()
    };
    let (at, uncut) = (render_bev(&scene().with_min_score(0.6), 800), render_bev(&scene(), 800));
    assert!(map(&at) == map(&uncut), "the cut is inclusive");
}
