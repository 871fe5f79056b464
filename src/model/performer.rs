//! Who a take's performer is: the one its source names, else the one its name says (CMU's
//! `SS_TT`, or a `--group-by` pattern). The model groups its training takes by performer (the
//! cross-validation's folds, performer effects); calibration evaluates per performer.

/// The performer of a take: the one its source names (`source`: a C3D file's single
/// `SUBJECTS:NAMES` entry, a JSON upload's `performer`) when there is one, else from its name
/// ([`performer_of`]).
pub fn performer(
    source: Option<&str>,
    name: &str,
    group_by: Option<&regex::Regex>,
) -> Option<String> {
    match source.map(str::trim) {
        Some(p) if !p.is_empty() => Some(p.to_string()),
        _ => performer_of(name, group_by),
    }
}

/// The performer of a take, from its name: the first capture group of `group_by` (the whole
/// match when it has none), or CMU's `SS_TT` subject number; `None` when neither applies.
pub fn performer_of(name: &str, group_by: Option<&regex::Regex>) -> Option<String> {
    if let Some(re) = group_by {
        let c = re.captures(name)?;
        return Some(c.get(1).or_else(|| c.get(0))?.as_str().to_string());
    }
    let (subject, rest) = name.split_once('_')?;
    let trial: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
    (!subject.is_empty()
        && subject.len() <= 3
        && subject.chars().all(|c| c.is_ascii_digit())
        && !trial.is_empty())
    .then(|| subject.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn performers_come_from_cmu_names_or_a_pattern() {
        assert_eq!(performer_of("07_12", None).as_deref(), Some("07"));
        assert_eq!(performer_of("35_01@0.80x#1", None).as_deref(), Some("35"));
        assert_eq!(performer_of("dataset-2_walk_normal_001", None), None);
        let re = regex::Regex::new(r"^actor(\d+)-").unwrap();
        assert_eq!(
            performer_of("actor12-walk", Some(&re)).as_deref(),
            Some("12")
        );
        assert_eq!(performer_of("walk", Some(&re)), None);
        // What the source says comes first; a blank source says nothing.
        assert_eq!(
            performer(Some("liu"), "07_12", None).as_deref(),
            Some("liu")
        );
        assert_eq!(performer(Some(" "), "07_12", None).as_deref(), Some("07"));
        assert_eq!(performer(None, "walk", Some(&re)), None);
    }
}

/// Takes of synthetic performers, for the model's and the calibration's tests.
#[cfg(test)]
pub(crate) mod synthetic {
    use crate::take::Take;

    /// A walking-like synthetic performer: pelvis markers plus 6 markers on phases; `shift`
    /// moves every non-pelvis marker (a longer limb, a marker placed elsewhere).
    pub(crate) fn take(name: &str, frames: usize, shift: [f32; 3], seed: f32) -> Take {
        let mut labels: Vec<String> = ["LFWT", "RFWT", "LBWT", "RBWT"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        labels.extend((0..6).map(|i| format!("M{i}")));
        let mut positions_mm = Vec::new();
        for fr in 0..frames {
            let t = fr as f32 / 60.0 + seed;
            positions_mm.extend_from_slice(&[
                -120.0, 80.0, 950.0, 120.0, 80.0, 950.0, -100.0, -80.0, 950.0, 100.0, -80.0, 950.0,
            ]);
            for i in 0..6 {
                let k = i as f32;
                positions_mm.extend_from_slice(&[
                    150.0 * (k - 2.5) + 60.0 * (t * 3.0 + k).sin() + shift[0],
                    40.0 * (t * 2.0 + k).cos() + shift[1],
                    400.0 + 80.0 * k + 50.0 * (t * 3.0 + 0.5 * k).sin() + shift[2],
                ]);
            }
        }
        Take {
            name: name.into(),
            fps: 60.0,
            missing: vec![false; frames * labels.len()],
            labels,
            positions_mm,
        }
    }
}
