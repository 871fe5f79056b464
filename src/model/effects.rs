//! Performer effects out of the leaf maps (mixed-effects training).
//!
//! A leaf whose frames come mostly from one training performer would learn that performer's
//! body (limb lengths, marker placement) as if it were the pose class's: it memorises, and the
//! cross-validation by performer shrinks every leaf toward the global map to undo it. Here each
//! training performer `p` gets an offset `u_p`, their mean residual under the global map over
//! their frames (shrunk toward 0 by `n_p / (n_p + κ)`), and the leaf maps are fitted on
//! `pose − u_p`: the pose structure of the population, not of its people. The global map itself
//! is fitted on the poses as they are (it is the baseline). An unseen performer's effect is 0
//! (the population); a calibration estimates it.
//!
//! Offsets are zero on the principal features, so a node's `s × s` moments stay the poses', and
//! only the means and the `s × f` scatter change, from each node's per-group frame counts and
//! principal-feature sums ([`NodeStats::groups`]): no second pass over the frames.

use super::linalg::Rows;
use super::linear_map::{plain_map, to_map, LinearMap};
use super::tree::{NodeStats, NO_GROUP};
use super::{TrainConfig, TrainingSet};
use nalgebra::DMatrix;

/// Per group, the offset taken out of its frames' targets (`f` values, zero on the principal
/// features; all zero for a group without frames).
pub(crate) struct Effects {
    /// `groups × f`, row-major.
    offsets: Vec<f64>,
    f: usize,
}

impl Effects {
    /// Each group's mean residual of `predict` (principal features to the full pose) over its
    /// frames among `idx` (rows of `rows`, grouped by `groups`, [`NO_GROUP`] for none), times
    /// `n / (n + kappa)`.
    pub(crate) fn estimate(
        rows: Rows,
        idx: &[u32],
        groups: &[u32],
        n_groups: usize,
        predict: &dyn Fn(&[f32], &mut [f32]),
        pf: &[usize],
        kappa: f64,
    ) -> Effects {
        let f = rows.dim;
        let mut offsets = vec![0.0f64; n_groups * f];
        let mut counts = vec![0usize; n_groups];
        let mut s = Vec::with_capacity(pf.len());
        let mut out = vec![0f32; f];
        for &i in idx {
            let g = groups[i as usize];
            if g == NO_GROUP {
                continue;
            }
            let pose = rows.row(i as usize);
            s.clear();
            s.extend(pf.iter().map(|&c| pose[c]));
            predict(&s, &mut out);
            let acc = &mut offsets[g as usize * f..(g as usize + 1) * f];
            for ((a, &x), &y) in acc.iter_mut().zip(pose).zip(&out) {
                *a += x as f64 - y as f64;
            }
            counts[g as usize] += 1;
        }
        for (g, &n) in counts.iter().enumerate() {
            let row = &mut offsets[g * f..(g + 1) * f];
            let scale = if n == 0 {
                0.0
            } else {
                1.0 / (n as f64 + kappa.max(0.0))
            };
            row.iter_mut().for_each(|v| *v *= scale);
            for &c in pf {
                row[c] = 0.0;
            }
        }
        Effects { offsets, f }
    }

    fn offset(&self, g: u32) -> &[f64] {
        &self.offsets[g as usize * self.f..(g as usize + 1) * self.f]
    }

    /// The nodes' moments of `pose − u_g` in place of the poses': the mean loses the frames'
    /// average offset, the `s × f` scatter `Σ_g (Σ_{i∈g} s_i − n_g μ_s) u_gᵀ`.
    pub(crate) fn adjust(&self, stats: &[NodeStats], pf: &[usize]) -> Vec<NodeStats> {
        stats
            .iter()
            .map(|st| {
                let mut mean = st.mean.clone();
                let mut scatter_sf: DMatrix<f64> = st.scatter_sf.clone();
                let n = st.n.max(1) as f64;
                for gs in &st.groups {
                    let u = self.offset(gs.group);
                    let w = gs.n as f64 / n;
                    for (m, &v) in mean.iter_mut().zip(u) {
                        *m -= w * v;
                    }
                    for (a, &c) in pf.iter().enumerate() {
                        let d = gs.sum_s[a] - gs.n as f64 * st.mean[c];
                        if d == 0.0 {
                            continue;
                        }
                        for (col, &v) in u.iter().enumerate() {
                            scatter_sf[(a, col)] -= d * v;
                        }
                    }
                }
                NodeStats {
                    n: st.n,
                    mean,
                    scatter_sf,
                    groups: Vec::new(),
                }
            })
            .collect()
    }
}

/// Per frame of a training set, the performer it belongs to (for [the module's](self)).
pub(super) struct Groups {
    /// Per frame, the performer's id ([`NO_GROUP`] where the take's performer is unknown).
    pub(super) of_frame: Vec<u32>,
    /// Distinct performers.
    count: usize,
}

/// Per take, its performer: the one its source names, else from its name.
pub(super) fn take_performers(
    set: &TrainingSet,
    group_by: Option<&regex::Regex>,
) -> Vec<Option<String>> {
    set.takes
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let source = set.performers.get(i).and_then(|p| p.as_deref());
            super::performer::performer(source, &t.name, group_by)
        })
        .collect()
}

/// The frames' performers when `cfg` asks for performer effects and the model is for people
/// it has not seen: at least 3 known performers and no `cv_by_take` (a model folded by take is
/// for the performers it was trained on, whose own offsets it may as well keep). `None`
/// otherwise.
pub(super) fn performer_groups(set: &TrainingSet, cfg: &TrainConfig) -> Option<Groups> {
    cfg.performer_effects?;
    if cfg.cv_by_take {
        return None;
    }
    let per_take = take_performers(set, cfg.group_by.as_ref());
    let mut names: Vec<&String> = per_take.iter().flatten().collect();
    names.sort();
    names.dedup();
    let id: Vec<u32> = per_take
        .iter()
        .map(|p| {
            p.as_ref().map_or(NO_GROUP, |p| {
                names.binary_search(&p).expect("listed") as u32
            })
        })
        .collect();
    (names.len() >= 3).then(|| Groups {
        of_frame: set.frame_take.iter().map(|&t| id[t as usize]).collect(),
        count: names.len(),
    })
}

/// The global map (the root's plain least squares on the poses), and the moments the leaf maps
/// are fitted on: the poses', or, with performer effects (`cfg.performer_effects` and
/// `groups`), the poses less each performer's mean residual under the global map over their
/// frames among `idx` ([the module's](self)).
pub(super) fn map_stats(
    stats: Vec<NodeStats>,
    rows: Rows,
    idx: &[u32],
    groups: Option<&Groups>,
    pf: &[usize],
    cfg: &TrainConfig,
) -> (LinearMap, Vec<NodeStats>) {
    let global = to_map(&plain_map(&stats[0], pf));
    let (Some(g), Some(kappa)) = (groups, cfg.performer_effects) else {
        return (global, stats);
    };
    let predict = |s: &[f32], out: &mut [f32]| global.predict(s, out);
    let fx = Effects::estimate(rows, idx, &g.of_frame, g.count, &predict, pf, kappa);
    let adjusted = fx.adjust(&stats, pf);
    (global, adjusted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::linalg::{mean, scatter};
    use crate::model::performer::synthetic::take;
    use crate::model::tree::{self, TreeParams};
    use crate::model::{self, NoProgress, TrainConfig, TrainingSet};
    use crate::take::Take;

    /// Rows of 4 markers on a phase; each group's frames shifted by its own offset.
    fn rows(n: usize) -> (Vec<f32>, Vec<u32>) {
        let mut data = Vec::new();
        let mut groups = Vec::new();
        for i in 0..n {
            let g = (i * 3 / n) as u32;
            let t = i as f32 * 0.05;
            let shift = [0.0, 15.0, -25.0][g as usize];
            for k in 0..12 {
                let kf = k as f32;
                // The offset is in the features that are not principal: a body, not a pose.
                let body = if (k / 3) % 2 == 1 { shift } else { 0.0 };
                data.push(100.0 * (t + kf).sin() + 30.0 * (2.0 * t).cos() * kf + body);
            }
            groups.push(if i % 17 == 0 { NO_GROUP } else { g });
        }
        (data, groups)
    }

    #[test]
    fn adjusted_moments_are_the_moments_of_the_poses_less_their_offsets() {
        let (data, groups) = rows(900);
        let r = Rows::new(&data, 12);
        let pf = [0usize, 1, 2, 6, 7, 8];
        let params = TreeParams {
            max_depth: 0,
            ..TreeParams::default()
        };
        let all: Vec<u32> = (0..900).collect();
        let fitted = tree::fit_grouped(r, &all, &pf, &params, Some(&groups), &|_| {});
        let global = crate::model::linear_map::to_map(&crate::model::linear_map::plain_map(
            &fitted.stats[0],
            &pf,
        ));
        let predict = |s: &[f32], out: &mut [f32]| global.predict(s, out);
        let fx = Effects::estimate(r, &all, &groups, 3, &predict, &pf, 50.0);
        for c in pf {
            assert_eq!(fx.offset(1)[c], 0.0, "no offset on a principal feature");
        }
        assert!(fx.offset(2).iter().any(|v| v.abs() > 1.0));
        // Any subset: the adjusted moments against those of explicitly shifted rows.
        for subset in [
            all.clone(),
            all.iter().copied().filter(|i| i % 5 < 2).collect(),
        ] {
            let st = tree::fit_grouped(r, &subset, &pf, &params, Some(&groups), &|_| {}).stats;
            let adj = fx.adjust(&st, &pf);
            let fx = &fx;
            let shifted: Vec<f32> = data
                .chunks_exact(12)
                .zip(&groups)
                .flat_map(|(row, &g)| {
                    row.iter()
                        .enumerate()
                        .map(move |(c, &v)| match g {
                            NO_GROUP => v,
                            g => v - fx.offset(g)[c] as f32,
                        })
                        .collect::<Vec<_>>()
                })
                .collect();
            let sr = Rows::new(&shifted, 12);
            let mu = mean(sr, &subset);
            let sc = scatter(sr, &subset, &mu);
            for c in 0..12 {
                assert!((adj[0].mean[c] - mu[c]).abs() < 1e-3, "mean {c}");
                for (a, &p) in pf.iter().enumerate() {
                    let want = sc[(p, c)];
                    let got = adj[0].scatter_sf[(a, c)];
                    assert!((got - want).abs() < 1e-3 * want.abs().max(1e3), "{a} {c}");
                }
            }
        }
    }

    #[test]
    fn performer_effects_change_the_leaf_maps_not_the_tree_nor_the_global_map() {
        let takes: Vec<Take> = (0..6)
            .map(|i| {
                let p = i / 2;
                let shift = [0.0, 10.0 * p as f32, 5.0 * p as f32];
                take(&format!("1{p}_0{i}"), 300, shift, i as f32)
            })
            .collect();
        let labels = model::default_marker_set(&takes);
        let set = TrainingSet::build(&takes, &labels).unwrap();
        let mut cfg = TrainConfig {
            shrinkage: model::Shrinkage::Fixed(30.0),
            ..TrainConfig::default()
        };
        cfg.tree.tolerance_mm = 2.0;
        cfg.performer_effects = None;
        let (plain, _) = model::train(&set, &cfg, &NoProgress).unwrap();
        cfg.performer_effects = Some(0.0);
        let (fx, _) = model::train(&set, &cfg, &NoProgress).unwrap();
        assert_eq!(plain.tree, fx.tree);
        assert_eq!(plain.global_map, fx.global_map);
        assert_ne!(plain.maps, fx.maps);
    }
}
