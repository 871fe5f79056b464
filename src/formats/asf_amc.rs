//! Acclaim ASF (skeleton) + AMC (joint angles) importer, as used by the CMU database.
//!
//! Principal functions: [`parse_asf`] reads a [`Skeleton`], [`parse_amc`] turns an AMC motion on
//! that skeleton into a [`Take`], [`find_skeleton`] locates the `.asf` for an `.amc`.
//!
//! Conventions (those of the CMU/Acclaim tools):
//! - An axis-order string `XYZ` means rotate about X first, then Y, then Z, about fixed axes:
//!   `R = Rz * Ry * Rx` for column vectors. This order serves the bone `axis` (giving `C`) and
//!   its DOF rotation `R_dof`; the root uses the `:root axis` order for both.
//! - A bone's local rotation is `M_local = C * R_dof * C^-1` (C from the bone's `axis`), composed
//!   down the `:hierarchy`: `M = M_parent * M_local`; its end is
//!   `parent end + M * direction * length`. The root sits at `:root position` + its
//!   TX/TY/TZ values, rotated by `C_root * R_root * C_root^-1` (C_root from `orientation`).
//! - Output: one point `root` (the root position), then one point per bone **end**, labelled by
//!   the bone name, in `:bonedata` order (so `lfemur` is the knee, `ltibia` the ankle).
//! - Lengths: `:units length 0.45` (CMU) is scaled by [`CMU_UNIT_MM`]; another length unit `u`
//!   by `CMU_UNIT_MM * 0.45 / u` (CMU's reading: a file unit is `1/u` inch). Y-up ASF axes are
//!   rotated into the Z-up take frame, `(x, y, z) -> (x, -z, y)`.
//! - AMC angles are degrees under `:DEGREES`, radians under `:RADIANS`, else the ASF angle unit.
//!   Bones absent from a frame get zero DOF values. AMC stores no rate: fps is CMU's 120.
//!
//! Errors name the file, the line and the problem (AMC frames by the number written in the
//! file); the parser never panics on any input.

use super::bvh::{axis_rotation, check_output_size, to_take_frame};
use super::{FormatError, CMU_UNIT_MM};
use crate::take::Take;
use nalgebra::{Matrix3, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The nominal CMU capture rate; AMC files carry none.
const AMC_FPS: f64 = 120.0;

/// A coordinate axis of the ASF (Y-up) frame, as named in axis-order strings and DOF lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// The X axis.
    X,
    /// The Y axis (up in the ASF).
    Y,
    /// The Z axis.
    Z,
}

impl Axis {
    fn index(self) -> usize {
        self as usize
    }

    fn from_char(c: char) -> Option<Axis> {
        match c.to_ascii_uppercase() {
            'X' => Some(Axis::X),
            'Y' => Some(Axis::Y),
            'Z' => Some(Axis::Z),
            _ => None,
        }
    }

    /// `XYZ`, any permutation of the three letters.
    fn parse_order(s: &str) -> Option<[Axis; 3]> {
        let v: Vec<Axis> = s.chars().map(Axis::from_char).collect::<Option<_>>()?;
        match v[..] {
            [a, b, c] if a != b && b != c && a != c => Some([a, b, c]),
            _ => None,
        }
    }
}

/// One of the root's six AMC channels, as named in `:root order`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RootDof {
    /// `TX`, `TY` or `TZ`: added to `:root position`, ASF length units.
    Translate(Axis),
    /// `RX`, `RY` or `RZ`: a root rotation angle, in the AMC's angle unit.
    Rotate(Axis),
}

/// One bone of an ASF `:bonedata` block.
#[derive(Debug, Clone)]
pub struct Bone {
    /// The block's `id`, if it has one (read, not used).
    pub id: Option<i64>,
    /// The block's `name`: the label of the bone's end point in the take.
    pub name: String,
    /// Rest direction in the ASF (Y-up) world frame, normalised.
    pub direction: [f64; 3],
    /// In ASF length units.
    pub length: f64,
    /// Orientation of the bone's local frame, radians, applied in `axis_order`.
    pub axis: [f64; 3],
    /// The order `axis` is applied in (the bone's `axis` line, `XYZ` when it gives none).
    pub axis_order: [Axis; 3],
    /// Rotational DOFs in AMC value order.
    pub dof: Vec<Axis>,
    /// `(min, max)` per DOF, radians (may be infinite); empty when the file gives none.
    pub limits: Vec<(f64, f64)>,
    /// Index into [`Skeleton::bones`]; `None` for a child of the root.
    pub parent: Option<usize>,
    line: usize,
}

/// An ASF skeleton as [`parse_asf`] reads it: units, root and bones.
#[derive(Debug, Clone)]
pub struct Skeleton {
    /// The file it was read from, for messages.
    pub file: String,
    /// `:units mass` (1 when absent; read, not used).
    pub mass: f64,
    /// `:units length` (0.45 for CMU).
    pub length_unit: f64,
    /// `:units angle` is `deg` (else radians).
    pub degrees: bool,
    /// The meaning of the six (or fewer) root values of each AMC frame.
    pub root_order: Vec<RootDof>,
    /// `:root axis`: the order of the root's orientation and of its rotation values.
    pub root_axis_order: [Axis; 3],
    /// `:root position`, ASF length units (Y-up).
    pub root_position: [f64; 3],
    /// Radians.
    pub root_orientation: [f64; 3],
    /// The bones, in `:bonedata` order.
    pub bones: Vec<Bone>,
    /// Bone indices with every parent before its children.
    fk_order: Vec<usize>,
}

impl Skeleton {
    /// The bone called `name`.
    pub fn bone(&self, name: &str) -> Option<&Bone> {
        self.bones.iter().find(|b| b.name == name)
    }

    /// Values per fully-specified AMC frame (62 for the CMU skeletons).
    pub fn dof_count(&self) -> usize {
        self.root_order.len() + self.bones.iter().map(|b| b.dof.len()).sum::<usize>()
    }

    /// Millimetres per ASF length unit.
    pub fn mm_per_unit(&self) -> f64 {
        CMU_UNIT_MM * 0.45 / self.length_unit
    }

    /// Length of the bone called `name`, mm.
    pub fn bone_length_mm(&self, name: &str) -> Option<f64> {
        self.bone(name).map(|b| b.length * self.mm_per_unit())
    }
}

/// Parses an ASF skeleton. `file` is used in messages only.
pub fn parse_asf(file: &str, bytes: &[u8]) -> Result<Skeleton, FormatError> {
    let text = String::from_utf8_lossy(bytes);
    let err =
        |line: usize, what: String| FormatError::malformed(file, format!("line {line}: {what}"));

    let mut sk = Skeleton {
        file: file.to_string(),
        mass: 1.0,
        length_unit: 1.0,
        degrees: true,
        root_order: Vec::new(),
        root_axis_order: [Axis::X, Axis::Y, Axis::Z],
        root_position: [0.0; 3],
        root_orientation: [0.0; 3],
        bones: Vec::new(),
        fk_order: Vec::new(),
    };
    // Angles may precede `:units` in principle; convert once the whole file is read.
    let mut root_orientation_raw = [0.0; 3];
    let mut seen_root = false;
    let mut section = String::new();
    let mut bone: Option<Bone> = None;
    let mut bone_fields = BoneFields::default();
    let mut in_hierarchy_block = false;
    let mut hierarchy: Vec<(usize, Vec<String>)> = Vec::new();
    let mut last_line = 0;

    for (i, raw) in text.split('\n').enumerate() {
        let ln = i + 1;
        last_line = ln;
        let content = raw.split('#').next().unwrap_or("");
        let mut toks: Vec<&str> = content.split_whitespace().collect();
        if toks.is_empty() {
            continue;
        }
        if toks[0].starts_with(':') {
            if let Some(b) = &bone {
                return Err(err(
                    b.line,
                    format!("bone block not closed with 'end' before {}", toks[0]),
                ));
            }
            section = toks[0].to_ascii_lowercase();
            if section == ":root" {
                seen_root = true;
            }
            // `:units length 0.45` on one line is read like the indented form.
            toks.remove(0);
            if toks.is_empty() || !matches!(section.as_str(), ":units" | ":root") {
                continue;
            }
        }
        let line = Line {
            ln,
            file,
            key: toks[0].to_ascii_lowercase(),
            toks: &toks,
        };
        match section.as_str() {
            ":units" => units_line(&mut sk, &line, &err)?,
            ":root" => root_line(&mut sk, &mut root_orientation_raw, &line, &err)?,
            ":bonedata" => bonedata_line(&mut sk, &mut bone, &mut bone_fields, &line, &err)?,
            ":hierarchy" => match line.key.as_str() {
                "begin" => in_hierarchy_block = true,
                "end" => in_hierarchy_block = false,
                _ if !in_hierarchy_block => {
                    return Err(err(ln, "hierarchy line outside begin/end".into()));
                }
                _ => hierarchy.push((ln, toks.iter().map(|s| s.to_string()).collect())),
            },
            // :version, :name, :documentation and unknown sections carry nothing we use.
            _ => {}
        }
    }
    if let Some(b) = &bone {
        return Err(err(
            b.line,
            format!("file ends inside the block of bone '{}'", b.name),
        ));
    }
    if !seen_root {
        return Err(err(last_line, "no :root section (not an ASF file?)".into()));
    }
    if sk.root_order.is_empty() {
        sk.root_order = "TX TY TZ RX RY RZ"
            .split(' ')
            .filter_map(root_dof)
            .collect();
    }

    // Angles to radians now that `:units angle` is known.
    let to_rad = |v: f64| if sk.degrees { v.to_radians() } else { v };
    sk.root_orientation = root_orientation_raw.map(to_rad);
    for b in &mut sk.bones {
        b.axis = b.axis.map(to_rad);
        for l in &mut b.limits {
            *l = (to_rad(l.0), to_rad(l.1));
        }
    }

    link_hierarchy(&mut sk, &hierarchy, &err)?;
    Ok(sk)
}

/// One line of an ASF section: its number, the file (for messages), the first word
/// lower-cased, and every word.
struct Line<'a> {
    ln: usize,
    file: &'a str,
    key: String,
    toks: &'a [&'a str],
}

fn outside_bone<E>(ln: usize, key: &str, err: &E) -> FormatError
where
    E: Fn(usize, String) -> FormatError,
{
    err(
        ln,
        format!("'{}' outside a begin/end bone block", clip(key)),
    )
}

/// A `:units` line: `mass`, `length` (positive), `angle` (deg or rad); others ignored.
fn units_line<E>(sk: &mut Skeleton, line: &Line, err: &E) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let (ln, args) = (line.ln, &line.toks[1..]);
    match line.key.as_str() {
        "mass" => sk.mass = one_number(ln, args, "mass", err)?,
        "length" => {
            let v = one_number(ln, args, "length", err)?;
            if v <= 0.0 {
                return Err(err(ln, format!("length unit must be positive, found {v}")));
            }
            sk.length_unit = v;
        }
        "angle" => {
            let a = args
                .first()
                .map(|s| s.to_ascii_lowercase())
                .unwrap_or_default();
            sk.degrees = if a.starts_with("deg") {
                true
            } else if a.starts_with("rad") {
                false
            } else {
                return Err(err(
                    ln,
                    format!("angle unit must be deg or rad, found '{a}'"),
                ));
            };
        }
        _ => {}
    }
    Ok(())
}

/// A `:root` line: `order`, `axis`, `position`, `orientation` (raw, converted at the end).
fn root_line<E>(
    sk: &mut Skeleton,
    orientation_raw: &mut [f64; 3],
    line: &Line,
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let (ln, key, args) = (line.ln, line.key.as_str(), &line.toks[1..]);
    match key {
        "order" => {
            let mut order = Vec::new();
            for t in args {
                let d = root_dof(t)
                    .ok_or_else(|| err(ln, format!("unknown root channel '{}'", clip(t))))?;
                if order.contains(&d) {
                    return Err(err(ln, format!("root channel '{t}' repeated")));
                }
                order.push(d);
            }
            sk.root_order = order;
        }
        "axis" => {
            sk.root_axis_order = args
                .first()
                .and_then(|s| Axis::parse_order(s))
                .ok_or_else(|| err(ln, "root axis must be an order like XYZ".into()))?;
        }
        "position" => sk.root_position = three_numbers(ln, args, "root position", err)?,
        "orientation" => *orientation_raw = three_numbers(ln, args, "root orientation", err)?,
        _ => return Err(err(ln, format!("unknown :root field '{}'", clip(key)))),
    }
    Ok(())
}

/// A `:bonedata` line: `begin` opens a bone block, `end` closes it, anything else is a field
/// of the open block.
fn bonedata_line<E>(
    sk: &mut Skeleton,
    bone: &mut Option<Bone>,
    fields: &mut BoneFields,
    line: &Line,
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let ln = line.ln;
    match line.key.as_str() {
        "begin" => {
            if bone.is_some() {
                return Err(err(ln, "'begin' inside an open bone block".into()));
            }
            *bone = Some(Bone {
                id: None,
                name: String::new(),
                direction: [0.0; 3],
                length: 0.0,
                axis: [0.0; 3],
                axis_order: [Axis::X, Axis::Y, Axis::Z],
                dof: Vec::new(),
                limits: Vec::new(),
                parent: None,
                line: ln,
            });
            *fields = BoneFields::default();
            Ok(())
        }
        "end" => {
            let b = bone
                .take()
                .ok_or_else(|| outside_bone(ln, &line.key, err))?;
            end_bone(sk, b, fields, ln, err)
        }
        _ => {
            let b = bone
                .as_mut()
                .ok_or_else(|| outside_bone(ln, &line.key, err))?;
            bone_line(b, fields, line, err)
        }
    }
}

/// A bone block's `end`: its name, direction and length seen, its limits matching its DOFs,
/// its name not taken.
fn end_bone<E>(
    sk: &mut Skeleton,
    b: Bone,
    fields: &BoneFields,
    ln: usize,
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let missing: Vec<&str> = [
        (fields.name, "name"),
        (fields.direction, "direction"),
        (fields.length, "length"),
    ]
    .iter()
    .filter(|(seen, _)| !seen)
    .map(|(_, f)| *f)
    .collect();
    if !missing.is_empty() {
        return Err(err(b.line, format!("bone lacks {}", missing.join(", "))));
    }
    if !b.limits.is_empty() && b.limits.len() != b.dof.len() {
        return Err(err(
            ln,
            format!(
                "bone '{}': {} limits for {} DOFs",
                b.name,
                b.limits.len(),
                b.dof.len()
            ),
        ));
    }
    if b.name == "root" || sk.bones.iter().any(|o| o.name == b.name) {
        return Err(err(b.line, format!("bone name '{}' used twice", b.name)));
    }
    sk.bones.push(b);
    Ok(())
}

/// A line inside a bone block: `id`, `name`, `direction`, `length`, `axis`, `dof`, `limits`
/// (continued on lines starting with `(`); `bodymass` and `cofmass` ignored.
fn bone_line<E>(
    b: &mut Bone,
    fields: &mut BoneFields,
    line: &Line,
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let Line { ln, file, toks, .. } = *line;
    // A `limits` entry continues on lines starting with `(`.
    let (key, args) = if toks[0].starts_with('(') && fields.in_limits {
        ("limits", toks)
    } else {
        fields.in_limits = false;
        (line.key.as_str(), &toks[1..])
    };
    match key {
        "id" => {
            b.id = Some(
                args.first()
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| err(ln, "bone id must be an integer".into()))?,
            )
        }
        "name" => {
            b.name = match args {
                [n] => n.to_string(),
                _ => return Err(err(ln, "bone name must be one word".into())),
            };
            fields.name = true;
        }
        "direction" => {
            let d = Vector3::from(three_numbers(ln, args, "direction", err)?);
            let n = d.norm();
            // Non-unit directions would silently rescale `length`.
            b.direction = if n > 1e-12 { (d / n).into() } else { d.into() };
            fields.direction = true;
        }
        "length" => {
            b.length = one_number(ln, args, "length", err)?;
            if b.length < 0.0 {
                return Err(err(ln, format!("negative bone length {}", b.length)));
            }
            fields.length = true;
        }
        "axis" => {
            if args.len() != 4 {
                return Err(err(ln, "expected 'axis <a> <b> <c> <order>'".into()));
            }
            b.axis = three_numbers(ln, &args[..3], "axis", err)?;
            b.axis_order = Axis::parse_order(args[3]).ok_or_else(|| {
                err(
                    ln,
                    format!("axis order must be like XYZ, found '{}'", clip(args[3])),
                )
            })?;
        }
        "dof" => {
            for t in args {
                let a = match t.to_ascii_lowercase().as_str() {
                    "rx" => Axis::X,
                    "ry" => Axis::Y,
                    "rz" => Axis::Z,
                    "tx" | "ty" | "tz" | "l" => {
                        return Err(FormatError::Unsupported {
                            file: file.to_string(),
                            what: format!(
                                "line {ln}: bone '{}': translation/length DOF '{t}'",
                                b.name
                            ),
                        })
                    }
                    _ => return Err(err(ln, format!("unknown DOF '{}'", clip(t)))),
                };
                if b.dof.contains(&a) {
                    return Err(err(ln, format!("DOF '{t}' repeated")));
                }
                b.dof.push(a);
            }
        }
        "limits" => {
            fields.in_limits = true;
            let joined = args.join(" ").replace(['(', ')'], " ");
            let mut vals = Vec::new();
            for t in joined.split_whitespace() {
                match t.parse::<f64>() {
                    Ok(v) if !v.is_nan() => vals.push(v),
                    _ => return Err(err(ln, format!("bad limit '{}'", clip(t)))),
                }
            }
            if vals.len() % 2 != 0 {
                return Err(err(ln, "limits come in (min max) pairs".into()));
            }
            b.limits.extend(vals.chunks(2).map(|p| (p[0], p[1])));
        }
        "bodymass" | "cofmass" => {}
        _ => return Err(err(ln, format!("unknown bone field '{}'", clip(key)))),
    }
    Ok(())
}

#[derive(Default)]
struct BoneFields {
    name: bool,
    direction: bool,
    length: bool,
    in_limits: bool,
}

fn root_dof(s: &str) -> Option<RootDof> {
    let s = s.to_ascii_uppercase();
    let mut c = s.chars();
    let (kind, axis, rest) = (c.next()?, Axis::from_char(c.next()?)?, c.next());
    match (kind, rest) {
        ('T', None) => Some(RootDof::Translate(axis)),
        ('R', None) => Some(RootDof::Rotate(axis)),
        _ => None,
    }
}

/// Sets each bone's parent from the `:hierarchy` lines and the parents-first order.
fn link_hierarchy<E>(
    sk: &mut Skeleton,
    lines: &[(usize, Vec<String>)],
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let index: HashMap<&str, usize> = sk
        .bones
        .iter()
        .enumerate()
        .map(|(i, b)| (b.name.as_str(), i))
        .collect();
    // children[0] are the root's, children[i + 1] those of bone i.
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); sk.bones.len() + 1];
    let mut parents: Vec<Option<Option<usize>>> = vec![None; sk.bones.len()];
    for (ln, toks) in lines {
        let parent = if toks[0] == "root" {
            0
        } else {
            1 + *index.get(toks[0].as_str()).ok_or_else(|| {
                err(
                    *ln,
                    format!("unknown bone '{}' in :hierarchy", clip(&toks[0])),
                )
            })?
        };
        for c in &toks[1..] {
            let ci = *index
                .get(c.as_str())
                .ok_or_else(|| err(*ln, format!("unknown bone '{}' in :hierarchy", clip(c))))?;
            if parents[ci].is_some() {
                return Err(err(*ln, format!("bone '{c}' has two parents")));
            }
            parents[ci] = Some((parent > 0).then(|| parent - 1));
            children[parent].push(ci);
        }
    }
    for (b, p) in sk.bones.iter_mut().zip(parents) {
        b.parent = p.flatten();
    }
    // Each bone has at most one parent, so a walk from the root terminates; what it misses is
    // disconnected or on a cycle.
    let mut order = Vec::with_capacity(sk.bones.len());
    let mut stack: Vec<usize> = children[0].iter().rev().copied().collect();
    while let Some(b) = stack.pop() {
        order.push(b);
        stack.extend(children[b + 1].iter().rev());
    }
    if order.len() != sk.bones.len() {
        let mut seen = vec![false; sk.bones.len()];
        for &b in &order {
            seen[b] = true;
        }
        if let Some(b) = (0..sk.bones.len()).find(|&b| !seen[b]) {
            let bone = &sk.bones[b];
            return Err(err(
                bone.line,
                format!(
                    "bone '{}' is not connected to root in :hierarchy",
                    bone.name
                ),
            ));
        }
    }
    sk.fk_order = order;
    Ok(())
}

fn clip(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_string()
    } else {
        format!("{}...", s.chars().take(MAX).collect::<String>())
    }
}

fn finite_number<E>(ln: usize, s: &str, what: &str, err: &E) -> Result<f64, FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(err(ln, format!("{what}: non-finite value '{s}'"))),
        Err(_) => Err(err(ln, format!("{what}: '{}' is not a number", clip(s)))),
    }
}

fn one_number<E>(ln: usize, args: &[&str], what: &str, err: &E) -> Result<f64, FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    match args {
        [s] => finite_number(ln, s, what, err),
        _ => Err(err(
            ln,
            format!("{what}: expected 1 value, found {}", args.len()),
        )),
    }
}

fn three_numbers<E>(ln: usize, args: &[&str], what: &str, err: &E) -> Result<[f64; 3], FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    match args {
        [a, b, c] => Ok([
            finite_number(ln, a, what, err)?,
            finite_number(ln, b, what, err)?,
            finite_number(ln, c, what, err)?,
        ]),
        _ => Err(err(
            ln,
            format!("{what}: expected 3 values, found {}", args.len()),
        )),
    }
}

/// `R(o3) * R(o2) * R(o1)` for order `[o1, o2, o3]`: `o1` applied first, about fixed axes.
fn ordered_rotation(order: &[Axis; 3], angles_rad: &[f64; 3]) -> Matrix3<f64> {
    order.iter().fold(Matrix3::identity(), |m, a| {
        axis_rotation(a.index(), angles_rad[a.index()]) * m
    })
}

/// The frames an AMC motion declares (its lines holding only a frame number), counted without
/// parsing it: what parsing it will cost can be checked first.
pub fn declared_frames(bytes: &[u8]) -> usize {
    bytes
        .split(|&b| b == b'\n')
        .filter(|l| {
            let t = l.trim_ascii();
            !t.is_empty() && t.iter().all(u8::is_ascii_digit)
        })
        .count()
}

/// Parses an AMC motion for `skeleton`. `name` is the take name (usually the file stem);
/// messages call the file `<name>.amc`.
pub fn parse_amc(name: &str, skeleton: &Skeleton, bytes: &[u8]) -> Result<Take, FormatError> {
    let file = if name.to_ascii_lowercase().ends_with(".amc") {
        name.to_string()
    } else {
        format!("{name}.amc")
    };
    let err =
        |line: usize, what: String| FormatError::malformed(&file, format!("line {line}: {what}"));
    let text = String::from_utf8_lossy(bytes);

    let n_values = skeleton.dof_count();
    let (first_value, index) = amc_layout(skeleton);

    let mut degrees = None;
    let mut values: Vec<f64> = Vec::new();
    let mut seen = vec![false; skeleton.bones.len() + 1];
    let mut frame_label = String::new();
    // As written in the file (CMU: 1, 2, ...), for messages.
    let mut frame_labels: Vec<String> = Vec::new();
    let mut n_frames = 0usize;
    let mut last_line = 0;
    for (i, raw) in text.split('\n').enumerate() {
        let ln = i + 1;
        last_line = ln;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(kw) = line.strip_prefix(':') {
            let kw = kw.trim().to_ascii_uppercase();
            if kw.starts_with("DEG") {
                degrees = Some(true);
            } else if kw.starts_with("RAD") {
                degrees = Some(false);
            }
            continue;
        }
        let mut toks = line.split_whitespace();
        let first = toks.next().unwrap_or("");
        if first.bytes().all(|c| c.is_ascii_digit()) && toks.clone().next().is_none() {
            n_frames += 1;
            check_output_size(&file, n_frames, n_values.max(skeleton.bones.len() + 1))?;
            frame_label = first.to_string();
            frame_labels.push(frame_label.clone());
            values.resize(n_frames * n_values, 0.0);
            seen.fill(false);
            continue;
        }
        if n_frames == 0 {
            return Err(err(
                ln,
                format!("'{}' before the first frame number", clip(first)),
            ));
        }
        let bi = *index.get(first).ok_or_else(|| {
            err(
                ln,
                format!(
                    "frame {frame_label}: unknown bone '{}' (not in {})",
                    clip(first),
                    skeleton.file
                ),
            )
        })?;
        let (start, count, seen_slot) = if bi == usize::MAX {
            (0, skeleton.root_order.len(), 0)
        } else {
            (first_value[bi], skeleton.bones[bi].dof.len(), bi + 1)
        };
        if seen[seen_slot] {
            return Err(err(
                ln,
                format!("frame {frame_label}: bone '{first}' given twice"),
            ));
        }
        seen[seen_slot] = true;
        let found = toks.clone().count();
        if found != count {
            return Err(err(
                ln,
                format!("frame {frame_label}: bone '{first}' has {found} values, expected {count}"),
            ));
        }
        let row = &mut values[(n_frames - 1) * n_values + start..][..count];
        let at = |channel: String| format!("frame {frame_label}: {first} {channel}");
        bone_values(row, toks, |j| at(dof_name(skeleton, bi, j)), ln, &err)?;
    }
    if n_frames == 0 {
        return Err(err(last_line, "no frames".into()));
    }

    let degrees = degrees.unwrap_or(skeleton.degrees);
    let positions_mm =
        amc_kinematics(skeleton, &first_value, &values, n_frames, degrees).map_err(|(f, p)| {
            FormatError::malformed(
                &file,
                format!(
                    "frame {}: point {p}: position overflows (values too large)",
                    f + 1
                ),
            )
        })?;
    let mut labels = Vec::with_capacity(skeleton.bones.len() + 1);
    labels.push("root".to_string());
    labels.extend(skeleton.bones.iter().map(|b| b.name.clone()));
    let missing = vec![false; n_frames * labels.len()];
    Ok(Take {
        name: name.to_string(),
        fps: AMC_FPS,
        labels,
        positions_mm,
        missing,
    })
}

/// An AMC row's layout: the root's values, then each bone's DOFs in `bones` order (the first
/// value of each bone), and bones by name (`usize::MAX` stands for the root).
fn amc_layout(skeleton: &Skeleton) -> (Vec<usize>, HashMap<&str, usize>) {
    let mut first_value = Vec::with_capacity(skeleton.bones.len());
    let mut k = skeleton.root_order.len();
    for b in &skeleton.bones {
        first_value.push(k);
        k += b.dof.len();
    }
    let mut index: HashMap<&str, usize> = skeleton
        .bones
        .iter()
        .enumerate()
        .map(|(i, b)| (b.name.as_str(), i))
        .collect();
    index.insert("root", usize::MAX);
    (first_value, index)
}

/// A bone's values on an AMC line into `row`: finite numbers; `at(j)` names value `j` for
/// messages (frame, bone and channel).
fn bone_values<'a, E>(
    row: &mut [f64],
    toks: impl Iterator<Item = &'a str>,
    at: impl Fn(usize) -> String,
    ln: usize,
    err: &E,
) -> Result<(), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    for (j, (slot, t)) in row.iter_mut().zip(toks).enumerate() {
        *slot = match t.parse::<f64>() {
            Ok(v) if v.is_finite() => v,
            Ok(_) => return Err(err(ln, format!("{}: non-finite value '{t}'", at(j)))),
            Err(_) => return Err(err(ln, format!("{}: '{}' is not a number", at(j), clip(t)))),
        };
    }
    Ok(())
}

/// `rx`, `TY`, ... for value `j` of bone `bi` (`usize::MAX` = root), for messages.
fn dof_name(sk: &Skeleton, bi: usize, j: usize) -> String {
    let axis = |a: Axis| ["x", "y", "z"][a.index()];
    if bi == usize::MAX {
        match sk.root_order.get(j) {
            Some(RootDof::Translate(a)) => format!("T{}", axis(*a).to_uppercase()),
            Some(RootDof::Rotate(a)) => format!("R{}", axis(*a).to_uppercase()),
            None => format!("#{j}"),
        }
    } else {
        sk.bones[bi]
            .dof
            .get(j)
            .map_or_else(|| format!("#{j}"), |a| format!("r{}", axis(*a)))
    }
}

/// Root position then bone ends, frame-major, in take units. Errs with (frame, point label) on
/// f32 overflow.
fn amc_kinematics(
    sk: &Skeleton,
    first_value: &[usize],
    values: &[f64],
    n_frames: usize,
    degrees: bool,
) -> Result<Vec<f32>, (usize, String)> {
    let angle = |v: f64| if degrees { v.to_radians() } else { v };
    let scale = sk.mm_per_unit();
    let n_values = sk.dof_count();
    let c_root = ordered_rotation(&sk.root_axis_order, &sk.root_orientation);
    // Per bone: C, C^-1 (= C^T, a rotation), and the rest offset direction * length.
    let rest: Vec<(Matrix3<f64>, Matrix3<f64>, Vector3<f64>)> = sk
        .bones
        .iter()
        .map(|b| {
            let c = ordered_rotation(&b.axis_order, &b.axis);
            (c, c.transpose(), Vector3::from(b.direction) * b.length)
        })
        .collect();

    let n_points = sk.bones.len() + 1;
    let mut out = Vec::with_capacity(n_frames * n_points * 3);
    let mut rot = vec![Matrix3::identity(); sk.bones.len()];
    let mut end = vec![Vector3::zeros(); sk.bones.len()];
    for f in 0..n_frames {
        let row = &values[f * n_values..(f + 1) * n_values];
        let mut t = Vector3::from(sk.root_position);
        let mut r = [0.0; 3];
        for (d, &v) in sk.root_order.iter().zip(row) {
            match *d {
                RootDof::Translate(a) => t[a.index()] += v,
                RootDof::Rotate(a) => r[a.index()] = angle(v),
            }
        }
        let root_rot = c_root * ordered_rotation(&sk.root_axis_order, &r) * c_root.transpose();
        for &b in &sk.fk_order {
            let bone = &sk.bones[b];
            let mut th = [0.0; 3];
            for (j, a) in bone.dof.iter().enumerate() {
                th[a.index()] = angle(row[first_value[b] + j]);
            }
            let (c, c_inv, offset) = &rest[b];
            let local = c * ordered_rotation(&bone.axis_order, &th) * c_inv;
            let (parent_rot, parent_end) = match bone.parent {
                Some(p) => (rot[p], end[p]),
                None => (root_rot, t),
            };
            rot[b] = parent_rot * local;
            end[b] = parent_end + rot[b] * offset;
        }
        let overflow = |label: &str| (f, label.to_string());
        out.extend_from_slice(&to_take_frame(&t, scale).ok_or_else(|| overflow("root"))?);
        for (b, e) in end.iter().enumerate() {
            out.extend_from_slice(
                &to_take_frame(e, scale).ok_or_else(|| overflow(&sk.bones[b].name))?,
            );
        }
    }
    Ok(out)
}

/// The skeleton for an AMC file: `<subject>.asf` beside it (`02_01.amc` -> `02.asf`), else the
/// only `.asf` in its folder.
pub fn find_skeleton(amc_path: &Path) -> Result<PathBuf, FormatError> {
    let dir = match amc_path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let stem = amc_path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    let subject = stem.split('_').next().unwrap_or(stem);
    let entries = std::fs::read_dir(&dir).map_err(|source| FormatError::Io {
        path: dir.clone(),
        source,
    })?;
    let mut asfs = Vec::new();
    for e in entries {
        let p = e
            .map_err(|source| FormatError::Io {
                path: dir.clone(),
                source,
            })?
            .path();
        let is_asf = p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| x.eq_ignore_ascii_case("asf"));
        if is_asf && p.is_file() {
            asfs.push(p);
        }
    }
    asfs.sort();
    // Case-insensitive so `02.ASF` also matches.
    if let Some(p) = asfs.iter().find(|p| {
        p.file_stem()
            .and_then(|s| s.to_str())
            .is_some_and(|s| !subject.is_empty() && s.eq_ignore_ascii_case(subject))
    }) {
        return Ok(p.clone());
    }
    match asfs.len() {
        1 => Ok(asfs.remove(0)),
        n => Err(FormatError::malformed(
            &amc_path.display().to_string(),
            format!(
                "no skeleton: {subject}.asf is not in {} and it holds {n} other .asf files{}",
                dir.display(),
                if n > 1 { " (ambiguous)" } else { "" }
            ),
        )),
    }
}
