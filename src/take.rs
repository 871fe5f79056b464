//! The principal type here is [`Take`]: one recorded motion, whatever file it came from.

/// Frame rates a take may have, in Hz: from 1 (slower is not motion capture) to 10,000 (faster
/// than any optical or inertial system records; a C3D export stores the rate as an f32 and
/// its frame count as integers, so extreme finite rates would not survive a round trip).
pub const FPS_RANGE: std::ops::RangeInclusive<f64> = 1.0..=10_000.0;

/// Refuses a frame rate outside [`FPS_RANGE`] (NaN and infinities included), saying the range.
pub fn check_fps(fps: f64) -> Result<(), String> {
    if FPS_RANGE.contains(&fps) {
        Ok(())
    } else {
        Err(format!(
            "fps {fps}: the frame rate must be between {} and {} Hz",
            FPS_RANGE.start(),
            FPS_RANGE.end()
        ))
    }
}

/// One motion-capture take: every format importer produces this.
///
/// Positions are in millimetres in a right-handed, **Z-up** world frame (importers of Y-up
/// formats rotate), stored frame-major: `positions_mm[(frame * points + point) * 3 + axis]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Take {
    /// Usually the file stem, e.g. `02_01`.
    pub name: String,
    /// Frames per second.
    pub fps: f64,
    /// Point labels with any `Prefix:` stripped, one per point.
    pub labels: Vec<String>,
    /// `frames × points × 3` coordinates, mm (see above for the layout).
    pub positions_mm: Vec<f32>,
    /// `missing[frame * points + point]`: true when the sample is occluded or invalid.
    pub missing: Vec<bool>,
}

impl Take {
    /// Number of points (labels).
    pub fn points(&self) -> usize {
        self.labels.len()
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        if self.labels.is_empty() {
            0
        } else {
            self.positions_mm.len() / (3 * self.labels.len())
        }
    }

    /// Position of `point` in `frame`, in mm.
    pub fn position(&self, frame: usize, point: usize) -> [f32; 3] {
        let i = (frame * self.points() + point) * 3;
        [
            self.positions_mm[i],
            self.positions_mm[i + 1],
            self.positions_mm[i + 2],
        ]
    }

    /// Whether `point` is missing in `frame`.
    pub fn is_missing(&self, frame: usize, point: usize) -> bool {
        self.missing[frame * self.points() + point]
    }

    /// Fraction of (frame, point) samples flagged missing.
    pub fn missing_ratio(&self) -> f64 {
        if self.missing.is_empty() {
            return 0.0;
        }
        self.missing.iter().filter(|&&m| m).count() as f64 / self.missing.len() as f64
    }

    /// Index of the point labelled `label`.
    pub fn point_index(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }

    /// [`Take::select`] of a take the caller gives up: itself, not a copy, when it already
    /// holds exactly `labels` in that order.
    pub fn into_selected(self, labels: &[String]) -> Result<Take, Vec<String>> {
        if self.labels == labels {
            return Ok(self);
        }
        self.select(labels)
    }

    /// A new take holding only the named points, in the given order.
    /// Errors with the list of labels this take lacks.
    pub fn select(&self, labels: &[String]) -> Result<Take, Vec<String>> {
        let mut idx = Vec::with_capacity(labels.len());
        let mut lacking = Vec::new();
        for l in labels {
            match self.point_index(l) {
                Some(i) => idx.push(i),
                None => lacking.push(l.clone()),
            }
        }
        if !lacking.is_empty() {
            return Err(lacking);
        }
        let (n, p) = (self.frames(), self.points());
        // Already in that order (a take read for the model, selected again): a copy.
        if idx.len() == p && idx.iter().enumerate().all(|(k, &i)| k == i) {
            return Ok(Take {
                labels: labels.to_vec(),
                ..self.clone()
            });
        }
        let m = idx.len();
        let mut positions_mm = vec![0f32; n * m * 3];
        let mut missing = vec![false; n * m];
        let frames = self
            .positions_mm
            .chunks_exact(3 * p.max(1))
            .zip(self.missing.chunks_exact(p.max(1)));
        for ((src, miss), (dst, dmiss)) in frames.zip(
            positions_mm
                .chunks_exact_mut(3 * m.max(1))
                .zip(missing.chunks_exact_mut(m.max(1))),
        ) {
            for (k, &i) in idx.iter().enumerate() {
                dst[3 * k..3 * k + 3].copy_from_slice(&src[3 * i..3 * i + 3]);
                dmiss[k] = miss[i];
            }
        }
        Ok(Take {
            name: self.name.clone(),
            fps: self.fps,
            labels: labels.to_vec(),
            positions_mm,
            missing,
        })
    }

    /// A new take holding frames `frames` (start inclusive, end exclusive) of this one, under
    /// the same name. Panics when the range is not within the take's frames.
    pub fn slice(&self, frames: std::ops::Range<usize>) -> Take {
        let p = self.points();
        Take {
            name: self.name.clone(),
            fps: self.fps,
            labels: self.labels.clone(),
            positions_mm: self.positions_mm[frames.start * p * 3..frames.end * p * 3].to_vec(),
            missing: self.missing[frames.start * p..frames.end * p].to_vec(),
        }
    }
}
