//! Timings of the pieces one objective evaluation is made of (release): parry3d mesh build and
//! refit, closest-point queries, shape evaluation, posing, face centres.
use parry3d::math::Vector;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh, TriMeshFlags};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let model = troupe_body::BodyModel::load("models/body/anny_notoes.safetensors")?;
    let p = model.neutral_params();
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let rest = model.rest(&p.shape)?;
    println!("rest (shape evaluation) {:.2} ms", ms(t));
    let t = Instant::now();
    let rest2 = rest.clone();
    println!("rest clone {:.2} ms", ms(t));
    let t = Instant::now();
    let posed = model.pose_rest(&rest2, &p)?;
    println!("pose_rest {:.2} ms", ms(t));
    let t = Instant::now();
    let _c = model.face_centres(&posed.vertices);
    println!("face centres {:.2} ms", ms(t));
    let v = posed.vertices;
    let verts: Vec<Vector> = v
        .iter()
        .map(|x| Vector::new(x[0] as f32, x[1] as f32, x[2] as f32))
        .collect();
    for flags in [TriMeshFlags::empty(), TriMeshFlags::ORIENTED] {
        let t = Instant::now();
        let mut m = TriMesh::with_flags(verts.clone(), model.faces().to_vec(), flags)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let build = ms(t);
        let moved: Vec<Vector> = verts
            .iter()
            .map(|q| *q + Vector::new(0.01, 0.0, 0.0))
            .collect();
        let t = Instant::now();
        m.set_vertices(&moved);
        let refit = ms(t);
        let t = Instant::now();
        for q in verts.iter().step_by(4) {
            let _ = m.project_local_point_and_get_location(*q, false);
        }
        println!(
            "{flags:?}: build {build:.1} ms, set_vertices {refit:.1} ms, {} queries {:.1} ms",
            verts.len().div_ceil(4),
            ms(t)
        );
    }
    Ok(())
}
