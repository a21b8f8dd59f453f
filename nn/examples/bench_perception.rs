//! Milliseconds per call of each perception model on `examples/basketball1.png`, 2 threads.
//!
//! ```sh
//! cargo run --release -p troupe-nn --example bench_perception [-- THREADS [REPEATS]]
//! ```
//!
//! Times include each wrapper's pre- and post-processing (resizing, crop, mask mapping).

use std::path::Path;
use std::time::Instant;

use troupe_nn::perception::{
    BlazePose, MoveNet, MoveNetSize, RgbImage, SelfieSegmentation, SquareCrop, BLAZEPOSE_FILE,
    CROP_SIZE, MOVENET_FILE, SELFIE_FILE,
};
use troupe_nn::SessionOptions;

fn time<T>(label: &str, repeats: usize, mut f: impl FnMut() -> T) -> T {
    let mut out = f(); // warm-up
    let mut samples = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        out = f();
        samples.push(start.elapsed().as_secs_f64() * 1e3);
    }
    samples.sort_by(f64::total_cmp);
    let mean = samples.iter().sum::<f64>() / samples.len() as f64;
    println!(
        "{label:<44} median {:7.2} ms   mean {mean:7.2} ms   min {:7.2} ms   ({repeats} runs)",
        samples[samples.len() / 2],
        samples[0]
    );
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(2);
    let repeats: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(20);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let models = root.join("models/perception");
    let img = image::open(root.join("examples/basketball1.png"))?.to_rgb8();
    let (width, height) = (img.width() as usize, img.height() as usize);
    let pixels = img.into_raw();
    let image = RgbImage::new(&pixels, width, height)?;
    let session = SessionOptions::with_threads(threads);
    println!("basketball1.png {width}x{height}, {threads} intra-op threads");

    let start = Instant::now();
    let mut movenet256 = MoveNet::load(models.join(MOVENET_FILE), MoveNetSize::S256, &session)?;
    println!(
        "load MoveNet (and ONNX Runtime): {:.0} ms",
        start.elapsed().as_secs_f64() * 1e3
    );
    let mut movenet512 = MoveNet::load(models.join(MOVENET_FILE), MoveNetSize::S512, &session)?;
    let start = Instant::now();
    let mut blazepose = BlazePose::load(models.join(BLAZEPOSE_FILE), &session)?;
    println!(
        "load BlazePose: {:.0} ms",
        start.elapsed().as_secs_f64() * 1e3
    );
    let mut selfie = SelfieSegmentation::load(models.join(SELFIE_FILE), &session)?;

    let people = time("MoveNet 256 (letterbox + run)", repeats, || {
        movenet256.detect(image)
    })?;
    let people512 = time("MoveNet 512 (letterbox + run)", repeats, || {
        movenet512.detect(image)
    })?;
    println!(
        "  people: {} at 256, {} at 512",
        people.len(),
        people512.len()
    );
    let person = people.first().ok_or("MoveNet found nobody")?;
    let crop = SquareCrop::around(&person.bbox, 0.25, CROP_SIZE);
    let input = time("crop 256x256 for BlazePose", repeats, || {
        crop.extract(image)
    });
    let pose = time("BlazePose full (run on the crop)", repeats, || {
        blazepose.estimate(&input)
    })?;
    time("BlazePose mask -> image", repeats, || {
        crop.mask_to_image(&pose.mask, width, height)
    });
    time(
        "selfie segmentation (square + run + map back)",
        repeats,
        || selfie.segment(image),
    )?;
    Ok(())
}
