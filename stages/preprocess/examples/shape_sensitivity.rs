//! How much of the body surface error a shape guess costs at the right stature and pose: the
//! chamfer distance between a body of synth's adult shape distribution and the same body (same
//! pose, same stature) with some phenotypes replaced by the fit's prior values.
//! `cargo run --release -p troupe-preprocess --example shape_sensitivity [N]`
use troupe_body::BodyModel;
use troupe_geometry::metrics::{chamfer_cm, SamplingOptions};
use troupe_geometry::TriMesh;
use troupe_preprocess::fit::shape_with_stature;

fn main() -> anyhow::Result<()> {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(20);
    let model = BodyModel::load("models/body/anny_notoes.safetensors")?;
    let mut state = 12345u64;
    let mut unit = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mesh = |shape: &[f64]| -> anyhow::Result<TriMesh> {
        let mut p = model.neutral_params();
        p.shape = shape.to_vec();
        let v = model.pose(&p)?.vertices;
        Ok(TriMesh::new(
            v.iter()
                .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
                .collect(),
            model.faces().to_vec(),
        ))
    };
    // which phenotypes are replaced by the prior's value (gender, age, muscle, weight, -, proportions)
    let cases: [(&str, &[(usize, f64)]); 5] = [
        ("gender->0.5", &[(0, 0.5)]),
        ("muscle,weight->0.5", &[(2, 0.5), (3, 0.5)]),
        ("proportions->0.5", &[(5, 0.5)]),
        ("age->0.65", &[(1, 0.65)]),
        (
            "all but height",
            &[(0, 0.5), (1, 0.65), (2, 0.5), (3, 0.5), (5, 0.5)],
        ),
    ];
    let mut sums = vec![0.0; cases.len()];
    let o = SamplingOptions {
        samples: 5000,
        seed: 1,
    };
    for _ in 0..n {
        let shape = vec![
            unit(),
            0.67 + 0.28 * unit(),
            0.2 + 0.6 * unit(),
            0.2 + 0.6 * unit(),
            0.3 + 0.4 * unit(),
            0.3 + 0.4 * unit(),
        ];
        let h = model.standing_height(&shape)?;
        let truth = mesh(&shape)?;
        for (c, (_, repl)) in cases.iter().enumerate() {
            let mut s = shape.clone();
            for &(i, v) in repl.iter() {
                s[i] = v;
            }
            let s = shape_with_stature(&model, &s, h)?;
            sums[c] += chamfer_cm(&mesh(&s)?, &truth, &o)?.chamfer_cm;
        }
    }
    for (c, (name, _)) in cases.iter().enumerate() {
        println!("{name}: CD {:.2} cm (mean of {n})", sums[c] / n as f64);
    }
    Ok(())
}
