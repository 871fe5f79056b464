//! Length units of skeleton files, decided from the skeleton itself when the file does not say.
//!
//! The principal type is [`UnitDecision`]. BVH has no unit field: tools write CMU units
//! (the cgspeed conversion), centimetres (MotionBuilder, game studios), metres, millimetres or
//! inches. The unit is the one among those that makes the performer human: an estimated standing
//! height within [`HUMAN_HEIGHT_M`]. The height is estimated from the leg (hip to knee to ankle,
//! about [`LEG_PER_HEIGHT`] of the height) when a rig profile names those joints, else from the
//! pose's vertical extent (lowest to highest joint, about [`EXTENT_PER_HEIGHT`] of the height),
//! the median over frames. Where two units give a human height, the one nearer
//! [`TYPICAL_HEIGHT_M`] wins, and the reason says which other one was possible.
//!
//! A unit a person gives is measured the same way ([`check_given`]): one that makes the
//! performer shorter or taller than [`HUMAN_HEIGHT_M`] is [`Implausible`], naming the height it
//! implies and the unit that would make the performer human, unless the caller says it means
//! it (`--unit-force`, `?unit_force=true`).

use serde::Serialize;

/// Heights accepted as human, metres.
pub const HUMAN_HEIGHT_M: (f64, f64) = (1.0, 2.3);
/// Tie-break between two human readings, metres.
pub const TYPICAL_HEIGHT_M: f64 = 1.7;
/// Hip-to-ankle length over standing height (anthropometric tables: femur ~0.245, tibia ~0.246;
/// CMU subject 07 measures 0.49, the Bandai performer 0.48 with the heights read here).
pub const LEG_PER_HEIGHT: f64 = 0.485;
/// Lowest to highest joint of an upright pose over standing height (the top joint is the head's
/// base or centre, not the crown).
pub const EXTENT_PER_HEIGHT: f64 = 0.9;

/// A length unit a skeleton file may be written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LengthUnit {
    /// CMU's ASF unit: an inch / 0.45 (0.056444 m).
    Cmu,
    /// Millimetres.
    Mm,
    /// Centimetres.
    Cm,
    /// Metres.
    M,
    /// Inches (25.4 mm).
    Inch,
}

impl LengthUnit {
    /// Every unit.
    pub const ALL: [LengthUnit; 5] = [
        LengthUnit::Cmu,
        LengthUnit::Mm,
        LengthUnit::Cm,
        LengthUnit::M,
        LengthUnit::Inch,
    ];

    /// Millimetres per unit.
    pub fn mm(self) -> f64 {
        match self {
            LengthUnit::Cmu => super::CMU_UNIT_MM,
            LengthUnit::Mm => 1.0,
            LengthUnit::Cm => 10.0,
            LengthUnit::M => 1000.0,
            LengthUnit::Inch => 25.4,
        }
    }

    /// The unit's name, as [`LengthUnit::parse`] reads it and reports show it.
    pub fn name(self) -> &'static str {
        match self {
            LengthUnit::Cmu => "cmu",
            LengthUnit::Mm => "mm",
            LengthUnit::Cm => "cm",
            LengthUnit::M => "m",
            LengthUnit::Inch => "inch",
        }
    }

    /// `cmu`, `mm`, `cm`, `m`, `inch` (also `in`, `meters`...).
    pub fn parse(s: &str) -> Result<LengthUnit, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cmu" => Ok(LengthUnit::Cmu),
            "mm" | "millimetre" | "millimeter" | "millimetres" | "millimeters" => {
                Ok(LengthUnit::Mm)
            }
            "cm" | "centimetre" | "centimeter" | "centimetres" | "centimeters" => {
                Ok(LengthUnit::Cm)
            }
            "m" | "metre" | "meter" | "metres" | "meters" => Ok(LengthUnit::M),
            "in" | "inch" | "inches" => Ok(LengthUnit::Inch),
            other => Err(format!(
                "unknown length unit {other:?}: expected cmu, mm, cm, m or inch"
            )),
        }
    }
}

/// Which unit a file's lengths were read in, and why.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct UnitDecision {
    /// The unit; `inch` when the file's is none of these (an ASF's `1/u` inch), whose exact scale
    /// is then `mm_per_unit` alone.
    pub unit: LengthUnit,
    /// Millimetres per file unit: what the file's lengths were multiplied by.
    pub mm_per_unit: f64,
    /// `explicit`, `file` (the file says), or `skeleton` (decided from the body's size).
    pub decided_by: String,
    /// Why, in words: the option given, the file's unit field, or the heights each unit gave.
    pub reason: String,
    /// The estimated standing height in metres, when decided from the skeleton.
    pub height_m: Option<f64>,
}

impl UnitDecision {
    /// The unit the caller gave (`decided_by` `explicit`).
    pub fn explicit(unit: LengthUnit) -> UnitDecision {
        UnitDecision {
            unit,
            mm_per_unit: unit.mm(),
            decided_by: "explicit".into(),
            reason: format!("given as {}", unit.name()),
            height_m: None,
        }
    }

    /// The unit the caller gave, with the standing height it implies for `measure`
    /// (`decided_by` `explicit`; the reason says when that height is not a human's).
    pub fn given(unit: LengthUnit, measure: Measure) -> UnitDecision {
        let h = height_m(measure, unit);
        let mut reason = format!(
            "given as {}: {} {:.4} file units, a {h:.2} m tall performer",
            unit.name(),
            measure.what(),
            measure.value()
        );
        if !is_human(h) {
            reason.push_str(&format!(
                " (outside {:.1}-{:.1} m; forced)",
                HUMAN_HEIGHT_M.0, HUMAN_HEIGHT_M.1
            ));
        }
        UnitDecision {
            unit,
            mm_per_unit: unit.mm(),
            decided_by: "explicit".into(),
            reason,
            height_m: Some(h),
        }
    }

    /// The unit the file says it is in (`decided_by` `file`), `mm_per_unit` millimetres each.
    pub fn from_file(unit: LengthUnit, mm_per_unit: f64, reason: String) -> UnitDecision {
        UnitDecision {
            unit,
            mm_per_unit,
            decided_by: "file".into(),
            reason,
            height_m: None,
        }
    }
}

/// What the height estimate is based on, in file units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measure {
    /// Mean hip-knee-ankle length of both legs.
    Leg(f64),
    /// Median vertical extent of the pose.
    Extent(f64),
}

impl Measure {
    /// The measured length, file units.
    pub fn value(self) -> f64 {
        match self {
            Measure::Leg(v) | Measure::Extent(v) => v,
        }
    }

    /// The measured length over the standing height.
    fn per_height(self) -> f64 {
        match self {
            Measure::Leg(_) => LEG_PER_HEIGHT,
            Measure::Extent(_) => EXTENT_PER_HEIGHT,
        }
    }

    /// What was measured, in words.
    pub fn what(self) -> &'static str {
        match self {
            Measure::Leg(_) => "leg length (hip-knee-ankle)",
            Measure::Extent(_) => "vertical extent of the pose",
        }
    }
}

/// The standing height, metres, that `measure` implies when the file is in `unit`.
pub fn height_m(measure: Measure, unit: LengthUnit) -> f64 {
    measure.value() * unit.mm() / 1000.0 / measure.per_height()
}

fn is_human(h: f64) -> bool {
    (HUMAN_HEIGHT_M.0..=HUMAN_HEIGHT_M.1).contains(&h)
}

/// A unit given for a file that makes its performer no human: what [`check_given`] refuses.
#[derive(Debug, Clone, PartialEq)]
pub struct Implausible {
    /// The unit given.
    pub unit: LengthUnit,
    /// The standing height it implies, metres.
    pub height_m: f64,
    /// What the height was measured from.
    pub measure: Measure,
    /// The unit the skeleton's size decides, and the height it gives; `None`: no unit makes
    /// the performer human.
    pub fits: Option<(LengthUnit, f64)>,
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (u, h) = (self.unit.name(), self.height_m);
        write!(
            f,
            "the unit given, {u}, makes the performer {h:.2} m tall ({} {:.4} file units), \
             outside the {:.1}-{:.1} m a performer can be; ",
            self.measure.what(),
            self.measure.value(),
            HUMAN_HEIGHT_M.0,
            HUMAN_HEIGHT_M.1
        )?;
        match self.fits {
            Some((fit, fh)) => write!(
                f,
                "in {} the performer is {fh:.2} m tall: give that unit (unit={} on an upload, \
                 --unit {} on the command line) or none to have it decided",
                fit.name(),
                fit.name(),
                fit.name()
            )?,
            None => write!(
                f,
                "no unit (cmu, mm, cm, m, inch) makes the performer human"
            )?,
        }
        write!(
            f,
            ", or, if {u} is right, say so with unit_force=true (--unit-force)"
        )
    }
}

/// A unit a person gave, measured against the skeleton (`measure`): the decision, with the
/// height it implies, when that height is a human's; [`Implausible`] otherwise.
pub fn check_given(unit: LengthUnit, measure: Measure) -> Result<UnitDecision, Implausible> {
    let d = UnitDecision::given(unit, measure);
    let h = d.height_m.unwrap_or(f64::NAN);
    if is_human(h) {
        return Ok(d);
    }
    Err(Implausible {
        unit,
        height_m: h,
        measure,
        fits: decide(measure)
            .ok()
            .and_then(|d| Some((d.unit, d.height_m?))),
    })
}

/// Decides the unit that makes `measure` a human, or says why none does (naming the override).
pub fn decide(measure: Measure) -> Result<UnitDecision, String> {
    let (value, what) = (measure.value(), measure.what());
    if !(value.is_finite() && value > 0.0) {
        return Err(format!(
            "cannot decide the length unit: the skeleton has no size ({what} {value}); give it with --unit (cmu, mm, cm, m, inch)"
        ));
    }
    let height_m = |u: LengthUnit| height_m(measure, u);
    let mut human: Vec<(LengthUnit, f64)> = LengthUnit::ALL
        .iter()
        .map(|&u| (u, height_m(u)))
        .filter(|&(_, h)| is_human(h))
        .collect();
    let off = |h: f64| (h / TYPICAL_HEIGHT_M).ln().abs();
    human.sort_by(|a, b| off(a.1).total_cmp(&off(b.1)));
    let Some(&(unit, h)) = human.first() else {
        let readings: Vec<String> = LengthUnit::ALL
            .iter()
            .map(|&u| format!("{} {:.2} m", u.name(), height_m(u)))
            .collect();
        return Err(format!(
            "cannot decide the length unit: {what} {value:.4} file units gives no human height ({:.1}-{:.1} m) in any unit ({}); give it with --unit (or the upload's unit= parameter)",
            HUMAN_HEIGHT_M.0,
            HUMAN_HEIGHT_M.1,
            readings.join(", ")
        ));
    };
    let mut reason = format!(
        "{what} {value:.4} file units: a {h:.2} m tall performer in {}",
        unit.name()
    );
    if let Some(&(other, h2)) = human.get(1) {
        reason.push_str(&format!(
            " (also possible: {} for {h2:.2} m; override with --unit)",
            other.name()
        ));
    }
    Ok(UnitDecision {
        unit,
        mm_per_unit: unit.mm(),
        decided_by: "skeleton".into(),
        reason,
        height_m: Some(h),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_leg_of_each_unit_is_read_as_that_unit() {
        // A 0.84 m leg (a 1.73 m performer) written in each unit.
        for u in LengthUnit::ALL {
            let d = decide(Measure::Leg(840.0 / u.mm())).unwrap();
            assert_eq!(d.unit, u, "{}", d.reason);
            assert!((d.height_m.unwrap() - 1.73).abs() < 0.01);
        }
    }

    #[test]
    fn a_size_no_unit_makes_human_is_refused_naming_the_override() {
        let e = decide(Measure::Leg(3.0)).unwrap_err();
        assert!(e.contains("--unit"), "{e}");
        assert!(decide(Measure::Extent(0.0))
            .unwrap_err()
            .contains("no size"));
    }

    #[test]
    fn a_given_unit_that_makes_no_human_names_the_height_and_the_unit_that_does() {
        // A centimetre rig's 84 cm leg given as metres: a 173 m performer.
        let leg = Measure::Leg(84.0);
        let e = check_given(LengthUnit::M, leg).unwrap_err();
        assert!((e.height_m - 173.2).abs() < 0.1, "{e:?}");
        assert_eq!(e.fits.map(|f| f.0), Some(LengthUnit::Cm));
        let msg = e.to_string();
        for word in [
            "173.20 m tall",
            "in cm",
            "1.73 m",
            "unit=cm",
            "unit_force=true",
        ] {
            assert!(msg.contains(word), "{word}: {msg}");
        }
        // The unit that fits is taken, with the height it implies recorded.
        let d = check_given(LengthUnit::Cm, leg).unwrap();
        assert_eq!(
            (d.unit, d.decided_by.as_str()),
            (LengthUnit::Cm, "explicit")
        );
        assert!((d.height_m.unwrap() - 1.732).abs() < 0.001, "{d:?}");
        // Too short counts as well as too tall: the same leg in mm is a 17 cm performer.
        let e = check_given(LengthUnit::Mm, leg).unwrap_err();
        assert!(e.height_m < HUMAN_HEIGHT_M.0, "{e:?}");
        // A size no unit makes human says so rather than proposing one.
        let e = check_given(LengthUnit::Cm, Measure::Leg(3.0)).unwrap_err();
        assert_eq!(e.fits, None);
        assert!(e.to_string().contains("no unit"), "{e}");
        // Forced, the decision records that the height is outside the range.
        assert!(UnitDecision::given(LengthUnit::M, leg)
            .reason
            .contains("forced"));
    }

    #[test]
    fn units_parse_by_name() {
        assert_eq!(LengthUnit::parse("CM").unwrap(), LengthUnit::Cm);
        assert_eq!(LengthUnit::parse("in").unwrap(), LengthUnit::Inch);
        assert!(LengthUnit::parse("furlong").is_err());
    }
}
