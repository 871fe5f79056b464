//! Which values of a pose refinement and the window descriptors compare, and how they mirror.
//!
//! The principal type is [`FeatureSpec`]: the columns of the normalised pose (marker · 3 +
//! axis; pelvis-relative, the pelvis' left-to-right axis along +X) that make a feature row,
//! then the motion channels of [`dtw::MOTION_DIMS`]. The columns are the model's principal
//! features **and their left/right counterparts**: principal feature analysis picks the
//! markers that best predict the rest, and on a near-symmetric body it happily picks one wrist
//! and not the other, which makes a left-hand wave and a right-hand one differ only through
//! what that wrist does (see BENCHMARKS.md, "Search a studio can rely on"). With every chosen
//! marker's counterpart beside it, the rows are closed under mirroring, so a mirror image of a
//! feature row is a permutation and a sign change ([`FeatureSpec::mirror_rows`]): what
//! `mirror: true` searches with, and what lets left and right stay apart otherwise (nothing in
//! the features is symmetric by construction).
//!
//! [`FeatureSpec::parts`] groups the columns by the body's parts ([`crate::profile::parts`]),
//! for searches that compare one part of the body only.

use super::dtw::{self, MOTION_DIMS};
use super::refine::Features;
use crate::model::{Model, NormalisedTake};
use crate::profile;

/// The feature rows of a model: pose columns, then the motion channels.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureSpec {
    /// Normalised-pose columns (marker · 3 + axis), in row order: the principal features,
    /// then those of the principal markers' counterparts that are not principal.
    pub columns: Vec<usize>,
    /// For each value of a row (columns, then the motion channels), the value its mirror
    /// image takes it from, and the sign (−1: the lateral axis, the turn and sideways travel).
    pub mirror: Vec<(usize, f32)>,
    /// Every paired marker among the columns has its counterpart's column there too.
    pub closed: bool,
    /// Weight (mm) of the facing direction in the capture volume, `(cos, sin)` of the heading,
    /// after the motion channels (0: none).
    pub heading_mm: f32,
}

/// What [`FeatureSpec::with_options`] puts in a feature row beside the principal features.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FeatureOptions {
    /// Add the principal markers' left/right counterparts (default [`LATERAL_COUNTERPARTS`]).
    pub counterparts: bool,
    /// Weight (mm) of the facing direction in the capture volume (default
    /// [`STAGE_HEADING_MM`]; 0: none).
    pub heading_mm: f32,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions {
            counterparts: LATERAL_COUNTERPARTS,
            heading_mm: STAGE_HEADING_MM,
        }
    }
}

/// Whether [`FeatureSpec::of`] adds the principal markers' counterparts (the default since
/// issue 28; `false` gives the principal features alone, as before, for measuring).
pub const LATERAL_COUNTERPARTS: bool = true;

/// Default [`FeatureOptions::heading_mm`]: 0, no heading (see BENCHMARKS.md, "Search a studio
/// can rely on": within one capture volume the facing direction tells a walk to stage left
/// from one to stage right, but it makes every take walking another way a worse match, and it
/// means nothing across studios).
pub const STAGE_HEADING_MM: f32 = 0.0;

impl FeatureSpec {
    /// The model's feature rows under the default [`FeatureOptions`].
    pub fn of(model: &Model) -> FeatureSpec {
        FeatureSpec::with_options(model, &FeatureOptions::default())
    }

    /// The model's feature rows: its principal features and, with `counterparts`, the columns
    /// of every principal marker's left/right counterpart that is not itself principal; the
    /// motion channels; the heading when `heading_mm` is above 0.
    pub fn with_options(model: &Model, opts: &FeatureOptions) -> FeatureSpec {
        let mut columns = model.tree.principal_features.clone();
        let partner = model.profile.mirror_map(&model.labels);
        if opts.counterparts {
            let markers: Vec<usize> = model.principal_markers.clone();
            for m in markers {
                let p = partner.get(m).copied().unwrap_or(m);
                if p != m && !model.principal_markers.contains(&p) {
                    for axis in 0..3 {
                        let c = p * 3 + axis;
                        if model.tree.principal_features.contains(&(m * 3 + axis))
                            && !columns.contains(&c)
                        {
                            columns.push(c);
                        }
                    }
                }
            }
        }
        FeatureSpec::with_columns(columns, &partner).with_heading(opts.heading_mm)
    }

    /// Rows of pose `columns`, markers' counterparts by `partner` (marker to marker).
    pub fn with_columns(columns: Vec<usize>, partner: &[usize]) -> FeatureSpec {
        let (mirror, closed) = mirror_of(&columns, partner);
        FeatureSpec {
            columns,
            mirror,
            closed,
            heading_mm: 0.0,
        }
    }

    /// These rows with the heading at `heading_mm` after the motion channels (0: without).
    pub fn with_heading(mut self, heading_mm: f32) -> FeatureSpec {
        let n = self.columns.len() + MOTION_DIMS;
        self.mirror.truncate(n);
        self.heading_mm = if heading_mm.is_finite() {
            heading_mm.max(0.0)
        } else {
            0.0
        };
        if self.heading_mm > 0.0 {
            // Mirroring negates the world's X: the hip axis' (cos, sin) becomes (cos, -sin).
            self.mirror.extend([(n, 1.0), (n + 1, -1.0)]);
        }
        self
    }

    /// Values per feature row.
    pub fn dims(&self) -> usize {
        self.columns.len() + MOTION_DIMS + if self.heading_mm > 0.0 { 2 } else { 0 }
    }

    /// Whether every column's mirror image is among the columns (a mirrored search needs it).
    pub fn mirrors(&self) -> bool {
        self.closed
    }

    /// `frames × dims` of a normalised take: per frame the columns (a frame without its root
    /// or a principal marker repeats the last usable one, zeros before the first; a
    /// counterpart missing where the principal markers are not repeats its own last value),
    /// then the motion channels over the columns' path (see [`dtw::principal_trajectory`]).
    pub fn trajectory(&self, model: &Model, take: &NormalisedTake) -> Vec<f32> {
        let s = self.columns.len();
        let n = take.frames();
        let mut pose = Vec::with_capacity(n * s);
        let mut last = vec![0f32; s];
        let mut first = None;
        for fr in 0..n {
            if model.classifiable(take, fr) {
                let p = take.pose(fr);
                let gone = take.frame_missing(fr);
                for (l, &c) in last.iter_mut().zip(&self.columns) {
                    if !gone[c / 3] {
                        *l = p[c];
                    }
                }
                first.get_or_insert(fr);
            }
            pose.extend_from_slice(&last);
        }
        let path_s = model.tree.principal_features.len().min(s);
        let rows = dtw::with_motion_channels(take, pose, s, path_s, first.unwrap_or(n));
        if self.heading_mm <= 0.0 {
            return rows;
        }
        let d0 = s + MOTION_DIMS;
        let mut out = Vec::with_capacity(n * (d0 + 2));
        for (fr, r) in rows.chunks_exact(d0).enumerate() {
            out.extend_from_slice(r);
            let (sn, cs) = take.roots[fr].heading_rad.sin_cos();
            out.extend([cs as f32 * self.heading_mm, sn as f32 * self.heading_mm]);
        }
        out
    }

    /// `rows` (`n × dims`) as their mirror image: left and right columns swapped, the lateral
    /// axis, the turn and the sideways travel negated. `None` when the columns are not closed
    /// under mirroring ([`FeatureSpec::mirrors`]).
    pub fn mirror_rows(&self, rows: &[f32]) -> Option<Vec<f32>> {
        if !self.mirrors() {
            return None;
        }
        let d = self.dims();
        let mut out = vec![0f32; rows.len()];
        for (o, r) in out.chunks_exact_mut(d).zip(rows.chunks_exact(d)) {
            for (k, &(j, sign)) in self.mirror.iter().enumerate() {
                o[k] = sign * r[j];
            }
        }
        Some(out)
    }

    /// For each part of `model`'s body ([`profile::parts`]), the row values that belong to it:
    /// the columns of its markers, and the motion channels for the parts that carry the body
    /// (those with a leg: the turn and the travel are what the legs do). Parts none of whose
    /// markers is among the columns are left out.
    pub fn parts(&self, model: &Model) -> Vec<(String, Vec<usize>)> {
        let groups = profile::parts(&model.profile, &model.labels);
        let s = self.columns.len();
        groups
            .into_iter()
            .filter_map(|(name, markers)| {
                let mut vals: Vec<usize> = (0..s)
                    .filter(|&i| markers.contains(&(self.columns[i] / 3)))
                    .collect();
                if vals.is_empty() {
                    return None;
                }
                if profile::PART_CARRIES_BODY.contains(&name) {
                    vals.extend(s..s + MOTION_DIMS);
                }
                Some((name.to_string(), vals))
            })
            .collect()
    }
}

/// A search named a part the body does not have among its feature rows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown body part {asked:?}: this body's parts are {parts}")]
pub struct UnknownPart {
    /// The name asked for.
    pub asked: String,
    /// The parts the body has, comma-separated.
    pub parts: String,
}

impl super::Index {
    /// The parts of this index's body a search may name ([`FeatureSpec::parts`]), in
    /// [`profile::PART_NAMES`] order.
    pub fn part_names(&self) -> Vec<String> {
        self.spec
            .parts(&self.model)
            .into_iter()
            .map(|p| p.0)
            .collect()
    }

    /// `names` (duplicates dropped) as the parts [`super::refine::RefineParams::parts`] takes;
    /// an error names the first unknown one and lists the body's.
    pub fn parts_of(&self, names: &[String]) -> Result<Vec<(String, Vec<usize>)>, UnknownPart> {
        let all = self.spec.parts(&self.model);
        let mut out: Vec<(String, Vec<usize>)> = Vec::new();
        for n in names {
            let Some(p) = all.iter().find(|p| &p.0 == n) else {
                return Err(UnknownPart {
                    asked: n.clone(),
                    parts: all
                        .iter()
                        .map(|p| p.0.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            };
            if !out.iter().any(|o| o.0 == p.0) {
                out.push(p.clone());
            }
        }
        Ok(out)
    }

    /// The query of `take`'s mirror image (frames `range`): world X negated and left and right
    /// labels swapped by the body's pairs, so a left-hand wave becomes a right-hand one.
    pub fn mirrored_query(
        &self,
        take: &crate::take::Take,
        range: Option<std::ops::Range<usize>>,
    ) -> super::Result<super::Query> {
        let m = crate::profile::mirror_take(take, &self.model.profile.pairs);
        self.query_of_take(&m, range)
    }
}

/// The mirror map of feature rows with pose `columns` (see [`FeatureSpec::mirror`]), markers'
/// counterparts by `partner`, and whether every counterpart's column is there.
fn mirror_of(columns: &[usize], partner: &[usize]) -> (Vec<(usize, f32)>, bool) {
    let mut closed = true;
    let mut out: Vec<(usize, f32)> = columns
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let (m, axis) = (c / 3, c % 3);
            let p = partner.get(m).copied().unwrap_or(m);
            let j = columns.iter().position(|&x| x == p * 3 + axis);
            closed &= j.is_some();
            (j.unwrap_or(i), if axis == 0 { -1.0 } else { 1.0 })
        })
        .collect();
    let s = columns.len();
    // The turn and the sideways travel change sign; forward travel does not.
    out.extend([(s, -1.0), (s + 1, 1.0), (s + 2, -1.0)]);
    (out, closed)
}

/// Only the values `keep` of each row of `rows` (`n × d`).
pub fn project(rows: &[f32], d: usize, keep: &[usize]) -> Vec<f32> {
    let n = rows.len().checked_div(d).unwrap_or(0);
    let mut out = Vec::with_capacity(n * keep.len());
    for r in rows.chunks_exact(d.max(1)) {
        out.extend(keep.iter().map(|&k| r[k]));
    }
    out
}

/// `f` with only the values `keep` of each row (and their window descriptors).
pub fn project_features(f: &Features, keep: &[usize]) -> Features {
    Features {
        frames: f.frames,
        ..Features::from_rows(project(&f.rows, f.d, keep), keep.len(), f.fps, f.step)
    }
}

/// Each part's mean distance (mm) between the query's rows and the hit's along the warp path
/// `path` (`[query frame, hit frame]` pairs), best first.
pub fn part_costs(
    query: &Features,
    hit: &Features,
    path: &[[u32; 2]],
    parts: &[(String, Vec<usize>)],
) -> Vec<(String, f32)> {
    let (d, nq, nh) = (query.d, query.len(), hit.len());
    if path.is_empty() || d != hit.d || nq == 0 || nh == 0 {
        return Vec::new();
    }
    let mut out: Vec<(String, f32)> = parts
        .iter()
        .map(|(name, vals)| {
            let total: f32 = path
                .iter()
                .map(|&[qf, hf]| {
                    let qr = ((qf / query.step.max(1)) as usize).min(nq - 1);
                    let hr = ((hf / hit.step.max(1)) as usize).min(nh - 1);
                    let (a, b) = (&query.rows[qr * d..], &hit.rows[hr * d..]);
                    vals.iter()
                        .map(|&k| (a[k] - b[k]).powi(2))
                        .sum::<f32>()
                        .sqrt()
                })
                .sum();
            (name.clone(), total / path.len() as f32)
        })
        .collect();
    out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_swaps_counterparts_and_negates_the_lateral_axis_and_the_turn() {
        // Markers 0 (left) and 1 (right), 2 unpaired: columns of 0 and of 2.
        let partner = vec![1, 0, 2];
        let columns = vec![0, 1, 2, 3, 4, 5, 6, 7, 8];
        let spec = FeatureSpec::with_columns(columns, &partner);
        assert!(spec.mirrors());
        let row: Vec<f32> = (1..=12).map(|v| v as f32).collect();
        let m = spec.mirror_rows(&row).unwrap();
        assert_eq!(
            m,
            [-4.0, 5.0, 6.0, -1.0, 2.0, 3.0, -7.0, 8.0, 9.0, -10.0, 11.0, -12.0]
        );
        assert_eq!(spec.mirror_rows(&m).unwrap(), row);
    }

    #[test]
    fn a_marker_without_its_counterpart_does_not_mirror() {
        let partner = vec![1, 0];
        let columns = vec![0, 1, 2];
        let spec = FeatureSpec::with_columns(columns, &partner);
        assert!(!spec.mirrors());
        assert!(spec.mirror_rows(&[0.0; 6]).is_none());
    }

    #[test]
    fn projection_keeps_the_values_asked_for() {
        let rows = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(project(&rows, 3, &[2, 0]), [3.0, 1.0, 6.0, 4.0]);
    }
}
