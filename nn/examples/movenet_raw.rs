//! Every row MoveNet MultiPose returns for an image, before the score threshold and the duplicate
//! suppression: score, box and the number of keypoints above 0.3; at 256 and 512.
//!
//! ```sh
//! cargo run --release -p troupe-nn --example movenet_raw -- IMAGE...
//! ```

// run by hand: a panic with its message is the report
#![allow(clippy::unwrap_used)]

use std::path::Path;

use troupe_nn::perception::{MoveNet, MoveNetOptions, MoveNetSize, RgbImage, MOVENET_FILE};
use troupe_nn::SessionOptions;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let session = SessionOptions::default();
    for path in std::env::args().skip(1) {
        let img = image::open(&path)?.to_rgb8();
        println!("{path} ({}x{})", img.width(), img.height());
        for size in [MoveNetSize::S256, MoveNetSize::S512] {
            let mut net = MoveNet::with_options(
                root.join("models/perception").join(MOVENET_FILE),
                MoveNetOptions {
                    size,
                    min_person_score: 0.0,
                    max_overlap: 1.0,
                    ..MoveNetOptions::default()
                },
                &session,
            )?;
            let people = net.detect(RgbImage::new(
                img.as_raw(),
                img.width() as usize,
                img.height() as usize,
            )?)?;
            let shown: Vec<_> = people.iter().filter(|p| p.score >= 0.02).collect();
            for (i, a) in shown.iter().enumerate() {
                for (j, b) in shown.iter().enumerate().skip(i + 1) {
                    let mut d: Vec<f32> = a
                        .keypoints
                        .iter()
                        .zip(&b.keypoints)
                        .filter(|(p, q)| p.score >= 0.3 && q.score >= 0.3)
                        .map(|(p, q)| (p.x - q.x).hypot(p.y - q.y))
                        .collect();
                    d.sort_by(f32::total_cmp);
                    let h = a.bbox.height().max(b.bbox.height());
                    println!(
                        "  {size:?} rows {i} and {j}: box IoU {:.2}, median distance of the {} keypoints confident in both {}",
                        a.bbox.iou(&b.bbox),
                        d.len(),
                        d.get(d.len() / 2)
                            .map_or("-".to_string(), |m| format!("{:.2} of the taller box", m / h))
                    );
                }
            }
            for p in shown {
                let b = &p.bbox;
                println!(
                    "  {size:?} score {:.3} box ({:.0},{:.0})-({:.0},{:.0}) keypoints > 0.3: {}",
                    p.score,
                    b.x0,
                    b.y0,
                    b.x1,
                    b.y1,
                    p.keypoints.iter().filter(|k| k.score > 0.3).count()
                );
            }
        }
    }
    Ok(())
}
