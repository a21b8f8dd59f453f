//! Contact scores of every pair of ground-truth people ([`PairScores`]): a predicted contact list
//! (the predicted meshes' geometric contacts, or an exported Contacts message) against the truth's.

use troupe_geometry::metrics;
use troupe_schemas::scene_file::ContactEntry;
use troupe_schemas::REGION_COUNT;
use troupe_synth::truth::{signature_of, ContactTruth};

use crate::{EvalError, PairScores, PredictedPerson};

fn flags(values: &[f32]) -> Vec<bool> {
    values.iter().map(|&v| v > 0.5).collect()
}

/// Contact scores of every pair of the `found.len()` ground-truth people from a predicted contact
/// list already in ground-truth indices (`predicted` pairs a < b); `found[t]`: whether truth person
/// `t` was matched to a prediction.
pub(crate) fn pair_scores(
    truth: &[ContactTruth],
    predicted: &[ContactTruth],
    found: &[bool],
    scene: &str,
) -> Result<Vec<PairScores>, EvalError> {
    let n = found.len();
    let metric = |e: metrics::MetricsError| EvalError::Metric {
        scene: scene.to_string(),
        why: e.to_string(),
    };
    let mut out = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let gt = signature_of(truth, a, b);
            let pr = signature_of(predicted, a, b);
            let seg = |s: &[f32]| -> Vec<bool> {
                let mut v = vec![false; 2 * REGION_COUNT];
                for ra in 0..REGION_COUNT {
                    for rb in 0..REGION_COUNT {
                        if s[ra * REGION_COUNT + rb] > 0.5 {
                            v[ra] = true;
                            v[REGION_COUNT + rb] = true;
                        }
                    }
                }
                v
            };
            out.push(PairScores {
                people: [a, b],
                in_contact: gt.iter().any(|&v| v > 0.5),
                predicted_contact: pr.iter().any(|&v| v > 0.5),
                both_found: found[a] && found[b],
                signature: metrics::contact_signature_scores(&flags(&pr), &flags(&gt))
                    .map_err(metric)?
                    .into(),
                segmentation: metrics::binary_scores(&seg(&pr), &seg(&gt))
                    .map_err(metric)?
                    .into(),
            });
        }
    }
    Ok(out)
}

/// `contacts` between predicted people (indices into the prediction) in ground-truth indices,
/// through `matches` ((truth, predicted, similarity), [`crate::match_people`]), each pair a < b;
/// contacts of a person without a match are left out.
pub(crate) fn in_truth_indices(
    contacts: Vec<ContactTruth>,
    matches: &[(usize, usize, f64)],
) -> Vec<ContactTruth> {
    let to_truth = |p: usize| matches.iter().find(|m| m.1 == p).map(|m| m.0);
    contacts
        .into_iter()
        .filter_map(|c| {
            let (a, b) = (to_truth(c.people[0])?, to_truth(c.people[1])?);
            Some(if a < b {
                ContactTruth {
                    people: [a, b],
                    regions: c.regions,
                }
            } else {
                ContactTruth {
                    people: [b, a],
                    regions: c.regions.into_iter().map(|[x, y]| [y, x]).collect(),
                }
            })
        })
        .collect()
}

/// The contacts of an exported Contacts message (those over probability 0.5, with their region
/// pairs over 0.5) in indices into `predicted`; a contact naming a person not in `predicted` is
/// left out.
pub(crate) fn exported_contacts(
    list: &[ContactEntry],
    predicted: &[PredictedPerson],
) -> Vec<ContactTruth> {
    let index_of = |id: u32| predicted.iter().position(|p| p.person_id == id);
    let mut found = Vec::new();
    for c in list.iter().filter(|c| c.probability > 0.5) {
        let (Some(a), Some(b)) = (index_of(c.people[0]), index_of(c.people[1])) else {
            continue;
        };
        let regions: Vec<[u16; 2]> = c
            .region_pairs
            .iter()
            .filter(|r| r.probability > 0.5)
            .map(|r| r.regions)
            .collect();
        found.push(ContactTruth {
            people: [a, b],
            regions,
        });
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::contact_summary;

    #[test]
    fn pair_scores_of_equal_and_disjoint_contacts() {
        let truth = vec![ContactTruth {
            people: [0, 1],
            regions: vec![[1, 2], [3, 4]],
        }];
        let s = pair_scores(&truth, &truth, &[true, true, false], "x").unwrap();
        assert!(s[0].both_found && !s[1].both_found);
        assert_eq!(s.len(), 3);
        assert!(s[0].in_contact && s[0].predicted_contact);
        assert_eq!(s[0].signature.iou, 1.0);
        assert_eq!(s[0].segmentation.iou, 1.0);
        assert!(!s[1].in_contact && !s[1].predicted_contact);
        let other = vec![ContactTruth {
            people: [0, 1],
            regions: vec![[1, 2], [5, 6]],
        }];
        let s = pair_scores(&truth, &other, &[true; 2], "x").unwrap();
        assert!((s[0].signature.iou - 1.0 / 3.0).abs() < 1e-12);
        // segmentation: truth {1, 3 | 2, 4}, prediction {1, 5 | 2, 6}: 2 of 6.
        assert!((s[0].segmentation.iou - 2.0 / 6.0).abs() < 1e-12);
        let sum = contact_summary(s.iter());
        assert_eq!(sum.pairs_in_contact, 1);
    }
}
