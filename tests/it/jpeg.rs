//! Image decoding as the original's loader does it, and header size checks.
//!
//! Every JPEG of `tests/data/images/jpeg/` (written by `tools/make_jpeg_fixtures.py`) must decode
//! bit for bit as Pillow's `Image.open(f).convert("RGB")` did (stored beside it as `NAME.png`).
//! Crafted headers claiming huge images must be refused from the header, before anything the size
//! of the image is allocated.

use std::fs;
use std::path::{Path, PathBuf};

use bevdilation::frame::read_image;

const FIXTURE_DIR: &str = "tests/data/images/jpeg";

/// Every fixture the script writes: a missing one fails the test.
const FIXTURES: &[&str] = &[
    "baseline-420-1x1",
    "baseline-420-33x31",
    "baseline-420-40x24-q100",
    "baseline-420-48x32-q75",
    "baseline-422-35x17",
    "baseline-444-17x9",
    "baseline-444-1x1",
    "gray-23x19",
    "gray-progressive-18x13",
    "optimized-420-31x33",
    "progressive-420-41x27",
    "progressive-422-26x19",
    "progressive-444-19x23",
    "progressive-restart-420-45x29",
    "restart-blocks-420-50x34",
    "restart-rows-444-37x21",
    "rgb-444-21x15",
];

/// Pillow's decode of `NAME.jpg`, read with the png crate: `(width, height, rgb)`.
fn pillow_twin(name: &str) -> (usize, usize, Vec<u8>) {
    let path = Path::new(FIXTURE_DIR).join(format!("{name}.png"));
    let file = fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight), "{}", path.display());
    buf.truncate(info.buffer_size());
    (info.width as usize, info.height as usize, buf)
}

#[test]
fn every_jpeg_fixture_decodes_bit_identical_to_pillow() {
    for name in FIXTURES {
        let path = Path::new(FIXTURE_DIR).join(format!("{name}.jpg"));
        let (width, height, twin) = pillow_twin(name);
        let image = read_image(&path, Some([height, width])).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((image.width, image.height), (width, height), "{name}.jpg");
        if let Some(i) = image.data.iter().zip(&twin).position(|(a, b)| a != b) {
            let (x, y) = (i / 3 % width, i / 3 / width);
            let px = |d: &[u8]| [d[i / 3 * 3], d[i / 3 * 3 + 1], d[i / 3 * 3 + 2]];
            panic!("{name}.jpg: pixel ({x}, {y}) is {:?}, Pillow decodes {:?}", px(&image.data), px(&twin));
        }
    }
}

#[test]
fn the_fixture_list_matches_the_folder() {
    let mut found: Vec<String> = fs::read_dir(FIXTURE_DIR)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter_map(|f| f.strip_suffix(".jpg").map(str::to_owned))
        .collect();
    found.sort();
    assert_eq!(found, FIXTURES, "tools/make_jpeg_fixtures.py and FIXTURES must list the same files");
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("jpeg-tests");
    fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// CRC-32 (IEEE) of a PNG chunk's type and data.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0xEDB8_8320 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}

/// A PNG whose header claims `width` x `height` RGB, with a few bytes of image data.
fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8; 4], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let body = [&kind[..], data].concat();
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
    };
    let ihdr = [&width.to_be_bytes()[..], &height.to_be_bytes(), &[8, 2, 0, 0, 0]].concat();
    chunk(b"IHDR", &ihdr);
    // A zlib stream starting a stored block: valid enough for the header to be read.
    chunk(b"IDAT", &[0x78, 0x01, 0x00, 0x10, 0x00, 0xEF, 0xFF, 0, 0, 0, 0]);
    chunk(b"IEND", &[]);
    out
}

/// A 1x1 baseline JPEG fixture whose frame header (SOF0) is patched to claim `width` x `height`.
fn jpeg_claiming(width: u16, height: u16) -> Vec<u8> {
    let mut bytes = fs::read(Path::new(FIXTURE_DIR).join("baseline-444-1x1.jpg")).unwrap();
    let sof = bytes.windows(2).position(|m| m == [0xFF, 0xC0]).expect("a baseline frame header");
    // FF C0, length (2), precision (1), height (2), width (2).
    bytes[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
    bytes[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
    bytes
}

#[test]
fn a_huge_png_header_is_refused_before_allocation() {
    let path = scratch("huge.png");
    fs::write(&path, png_claiming(100_000, 100_000)).unwrap();
    for expected in [Some([900, 1600]), None] {
        let e = read_image(&path, expected).unwrap_err().to_string();
        assert!(e.contains("huge.png") && e.contains("100000x100000 (WxH)"), "{e}");
        if expected.is_some() {
            assert!(e.contains("1600x900 is expected"), "{e}");
        }
    }
}

#[test]
fn a_huge_jpeg_header_is_refused_before_allocation() {
    let path = scratch("huge.jpg");
    fs::write(&path, jpeg_claiming(65_500, 65_500)).unwrap();
    for expected in [Some([900, 1600]), None] {
        let e = read_image(&path, expected).unwrap_err().to_string();
        assert!(e.contains("huge.jpg") && e.contains("65500x65500 (WxH)"), "{e}");
        if expected.is_some() {
            assert!(e.contains("1600x900 is expected"), "{e}");
        }
    }
}

#[test]
fn a_size_other_than_the_expected_one_is_an_error_naming_both() {
    let path = Path::new(FIXTURE_DIR).join("baseline-420-33x31.jpg");
    let e = read_image(&path, Some([31, 32])).unwrap_err().to_string();
    assert!(
        e.contains("baseline-420-33x31.jpg") && e.contains("33x31 (WxH)") && e.contains("32x31 is expected"),
        "{e}"
    );
    let e = read_image(Path::new("tests/data/images/gradient-rgba.png"), Some([20, 12])).unwrap_err().to_string();
    assert!(e.contains("gradient-rgba.png") && e.contains("20x12 (WxH)") && e.contains("12x20 is expected"), "{e}");
}

#[test]
fn cmyk_and_corrupt_jpegs_are_errors() {
    let path = Path::new("tests/data/images/cmyk.jpg");
    let e = read_image(path, None).unwrap_err().to_string();
    assert!(e.contains("cmyk.jpg") && e.contains("a YCbCr, RGB or grayscale JPEG is needed"), "{e}");

    // Truncated scan data is an error, not a partly filled image.
    let bytes = fs::read(Path::new(FIXTURE_DIR).join("baseline-420-48x32-q75.jpg")).unwrap();
    let path = scratch("truncated.jpg");
    fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let e = read_image(&path, Some([32, 48])).unwrap_err().to_string();
    assert!(e.contains("truncated.jpg"), "{e}");
}
