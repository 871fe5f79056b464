//! Synthetic variations of real takes, for benchmarks at scale and robustness tests:
//! time scaling (resampling), mirroring (left/right), and small positional noise.
//! Deterministic for a given seed.

use crate::take::Take;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Resamples `take` to play `factor` times as fast (linear interpolation between frames);
/// `factor` 0.8 gives 25% more frames. A frame is missing where either neighbour is.
pub fn time_scale(take: &Take, factor: f64) -> Take {
    let (n, p) = (take.frames(), take.points());
    if n < 2 || factor <= 0.0 {
        return take.clone();
    }
    let out_n = (((n - 1) as f64) / factor).floor() as usize + 1;
    let mut positions_mm = Vec::with_capacity(out_n * p * 3);
    let mut missing = Vec::with_capacity(out_n * p);
    for k in 0..out_n {
        let t = k as f64 * factor;
        let i = (t.floor() as usize).min(n - 2);
        let w = (t - i as f64) as f32;
        for pt in 0..p {
            let a = (i * p + pt) * 3;
            let b = ((i + 1) * p + pt) * 3;
            for ax in 0..3 {
                positions_mm
                    .push(take.positions_mm[a + ax] * (1.0 - w) + take.positions_mm[b + ax] * w);
            }
            missing.push(take.missing[i * p + pt] || take.missing[(i + 1) * p + pt]);
        }
    }
    Take {
        name: format!("{}@{factor:.2}x", take.name),
        fps: take.fps,
        labels: take.labels.clone(),
        positions_mm,
        missing,
    }
}

/// The take as a mirror image: world X negated and left/right labels swapped, so that the
/// mirrored performer's left markers still carry left labels. The pairs are the profile's the
/// labels fit ([`BodyProfile::detect`](crate::profile::BodyProfile::detect): the canonical
/// humanoid's `left_`/`right_` joints, a marker set's pairs), else found by name
/// ([`crate::profile::pairs_by_name`]: `LKNE`/`RKNE`, `LeftArm`/`RightArm`, `Hand_L`/`Hand_R`).
pub fn mirror(take: &Take) -> Take {
    let pairs = match crate::profile::BodyProfile::detect(&take.labels) {
        Ok(p) if !p.pairs.is_empty() => p.pairs,
        _ => crate::profile::pairs_by_name(&take.labels),
    };
    mirror_with(take, &pairs)
}

/// [`mirror`] with the left/right `pairs` given (a model's `profile.pairs`):
/// [`crate::profile::mirror_take`].
pub fn mirror_with(take: &Take, pairs: &[[String; 2]]) -> Take {
    crate::profile::mirror_take(take, pairs)
}

/// Adds uniform noise in `[-amplitude_mm, amplitude_mm]` to every coordinate.
pub fn jitter(take: &Take, amplitude_mm: f32, seed: u64) -> Take {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = take.clone();
    if amplitude_mm > 0.0 {
        for v in &mut out.positions_mm {
            *v += rng.gen_range(-amplitude_mm..=amplitude_mm);
        }
    }
    out
}

/// Variations of `takes` until they hold at least `frames` frames: each round goes over the
/// takes with a new speed in 0.8-1.25x, every other round mirrored, with ±`noise_mm` noise.
pub fn to_frames(takes: &[Take], frames: usize, noise_mm: f32, seed: u64) -> Vec<Take> {
    to_frames_with(takes, frames, noise_mm, seed, None)
}

/// Whether mirroring by `pairs` turns the pelvis' left points into its right ones (and so keeps
/// the heading): a pelvis side without counterparts (`PV3` against `PV1 PV2`) cannot be mirrored.
pub fn mirrors_pelvis(body: &crate::profile::BodyProfile) -> bool {
    use crate::profile::Pelvis;
    let partner = |l: &str| {
        body.pairs.iter().find_map(|[a, b]| {
            if a == l {
                Some(b.as_str())
            } else if b == l {
                Some(a.as_str())
            } else {
                None
            }
        })
    };
    match &body.pelvis {
        Pelvis::Markers { left, right } => {
            left.len() == right.len()
                && left
                    .iter()
                    .all(|l| partner(l).is_some_and(|r| right.iter().any(|x| x == r)))
        }
        Pelvis::Joint { left, right, .. } => partner(left) == Some(right.as_str()),
    }
}

/// [`to_frames`] mirroring by `body`'s pairs (default: the profile the labels fit); takes are
/// not mirrored when that would not mirror the pelvis ([`mirrors_pelvis`]).
pub fn to_frames_with(
    takes: &[Take],
    frames: usize,
    noise_mm: f32,
    seed: u64,
    body: Option<&crate::profile::BodyProfile>,
) -> Vec<Take> {
    let detected = takes
        .first()
        .and_then(|t| crate::profile::BodyProfile::detect(&t.labels).ok());
    let body = body.or(detected.as_ref());
    let pairs: Option<&[[String; 2]]> = body
        .filter(|b| mirrors_pelvis(b))
        .map(|b| b.pairs.as_slice());
    let mut out = Vec::new();
    let mut total = 0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut round = 0usize;
    while total < frames && takes.iter().any(|t| t.frames() > 1) {
        for t in takes {
            if total >= frames {
                break;
            }
            let speed = rng.gen_range(0.8..1.25);
            let mut v = time_scale(t, speed);
            if let (1, Some(pairs)) = (round % 2, pairs) {
                v = mirror_with(&v, pairs);
            }
            v = jitter(&v, noise_mm, rng.gen());
            v.name = format!("{}#{round}", v.name);
            total += v.frames();
            out.push(v);
        }
        round += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take() -> Take {
        Take {
            name: "t".into(),
            fps: 120.0,
            labels: vec!["LKNE".into(), "RKNE".into(), "C7".into()],
            // Three frames of three points.
            positions_mm: (0..27).map(|v| v as f32).collect(),
            missing: vec![false; 9],
        }
    }

    #[test]
    fn half_speed_doubles_frames_and_interpolates() {
        let t = take();
        let s = time_scale(&t, 0.5);
        assert_eq!(s.frames(), 2 * (t.frames() - 1) + 1);
        // Frame 1 of the slowed take is halfway between frames 0 and 1.
        assert_eq!(s.position(1, 0), [4.5, 5.5, 6.5]);
    }

    #[test]
    fn canonical_joints_mirror_by_their_left_right_names() {
        let t = Take {
            name: "c".into(),
            fps: 30.0,
            labels: ["pelvis", "left_hip", "right_hip"]
                .iter()
                .map(|s| s.to_string())
                .collect(),
            positions_mm: vec![0.0, 0.0, 900.0, -90.0, 0.0, 850.0, 95.0, 0.0, 850.0],
            missing: vec![false; 3],
        };
        let m = mirror(&t);
        assert_eq!(m.position(0, 1), [-95.0, 0.0, 850.0]);
        assert_eq!(m.position(0, 2), [90.0, 0.0, 850.0]);
    }

    #[test]
    fn a_pelvis_without_counterparts_is_not_mirrored() {
        use crate::profile::{BodyProfile, Pelvis, ProfileKind};
        let body = |left: &[&str], right: &[&str], pairs: &[(&str, &str)]| BodyProfile {
            name: "p".into(),
            kind: ProfileKind::Markers,
            pelvis: Pelvis::Markers {
                left: left.iter().map(|s| s.to_string()).collect(),
                right: right.iter().map(|s| s.to_string()).collect(),
            },
            pairs: pairs
                .iter()
                .map(|(a, b)| [a.to_string(), b.to_string()])
                .collect(),
            bones: Vec::new(),
        };
        assert!(!mirrors_pelvis(&body(
            &["PV3"],
            &["PV1", "PV2"],
            &[("LTH1", "RTH1")]
        )));
        assert!(mirrors_pelvis(&body(
            &["LASI"],
            &["RASI"],
            &[("LASI", "RASI")]
        )));
    }

    #[test]
    fn mirroring_swaps_sides_and_negates_x() {
        let t = take();
        let m = mirror(&t);
        assert_eq!(m.position(0, 0), [-3.0, 4.0, 5.0]);
        assert_eq!(m.position(0, 1), [-0.0, 1.0, 2.0]);
        assert_eq!(m.position(0, 2), [-6.0, 7.0, 8.0]);
        assert_eq!(mirror(&m).positions_mm, t.positions_mm);
    }
}
