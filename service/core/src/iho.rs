//! The survey's IHO S-44 order and the verdicts' tolerance it sets.
//!
//! S-44 (edition 6) bounds the total vertical uncertainty (95 %) of a depth `d` by
//! `TVU(d) = sqrt(a² + (b d)²)`, with `a` and `b` per order. A sounding is rejected only when
//! it is off the cleaned surface by a meaningful part of that tolerance and a statistical
//! outlier there (`VerdictParams::rejects`): real residuals are heavy-tailed, so "improbable
//! under the noise" alone rejects soundings the order cannot tell from the surface.
//!
//! The statistics are the fit's (the factorisation's and the local verdicts' rules), but the
//! noise they judge against is never wider than the order's own: a sounding is an outlier too
//! when it stands beyond `VerdictParams::order_sigmas` standard deviations of its residual
//! under a survey that just meets the order, the sounding's own error of sigma TVU / 1.96 plus
//! the surface's posterior variance at its cell. A fit whose noise has lost its scale (a fish
//! school over most of a short block's bin, a kept blunder widening the calibrated noise around
//! it) would keep anything. A z outlier that survives all this is restored still when it is
//! continuous with the accepted seafloor (`crate::continuity`): a pit, not a blunder.
//!
//! Pure: no IPC, threads, clocks or I/O.

use crate::stats::Z95;

/// An IHO S-44 survey order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IhoOrder {
    /// Exclusive order: a = 0.15 m, b = 0.0075.
    Exclusive,
    /// Special order: a = 0.25 m, b = 0.0075.
    Special,
    /// Order 1a: a = 0.5 m, b = 0.013 (the default).
    #[default]
    Order1a,
    /// Order 1b: a = 0.5 m, b = 0.013.
    Order1b,
    /// Order 2: a = 1.0 m, b = 0.023.
    Order2,
}

impl IhoOrder {
    /// Every order, strictest first.
    pub const ALL: [IhoOrder; 5] = [
        Self::Exclusive,
        Self::Special,
        Self::Order1a,
        Self::Order1b,
        Self::Order2,
    ];

    /// The order's `a` (metres) and `b` (dimensionless).
    pub fn coefficients(self) -> (f64, f64) {
        match self {
            Self::Exclusive => (0.15, 0.0075),
            Self::Special => (0.25, 0.0075),
            Self::Order1a | Self::Order1b => (0.5, 0.013),
            Self::Order2 => (1.0, 0.023),
        }
    }

    /// `TVU(d) = sqrt(a² + (b d)²)` at depth `depth_m` (metres, positive down; a negative
    /// depth counts as 0), metres.
    pub fn tvu_m(self, depth_m: f64) -> f64 {
        let (a, b) = self.coefficients();
        a.hypot(b * depth_m.max(0.0))
    }

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Exclusive => "exclusive",
            Self::Special => "special",
            Self::Order1a => "1a",
            Self::Order1b => "1b",
            Self::Order2 => "2",
        }
    }

    /// The order of this `name()`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.name() == name)
    }
}

/// How the verdicts use the survey's order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerdictParams {
    /// The survey's order.
    pub order: IhoOrder,
    /// A sounding is rejected only if it stands off the cleaned surface by more than this
    /// fraction of its TVU (dimensionless; metres = fraction x TVU metres). A quarter: an
    /// error that size added in quadrature to a budget that meets the order grows it by 3 %,
    /// which no order can see, while every blunder it can see is farther (at 1a, 0.13 m in 10 m).
    pub tvu_fraction: f64,
    /// A sounding is an outlier, whatever the fit's noise, beyond this many standard deviations
    /// of its residual under a survey that just meets the order (dimensionless; `rejects`).
    /// Three, the fit's own cut (`CleanParams::outlier_sigmas`): 1.53 TVU where the surface is
    /// certain, which a survey that meets the order passes once in 370 soundings.
    pub order_sigmas: f64,
}

impl Default for VerdictParams {
    fn default() -> Self {
        Self {
            order: IhoOrder::default(),
            tvu_fraction: 0.25,
            order_sigmas: 3.0,
        }
    }
}

impl VerdictParams {
    /// The least distance from the surface, metres, at which a sounding of elevation `z_m`
    /// (positive up, the water line at 0) may be rejected.
    pub fn min_offset_m(&self, z_m: f64) -> f64 {
        self.tvu_fraction * self.order.tvu_m(-z_m)
    }

    /// Whether a sounding the statistics call an outlier, of elevation `z_m` and `residual_m`
    /// off the surface, is far enough off to be rejected.
    pub fn meaningful(&self, z_m: f64, residual_m: f64) -> bool {
        residual_m.abs() > self.min_offset_m(z_m)
    }

    /// Whether a sounding `residual_m` off the surface at elevation `z_m` is rejected: off by
    /// a meaningful part of the TVU (`meaningful`) and an outlier (`outlier`).
    pub fn rejects(
        &self,
        z_m: f64,
        residual_m: f64,
        improbable: bool,
        surface_var_m2: f64,
    ) -> bool {
        self.meaningful(z_m, residual_m)
            && self.outlier(z_m, residual_m, improbable, surface_var_m2)
    }

    /// Whether a sounding `residual_m` off the surface at elevation `z_m` is an outlier:
    /// `improbable` by the fit's statistics or beyond the order's sigmas (`beyond_order`).
    pub fn outlier(
        &self,
        z_m: f64,
        residual_m: f64,
        improbable: bool,
        surface_var_m2: f64,
    ) -> bool {
        improbable || self.beyond_order(z_m, residual_m, surface_var_m2)
    }

    /// Whether `residual_m` stands beyond `order_sigmas` standard deviations of a sounding's
    /// residual under a survey that just meets the order: its own error of sigma TVU / 1.96 at
    /// elevation `z_m`, plus the surface's posterior variance `surface_var_m2` at its cell
    /// (metres²; a negative or non-finite one counts as 0).
    pub fn beyond_order(&self, z_m: f64, residual_m: f64, surface_var_m2: f64) -> bool {
        residual_m.abs() > self.order_limit_m(z_m, surface_var_m2)
    }

    /// `order_sigmas` standard deviations of that residual (`beyond_order`), metres.
    fn order_limit_m(&self, z_m: f64, surface_var_m2: f64) -> f64 {
        let own = self.order.tvu_m(-z_m) / Z95;
        let surface = if surface_var_m2.is_finite() {
            surface_var_m2.max(0.0)
        } else {
            0.0
        };
        self.order_sigmas * (own * own + surface).sqrt()
    }

    /// The largest residual, metres, that `rejects` keeps at elevation `z_m` where the fit
    /// calls a residual improbable beyond `probable_m` and the surface's variance is
    /// `surface_var_m2`: within the least offset, or probable and within the order's sigmas.
    pub fn largest_kept_m(&self, z_m: f64, probable_m: f64, surface_var_m2: f64) -> f64 {
        let order = self.order_limit_m(z_m, surface_var_m2);
        self.min_offset_m(z_m).max(probable_m.min(order))
    }

    /// A sounding's deviation `residual_m` (metres) from the surface at elevation `z_m`, in
    /// units of the order's TVU there (dimensionless; 0 where the TVU is not positive).
    pub fn deviation_tvu(&self, z_m: f64, residual_m: f64) -> f64 {
        let tvu = self.order.tvu_m(-z_m);
        if tvu > 0.0 { residual_m / tvu } else { 0.0 }
    }

    /// Whether a cell of elevation `z_m` and standard deviation `sigma_z_m` (metres) meets
    /// the order: its 95 % uncertainty, 1.96 sigma, within the TVU at its depth.
    pub fn meets_order(&self, z_m: f64, sigma_z_m: f64) -> bool {
        sigma_z_m.is_finite() && Z95 * sigma_z_m <= self.order.tvu_m(-z_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_largest_kept_residual_is_where_rejects_starts() {
        let v = VerdictParams::default();
        // 12 m and 500 m deep; the fit's limit below the least offset, between it and the
        // order's sigmas, and beyond those.
        for z in [-12.0, -500.0] {
            let (offset, order) = (v.min_offset_m(z), 3.0 * v.order.tvu_m(-z) / Z95);
            for probable in [0.5 * offset, 0.5 * (offset + order), 2.0 * order] {
                let kept = v.largest_kept_m(z, probable, 0.0);
                for r in [kept * 0.999, -kept * 0.999] {
                    assert!(
                        !v.rejects(z, r, r.abs() > probable, 0.0),
                        "{z} {probable} {r}"
                    );
                }
                let r = kept * 1.001;
                assert!(v.rejects(z, r, r > probable, 0.0), "{z} {probable} {r}");
            }
        }
    }

    #[test]
    fn tvu_follows_s44() {
        // Order 1a at 10 m: sqrt(0.25 + 0.0169) = 0.5166 m; at 100 m: sqrt(0.25 + 1.69).
        assert!((IhoOrder::Order1a.tvu_m(10.0) - 0.516_624).abs() < 1e-5);
        assert!((IhoOrder::Order1a.tvu_m(100.0) - 1.392_839).abs() < 1e-5);
        assert_eq!(IhoOrder::Special.tvu_m(-5.0), 0.25);
        assert!((IhoOrder::Order2.tvu_m(1000.0) - 23.021_729).abs() < 1e-5);
        for o in IhoOrder::ALL {
            assert_eq!(IhoOrder::from_name(o.name()), Some(o));
        }
    }

    #[test]
    fn only_meaningful_offsets_are_rejected() {
        let v = VerdictParams::default();
        // At 10 m depth the least offset is a quarter of 0.5166 m.
        assert!(!v.meaningful(-10.0, 0.12));
        assert!(v.meaningful(-10.0, -0.14));
        // In 3,500 m, 2 % of the depth (70 m) is a blunder, 5 m is not.
        assert!(v.meaningful(-3500.0, 70.0));
        assert!(!v.meaningful(-3500.0, 5.0));
    }

    #[test]
    fn a_sounding_beyond_the_orders_sigmas_is_rejected_whatever_the_fit() {
        let v = VerdictParams::default();
        // At 3,500 m, order 1a: TVU 45.5 m, so three of the order's sigmas are 69.6 m.
        let tvu = IhoOrder::Order1a.tvu_m(3500.0);
        assert!((tvu - 45.502_747).abs() < 1e-5);
        assert!(v.rejects(-3500.0, 70.0, false, 0.0));
        assert!(!v.rejects(-3500.0, 69.0, false, 0.0));
        assert!(v.rejects(-3500.0, -20.0, true, 0.0));
        // A surface of sigma 23.2 m (as uncertain as the sounding) widens it by sqrt(2): 98.5 m.
        assert!(!v.rejects(-3500.0, 98.0, false, 23.215_688_f64.powi(2)));
        assert!(v.rejects(-3500.0, 99.0, false, 23.215_688_f64.powi(2)));
        // Improbable but inside a quarter of the TVU: kept.
        assert!(!v.rejects(-3500.0, 11.0, true, 0.0));
    }

    #[test]
    fn deviations_and_cells_are_measured_against_the_tvu() {
        let v = VerdictParams::default();
        // At 10 m, order 1a: TVU 0.5166 m; a 95 % uncertainty of 0.5 m meets it, 0.55 m not.
        assert!((v.deviation_tvu(-10.0, -0.258_312) + 0.5).abs() < 1e-5);
        assert!(v.meets_order(-10.0, 0.5 / 1.96));
        assert!(!v.meets_order(-10.0, 0.55 / 1.96));
        assert!(!v.meets_order(-10.0, f64::NAN));
    }
}
