//! Aggregation: the figures of the scenes of each category, and of all, as one table row each
//! ([`Summary`], [`summarise`]).

use crate::{joints, PairScores, PenetrationScores, PersonScores, SceneScores, Scores};

/// Means of contact scores over pairs.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ContactSummary {
    /// Ground-truth pairs in contact (the scores are their means; `None` without any).
    pub pairs_in_contact: usize,
    pub signature: Option<Scores>,
    pub segmentation: Option<Scores>,
    /// The same over the pairs in contact whose two people were both found.
    pub pairs_in_contact_found: usize,
    pub signature_found: Option<Scores>,
    pub segmentation_found: Option<Scores>,
    /// Ground-truth pairs not in contact, and how many of them the prediction says touch.
    pub pairs_without_contact: usize,
    pub false_contacts: usize,
    /// Pairs in contact that the prediction says touch.
    pub found_contacts: usize,
    /// Touching or not, over all pairs: 2 TP / (2 TP + FP + FN) (`None` without a pair in
    /// contact or a predicted one).
    pub contact_f1: Option<f64>,
}

pub(crate) fn contact_summary<'a>(pairs: impl Iterator<Item = &'a PairScores>) -> ContactSummary {
    let mut s = ContactSummary::default();
    let (mut sig, mut seg) = (Scores::default(), Scores::default());
    let (mut sig_found, mut seg_found) = (Scores::default(), Scores::default());
    let add = |acc: &mut Scores, x: &Scores| {
        acc.iou += x.iou;
        acc.precision += x.precision;
        acc.recall += x.recall;
        acc.f1 += x.f1;
    };
    for p in pairs {
        if p.in_contact {
            s.pairs_in_contact += 1;
            s.found_contacts += p.predicted_contact as usize;
            add(&mut sig, &p.signature);
            add(&mut seg, &p.segmentation);
            if p.both_found {
                s.pairs_in_contact_found += 1;
                add(&mut sig_found, &p.signature);
                add(&mut seg_found, &p.segmentation);
            }
        } else {
            s.pairs_without_contact += 1;
            s.false_contacts += p.predicted_contact as usize;
        }
    }
    let mean = |x: Scores, n: usize| {
        (n > 0).then(|| {
            let n = n as f64;
            Scores {
                iou: x.iou / n,
                precision: x.precision / n,
                recall: x.recall / n,
                f1: x.f1 / n,
            }
        })
    };
    s.signature = mean(sig, s.pairs_in_contact);
    s.segmentation = mean(seg, s.pairs_in_contact);
    s.signature_found = mean(sig_found, s.pairs_in_contact_found);
    s.segmentation_found = mean(seg_found, s.pairs_in_contact_found);
    let (tp, fp, fn_) = (
        s.found_contacts,
        s.false_contacts,
        s.pairs_in_contact - s.found_contacts,
    );
    if tp + fp + fn_ > 0 {
        s.contact_f1 = Some(2.0 * tp as f64 / (2 * tp + fp + fn_) as f64);
    }
    s
}

/// One row of a table: the figures of a category (or of everything).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub category: String,
    pub scenes: usize,
    /// Items the export wrote no frame for.
    pub not_exported: usize,
    pub truth_people: usize,
    pub predicted_people: usize,
    pub matched: usize,
    pub missed: usize,
    pub extra: usize,
    /// Means over matched people (cm); `None` without any.
    pub chamfer_cm: Option<f64>,
    pub p2s_cm: Option<f64>,
    /// The same with each prediction moved onto the truth's root.
    pub chamfer_root_aligned_cm: Option<f64>,
    pub p2s_root_aligned_cm: Option<f64>,
    pub root_error_cm: Option<f64>,
    /// Penetration of the predicted people in scenes with 2+ people: mean share of vertices
    /// inside another person (%), mean depth of those vertices (cm, over people with any), max.
    pub penetration_pct: Option<f64>,
    /// Mean over people of the share of vertices more than 5 mm inside another person (%).
    pub penetration_deep_pct: Option<f64>,
    pub penetration_mean_cm: Option<f64>,
    pub penetration_max_cm: Option<f64>,
    /// The same of the ground-truth bodies.
    pub truth_penetration_pct: Option<f64>,
    pub truth_penetration_max_cm: Option<f64>,
    /// Depth order accuracy between matched people (%), and the pairs it counts.
    pub depth_order_pct: Option<f64>,
    pub depth_order_pairs: usize,
    /// Means over matched people with exported keypoints (cm).
    pub mpjpe_cm: Option<f64>,
    pub pa_mpjpe_cm: Option<f64>,
    /// Median over pairs of matched people of the pairwise distance error (%), and the pairs.
    pub pair_distance_error_pct: Option<f64>,
    pub pair_distance_pairs: usize,
    pub contacts_geometric: Option<ContactSummary>,
    pub contacts_predicted: Option<ContactSummary>,
    /// Scenes whose camera-frame truth contacts differ from `scene.json`'s (ties at region
    /// borders, see [`SceneScores::truth_contacts_as_written`]).
    pub truth_contacts_differ_from_file: usize,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn summary_of(category: &str, scenes: &[&SceneScores]) -> Summary {
    let persons: Vec<&PersonScores> = scenes.iter().flat_map(|s| &s.matched).collect();
    let pen: Vec<&PenetrationScores> = scenes.iter().flat_map(|s| &s.penetration).collect();
    let tpen: Vec<&PenetrationScores> = scenes.iter().flat_map(|s| &s.truth_penetration).collect();
    let pen_depths: Vec<f64> = pen
        .iter()
        .filter(|p| p.share_pct > 0.0)
        .map(|p| p.mean_depth_cm)
        .collect();
    let max = |v: &[&PenetrationScores]| {
        (!v.is_empty()).then(|| v.iter().map(|p| p.max_depth_cm).fold(0.0, f64::max))
    };
    let correct: usize = scenes.iter().map(|s| s.depth_order_correct).sum();
    let pair_errors: Vec<f64> = scenes
        .iter()
        .flat_map(|s| s.pair_distance_errors_pct.iter().copied())
        .collect();
    let pairs: usize = scenes.iter().map(|s| s.depth_order_pairs).sum();
    let geometric: Vec<&PairScores> = scenes.iter().flat_map(|s| &s.contacts_geometric).collect();
    let any_predicted = scenes.iter().any(|s| s.contacts_predicted.is_some());
    let predicted: Vec<&PairScores> = scenes
        .iter()
        .flat_map(|s| s.contacts_predicted.iter().flatten())
        .collect();
    Summary {
        category: category.to_string(),
        scenes: scenes.len(),
        not_exported: scenes.iter().filter(|s| !s.exported).count(),
        truth_people: scenes.iter().map(|s| s.truth_people).sum(),
        predicted_people: scenes.iter().map(|s| s.predicted_people).sum(),
        matched: persons.len(),
        missed: scenes.iter().map(|s| s.missed.len()).sum(),
        extra: scenes.iter().map(|s| s.extra.len()).sum(),
        chamfer_cm: mean(&persons.iter().map(|p| p.chamfer_cm).collect::<Vec<_>>()),
        p2s_cm: mean(&persons.iter().map(|p| p.p2s_cm).collect::<Vec<_>>()),
        chamfer_root_aligned_cm: mean(
            &persons
                .iter()
                .map(|p| p.chamfer_root_aligned_cm)
                .collect::<Vec<_>>(),
        ),
        p2s_root_aligned_cm: mean(
            &persons
                .iter()
                .map(|p| p.p2s_root_aligned_cm)
                .collect::<Vec<_>>(),
        ),
        root_error_cm: mean(&persons.iter().map(|p| p.root_error_cm).collect::<Vec<_>>()),
        penetration_pct: mean(&pen.iter().map(|p| p.share_pct).collect::<Vec<_>>()),
        penetration_deep_pct: mean(&pen.iter().map(|p| p.deep_share_pct).collect::<Vec<_>>()),
        penetration_mean_cm: if pen.is_empty() {
            None
        } else {
            Some(mean(&pen_depths).unwrap_or(0.0))
        },
        penetration_max_cm: max(&pen),
        truth_penetration_pct: mean(&tpen.iter().map(|p| p.share_pct).collect::<Vec<_>>()),
        truth_penetration_max_cm: max(&tpen),
        depth_order_pct: (pairs > 0).then(|| 100.0 * correct as f64 / pairs as f64),
        depth_order_pairs: pairs,
        mpjpe_cm: mean(
            &persons
                .iter()
                .filter_map(|p| p.mpjpe_cm)
                .collect::<Vec<_>>(),
        ),
        pa_mpjpe_cm: mean(
            &persons
                .iter()
                .filter_map(|p| p.pa_mpjpe_cm)
                .collect::<Vec<_>>(),
        ),
        pair_distance_error_pct: joints::median(&pair_errors),
        pair_distance_pairs: pair_errors.len(),
        contacts_geometric: (!geometric.is_empty()).then(|| contact_summary(geometric.into_iter())),
        contacts_predicted: (any_predicted && !predicted.is_empty())
            .then(|| contact_summary(predicted.into_iter())),
        truth_contacts_differ_from_file: scenes
            .iter()
            .filter(|s| !s.truth_contacts_as_written)
            .count(),
    }
}

/// The row `loose` (only when the people were scored against the clothed truth): the per-person
/// figures of the matched people who wear a loose garment, over
/// the scenes that have one (penetration, contact and pair figures are left out: they are of
/// scenes and pairs, not of one person).
fn loose_row(scenes: &[SceneScores]) -> Summary {
    let kept: Vec<SceneScores> = scenes
        .iter()
        .filter_map(|s| {
            let matched: Vec<PersonScores> =
                s.matched.iter().filter(|p| p.loose).cloned().collect();
            (!matched.is_empty()).then_some((s, matched))
        })
        .map(|(s, matched)| SceneScores {
            truth_people: matched.len(),
            predicted_people: matched.len(),
            matched,
            missed: Vec::new(),
            extra: Vec::new(),
            penetration: Vec::new(),
            truth_penetration: Vec::new(),
            depth_order_correct: 0,
            depth_order_pairs: 0,
            pair_distance_errors_pct: Vec::new(),
            contacts_geometric: Vec::new(),
            contacts_predicted: None,
            ..s.clone()
        })
        .collect();
    summary_of("loose", &kept.iter().collect::<Vec<_>>())
}

/// The paper's category order.
const CATEGORY_ORDER: [&str; 6] = [
    "single",
    "occluded",
    "interacting",
    "close",
    "three",
    "images",
];

/// Rows per category (in the paper's order, then any other), then `all`.
pub fn summarise(scenes: &[SceneScores]) -> Vec<Summary> {
    let mut cats: Vec<String> = Vec::new();
    for c in CATEGORY_ORDER {
        if scenes.iter().any(|s| s.category == c) {
            cats.push(c.to_string());
        }
    }
    for s in scenes {
        if !cats.contains(&s.category) {
            cats.push(s.category.clone());
        }
    }
    let mut rows: Vec<Summary> = cats
        .iter()
        .map(|c| {
            let v: Vec<&SceneScores> = scenes.iter().filter(|s| &s.category == c).collect();
            summary_of(c, &v)
        })
        .collect();
    // scored against the clothed truth: the people in loose garments too, before `all`
    let clothed = |p: &PersonScores| p.loose && p.against_clothed_truth;
    if scenes.iter().any(|s| s.matched.iter().any(clothed)) {
        rows.push(loose_row(scenes));
    }
    if cats.len() > 1 {
        rows.push(summary_of("all", &scenes.iter().collect::<Vec<_>>()));
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(in_contact: bool, predicted_contact: bool) -> PairScores {
        PairScores {
            people: [0, 1],
            in_contact,
            predicted_contact,
            both_found: true,
            signature: Scores::default(),
            segmentation: Scores::default(),
        }
    }

    #[test]
    fn contact_f1_counts_pairs_touching_or_not() {
        // 2 found, 1 missed, 1 false, 1 right "no contact": F1 = 4 / (4 + 1 + 1)
        let pairs = [
            pair(true, true),
            pair(true, true),
            pair(true, false),
            pair(false, true),
            pair(false, false),
        ];
        let s = contact_summary(pairs.iter());
        assert_eq!((s.found_contacts, s.false_contacts), (2, 1));
        assert!((s.contact_f1.unwrap_or(f64::NAN) - 4.0 / 6.0).abs() < 1e-12);
        // nothing touches and nothing is predicted: no F1
        let none = [pair(false, false)];
        assert_eq!(contact_summary(none.iter()).contact_f1, None);
    }

    #[test]
    fn the_found_subset_averages_only_pairs_whose_people_were_both_found() {
        let scored = |iou: f64, both_found: bool| PairScores {
            both_found,
            signature: Scores {
                iou,
                ..Scores::default()
            },
            segmentation: Scores {
                iou: 2.0 * iou,
                ..Scores::default()
            },
            ..pair(true, true)
        };
        // a pair with a missed person scores 0 in the mean over all, and is left out of the other
        let pairs = [scored(0.4, true), scored(0.0, false), pair(false, false)];
        let s = contact_summary(pairs.iter());
        assert_eq!((s.pairs_in_contact, s.pairs_in_contact_found), (2, 1));
        assert!((s.signature.map_or(f64::NAN, |x| x.iou) - 0.2).abs() < 1e-12);
        assert!((s.signature_found.map_or(f64::NAN, |x| x.iou) - 0.4).abs() < 1e-12);
        assert!((s.segmentation_found.map_or(f64::NAN, |x| x.iou) - 0.8).abs() < 1e-12);
    }
}
