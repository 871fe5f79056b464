//! The hierarchical piecewise-linear model (§4): divisive clustering into leaves, each a
//! `d`-dimensional PCA that explains its frames within the tolerance ε.
//!
//! The principal type is [`Tree`]. A node becomes a leaf when every one of its frames is within ε
//! of its `d`-dim PCA reconstruction (ε is the per-frame RMS per-marker error in mm), when it is
//! too small to split, or at the depth limit. Otherwise 2-means on the **principal features** only
//! splits it; the two centroids define the decision hyperplane used at query time, and frames
//! within `fuzzy_margin` of that hyperplane (as a fraction of half the centroid distance) go to
//! both children, so neighbouring leaves overlap and reconstructions stay continuous across them.

use super::kmeans::kmeans;
use super::linalg::{dot, mean, scatter, top_eigenvectors, Rows};
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the divisive clustering.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TreeParams {
    /// ε: every frame of a leaf is within this RMS per-marker error (mm) of its leaf's PCA.
    pub tolerance_mm: f64,
    /// `d`: dimension of each leaf's linear model.
    pub dim: usize,
    /// Frames within this fraction of half the centroid distance from the split hyperplane go to
    /// both children.
    pub fuzzy_margin: f64,
    /// A node with fewer than twice this many frames is not split, nor is a split kept that would
    /// leave a child with fewer.
    pub min_leaf_frames: usize,
    /// Nodes at this depth are not split.
    pub max_depth: usize,
    /// Seed of the 2-means initialisations.
    pub seed: u64,
}

impl Default for TreeParams {
    fn default() -> Self {
        TreeParams {
            tolerance_mm: 10.0,
            dim: 6,
            fuzzy_margin: 0.1,
            min_leaf_frames: 10,
            max_depth: 24,
            seed: 1,
        }
    }
}

/// The root's `parent`.
pub const NO_PARENT: u32 = u32::MAX;

/// A node of the cluster tree.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Node {
    /// Index into [`Tree::nodes`] of the parent; [`NO_PARENT`] for the root.
    pub parent: u32,
    /// Depth in the tree; the root is 0.
    pub depth: u16,
    /// Training frames that reached this node (boundary frames counted in both children).
    pub frames: u32,
    /// Split into two children, or a leaf.
    pub kind: NodeKind,
}

/// What a node is: an inner node's split or a leaf.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub enum NodeKind {
    /// An inner node and how its frames divide.
    Split(Split),
    /// A leaf: its index into [`Tree::leaves`].
    Leaf(u32),
}

/// The two 2-means centroids over the principal features; a pose goes to the nearer one, i.e. to
/// child 1 when `normal · s > offset`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Split {
    /// The two centroids, each over the principal features, mm.
    pub centroids: [Vec<f32>; 2],
    /// `centroids[1] − centroids[0]`.
    pub normal: Vec<f32>,
    /// `(|c1|² − |c0|²) / 2`: `normal · s` beyond it is nearer `centroids[1]`.
    pub offset: f32,
    /// Node indices of the two children.
    pub children: [u32; 2],
}

impl Split {
    pub(crate) fn new(c0: Vec<f32>, c1: Vec<f32>) -> Split {
        let normal: Vec<f32> = c1.iter().zip(&c0).map(|(a, b)| a - b).collect();
        let n2 = |c: &[f32]| c.iter().map(|v| (*v as f64).powi(2)).sum::<f64>();
        let offset = ((n2(&c1) - n2(&c0)) / 2.0) as f32;
        Split {
            centroids: [c0, c1],
            normal,
            offset,
            children: [0, 0],
        }
    }

    /// The child `s` goes to: the nearer centroid (the hot path of every query).
    pub fn child(&self, s: &[f32]) -> u32 {
        self.children[(dot(&self.normal, s) > self.offset) as usize]
    }

    /// Signed distance of `s` past the hyperplane toward child 1, over half the centroid distance
    /// (so the centroids sit at -1 and +1).
    pub fn side(&self, s: &[f32]) -> f64 {
        let dot: f64 = self
            .normal
            .iter()
            .zip(s)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        let n2: f64 = self.normal.iter().map(|v| (*v as f64).powi(2)).sum();
        if n2 == 0.0 {
            return 0.0;
        }
        2.0 * (dot - self.offset as f64) / n2
    }
}

/// A leaf: its PCA (mean and `d` orthonormal axes over the full pose) and training figures.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Leaf {
    /// Index into [`Tree::nodes`] of the leaf's node.
    pub node: u32,
    /// Mean normalised pose of the leaf's training frames, `f` values, mm.
    pub mean: Vec<f32>,
    /// `d × f`, row-major; rows are orthonormal.
    pub basis: Vec<f32>,
    /// Training frames in the leaf.
    pub frames: u32,
    /// Largest per-frame RMS per-marker reconstruction error over the leaf's training frames.
    pub max_error_mm: f32,
}

/// The clustering without the leaf maps.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Tree {
    /// Every node, the root first.
    pub nodes: Vec<Node>,
    /// Every leaf, by leaf id.
    pub leaves: Vec<Leaf>,
    /// Feature (column) indices of the principal features in a pose vector.
    pub principal_features: Vec<usize>,
    /// `d`: dimension of each leaf's PCA.
    pub dim: usize,
    /// `|normal|` of every split ([`Tree::split_norms`]); derived, so not stored.
    #[serde(skip)]
    norms: NormsCache,
}

/// [`Tree::split_norms`], made on first use. Derived from the nodes, so it takes no part in a
/// tree's equality (a tree that has classified equals its copy read from a file) or its debug
/// form.
#[derive(Clone, Default)]
struct NormsCache(std::sync::OnceLock<Vec<f64>>);

impl PartialEq for NormsCache {
    fn eq(&self, _: &NormsCache) -> bool {
        true
    }
}

impl std::fmt::Debug for NormsCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("NormsCache")
    }
}

/// What fitting keeps of every node for the leaf maps: the moments over its frames.
pub struct NodeStats {
    /// Frames that reached the node.
    pub n: usize,
    /// Mean pose over those frames, `f` values, mm.
    pub mean: Vec<f64>,
    /// Scatter `Σ (x-μ)(x-μ)ᵀ` restricted to rows = principal features, all columns (`s × f`).
    pub scatter_sf: DMatrix<f64>,
    /// Per group (performer) with frames here, when [`fit_grouped`] was given groups: what the
    /// leaf maps need to take each group's offset out of the targets ([`super::effects`]).
    pub groups: Vec<GroupSum>,
}

/// One group's frames in a node: how many, and the sum of their principal features.
pub struct GroupSum {
    /// The group's id (an index into the groups [`fit_grouped`] was given).
    pub group: u32,
    /// Frames of the group in the node.
    pub n: usize,
    /// Sum of their principal features (`s` values).
    pub sum_s: Vec<f64>,
}

/// The group of a frame that belongs to none ([`fit_grouped`]).
pub const NO_GROUP: u32 = u32::MAX;

impl Tree {
    /// The leaf a pose goes to, from its principal features `s` alone.
    pub fn classify(&self, s: &[f32]) -> u32 {
        let mut node = 0usize;
        loop {
            match &self.nodes[node].kind {
                NodeKind::Leaf(l) => return *l,
                NodeKind::Split(sp) => node = sp.child(s) as usize,
            }
        }
    }

    /// `|normal|` of every node's split, rounded up so that a distance divided by it is not
    /// overstated (0 for a leaf): what [`super::descent::Descent`] bounds distances with. Made
    /// when first asked for; the nodes are not changed once a tree is made (fitting builds it
    /// whole, loading reads it whole).
    pub fn split_norms(&self) -> &[f64] {
        self.norms.0.get_or_init(|| {
            self.nodes
                .iter()
                .map(|n| match &n.kind {
                    NodeKind::Split(sp) => {
                        let n2: f64 = sp.normal.iter().map(|&v| (v as f64).powi(2)).sum();
                        n2.sqrt() * (1.0 + 1e-12)
                    }
                    NodeKind::Leaf(_) => 0.0,
                })
                .collect()
        })
    }

    /// A tree of `nodes` alone (no leaf models), over features `0..p`: for tests of the
    /// classification.
    #[cfg(test)]
    pub(crate) fn from_nodes(nodes: Vec<Node>, p: usize) -> Tree {
        Tree {
            nodes,
            leaves: Vec::new(),
            principal_features: (0..p).collect(),
            dim: 0,
            norms: Default::default(),
        }
    }

    /// Path of node ids from the root to the leaf `s` goes to.
    pub fn path(&self, s: &[f32]) -> Vec<u32> {
        let mut out = vec![0u32];
        let mut node = 0usize;
        while let NodeKind::Split(sp) = &self.nodes[node].kind {
            node = sp.child(s) as usize;
            out.push(node as u32);
        }
        out
    }

    /// Depth of the deepest node (the root is 0).
    pub fn depth(&self) -> usize {
        self.nodes
            .iter()
            .map(|n| n.depth as usize)
            .max()
            .unwrap_or(0)
    }

    /// Squared reconstruction error (sum over features, mm²) of `pose` in leaf `leaf`'s PCA.
    pub fn reconstruction_error2(&self, leaf: u32, pose: &[f32]) -> f64 {
        let l = &self.leaves[leaf as usize];
        pca_error2(
            &l.mean,
            &l.basis,
            self.dim.min(l.basis.len() / l.mean.len().max(1)),
            pose,
        )
    }
}

/// Squared residual of `x` after projection on the affine subspace `mean + span(basis)`.
///
/// `f32` with 8-lane accumulators (auto-vectorised): this runs once per frame per tree level.
pub fn pca_error2(mean: &[f32], basis: &[f32], d: usize, x: &[f32]) -> f64 {
    let f = mean.len();
    let mut r = [0f32; 512];
    let mut heap = Vec::new();
    let r: &mut [f32] = if f <= r.len() {
        &mut r[..f]
    } else {
        heap.resize(f, 0.0);
        &mut heap
    };
    for ((ri, &xi), &mi) in r.iter_mut().zip(x).zip(mean) {
        *ri = xi - mi;
    }
    let mut e2 = dot(r, r) as f64;
    for k in 0..d {
        let c = dot(&basis[k * f..(k + 1) * f], r) as f64;
        e2 -= c * c;
    }
    e2.max(0.0)
}

struct Pending {
    idx: Vec<u32>,
    /// The parent's basis (`d × f`), to warm-start this node's eigenvectors.
    warm: Option<Vec<f32>>,
    parent: u32,
    child: usize,
    depth: usize,
}

/// Why a node became a leaf. Only the first is what §4 asks of every leaf; the others are
/// counted in the training report for leaves whose frames are not all within ε.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LeafCause {
    /// Every frame is within ε of the leaf's PCA.
    WithinTolerance,
    /// Fewer than twice `min_leaf_frames` frames: too few for two leaf maps.
    TooSmall,
    /// At `max_depth`.
    MaxDepth,
    /// Neither 2-means nor the median cut along the principal features gave two usable sides
    /// (the frames above ε differ from the others only in markers that are not principal).
    NoSplit,
}

/// What [`fit`] returns: the tree, the moments of every node (for the leaf maps), and why each
/// leaf (by leaf id) was not split further.
pub struct Fitted {
    /// The fitted tree.
    pub tree: Tree,
    /// Per node, the moments of its frames.
    pub stats: Vec<NodeStats>,
    /// Per leaf, why it was not split further.
    pub causes: Vec<LeafCause>,
}

enum Outcome {
    Leaf(Leaf, LeafCause),
    Split(Split, [Vec<u32>; 2], Vec<f32>),
}

/// Fits the tree on the rows `idx` of `rows` (normalised poses, `f` columns).
/// `progress` is called with the number of frames that settled into leaves.
pub fn fit(
    rows: Rows,
    idx: &[u32],
    principal_features: &[usize],
    params: &TreeParams,
    progress: &(dyn Fn(u64) + Sync),
) -> Fitted {
    fit_grouped(rows, idx, principal_features, params, None, progress)
}

/// [`fit`], with every node's [`NodeStats::groups`] counted from `groups` (per row of `rows`,
/// [`NO_GROUP`] for none). The groups do not change the tree, only what its stats keep.
pub fn fit_grouped(
    rows: Rows,
    idx: &[u32],
    principal_features: &[usize],
    params: &TreeParams,
    groups: Option<&[u32]>,
    progress: &(dyn Fn(u64) + Sync),
) -> Fitted {
    let f = rows.dim;
    let dim = params.dim.min(f);
    let markers = (f / 3).max(1) as f64;
    let tol2 = params.tolerance_mm * params.tolerance_mm * markers;
    let mut nodes: Vec<Node> = Vec::new();
    let mut leaves: Vec<Leaf> = Vec::new();
    let mut stats: Vec<NodeStats> = Vec::new();
    let mut causes: Vec<LeafCause> = Vec::new();
    let mut level = vec![Pending {
        idx: idx.to_vec(),
        warm: None,
        parent: NO_PARENT,
        child: 0,
        depth: 0,
    }];
    while !level.is_empty() {
        let base = nodes.len();
        let results: Vec<(NodeStats, Outcome)> = level
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let r = fit_node(
                    rows,
                    p,
                    principal_features,
                    params,
                    groups,
                    (dim, tol2),
                    (base + i) as u64,
                );
                if let Outcome::Leaf(l, _) = &r.1 {
                    progress(l.frames as u64);
                }
                r
            })
            .collect();
        let mut next = Vec::new();
        for (i, ((st, outcome), p)) in results.into_iter().zip(&level).enumerate() {
            let id = (base + i) as u32;
            if p.parent != NO_PARENT {
                if let NodeKind::Split(sp) = &mut nodes[p.parent as usize].kind {
                    sp.children[p.child] = id;
                }
            }
            let kind = match outcome {
                Outcome::Leaf(mut leaf, cause) => {
                    leaf.node = id;
                    leaves.push(leaf);
                    causes.push(cause);
                    NodeKind::Leaf((leaves.len() - 1) as u32)
                }
                Outcome::Split(sp, children, basis) => {
                    for (c, idx) in children.into_iter().enumerate() {
                        next.push(Pending {
                            idx,
                            warm: Some(basis.clone()),
                            parent: id,
                            child: c,
                            depth: p.depth + 1,
                        });
                    }
                    NodeKind::Split(sp)
                }
            };
            nodes.push(Node {
                parent: p.parent,
                depth: p.depth as u16,
                frames: st.n as u32,
                kind,
            });
            stats.push(st);
        }
        level = next;
    }
    Fitted {
        tree: Tree {
            nodes,
            leaves,
            principal_features: principal_features.to_vec(),
            dim,
            norms: Default::default(),
        },
        stats,
        causes,
    }
}

fn fit_node(
    rows: Rows,
    p: &Pending,
    principal_features: &[usize],
    params: &TreeParams,
    groups: Option<&[u32]>,
    (dim, tol2): (usize, f64),
    node_seed: u64,
) -> (NodeStats, Outcome) {
    let f = rows.dim;
    let mu = mean(rows, &p.idx);
    let sc = scatter(rows, &p.idx, &mu);
    let n = p.idx.len();
    let warm = p.warm.as_ref().map(|b| {
        DMatrix::from_row_slice(dim, f, b)
            .transpose()
            .map(|v| v as f64)
    });
    let vectors = top_eigenvectors(&sc, dim, warm.as_ref());
    let mean32: Vec<f32> = mu.iter().map(|&v| v as f32).collect();
    let mut basis = Vec::with_capacity(dim * f);
    for k in 0..dim {
        basis.extend((0..f).map(|r| vectors[(r, k)] as f32));
    }
    let worst2 = if n >= 4096 {
        p.idx
            .par_iter()
            .map(|&i| pca_error2(&mean32, &basis, dim, rows.row(i as usize)))
            .reduce(|| 0.0, f64::max)
    } else {
        p.idx
            .iter()
            .map(|&i| pca_error2(&mean32, &basis, dim, rows.row(i as usize)))
            .fold(0.0, f64::max)
    };
    let stats = NodeStats {
        n,
        scatter_sf: DMatrix::from_fn(principal_features.len(), f, |a, b| {
            sc[(principal_features[a], b)]
        }),
        mean: mu,
        groups: groups.map_or_else(Vec::new, |g| {
            group_sums(rows, &p.idx, principal_features, g)
        }),
    };
    let leaf = |basis: Vec<f32>, cause: LeafCause| {
        Outcome::Leaf(
            Leaf {
                node: 0,
                mean: mean32.clone(),
                basis,
                frames: n as u32,
                max_error_mm: (worst2 / (f / 3).max(1) as f64).sqrt() as f32,
            },
            cause,
        )
    };
    if worst2 <= tol2 {
        return (stats, leaf(basis, LeafCause::WithinTolerance));
    }
    if n < 2 * params.min_leaf_frames.max(1) {
        return (stats, leaf(basis, LeafCause::TooSmall));
    }
    if p.depth >= params.max_depth {
        return (stats, leaf(basis, LeafCause::MaxDepth));
    }
    match split(rows, &p.idx, principal_features, params, node_seed) {
        Some((sp, children)) => (stats, Outcome::Split(sp, children, basis)),
        None => (stats, leaf(basis, LeafCause::NoSplit)),
    }
}

/// Per group with frames among `idx`, their count and principal-feature sum, by group id.
fn group_sums(rows: Rows, idx: &[u32], pf: &[usize], groups: &[u32]) -> Vec<GroupSum> {
    let mut out: Vec<GroupSum> = Vec::new();
    for &i in idx {
        let g = groups[i as usize];
        if g == NO_GROUP {
            continue;
        }
        let k = match out.iter().position(|x| x.group == g) {
            Some(k) => k,
            None => {
                out.push(GroupSum {
                    group: g,
                    n: 0,
                    sum_s: vec![0.0; pf.len()],
                });
                out.len() - 1
            }
        };
        let r = rows.row(i as usize);
        out[k].n += 1;
        for (a, &c) in out[k].sum_s.iter_mut().zip(pf) {
            *a += r[c] as f64;
        }
    }
    out.sort_by_key(|x| x.group);
    out
}

/// Sample size for the 2-means fit; all frames are then assigned by the hyperplane.
const SPLIT_SAMPLE: usize = 8192;

/// §4: 2-means on the principal features, then the fuzzy partition near the boundary.
///
/// When 2-means gives no usable split (one side nearly empty, or the fuzzy band taking every
/// frame), the node is cut at the median of its principal features' first principal axis
/// instead: always two halves, so a node above ε is split until its leaves are within ε or too
/// small.
fn split(
    rows: Rows,
    idx: &[u32],
    principal_features: &[usize],
    params: &TreeParams,
    node_seed: u64,
) -> Option<(Split, [Vec<u32>; 2])> {
    let s = principal_features.len();
    let step = idx.len().div_ceil(SPLIT_SAMPLE).max(1);
    let mut pts = Vec::with_capacity(idx.len() / step * s + s);
    for &i in idx.iter().step_by(step) {
        let r = rows.row(i as usize);
        pts.extend(principal_features.iter().map(|&c| r[c] as f64));
    }
    let seed = params.seed ^ node_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let km = kmeans(&pts, s, 2, 2, 40, seed);
    if km.centroids.len() == 2 * s {
        let c0: Vec<f32> = km.centroids[..s].iter().map(|&v| v as f32).collect();
        let c1: Vec<f32> = km.centroids[s..].iter().map(|&v| v as f32).collect();
        if let Some(children) =
            partition(rows, idx, principal_features, params, &Split::new(c0, c1))
        {
            return Some(children);
        }
    }
    let sp = median_cut(&pts, s)?;
    partition(rows, idx, principal_features, params, &sp)
}

/// The split at the median of the points' projection on their first principal axis, with the
/// centroids one robust deviation either side (1.4826 × the median absolute deviation, so an
/// outlier, the usual reason 2-means failed, does not widen the fuzzy band over every frame).
/// `None` when the points do not spread.
fn median_cut(pts: &[f64], s: usize) -> Option<Split> {
    let n = pts.len() / s;
    if n < 2 {
        return None;
    }
    let mu: Vec<f64> = (0..s)
        .map(|c| pts.iter().skip(c).step_by(s).sum::<f64>() / n as f64)
        .collect();
    let mut cov = DMatrix::<f64>::zeros(s, s);
    for p in pts.chunks_exact(s) {
        for a in 0..s {
            let da = p[a] - mu[a];
            for b in 0..s {
                cov[(a, b)] += da * (p[b] - mu[b]);
            }
        }
    }
    let axis = top_eigenvectors(&cov, 1, None);
    let u: Vec<f64> = axis.column(0).iter().copied().collect();
    let mut t: Vec<f64> = pts
        .chunks_exact(s)
        .map(|p| {
            p.iter()
                .zip(&mu)
                .zip(&u)
                .map(|((x, m), u)| (x - m) * u)
                .sum()
        })
        .collect();
    let sd = (t.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    let mid = n / 2;
    let (_, &mut median, _) = t.select_nth_unstable_by(mid, f64::total_cmp);
    let mut dev: Vec<f64> = t.iter().map(|v| (v - median).abs()).collect();
    let (_, &mut mad, _) = dev.select_nth_unstable_by(mid, f64::total_cmp);
    let sd = if 1.4826 * mad > 1e-6 {
        1.4826 * mad
    } else {
        sd
    };
    if sd.is_nan() || sd <= 1e-6 {
        return None;
    }
    let at = |k: f64| -> Vec<f32> {
        mu.iter()
            .zip(&u)
            .map(|(m, u)| (m + (median + k * sd) * u) as f32)
            .collect()
    };
    Some(Split::new(at(-1.0), at(1.0)))
}

/// The fuzzy partition of `idx` by `sp`; `None` when a side's hard share is too small or one
/// child would take every frame.
fn partition(
    rows: Rows,
    idx: &[u32],
    principal_features: &[usize],
    params: &TreeParams,
    sp: &Split,
) -> Option<(Split, [Vec<u32>; 2])> {
    let s = principal_features.len();
    let margin = params.fuzzy_margin;
    let mut children = [Vec::new(), Vec::new()];
    let mut hard = [0usize; 2];
    let mut feat = vec![0f32; s];
    for &i in idx {
        let r = rows.row(i as usize);
        for (d, &c) in feat.iter_mut().zip(principal_features) {
            *d = r[c];
        }
        let t = sp.side(&feat);
        hard[(t > 0.0) as usize] += 1;
        if t <= margin {
            children[0].push(i);
        }
        if t >= -margin {
            children[1].push(i);
        }
    }
    let min = params.min_leaf_frames.max(1);
    let degenerate = children.iter().any(|c| c.len() >= idx.len());
    if hard.iter().any(|&h| h < (min / 4).max(2)) || degenerate {
        return None;
    }
    Some((sp.clone(), children))
}
