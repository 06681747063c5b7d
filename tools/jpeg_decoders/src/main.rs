//! For each JPEG given: decodes it with each candidate decoder, compares the RGB output with
//! Pillow's decode stored beside it (`NAME.png`, written by `Image.open(f).convert("RGB")`) and
//! prints the median wall and process CPU time of `--runs` decodes (default 21; file already in
//! memory). CPU time is the steadier figure on a loaded machine.

use std::path::Path;
use std::time::Instant;

type Decode = fn(&[u8]) -> Result<Vec<u8>, String>;

fn jpeg_decoder(bytes: &[u8]) -> Result<Vec<u8>, String> {
    let mut d = jpeg_decoder::Decoder::new(bytes);
    let pixels = d.decode().map_err(|e| e.to_string())?;
    match d.info().map(|i| i.pixel_format) {
        Some(jpeg_decoder::PixelFormat::RGB24) => Ok(pixels),
        Some(jpeg_decoder::PixelFormat::L8) => Ok(pixels.iter().flat_map(|&v| [v, v, v]).collect()),
        other => Err(format!("pixel format {other:?}")),
    }
}

/// zune-jpeg as the engine's `frame::read_image` sets it up.
fn zune_jpeg(bytes: &[u8]) -> Result<Vec<u8>, String> {
    zune_jpeg_with(bytes, true)
}

/// The same without platform intrinsics: the portable code that machines without AVX2 or NEON run.
fn zune_jpeg_scalar(bytes: &[u8]) -> Result<Vec<u8>, String> {
    zune_jpeg_with(bytes, false)
}

fn zune_jpeg_with(bytes: &[u8], intrinsics: bool) -> Result<Vec<u8>, String> {
    use zune_jpeg::zune_core::{bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions};
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_strict_mode(true)
        .set_use_unsafe(intrinsics);
    zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options).decode().map_err(|e| e.to_string())
}

fn turbojpeg(bytes: &[u8]) -> Result<Vec<u8>, String> {
    // Flags 0: ISLOW IDCT, fancy upsampling (libjpeg-turbo's defaults, what Pillow uses).
    turbojpeg::decompress(bytes, turbojpeg::PixelFormat::RGB).map(|i| i.pixels).map_err(|e| e.to_string())
}

fn pillow_twin(jpeg: &Path) -> Vec<u8> {
    let path = jpeg.with_extension("png");
    let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    buf.truncate(info.buffer_size());
    buf
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut runs = 21;
    if let Some(i) = args.iter().position(|a| a == "--runs") {
        runs = args[i + 1].parse().expect("--runs N");
        args.drain(i..i + 2);
    }
    let decoders: [(&str, Decode); 4] = [
        ("jpeg-decoder 0.3.2", jpeg_decoder),
        ("zune-jpeg 0.5.17", zune_jpeg),
        ("zune-jpeg 0.5.17, no intrinsics", zune_jpeg_scalar),
        ("turbojpeg 0.5.4 + system libjpeg-turbo", turbojpeg),
    ];
    println!("| file | decoder | vs Pillow | median wall ms ({runs} runs) | median CPU ms |\n|---|---|---|---|---|");
    for file in &args {
        let path = Path::new(file);
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{file}: {e}"));
        let twin = pillow_twin(path);
        let name = path.file_name().unwrap().to_string_lossy();
        // Runs alternate between the decoders, so load on the machine spreads over all of them.
        let mut times = vec![Vec::new(); decoders.len()];
        for _ in 0..runs {
            for ((_, decode), times) in decoders.iter().zip(&mut times) {
                let (t, cpu) = (Instant::now(), process_cpu_ms());
                let _ = std::hint::black_box(decode(std::hint::black_box(&bytes)));
                times.push((t.elapsed().as_secs_f64() * 1e3, process_cpu_ms() - cpu));
            }
        }
        for ((decoder, decode), times) in decoders.into_iter().zip(times) {
            let median = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[runs / 2]
            };
            let (wall, cpu) = times.into_iter().unzip();
            let verdict = verdict(decode(&bytes), &twin);
            println!("| {name} | {decoder} | {verdict} | {:.2} | {:.2} |", median(wall), median(cpu));
        }
    }
}

/// The CPU time of the process (all its threads) in milliseconds.
fn process_cpu_ms() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

/// How a decode compares with Pillow's.
fn verdict(decoded: Result<Vec<u8>, String>, twin: &[u8]) -> String {
    match decoded {
        Err(e) => format!("error: {e}"),
        Ok(rgb) if rgb.len() != twin.len() => format!("{} bytes, Pillow {}", rgb.len(), twin.len()),
        Ok(rgb) => {
            let diff: Vec<i32> =
                rgb.iter().zip(twin).map(|(a, b)| (*a as i32 - *b as i32).abs()).filter(|d| *d > 0).collect();
            match diff.iter().max() {
                None => "exact".to_string(),
                Some(worst) => {
                    format!("{:.2} % of values differ, by up to {worst}", 100.0 * diff.len() as f64 / rgb.len() as f64)
                }
            }
        }
    }
}
