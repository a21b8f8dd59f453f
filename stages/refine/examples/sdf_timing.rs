use parry3d::math::Vector;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh, TriMeshFlags};
use std::time::Instant;
fn main() {
    let model = troupe_body::BodyModel::load("models/body/anny_notoes.safetensors").unwrap();
    let p = model.neutral_params();
    let v = model.pose(&p).unwrap().vertices;
    let verts: Vec<Vector> = v
        .iter()
        .map(|x| Vector::new(x[0] as f32, x[1] as f32, x[2] as f32))
        .collect();
    for flags in [
        TriMeshFlags::empty(),
        TriMeshFlags::ORIENTED,
        TriMeshFlags::ORIENTED | TriMeshFlags::DEFORMABLE,
    ] {
        let t = Instant::now();
        let mut m = TriMesh::with_flags(verts.clone(), model.faces().to_vec(), flags).unwrap();
        let build = t.elapsed().as_secs_f64() * 1e3;
        let moved: Vec<Vector> = verts
            .iter()
            .map(|q| *q + Vector::new(0.01, 0.0, 0.0))
            .collect();
        let t = Instant::now();
        m.set_vertices(&moved);
        let refit = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let mut inside = 0;
        for q in verts.iter().step_by(4) {
            let (pr, _) = m.project_local_point_and_get_location(*q, false);
            if pr.is_inside {
                inside += 1;
            }
        }
        println!("{flags:?}: build {build:.1} ms, set_vertices {refit:.1} ms, 3068 queries {:.1} ms ({inside} inside)", t.elapsed().as_secs_f64() * 1e3);
    }
}
