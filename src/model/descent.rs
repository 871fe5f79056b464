//! [`Descent`]: the tree's classification of consecutive frames, each frame's leaf exactly
//! [`Tree::classify`]'s, without the splits the frame cannot have crossed since the last.
//!
//! A split sends `s` to child 1 when `normal · s > offset`, a test 20-odd levels deep per frame
//! (a dot product over the principal features at each, each level waiting for the one above:
//! about a fifth of an estimate's time). Consecutive frames of a take move little against the
//! distance of most splits on their path, so [`Descent`] keeps, per level of the last frame's
//! path, a lower bound on the distance of the last frame from that split's hyperplane. A new
//! frame `s` that moved `d` from the last one is at least `bound − d` from it, on the same side
//! (the triangle inequality), so a level whose bound stays above the rounding of the dot product
//! at `s` ([`SLACK`]) is passed without computing anything; any other level is computed as
//! [`Tree::classify`] computes it, and where it goes the other way the rest of the path is
//! descended afresh. The leaves are therefore [`Tree::classify`]'s bit for bit (property test
//! below), whatever the frames.

use super::linalg::dot;
use super::tree::{NodeKind, Tree};

/// Relative bound on the rounding of [`dot`] in `f32`, as a distance over `|s|`: the dot's error
/// is at most `γ Σ|nᵢ sᵢ| ≤ γ |n| |s|` with `γ ≈ k·2⁻²⁴` for its `k` sequential roundings
/// (three per lane for 24 features, seven to sum the lanes, one for the tail: about a dozen);
/// 64 roundings' worth leaves a margin of five.
const SLACK: f64 = 64.0 / (1u64 << 24) as f64;

/// A margin for the `f64` arithmetic of the bounds themselves (distances of a few metres).
const ABSOLUTE_SLACK_MM: f64 = 1e-6;

/// One level of the last frame's path.
#[derive(Clone, Copy)]
struct Level {
    /// The split's node.
    node: u32,
    /// The child the last frame went to.
    child: u32,
    /// A lower bound (mm, in the principal features' space) on the distance from the split's
    /// hyperplane of the frame it was computed at, plus [`Descent::travelled`] then: the bound
    /// for a later frame is this less `travelled` now (each frame moved at most its step).
    bound_at: f64,
}

/// Classifies frames one after another, each as [`Tree::classify`] would (see the module).
pub struct Descent<'a> {
    tree: &'a Tree,
    /// `|normal|` of every node's split (0 for a leaf), rounded up.
    norms: &'a [f64],
    /// The last frame's path from the root, a level per split.
    path: Vec<Level>,
    /// The least `bound_at` of `path`: while it less `travelled` is above the rounding slack,
    /// no level needs looking at.
    least: f64,
    /// The distance moved frame to frame since the first frame (each step rounded up).
    travelled: f64,
    /// The last frame's leaf, when there was one.
    leaf: Option<u32>,
    /// The last frame's principal features.
    last: Vec<f32>,
    /// See [`Descent::splits_computed`].
    computed: u64,
}

impl<'a> Descent<'a> {
    /// A descent with no frame before.
    pub fn new(tree: &'a Tree) -> Descent<'a> {
        Descent {
            tree,
            norms: tree.split_norms(),
            path: Vec::with_capacity(32),
            least: f64::INFINITY,
            travelled: 0.0,
            leaf: None,
            last: Vec::with_capacity(tree.principal_features.len()),
            computed: 0,
        }
    }

    /// The leaf `s` goes to: [`Tree::classify`]`(s)`.
    pub fn classify(&mut self, s: &[f32]) -> u32 {
        let Some(leaf) = self.leaf.filter(|_| self.last.len() == s.len()) else {
            return self.fresh(s);
        };
        let (moved, size) = step_and_size(&self.last, s);
        self.travelled += moved;
        let slack = SLACK * size + ABSOLUTE_SLACK_MM;
        // NaN (a non-finite feature) fails these, so such a frame is computed level by level.
        if self.least - self.travelled > slack {
            // The path and its bounds are as they were.
            self.last.copy_from_slice(s);
            return leaf;
        }
        for k in 0..self.path.len() {
            let level = self.path[k];
            if level.bound_at - self.travelled > slack {
                continue;
            }
            let (child, bound) = self.split(level.node, s, slack);
            self.path[k] = Level {
                node: level.node,
                child,
                bound_at: bound + self.travelled,
            };
            if child != level.child {
                // The frame goes the other way here: the rest of its path is new.
                self.path.truncate(k + 1);
                let leaf = self.down(child, s, slack);
                return self.remember(s, leaf);
            }
        }
        self.remember(s, leaf)
    }

    /// How many splits' dot products were computed so far (of a frame's path, the levels not
    /// passed by their bound).
    pub fn splits_computed(&self) -> u64 {
        self.computed
    }

    /// The whole path of `s` from the root.
    fn fresh(&mut self, s: &[f32]) -> u32 {
        self.path.clear();
        let (_, size) = step_and_size(s, s);
        let leaf = self.down(0, s, SLACK * size + ABSOLUTE_SLACK_MM);
        self.remember(s, leaf)
    }

    /// Descends from `node`, pushing a level per split; the leaf reached.
    fn down(&mut self, mut node: u32, s: &[f32], slack: f64) -> u32 {
        loop {
            if let NodeKind::Leaf(l) = self.tree.nodes[node as usize].kind {
                return l;
            }
            let (child, bound) = self.split(node, s, slack);
            self.path.push(Level {
                node,
                child,
                bound_at: bound + self.travelled,
            });
            node = child;
        }
    }

    /// The child of split `node` that `s` goes to, exactly as [`Tree::classify`] decides it,
    /// and a lower bound on the distance of `s` from the split's hyperplane.
    fn split(&mut self, node: u32, s: &[f32], slack: f64) -> (u32, f64) {
        self.computed += 1;
        let NodeKind::Split(sp) = &self.tree.nodes[node as usize].kind else {
            unreachable!("a path's levels are splits");
        };
        let v = dot(&sp.normal, s);
        let child = sp.children[(v > sp.offset) as usize];
        let n = self.norms[node as usize];
        let bound = if n > 0.0 {
            (v as f64 - sp.offset as f64).abs() / n - slack
        } else {
            // A degenerate split (equal centroids) sends everything one way: no frame crosses it.
            f64::INFINITY
        };
        (child, bound)
    }

    /// Keeps `s` as the last frame, `leaf` its leaf, and the path's least bound.
    fn remember(&mut self, s: &[f32], leaf: u32) -> u32 {
        self.last.clear();
        self.last.extend_from_slice(s);
        self.leaf = Some(leaf);
        self.least = self
            .path
            .iter()
            .map(|l| l.bound_at)
            .fold(f64::INFINITY, f64::min);
        if self.path.iter().any(|l| l.bound_at.is_nan()) {
            self.least = f64::NAN;
        }
        leaf
    }
}

/// `|b − a|` and `|b|`, each rounded up: summed in `f32` over eight lanes (each square and sum
/// rounds by at most 2⁻²⁴ relative, a few dozen of them), so the squares are scaled by
/// `1 + 10⁻⁵` before the roots, with [`ABSOLUTE_SLACK_MM`] on top.
fn step_and_size(a: &[f32], b: &[f32]) -> (f64, f64) {
    let (mut d2, mut n2) = ([0f32; 8], [0f32; 8]);
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (xa, xb) in ca.zip(cb) {
        for i in 0..8 {
            let d = xb[i] - xa[i];
            d2[i] += d * d;
            n2[i] += xb[i] * xb[i];
        }
    }
    for (i, (&x, &y)) in ra.iter().zip(rb).enumerate() {
        let d = y - x;
        d2[i] += d * d;
        n2[i] += y * y;
    }
    let up = |v: [f32; 8]| {
        let sum: f64 = v.iter().map(|&x| x as f64).sum();
        (sum * (1.0 + 1e-5)).sqrt() + ABSOLUTE_SLACK_MM
    };
    (up(d2), up(n2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tree::{Node, Split};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random tree over `p` features, `depth` levels deep, its splits random hyperplanes
    /// through points near the origin; a few degenerate (a zero normal).
    fn random_tree(rng: &mut ChaCha8Rng, p: usize, depth: u16) -> Tree {
        let mut nodes = Vec::new();
        let mut leaves = 0u32;
        fn grow(
            rng: &mut ChaCha8Rng,
            nodes: &mut Vec<Node>,
            leaves: &mut u32,
            p: usize,
            parent: u32,
            depth: u16,
            max: u16,
        ) -> u32 {
            let id = nodes.len() as u32;
            nodes.push(Node {
                parent,
                depth,
                frames: 0,
                kind: NodeKind::Leaf(0),
            });
            if depth == max || (depth > 2 && rng.gen_bool(0.15)) {
                nodes[id as usize].kind = NodeKind::Leaf(*leaves);
                *leaves += 1;
                return id;
            }
            let c0: Vec<f32> = (0..p).map(|_| rng.gen_range(-300.0..300.0)).collect();
            let c1: Vec<f32> = if rng.gen_bool(0.05) {
                c0.clone()
            } else {
                c0.iter()
                    .map(|&x| x + rng.gen_range(-100.0..100.0))
                    .collect()
            };
            let mut split = Split::new(c0, c1);
            let a = grow(rng, nodes, leaves, p, id, depth + 1, max);
            let b = grow(rng, nodes, leaves, p, id, depth + 1, max);
            split.children = [a, b];
            nodes[id as usize].kind = NodeKind::Split(split);
            id
        }
        grow(rng, &mut nodes, &mut leaves, p, u32::MAX, 0, depth);
        Tree::from_nodes(nodes, p)
    }

    /// The leaf by the nodes themselves: each split's [`Split::child`] from the root.
    fn by_nodes(tree: &Tree, s: &[f32]) -> u32 {
        let mut node = 0usize;
        loop {
            match &tree.nodes[node].kind {
                NodeKind::Leaf(l) => return *l,
                NodeKind::Split(sp) => node = sp.child(s) as usize,
            }
        }
    }

    #[test]
    fn consecutive_frames_get_the_leaves_classify_gives() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut computed, mut levels) = (0u64, 0usize);
        for case in 0..40 {
            let p = [3, 8, 24, 27][case % 4];
            let tree = random_tree(&mut rng, p, 4 + (case % 12) as u16);
            let mut descent = Descent::new(&tree);
            let mut s: Vec<f32> = (0..p).map(|_| rng.gen_range(-300.0..300.0)).collect();
            for fr in 0..2_000 {
                // Steps from a hundredth of a millimetre to jumps across the space; now and
                // then a frame on a hyperplane exactly, or a non-finite value.
                let step = [0.01f32, 0.5, 3.0, 20.0, 400.0][rng.gen_range(0..5)];
                for x in s.iter_mut() {
                    *x += rng.gen_range(-step..step);
                }
                let mut frame = s.clone();
                match rng.gen_range(0..100) {
                    0 => {
                        // Onto the root's hyperplane along the first feature, where it can be.
                        if let NodeKind::Split(sp) = &tree.nodes[0].kind {
                            if sp.normal[0] != 0.0 {
                                let rest = dot(&sp.normal, &frame) - sp.normal[0] * frame[0];
                                frame[0] = (sp.offset - rest) / sp.normal[0];
                            }
                        }
                    }
                    1 => frame[fr % p] = f32::NAN,
                    2 => frame[fr % p] = f32::INFINITY,
                    _ => {}
                }
                let leaf = by_nodes(&tree, &frame);
                assert_eq!(tree.classify(&frame), leaf, "case {case}, frame {fr}");
                assert_eq!(descent.classify(&frame), leaf, "case {case}, frame {fr}");
                levels += descent.path.len();
            }
            computed += descent.splits_computed();
        }
        // The leaves would be the same with every level computed: say that some were not.
        assert!(computed < levels as u64, "{computed} of {levels}");
    }

    #[test]
    fn slow_frames_skip_most_levels() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let tree = random_tree(&mut rng, 24, 16);
        let mut descent = Descent::new(&tree);
        let mut s: Vec<f32> = (0..24).map(|_| rng.gen_range(-300.0..300.0)).collect();
        let mut levels = 0usize;
        for _ in 0..5_000 {
            for x in s.iter_mut() {
                *x += rng.gen_range(-0.5..0.5);
            }
            assert_eq!(descent.classify(&s), by_nodes(&tree, &s));
            levels += descent.path.len();
        }
        let computed = descent.splits_computed();
        assert!(
            computed * 4 < levels as u64,
            "{computed} of {levels} levels computed for frames moving under 2.5 mm"
        );
    }
}
