//! Part masks: every person's posed body rendered with the frame's camera by the z-buffered
//! rasteriser, so that people in front occlude people behind; each pixel of person i's part mask holds
//! the contact region + 1 of the body surface seen there (0 elsewhere).

use troupe_body::BodyModel;
use troupe_geometry::raster::RenderError;
use troupe_geometry::raster::{render, RenderOptions, NO_LABEL};
use troupe_geometry::TriMesh;
use troupe_schemas::PinholeCamera;

/// A posed body as a labelled triangle mesh in the camera frame.
pub fn labelled_mesh(model: &BodyModel, vertices: &[[f64; 3]]) -> TriMesh {
    TriMesh::new(
        vertices
            .iter()
            .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
            .collect(),
        model.faces().to_vec(),
    )
    .with_labels(model.vertex_regions().iter().map(|&r| r as u16).collect())
}

/// One part mask per mesh (`camera.width x camera.height`), in the meshes' order.
pub fn part_masks(camera: &PinholeCamera, meshes: &[TriMesh]) -> Result<Vec<Vec<u8>>, RenderError> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut out = vec![vec![0u8; w * h]; meshes.len()];
    if meshes.is_empty() {
        return Ok(out);
    }
    let refs: Vec<&TriMesh> = meshes.iter().collect();
    let rendering = render(
        camera,
        &nalgebra::Isometry3::identity(),
        &refs,
        &RenderOptions::default(),
    )?;
    for (i, (&inst, &label)) in rendering.instance.iter().zip(&rendering.label).enumerate() {
        if inst > 0 && label != NO_LABEL {
            out[inst as usize - 1][i] = (label + 1).min(255) as u8;
        }
    }
    Ok(out)
}
