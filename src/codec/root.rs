//! [`Root`]: a decoded root (origin and heading), and the sine and cosine it is built with,
//! computed from IEEE operations only so that decoded values do not depend on the platform's
//! libm.

/// `(sin x, cos x)` from IEEE operations only (fdlibm kernels after a Cody-Waite reduction).
pub(super) fn sin_cos(x: f64) -> (f64, f64) {
    const PIO2_1: f64 = 1.570_796_326_734_125_6;
    const PIO2_2: f64 = 6.077_100_506_303_966e-11;
    const PIO2_3: f64 = 2.022_266_248_711_166_5e-21;
    let k = (x * std::f64::consts::FRAC_2_PI).round();
    let r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3;
    let z = r * r;
    let s = r + r
        * z
        * (-1.666_666_666_666_663_2e-1
            + z * (8.333_333_333_322_49e-3
                + z * (-1.984_126_982_985_795e-4
                    + z * (2.755_731_370_707_006_8e-6
                        + z * (-2.505_076_025_340_686_3e-8 + z * 1.589_690_995_211_55e-10)))));
    let c = 1.0 - 0.5 * z
        + z * z
            * (4.166_666_666_666_66e-2
                + z * (-1.388_888_888_887_411e-3
                    + z * (2.480_158_728_947_673e-5
                        + z * (-2.755_731_435_139_066_3e-7
                            + z * (2.087_572_321_298_175e-9 + z * -1.135_964_755_778_819_5e-11)))));
    match (k as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// A decoded root: origin and the sine/cosine of the heading.
#[derive(Clone, Copy, Debug)]
pub(super) struct Root {
    pub o: [f64; 3],
    pub s: f64,
    pub c: f64,
}

impl Root {
    pub fn from_ints(q: &[i64; 4], s_o: f64, s_h: f64) -> Root {
        let (s, c) = sin_cos(q[3] as f64 * s_h);
        Root {
            o: [q[0] as f64 * s_o, q[1] as f64 * s_o, q[2] as f64 * s_o],
            s,
            c,
        }
    }
    pub fn world_of(&self, v: &[f64]) -> [f64; 3] {
        [
            self.c * v[0] - self.s * v[1] + self.o[0],
            self.s * v[0] + self.c * v[1] + self.o[1],
            v[2] + self.o[2],
        ]
    }
    pub fn local_of(&self, w: &[f64]) -> [f64; 3] {
        let (x, y, z) = (w[0] - self.o[0], w[1] - self.o[1], w[2] - self.o[2]);
        [self.c * x + self.s * y, -self.s * x + self.c * y, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_matches_libm() {
        for i in -2000..2000 {
            let x = i as f64 * 0.0137;
            let (s, c) = sin_cos(x);
            assert!((s - x.sin()).abs() < 1e-15, "{x}");
            assert!((c - x.cos()).abs() < 1e-15, "{x}");
        }
    }

    #[test]
    fn local_of_inverts_world_of() {
        let root = Root::from_ints(&[120, -45, 900, 3_000], 0.5, 0.001);
        for v in [[0.0, 0.0, 0.0], [250.0, -40.0, 1_300.0], [-1e4, 3.5, -7.0]] {
            let back = root.local_of(&root.world_of(&v));
            for a in 0..3 {
                assert!((back[a] - v[a]).abs() < 1e-9, "{v:?} -> {back:?}");
            }
        }
    }
}
