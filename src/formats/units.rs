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

/// Decides the unit that makes `measure` a human, or says why none does (naming the override).
pub fn decide(measure: Measure) -> Result<UnitDecision, String> {
    let (value, per_height, what) = match measure {
        Measure::Leg(v) => (v, LEG_PER_HEIGHT, "leg length (hip-knee-ankle)"),
        Measure::Extent(v) => (v, EXTENT_PER_HEIGHT, "vertical extent of the pose"),
    };
    if !(value.is_finite() && value > 0.0) {
        return Err(format!(
            "cannot decide the length unit: the skeleton has no size ({what} {value}); give it with --unit (cmu, mm, cm, m, inch)"
        ));
    }
    let height_m = |u: LengthUnit| value * u.mm() / 1000.0 / per_height;
    let mut human: Vec<(LengthUnit, f64)> = LengthUnit::ALL
        .iter()
        .map(|&u| (u, height_m(u)))
        .filter(|(_, h)| (HUMAN_HEIGHT_M.0..=HUMAN_HEIGHT_M.1).contains(h))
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
    fn units_parse_by_name() {
        assert_eq!(LengthUnit::parse("CM").unwrap(), LengthUnit::Cm);
        assert_eq!(LengthUnit::parse("in").unwrap(), LengthUnit::Inch);
        assert!(LengthUnit::parse("furlong").is_err());
    }
}
