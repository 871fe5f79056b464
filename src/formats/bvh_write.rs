//! BVH out: a skeleton take as a file that Blender and MotionBuilder read.
//!
//! The principal type is [`super::bvh::Motion`] (a hierarchy's text, each joint's channels, the
//! rows' values), which [`write()`] prints. A take gets there in one of two ways:
//!
//! - **From its original BVH** ([`super::bvh::read_motion`], then [`cut`]): the hierarchy text
//!   exactly as uploaded, the rows cut to a range and resampled onto an export [`Plan`] (the
//!   same output frames as CSV, TRC and C3D). An output frame that falls on a source frame is
//!   that row, unchanged. Between two rows, position channels are interpolated linearly and a
//!   joint's three rotation channels as one rotation: both rows' Euler angles to quaternions
//!   (applied in the listed order, as the reader does), slerp, then back to Euler angles in the
//!   same order, choosing among the equivalent angle triples (the two Tait-Bryan solutions, each
//!   angle up to whole turns) the one nearest the linear interpolation, so curves stay
//!   continuous where the file's angles run past ±180°. A joint with one or two rotation
//!   channels is interpolated linearly (exact for one axis).
//! - **From joint positions** ([`from_positions`]): the canonical humanoid
//!   ([`crate::profile::skeleton::CANONICAL`], the joints the take has). Each joint's parent is
//!   its nearest canonical ancestor the take has; the rest pose (the OFFSETs) is the take's first
//!   frame with every joint (a joint's bone length the median over the take, so that one frame's
//!   noise does not set it); a joint without a child ends in an End Site half its own bone
//!   long, along it. Each frame's rotations are solved parents first, from the directions to
//!   the children: a joint with one child gets the **swing** (the shortest rotation turning its
//!   rest bone onto the frame's bone; no twist about the bone, which positions cannot show), a
//!   joint with several (pelvis, chest) the rotation that best maps its rest bones onto the
//!   frame's in least squares (Kabsch), and a joint without one in a frame keeps the last
//!   frame's rotation. The children of a joint with several carry position channels (the
//!   translation that puts them where they are in their parent's frame): a CMU spine and hips,
//!   or neck and shoulders, do not keep one shape, and a rotation alone would leave the fit's
//!   residual on everything below them. The root `pelvis` and those children have
//!   `Xposition Yposition Zposition Zrotation Xrotation Yrotation`, every other joint
//!   `Zrotation Xrotation Yrotation`. Positions come back exactly where bones keep their
//!   lengths; a bone that stretches over the take is off by its stretch from the median.
//!   Lengths are written in centimetres ([`CANONICAL_MM_PER_UNIT`]), Y up (the take's Z up
//!   rotated as the reader rotates it back).
//!
//! Numbers are written with at most six decimals; the line ending is the hierarchy's (CRLF when
//! the original used it).

use super::bvh::{axis_rotation, Channel, Motion, MotionJoint};
use super::export::Plan;
use crate::profile::skeleton::{self, CANONICAL, REQUIRED};
use crate::take::Take;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;

/// Millimetres per unit of a BVH made from joint positions: centimetres, which the reader
/// decides again for a performer of human size, and what MotionBuilder writes.
pub const CANONICAL_MM_PER_UNIT: f64 = 10.0;

/// Slack for an output time that falls on a source frame (as [`super::export`] has it).
const EPS: f64 = 1e-9;

/// Why a take cannot be written as a canonical skeleton.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct SkeletonError(pub String);

/// The rows of `m` (a take at `source_fps`) for source frames `from..to` on the output frames of
/// `plan` ([`Plan::new`] of the same range): see the module doc.
pub fn cut(m: &Motion, source_fps: f64, from: usize, to: usize, plan: Plan) -> Motion {
    let c = m.channels();
    let row = |i: usize| &m.values[i * c..(i + 1) * c];
    let mut values = Vec::with_capacity(plan.count * c);
    let frame_time_s = if plan.fps == source_fps {
        for i in plan.first..plan.first + plan.count {
            values.extend_from_slice(row(i));
        }
        m.frame_time_s
    } else {
        let ratio = source_fps / plan.fps;
        for k in 0..plan.count {
            let s = ((plan.first + k) as f64 * ratio).clamp(from as f64, (to - 1) as f64);
            let i = ((s + EPS).floor() as usize).min(to - 1);
            let w = s - i as f64;
            if w <= 1e-6 {
                values.extend_from_slice(row(i));
            } else {
                interpolate(&m.joints, row(i), row(i + 1), w, &mut values);
            }
        }
        1.0 / plan.fps
    };
    Motion {
        hierarchy: m.hierarchy.clone(),
        joints: m.joints.clone(),
        frame_time_s,
        values,
    }
}

/// The row `w` of the way from row `a` to row `b` (`0 < w < 1`), appended to `out`.
fn interpolate(joints: &[MotionJoint], a: &[f64], b: &[f64], w: f64, out: &mut Vec<f64>) {
    let mut at = 0;
    for j in joints {
        let n = j.channels.len();
        let (ja, jb) = (&a[at..at + n], &b[at..at + n]);
        let start = out.len();
        out.extend(ja.iter().zip(jb).map(|(x, y)| x + (y - x) * w));
        let rot: Vec<(usize, usize)> = j
            .channels
            .iter()
            .enumerate()
            .filter_map(|(k, ch)| match ch {
                Channel::Rot(axis) => Some((k, *axis)),
                Channel::Pos(_) => None,
            })
            .collect();
        if let [(k0, a0), (k1, a1), (k2, a2)] = rot[..] {
            let axes = [a0, a1, a2];
            let qa = quaternion(&euler_matrix(axes, [ja[k0], ja[k1], ja[k2]]));
            let qb = quaternion(&euler_matrix(axes, [jb[k0], jb[k1], jb[k2]]));
            let linear = [out[start + k0], out[start + k1], out[start + k2]];
            let r = slerp(&qa, &qb, w).to_rotation_matrix().into_inner();
            let e = euler_angles(axes, &r, linear);
            (out[start + k0], out[start + k1], out[start + k2]) = (e[0], e[1], e[2]);
        }
        at += n;
    }
}

fn quaternion(r: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r))
}

/// Spherical interpolation along the shorter arc (`q` and `-q` are one rotation).
fn slerp(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, w: f64) -> UnitQuaternion<f64> {
    let b = if a.coords.dot(&b.coords) < 0.0 {
        UnitQuaternion::new_unchecked(-b.into_inner())
    } else {
        *b
    };
    // Within 90 degrees of each other as 4-vectors after the flip: never the undefined case.
    a.try_slerp(&b, w, 1e-12).unwrap_or(b)
}

/// The rotation of Euler angles `deg` (degrees) about `axes`, applied in that order as a BVH
/// reader applies a joint's channels: `R(axes[0]) R(axes[1]) R(axes[2])`.
pub fn euler_matrix(axes: [usize; 3], deg: [f64; 3]) -> Matrix3<f64> {
    axis_rotation(axes[0], deg[0].to_radians())
        * axis_rotation(axes[1], deg[1].to_radians())
        * axis_rotation(axes[2], deg[2].to_radians())
}

/// The Euler angles (degrees) of `r` about the three distinct `axes` ([`euler_matrix`]'s
/// convention): of the two solutions, each angle moved by whole turns to lie nearest `near`, the
/// one nearer `near`. At gimbal lock (the middle angle ±90°) the first angle is taken from `near`.
pub fn euler_angles(axes: [usize; 3], r: &Matrix3<f64>, near: [f64; 3]) -> [f64; 3] {
    let [a, b, c] = axes;
    // +1 for the cyclic orders (XYZ, YZX, ZXY), -1 for the others.
    let s = if b == (a + 1) % 3 { 1.0 } else { -1.0 };
    let beta = (s * r[(a, c)]).clamp(-1.0, 1.0).asin();
    let (alpha, gamma) = if beta.cos() > 1e-9 {
        (
            (-s * r[(b, c)]).atan2(r[(c, c)]),
            (-s * r[(a, b)]).atan2(r[(a, a)]),
        )
    } else {
        let alpha = near[0].to_radians();
        // What is left after the first two rotations is a rotation about the third axis.
        let m = (axis_rotation(a, alpha) * axis_rotation(b, beta)).transpose() * r;
        let (i, j) = ((c + 1) % 3, (c + 2) % 3);
        (alpha, m[(j, i)].atan2(m[(i, i)]))
    };
    let pi = std::f64::consts::PI;
    let first = [alpha, beta, gamma].map(f64::to_degrees);
    let second = [alpha + pi, pi - beta, gamma + pi].map(f64::to_degrees);
    let wrap = |v: [f64; 3]| -> [f64; 3] {
        let mut out = v;
        for (o, n) in out.iter_mut().zip(near) {
            *o -= 360.0 * ((*o - n) / 360.0).round();
        }
        out
    };
    let dist = |v: &[f64; 3]| -> f64 { v.iter().zip(near).map(|(x, n)| (x - n).powi(2)).sum() };
    let (first, second) = (wrap(first), wrap(second));
    if dist(&second) < dist(&first) {
        second
    } else {
        first
    }
}

/// The file: the hierarchy, then `MOTION`, `Frames:`, `Frame Time:` and one row a frame.
pub fn write(m: &Motion) -> Vec<u8> {
    let nl = if m.hierarchy.windows(2).any(|w| w == b"\r\n") {
        "\r\n"
    } else {
        "\n"
    };
    let c = m.channels();
    let frames = m.frames();
    let mut text = String::with_capacity(64 + frames * (c * 11 + 2));
    let _ = write!(
        text,
        "MOTION{nl}Frames: {frames}{nl}Frame Time: {}{nl}",
        m.frame_time_s
    );
    for row in m.values.chunks_exact(c.max(1)) {
        for (k, &v) in row.iter().enumerate() {
            if k > 0 {
                text.push(' ');
            }
            push_number(&mut text, v);
        }
        text.push_str(nl);
    }
    let mut out = Vec::with_capacity(m.hierarchy.len() + text.len());
    out.extend_from_slice(&m.hierarchy);
    out.extend_from_slice(text.as_bytes());
    out
}

/// `v` with at most six decimals, no exponent, no `-0`.
fn push_number(out: &mut String, v: f64) {
    let r = (v * 1e6).round() / 1e6;
    let r = if r == 0.0 { 0.0 } else { r };
    if r.is_finite() {
        let _ = write!(out, "{r}");
    } else {
        let _ = write!(out, "{v}");
    }
}

/// A joint of the canonical skeleton being written.
struct Node {
    name: &'static str,
    /// Index into the take's labels.
    label: usize,
    /// Index into the nodes (parents come first).
    parent: Option<usize>,
    children: Vec<usize>,
    /// Rest offset from the parent (the root: its rest position), BVH frame, file units.
    offset: Vector3<f64>,
}

/// A point of the take in the BVH frame (Y up) and file units; `None` where it is missing.
fn bvh_point(take: &Take, f: usize, label: usize) -> Option<Vector3<f64>> {
    let p = take.points();
    if take.missing[f * p + label] {
        return None;
    }
    let q = &take.positions_mm[(f * p + label) * 3..(f * p + label) * 3 + 3];
    let (x, y, z) = (q[0] as f64, q[1] as f64, q[2] as f64);
    Some(Vector3::new(x, z, -y) / CANONICAL_MM_PER_UNIT)
}

/// The canonical humanoid's BVH of `take`'s joint positions (labels named as
/// [`CANONICAL`]; others are ignored): see the module doc. Its frames and rate are the take's.
pub fn from_positions(take: &Take) -> Result<Motion, SkeletonError> {
    let nodes = canonical_nodes(take)?;
    let zxy = [2, 0, 1];
    let joints: Vec<MotionJoint> = (0..nodes.len())
        .map(|i| MotionJoint {
            name: nodes[i].name.to_string(),
            channels: if positioned(&nodes, i) {
                [Channel::Pos(0), Channel::Pos(1), Channel::Pos(2)]
                    .into_iter()
                    .chain(zxy.map(Channel::Rot))
                    .collect()
            } else {
                zxy.map(Channel::Rot).to_vec()
            },
        })
        .collect();
    let width: usize = joints.iter().map(|j| j.channels.len()).sum();
    let mut values = Vec::with_capacity(take.frames() * width);
    // What a frame without the data keeps of the last: local rotations, their angles, the
    // positioned joints' translations.
    let mut local = vec![Matrix3::identity(); nodes.len()];
    let mut angles = vec![[0.0; 3]; nodes.len()];
    let mut shift: Vec<Vector3<f64>> = nodes.iter().map(|j| j.offset).collect();
    let mut world = vec![Matrix3::identity(); nodes.len()];
    // Where the file puts each joint (parents first), which the children are solved from.
    let mut placed = vec![Vector3::zeros(); nodes.len()];
    for f in 0..take.frames() {
        let at: Vec<Option<Vector3<f64>>> =
            nodes.iter().map(|j| bvh_point(take, f, j.label)).collect();
        for (i, j) in nodes.iter().enumerate() {
            let (up, base) = j
                .parent
                .map_or((Matrix3::identity(), Vector3::zeros()), |p| {
                    (world[p], placed[p])
                });
            if positioned(&nodes, i) {
                if let Some(p) = at[i] {
                    shift[i] = up.transpose() * (p - base);
                }
            }
            placed[i] = base + up * shift[i];
            // Rest bones to this frame's, in the parent's frame.
            let pairs: Vec<(Vector3<f64>, Vector3<f64>)> = j
                .children
                .iter()
                .filter(|&&c| nodes[c].offset.norm() > 1e-9)
                .filter_map(|&c| Some((nodes[c].offset, up.transpose() * (at[c]? - placed[i]))))
                .filter(|(_, d)| d.norm() > 1e-9)
                .collect();
            match pairs.as_slice() {
                [] => {}
                [(o, d)] => {
                    if let Some(r) = swing(o, d) {
                        local[i] = r;
                    }
                }
                many => local[i] = best_rotation(many),
            }
            world[i] = up * local[i];
            angles[i] = euler_angles(zxy, &local[i], angles[i]);
            if positioned(&nodes, i) {
                values.extend_from_slice(shift[i].as_slice());
            }
            values.extend_from_slice(&angles[i]);
        }
    }
    Ok(Motion {
        hierarchy: hierarchy_text(&nodes, &joints).into_bytes(),
        joints,
        frame_time_s: 1.0 / take.fps,
        values,
    })
}

/// Whether node `i` carries position channels: the root, and each child of a joint with
/// several (a rotation cannot put them all where they are).
fn positioned(nodes: &[Node], i: usize) -> bool {
    nodes[i].parent.is_none_or(|p| nodes[p].children.len() > 1)
}

/// The shortest rotation turning `o` onto `d`'s direction; `None` when they are opposite.
/// (nalgebra's `rotation_between` answers NaN for nearly parallel vectors whose cosine rounds
/// above 1: the angle here is `atan2(|a x b|, a . b)`.)
fn swing(o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let (a, b) = (o.normalize(), d.normalize());
    let axis = a.cross(&b);
    let (sin, cos) = (axis.norm(), a.dot(&b));
    if sin < 1e-12 {
        return (cos > 0.0).then(Matrix3::identity);
    }
    let axis = nalgebra::Unit::new_normalize(axis);
    Some(Rotation3::from_axis_angle(&axis, sin.atan2(cos)).into_inner())
}

/// The rotation `r` minimising `sum |r o - d|^2` over the pairs (Kabsch: the SVD of the
/// covariance, the reflection taken out).
fn best_rotation(pairs: &[(Vector3<f64>, Vector3<f64>)]) -> Matrix3<f64> {
    let h: Matrix3<f64> = pairs.iter().map(|(o, d)| o * d.transpose()).sum();
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    let v = v_t.transpose();
    let sign = (v * u.transpose()).determinant().signum();
    v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * u.transpose()
}

/// The take's canonical joints as a tree rooted at the pelvis, parents first (a BVH's order),
/// with their rest offsets.
fn canonical_nodes(take: &Take) -> Result<Vec<Node>, SkeletonError> {
    let n = take.frames();
    let p = take.points();
    let present_somewhere = |l: usize| (0..n).any(|f| !take.missing[f * p + l]);
    let label: Vec<(&'static str, usize)> = CANONICAL
        .iter()
        .filter_map(|&c| Some((c, take.labels.iter().position(|l| l == c)?)))
        .filter(|&(_, l)| present_somewhere(l))
        .collect();
    let has = |c: &str| label.iter().any(|(x, _)| *x == c);
    let lacking: Vec<&str> = REQUIRED.iter().copied().filter(|r| !has(r)).collect();
    if !lacking.is_empty() {
        return Err(SkeletonError(format!(
            "the take's points are not a skeleton's: the canonical humanoid needs {} (a joint \
             take read through a rig profile), and the take has no {} among {}",
            REQUIRED.join(", "),
            lacking.join(", "),
            crate::profile::shown(&take.labels)
        )));
    }
    // The nearest ancestor the take has.
    let parent_of = |c: &str| {
        let mut q = skeleton::parent(c);
        while let Some(x) = q {
            if has(x) {
                return Some(x);
            }
            q = skeleton::parent(x);
        }
        None
    };
    let mut nodes: Vec<Node> = Vec::with_capacity(label.len());
    // Preorder from the pelvis, children in CANONICAL order.
    let mut stack = vec![("pelvis", None::<usize>)];
    while let Some((name, parent)) = stack.pop() {
        let Some(&(_, l)) = label.iter().find(|(c, _)| *c == name) else {
            continue;
        };
        let i = nodes.len();
        nodes.push(Node {
            name,
            label: l,
            parent,
            children: Vec::new(),
            offset: Vector3::zeros(),
        });
        if let Some(p) = parent {
            nodes[p].children.push(i);
        }
        let kids: Vec<&'static str> = label
            .iter()
            .map(|&(c, _)| c)
            .filter(|&c| c != "pelvis" && parent_of(c) == Some(name))
            .collect();
        stack.extend(kids.into_iter().rev().map(|c| (c, Some(i))));
    }
    let complete = (0..n).find(|&f| nodes.iter().all(|j| !take.missing[f * p + j.label]));
    let both =
        |f: usize, a: usize, b: usize| Some((bvh_point(take, f, a)?, bvh_point(take, f, b)?));
    for i in 0..nodes.len() {
        let (l, parent) = (nodes[i].label, nodes[i].parent);
        let Some(par) = parent.map(|q| nodes[q].label) else {
            let f = complete
                .or_else(|| (0..n).find(|&f| !take.missing[f * p + l]))
                .unwrap_or(0);
            nodes[i].offset = bvh_point(take, f, l).unwrap_or_default();
            continue;
        };
        let rest = complete
            .and_then(|f| both(f, l, par))
            .or_else(|| (0..n).find_map(|f| both(f, l, par)));
        let Some((at, from)) = rest else {
            continue;
        };
        let mut lengths: Vec<f64> = (0..n)
            .filter_map(|f| both(f, l, par))
            .map(|(a, b)| (a - b).norm())
            .collect();
        lengths.sort_by(f64::total_cmp);
        let length = lengths.get(lengths.len() / 2).copied().unwrap_or(0.0);
        let dir = at - from;
        nodes[i].offset = if dir.norm() > 1e-9 {
            dir / dir.norm() * length
        } else {
            Vector3::zeros()
        };
    }
    Ok(nodes)
}

/// The `HIERARCHY` section of `nodes` ([`canonical_nodes`]) with the channels of `joints`,
/// tab-indented.
fn hierarchy_text(nodes: &[Node], joints: &[MotionJoint]) -> String {
    fn numbers(v: &Vector3<f64>) -> String {
        let mut s = String::new();
        for (k, x) in v.iter().enumerate() {
            if k > 0 {
                s.push(' ');
            }
            push_number(&mut s, *x);
        }
        s
    }
    fn joint(nodes: &[Node], joints: &[MotionJoint], i: usize, depth: usize, out: &mut String) {
        let pad = "\t".repeat(depth);
        let j = &nodes[i];
        let word = if j.parent.is_none() { "ROOT" } else { "JOINT" };
        let channels = &joints[i].channels;
        let _ = writeln!(out, "{pad}{word} {}", j.name);
        let _ = writeln!(out, "{pad}{{");
        let _ = writeln!(out, "{pad}\tOFFSET {}", numbers(&j.offset));
        let _ = write!(out, "{pad}\tCHANNELS {}", channels.len());
        for c in channels {
            let _ = write!(out, " {}", c.name());
        }
        out.push('\n');
        for &c in &j.children {
            joint(nodes, joints, c, depth + 1, out);
        }
        if j.children.is_empty() {
            // Half the joint's own bone, along it (a root alone: a decimetre up).
            let end = if j.parent.is_some() {
                j.offset * 0.5
            } else {
                Vector3::new(0.0, 10.0, 0.0)
            };
            let _ = writeln!(out, "{pad}\tEnd Site");
            let _ = writeln!(out, "{pad}\t{{");
            let _ = writeln!(out, "{pad}\t\tOFFSET {}", numbers(&end));
            let _ = writeln!(out, "{pad}\t}}");
        }
        let _ = writeln!(out, "{pad}}}");
    }
    let mut out = String::from("HIERARCHY\n");
    if !nodes.is_empty() {
        joint(nodes, joints, 0, 0, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::bvh;

    const ORDERS: [[usize; 3]; 6] = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];

    fn close(a: &Matrix3<f64>, b: &Matrix3<f64>) -> bool {
        (a - b).abs().max() < 1e-9
    }

    #[test]
    fn euler_angles_give_back_the_rotation_in_every_order_including_gimbal_lock() {
        let samples = [
            [10.0, 20.0, 30.0],
            [-170.0, 85.0, 120.0],
            [45.0, 90.0, -30.0],
            [0.0, -90.0, 60.0],
            [179.0, -1.0, -179.0],
            [300.0, 10.0, -400.0],
        ];
        for axes in ORDERS {
            for deg in samples {
                let r = euler_matrix(axes, deg);
                let e = euler_angles(axes, &r, deg);
                assert!(
                    close(&euler_matrix(axes, e), &r),
                    "{axes:?} {deg:?} -> {e:?}"
                );
                // Away from gimbal lock, angles near the reference are the reference.
                if (deg[1].abs() - 90.0).abs() > 1.0 {
                    for (x, y) in e.iter().zip(deg) {
                        assert!((x - y).abs() < 1e-6, "{axes:?} {deg:?} -> {e:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_solution_nearest_the_reference_is_chosen_across_the_wrap() {
        // 179 and -179 degrees are two degrees apart: near 181, -179 is written as 181.
        let r = euler_matrix([2, 0, 1], [-179.0, 0.0, 0.0]);
        let e = euler_angles([2, 0, 1], &r, [181.0, 0.0, 0.0]);
        assert!((e[0] - 181.0).abs() < 1e-9, "{e:?}");
    }

    fn two_joint_file(rows: &str, frames: usize, crlf: bool) -> String {
        let text = format!(
            "HIERARCHY\nROOT Hips\n{{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT Leg\n  {{\n    OFFSET 0 -40 0\n    CHANNELS 3 Xrotation Yrotation Zrotation\n    End Site\n    {{\n      OFFSET 0 -40 0\n    }}\n  }}\n}}\nMOTION\nFrames: {frames}\nFrame Time: 0.0083333\n{rows}"
        );
        if crlf {
            text.replace('\n', "\r\n")
        } else {
            text
        }
    }

    #[test]
    fn an_original_is_written_back_with_its_hierarchy_and_rows_unchanged() {
        for crlf in [false, true] {
            let src = two_joint_file(
                "1 90 2 10 20 30 5 -5 170\n1.5 91 2.5 12 22 32 6 -6 -170\n",
                2,
                crlf,
            );
            let m = bvh::read_motion("two", src.as_bytes()).unwrap();
            assert_eq!(m.frames(), 2);
            let plan = Plan::new(120.0, 0, 2, 120.0);
            let out = write(&cut(&m, 120.0, 0, 2, plan));
            assert_eq!(String::from_utf8(out).unwrap(), src, "crlf {crlf}");
        }
    }

    #[test]
    fn resampling_slerps_rotations_and_keeps_the_angles_continuous() {
        // The leg turns from 170 to -170 degrees about Z: 20 degrees through 180, not 340
        // back through 0.
        let src = two_joint_file("0 90 0 0 0 0 0 0 170\n2 90 0 0 0 0 0 0 -170\n", 2, false);
        let m = bvh::read_motion("two", src.as_bytes()).unwrap();
        // 240 Hz from 120: the frame between the two.
        let plan = Plan::new(120.0, 0, 2, 240.0);
        assert_eq!(plan.count, 3);
        let out = cut(&m, 120.0, 0, 2, plan);
        let mid = &out.values[9..18];
        assert!((mid[0] - 1.0).abs() < 1e-12, "{mid:?}");
        assert!((mid[8].abs() - 180.0).abs() < 1e-6, "{mid:?}");
        assert!((out.frame_time_s - 1.0 / 240.0).abs() < 1e-15);
        // The ends are the rows themselves.
        assert_eq!(&out.values[..9], &m.values[..9]);
        assert_eq!(&out.values[18..], &m.values[9..]);
        // And it parses again, at the new rate.
        let t = read_cm(&write(&out));
        assert_eq!((t.frames(), t.fps), (3, 240.0));
    }

    /// A three-frame canonical take: a pelvis with spine and hips moving forward, the thighs
    /// (400 mm) swinging forward and back by 0, 15 and 30 degrees.
    fn canonical_take() -> Take {
        let labels: Vec<String> = [
            "pelvis",
            "spine",
            "left_hip",
            "left_knee",
            "right_hip",
            "right_knee",
        ]
        .map(String::from)
        .to_vec();
        let frame = |dx: f32, deg: f32| -> Vec<f32> {
            let (s, c) = deg.to_radians().sin_cos();
            let (sy, sz) = (400.0 * s, 880.0 - 400.0 * c);
            vec![
                dx,
                0.0,
                900.0,
                dx,
                0.0,
                1000.0,
                dx - 100.0,
                0.0,
                880.0,
                dx - 100.0,
                sy,
                sz,
                dx + 100.0,
                0.0,
                880.0,
                dx + 100.0,
                -sy,
                sz,
            ]
        };
        let positions_mm = [frame(0.0, 0.0), frame(50.0, 15.0), frame(100.0, 30.0)].concat();
        Take {
            name: "t".into(),
            fps: 60.0,
            labels,
            missing: vec![false; positions_mm.len() / 3],
            positions_mm,
        }
    }

    fn read_cm(bytes: &[u8]) -> Take {
        let opts = bvh::BvhOptions {
            unit: Some(crate::formats::units::LengthUnit::Cm),
            ..Default::default()
        };
        bvh::parse_with("t", bytes, &opts).unwrap().0
    }

    #[test]
    fn joint_positions_come_back_from_the_solved_rotations() {
        let take = canonical_take();
        let m = from_positions(&take).unwrap();
        let text = String::from_utf8(write(&m)).unwrap();
        assert!(
            text.starts_with("HIERARCHY\nROOT pelvis\n{\n\tOFFSET 0 90 0\n"),
            "{text}"
        );
        let back = read_cm(text.as_bytes());
        assert_eq!(back.fps, 60.0);
        let back = back.select(&take.labels).unwrap();
        // Rigid bones: every joint where it was, to the six decimals (of a cm) written.
        let worst = back
            .positions_mm
            .iter()
            .zip(&take.positions_mm)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{worst} mm");
        // A thigh that stretches is written at its median length: the knee is off by the
        // stretch, no more.
        let mut stretched = take.clone();
        stretched.positions_mm[3 * 3 + 2] -= 20.0;
        let back = read_cm(&write(&from_positions(&stretched).unwrap()));
        let e = (back.positions_mm[3 * 3 + 2] - stretched.positions_mm[3 * 3 + 2]).abs();
        assert!((e - 20.0).abs() < 1e-2, "{e} mm");
    }

    #[test]
    fn a_swing_between_nearly_parallel_bones_is_a_rotation() {
        // Parallel to 1e-8: nalgebra's rotation_between gives NaN here.
        let o = Vector3::new(-3.8396969059411012, -27.408664424678786, 6.243212305791606);
        let d = Vector3::new(-3.839697265625005, -27.40866699218748, 6.243212890624984);
        let r = swing(&o, &d).unwrap();
        assert!(r.iter().all(|v| v.is_finite()));
        assert!((r * o.normalize() - d.normalize()).norm() < 1e-12);
        let r = swing(&Vector3::x(), &Vector3::y()).unwrap();
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-12);
        assert!(swing(&Vector3::x(), &-Vector3::x()).is_none());
    }

    #[test]
    fn a_marker_take_is_not_a_skeleton() {
        let take = Take {
            name: "m".into(),
            fps: 60.0,
            labels: vec!["LFWT".into(), "RFWT".into()],
            positions_mm: vec![0.0; 6],
            missing: vec![false; 2],
        };
        let e = from_positions(&take).unwrap_err();
        assert!(e.0.contains("pelvis") && e.0.contains("LFWT"), "{e}");
    }
}
