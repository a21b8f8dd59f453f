//! What the stage logs to Rerun per frame: each group's loss terms and L_opt per iteration as
//! scalars (`refine/group_<g>/<term>` on the `iteration` timeline, the frame's `frame` time), the
//! objective per iteration as a bar chart on the frame (`refine/loss/group_<g>`: the loss curve
//! without leaving the `frame` timeline), and the bodies before and after under `world/refine/`.

use troupe_graph::recording::rerun;

use crate::frame::{person_color, FrameOutput};
use crate::objective::Weights;
use crate::solve::Phase;

/// Person id, colour, vertices before, vertices after.
type Body = (u32, [u8; 4], Vec<[f32; 3]>, Vec<[f32; 3]>);

struct Series {
    path: String,
    /// (iteration counted over both phases, value)
    values: Vec<(i64, f64)>,
}

/// An owned copy of what one frame logs (the logging runs on the recorder's thread).
pub struct Logged {
    series: Vec<Series>,
    /// Per group, the objective before the first iteration and after each.
    objectives: Vec<Vec<f64>>,
    bodies: Vec<Body>,
    triangles: Vec<[u32; 3]>,
    text: String,
}

impl Logged {
    pub fn new(out: &FrameOutput, weights: &Weights, triangles: &[[u32; 3]], text: String) -> Self {
        let mut series = Vec::new();
        let mut objectives = Vec::new();
        for (g, outcome) in out.groups.iter().enumerate() {
            let r = &outcome.result;
            objectives.push(
                std::iter::once(r.l_opt_before)
                    .chain(r.iterations.iter().map(|it| it.objective))
                    .collect(),
            );
            let mut add =
                |name: &str, f: &dyn Fn(&crate::solve::IterationRecord) -> f64, before: f64| {
                    let mut values = vec![(0, before)];
                    for (k, it) in r.iterations.iter().enumerate() {
                        values.push((k as i64 + 1, f(it)));
                    }
                    series.push(Series {
                        path: format!("refine/group_{g}/{name}"),
                        values,
                    });
                };
            let b = &r.before;
            add("L_contact", &|it| it.terms.contact, b.contact);
            add("L_penet", &|it| it.terms.penetration, b.penetration);
            add("L_gmm", &|it| it.terms.prior, b.prior);
            add("L_reg", &|it| it.terms.regularisation, b.regularisation);
            add(
                "L_opt",
                &|it| match it.phase {
                    Phase::Translation => f64::NAN,
                    Phase::Joint => it.terms.total(weights),
                },
                r.l_opt_before,
            );
            add("objective", &|it| it.objective, r.l_opt_before);
        }
        let bodies = out
            .persons
            .iter()
            .enumerate()
            .map(|(i, p)| {
                (
                    p.person_id,
                    person_color(p.person_id as usize),
                    out.vertices_before[i].clone(),
                    out.vertices_after[i].clone(),
                )
            })
            .collect();
        Self {
            series,
            objectives,
            bodies,
            triangles: triangles.to_vec(),
            text,
        }
    }

    pub fn log(self, rec: &rerun::RecordingStream) {
        for s in &self.series {
            for &(i, v) in &s.values {
                if v.is_finite() {
                    rec.set_time_sequence("iteration", i);
                    rec.log(s.path.as_str(), &rerun::Scalars::new([v])).ok();
                }
            }
        }
        rec.disable_timeline("iteration");
        for (g, values) in self.objectives.iter().enumerate() {
            rec.log(
                format!("refine/loss/group_{g}"),
                &rerun::BarChart::new(values.as_slice()),
            )
            .ok();
        }
        for (id, color, before, after) in self.bodies {
            for (name, v, alpha) in [("before", before, 90u8), ("after", after, 200u8)] {
                rec.log(
                    format!("world/refine/{name}/person_{id}"),
                    &rerun::Mesh3D::new(v)
                        .with_triangle_indices(self.triangles.iter().copied())
                        .with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(
                            color[0], color[1], color[2], alpha,
                        )),
                )
                .ok();
            }
        }
        rec.log("refine/log", &rerun::TextLog::new(self.text)).ok();
    }
}
