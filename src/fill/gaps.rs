//! Where a take's gaps are, what context each has, and which given samples are impossible.
//!
//! The principal type is [`Gap`]: one marker's run of missing frames inside frames whose root is
//! known, with the measured frames on either side (its context) and the markers present all
//! through it and its context (its predictors).

use crate::model::NormalisedTake;

/// Measured frames read on each side of a gap: the edge values and velocities of the time
/// source, the edge residuals of the others.
pub const CONTEXT_FRAMES: usize = 3;

/// Fastest a body marker is taken to move, m/s: above the fastest human limb motion measured
/// (a pitcher's hand, about 30 m/s). A measured sample further than this from the marker's
/// previous one (over the frames between them) is refused as impossible.
pub const MAX_MARKER_SPEED_M_S: f64 = 40.0;

/// A step between two measured samples shorter than this is never impossible, whatever the
/// frame rate: "metres in one frame" is what the check is for. Steps are measured relative to
/// the body's root (a whole take that jumps, as a converter's rest frame at the origin does, is
/// not a marker's fault), and a rest pose's arms swing up to about 1.7 m from one frame to the
/// next.
pub const MIN_IMPOSSIBLE_STEP_MM: f64 = 2_000.0;

/// Which sides of a gap have measured frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GapKind {
    /// Measured frames on both sides.
    Interior,
    /// At the start of the take (or after frames without a root): measured frames after it only.
    Leading,
    /// At the end: measured frames before it only.
    Trailing,
    /// No measured frame of the marker on either side (a marker the request never gives, as in
    /// estimation from the principal markers, or one bounded by frames without a root).
    Isolated,
}

impl GapKind {
    /// Measured frames before the gap.
    pub fn left(self) -> bool {
        matches!(self, GapKind::Interior | GapKind::Trailing)
    }
    /// Measured frames after the gap.
    pub fn right(self) -> bool {
        matches!(self, GapKind::Interior | GapKind::Leading)
    }
}

/// One marker's run of missing frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// Marker index (the model's labels).
    pub marker: usize,
    /// First missing frame.
    pub start: usize,
    /// One past the last missing frame.
    pub end: usize,
    /// Which sides have measured frames.
    pub kind: GapKind,
}

impl Gap {
    /// Frames in the gap.
    pub fn len(&self) -> usize {
        self.end - self.start
    }
    /// True for a gap of no frames (never made by [`find`]).
    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
    /// Frames from `fr` (inside the gap) to the nearest side with measured frames, at least 1.
    pub fn depth(&self, fr: usize) -> usize {
        let l = fr + 1 - self.start;
        let r = self.end - fr;
        match self.kind {
            GapKind::Interior => l.min(r),
            GapKind::Trailing => l,
            GapKind::Leading => r,
            GapKind::Isolated => l.min(r),
        }
    }
}

/// Per frame, which markers are present, as bit words (so "are these markers all present" is a
/// few word operations, whatever the marker count).
#[derive(Debug, Clone)]
pub struct Presence {
    words: usize,
    bits: Vec<u64>,
}

impl Presence {
    /// Presence of every marker of `take` in every frame (a frame without a root has none).
    pub fn of(take: &NormalisedTake) -> Presence {
        let words = take.markers.div_ceil(64).max(1);
        let mut bits = vec![0u64; take.frames() * words];
        for fr in 0..take.frames() {
            if !take.root_ok[fr] {
                continue;
            }
            for (p, &miss) in take.frame_missing(fr).iter().enumerate() {
                if !miss {
                    bits[fr * words + p / 64] |= 1 << (p % 64);
                }
            }
        }
        Presence { words, bits }
    }

    /// Marker `p` is present in frame `fr`.
    pub fn has(&self, fr: usize, p: usize) -> bool {
        self.bits[fr * self.words + p / 64] & (1 << (p % 64)) != 0
    }

    /// Every marker of `set` is present in frame `fr`.
    pub fn has_all(&self, fr: usize, set: &MarkerSet) -> bool {
        self.bits[fr * self.words..(fr + 1) * self.words]
            .iter()
            .zip(&set.0)
            .all(|(&have, &want)| have & want == want)
    }

    /// The markers present in every frame of `frames`.
    pub fn common(&self, frames: std::ops::Range<usize>) -> MarkerSet {
        let mut out = vec![u64::MAX; self.words];
        for fr in frames {
            for (o, &b) in out
                .iter_mut()
                .zip(&self.bits[fr * self.words..(fr + 1) * self.words])
            {
                *o &= b;
            }
        }
        MarkerSet(out)
    }
}

/// A set of markers as bit words (see [`Presence`]).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct MarkerSet(pub Vec<u64>);

impl MarkerSet {
    /// Whether marker `p` is in the set.
    pub fn contains(&self, p: usize) -> bool {
        self.0.get(p / 64).is_some_and(|w| w & (1 << (p % 64)) != 0)
    }
    /// The set without marker `p`.
    pub fn without(mut self, p: usize) -> MarkerSet {
        if let Some(w) = self.0.get_mut(p / 64) {
            *w &= !(1 << (p % 64));
        }
        self
    }
    /// The markers of the set below `markers`, ascending.
    pub fn members(&self, markers: usize) -> Vec<usize> {
        (0..markers).filter(|&p| self.contains(p)).collect()
    }
}

/// Every gap of every marker not in `skip` (the root markers, filled before the take is
/// normalised), in frames whose root is known: runs of missing frames, bounded by frames
/// without a root too. Marker-major, frames ascending.
pub fn find(take: &NormalisedTake, skip: &[usize]) -> Vec<Gap> {
    let (m, n) = (take.markers, take.frames());
    // Markers never visible (most of a request of principal markers alone) have one isolated
    // gap per run of frames with a root: found once for all of them.
    let seen = seen(take);
    let mut unseen_runs: Option<Vec<Gap>> = None;
    let mut out = Vec::new();
    for p in (0..m).filter(|p| !skip.contains(p)) {
        if !seen[p] {
            let root_runs =
                unseen_runs.get_or_insert_with(|| runs(n, 0, &|_| false, &|fr| take.root_ok[fr]));
            out.extend(root_runs.iter().map(|g| Gap {
                marker: p,
                ..g.clone()
            }));
            continue;
        }
        let visible = |fr: usize| take.root_ok[fr] && !take.missing[fr * m + p];
        out.extend(runs(n, p, &visible, &|fr| take.root_ok[fr]));
    }
    out
}

/// Per marker, whether any frame with a root measured it (one frame-major pass).
fn seen(take: &NormalisedTake) -> Vec<bool> {
    let m = take.markers;
    let mut seen = vec![false; m];
    for (miss, _) in take
        .missing
        .chunks_exact(m.max(1))
        .zip(&take.root_ok)
        .filter(|(_, &ok)| ok)
    {
        for (s, &x) in seen.iter_mut().zip(miss) {
            *s |= !x;
        }
    }
    seen
}

/// Marker `p`'s runs of frames (of `n`) that are `usable` but not `visible`, each with the sides
/// where the neighbouring frame is visible.
pub fn runs(
    n: usize,
    p: usize,
    visible: &dyn Fn(usize) -> bool,
    usable: &dyn Fn(usize) -> bool,
) -> Vec<Gap> {
    let mut out = Vec::new();
    let mut fr = 0;
    while fr < n {
        if !usable(fr) || visible(fr) {
            fr += 1;
            continue;
        }
        let start = fr;
        while fr < n && usable(fr) && !visible(fr) {
            fr += 1;
        }
        let left = start > 0 && visible(start - 1);
        let right = fr < n && visible(fr);
        let kind = match (left, right) {
            (true, true) => GapKind::Interior,
            (false, true) => GapKind::Leading,
            (true, false) => GapKind::Trailing,
            (false, false) => GapKind::Isolated,
        };
        out.push(Gap {
            marker: p,
            start,
            end: fr,
            kind,
        });
    }
    out
}

/// A measured sample that cannot be a body marker's: further from the marker's previous
/// measured sample than [`MAX_MARKER_SPEED_M_S`] allows (and than [`MIN_IMPOSSIBLE_STEP_MM`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Jump {
    /// Marker index (the take's points).
    pub marker: usize,
    /// The frame the marker jumped to.
    pub frame: usize,
    /// The measured sample before it.
    pub from_frame: usize,
    /// The distance, mm.
    pub step_mm: f64,
    /// The most the check allows over those frames, mm.
    pub limit_mm: f64,
}

/// Every impossible jump in the measured samples of `take` (normalised: relative to the root,
/// in frames whose root is known), marker-major, the markers of `skip` (the root's own) left
/// out, at most `max` of them.
pub fn jumps(take: &NormalisedTake, skip: &[usize], max: usize) -> Vec<Jump> {
    let (m, n) = (take.markers, take.frames());
    let seen = seen(take);
    let mut out = Vec::new();
    for p in (0..m).filter(|&p| seen[p] && !skip.contains(&p)) {
        let mut last: Option<(usize, [f32; 3])> = None;
        for fr in (0..n).filter(|&fr| take.root_ok[fr] && !take.missing[fr * m + p]) {
            let x: [f32; 3] = take.pose(fr)[3 * p..3 * p + 3]
                .try_into()
                .expect("three coordinates");
            if let Some((lf, lx)) = last {
                let step = dist(&x, &lx);
                let limit = MIN_IMPOSSIBLE_STEP_MM
                    .max(MAX_MARKER_SPEED_M_S * 1000.0 * (fr - lf) as f64 / take.fps);
                if step > limit {
                    out.push(Jump {
                        marker: p,
                        frame: fr,
                        from_frame: lf,
                        step_mm: step,
                        limit_mm: limit,
                    });
                    if out.len() >= max {
                        return out;
                    }
                }
            }
            last = Some((fr, x));
        }
    }
    out
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    (0..3)
        .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(missing: Vec<bool>, root_ok: Vec<bool>, markers: usize) -> NormalisedTake {
        let n = root_ok.len();
        NormalisedTake {
            name: "t".into(),
            fps: 120.0,
            markers,
            poses: vec![0.0; n * markers * 3],
            missing,
            roots: vec![crate::pose::RootTransform::default(); n],
            root_ok,
        }
    }

    #[test]
    fn gaps_and_their_sides() {
        // One marker over 8 frames: missing at 0, 3-4 and 7; frame 5 has no root.
        let miss = vec![true, false, false, true, true, false, false, true];
        let ok = vec![true, true, true, true, true, false, true, true];
        let t = norm(miss, ok, 1);
        let g = find(&t, &[]);
        let kinds: Vec<_> = g.iter().map(|g| (g.start, g.end, g.kind)).collect();
        assert_eq!(
            kinds,
            vec![
                (0, 1, GapKind::Leading),
                (3, 5, GapKind::Trailing),
                (7, 8, GapKind::Trailing),
            ]
        );
        assert_eq!(g[1].depth(3), 1);
        assert_eq!(g[1].depth(4), 2);
    }

    #[test]
    fn markers_never_visible_get_the_root_runs_as_one_scan_per_marker_would() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..50 {
            let (n, m) = (rng.gen_range(1..40), rng.gen_range(1..6));
            // Some markers never seen, some seen at random; roots lost at random.
            let never: Vec<bool> = (0..m).map(|_| rng.gen_bool(0.5)).collect();
            let miss: Vec<bool> = (0..n * m)
                .map(|i| never[i % m] || rng.gen_bool(0.3))
                .collect();
            let ok: Vec<bool> = (0..n).map(|_| rng.gen_bool(0.8)).collect();
            let t = norm(miss, ok, m);
            let skip = [trial % m];
            let mut scan = Vec::new();
            for p in (0..m).filter(|p| !skip.contains(p)) {
                let visible = |fr: usize| t.root_ok[fr] && !t.missing[fr * m + p];
                scan.extend(runs(n, p, &visible, &|fr| t.root_ok[fr]));
            }
            assert_eq!(find(&t, &skip), scan, "trial {trial}");
        }
    }

    #[test]
    fn presence_words() {
        let markers = 70;
        let mut miss = vec![false; 2 * markers];
        miss[markers + 65] = true;
        let t = norm(miss, vec![true, true], markers);
        let pr = Presence::of(&t);
        assert!(pr.has(0, 65) && !pr.has(1, 65));
        let common = pr.common(0..2);
        assert!(!common.contains(65) && common.contains(64));
        assert!(pr.has_all(0, &common) && pr.has_all(1, &common));
        assert_eq!(
            common.clone().without(3).members(markers).len(),
            markers - 2
        );
    }

    #[test]
    fn a_jump_of_metres_is_found_and_a_fast_limb_is_not() {
        let mut t = norm(vec![false; 6], vec![true; 6], 1);
        // 250 mm per frame at 120 fps = 30 m/s: fast, possible.
        for fr in 0..6 {
            t.poses[3 * fr] = 250.0 * fr as f32;
        }
        assert!(jumps(&t, &[], 10).is_empty());
        t.poses[3 * 4 + 1] = 3_000.0;
        let j = jumps(&t, &[], 10);
        assert_eq!(j.len(), 2, "{j:?}");
        assert_eq!((j[0].frame, j[0].from_frame), (4, 3));
        // The root's own markers are not checked, and neither are frames without a root.
        assert!(jumps(&t, &[0], 10).is_empty());
        t.root_ok[4] = false;
        assert!(jumps(&t, &[], 10).is_empty());
    }
}
