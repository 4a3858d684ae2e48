//! Cell classes and per-sounding verdicts, with the conventions users already know.
//!
//! A verdict is a flag, never a deletion.
//! Each maps to an MB-System flag byte (the "flag" bit plus the "filter" reason bit, as in
//! `mb_status.h`) and to a LAS classification: 40 bathymetric point, 7 low noise, 18 high noise, 43 submerged object.

/// What the cleaner did with one grid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum CellClass {
    /// Observed, and its sounding agreed with the fitted seafloor.
    Kept = 0,
    /// Not observed: the value is the model's completion (a filled hole).
    Completed = 1,
    /// Observed, but the chosen sounding was an outlier or a feature's: the value is the
    /// model's replacement (under a feature, the seafloor filled under it).
    Replaced = 2,
    /// Outside the block's data entirely (never produced by a successful fit).
    Empty = 3,
}

impl CellClass {
    /// All classes, in code order.
    pub const ALL: [CellClass; 4] = [Self::Kept, Self::Completed, Self::Replaced, Self::Empty];

    /// The class for a wire code; unknown codes read as `Empty`.
    pub fn from_code(code: u8) -> Self {
        match code {
            0 => Self::Kept,
            1 => Self::Completed,
            2 => Self::Replaced,
            _ => Self::Empty,
        }
    }

    /// The lowercase name used in CSV and JSON output.
    pub fn name(self) -> &'static str {
        match self {
            Self::Kept => "kept",
            Self::Completed => "completed",
            Self::Replaced => "replaced",
            Self::Empty => "empty",
        }
    }
}

/// The verdict on one sounding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Flag {
    /// A seafloor sounding.
    Accepted = 0,
    /// Rejected: noise above the seafloor (water column, fish, particles).
    NoiseAbove = 1,
    /// Rejected: noise below the seafloor (multipath).
    NoiseBelow = 2,
    /// Rejected: a gross outlier, its horizontal position disagrees with the swath geometry.
    Outlier = 3,
    /// Rejected before cleaning: non-finite or physically absurd values.
    Invalid = 4,
    /// Not the seafloor: a return from a compact object standing on it (a rock, a wreck,
    /// debris), a feature candidate to report. The seafloor surface is filled under it.
    Feature = 5,
}

/// MB-System's "flagged" bit: the beam is flagged as bad and should be ignored
/// (`MB_FLAG_FLAG` in MB-System's `mb_status.h`).
pub const MB_FLAG_FLAG: u8 = 0x01;
/// MB-System's "filter" reason bit: flagged by an automatic filter (`MB_FLAG_FILTER`, 0x08;
/// 0x04 is manual editing, 0x10 the second filter `MB_FLAG_FILTER2`).
pub const MB_FLAG_FILTER: u8 = 0x08;
/// MB-System's "null" value: the flag bit alone, no detection made (`MB_FLAG_NULL`, which
/// `mb_status.h` defines as 0x01 and tests with `F == MB_FLAG_NULL`).
pub const MB_FLAG_NULL: u8 = 0x01;

impl Flag {
    /// All flags, in code order.
    pub const ALL: [Flag; 6] = [
        Self::Accepted,
        Self::NoiseAbove,
        Self::NoiseBelow,
        Self::Outlier,
        Self::Invalid,
        Self::Feature,
    ];

    /// The flag for a wire code; unknown codes read as `Invalid`.
    pub fn from_code(code: u8) -> Self {
        match code {
            0 => Self::Accepted,
            1 => Self::NoiseAbove,
            2 => Self::NoiseBelow,
            3 => Self::Outlier,
            5 => Self::Feature,
            _ => Self::Invalid,
        }
    }

    /// The lowercase name used in CSV and JSON output.
    pub fn name(self) -> &'static str {
        match self {
            Self::Accepted => "accepted",
            Self::NoiseAbove => "noise_above",
            Self::NoiseBelow => "noise_below",
            Self::Outlier => "outlier",
            Self::Invalid => "invalid",
            Self::Feature => "feature",
        }
    }

    /// The noise flag of a rejected sounding `residual_m` metres off the surface: above it
    /// (water column, fish) when positive, else below it (multipath).
    pub fn noise_by_side(residual_m: f64) -> Self {
        if residual_m > 0.0 {
            Self::NoiseAbove
        } else {
            Self::NoiseBelow
        }
    }

    /// Whether the sounding is rejected from the seafloor surface (anything but `Accepted`;
    /// a `Feature` is a true return, but not from the seafloor).
    pub fn is_rejected(self) -> bool {
        self != Self::Accepted
    }

    /// Whether a file writer should withhold the sounding (set LAS's withheld bit): every
    /// rejected one but a feature's, a possible hazard that is never hidden.
    pub fn is_withheld(self) -> bool {
        self.is_rejected() && self != Self::Feature
    }

    /// The ASPRS LAS 1.4 classification of a sounding with this verdict (point formats 6-10):
    /// 40 bathymetric point, 18 high noise (noise above the seafloor, and an outlier above
    /// it: `residual_m` >= 0), 7 low noise (noise below, an outlier below, an invalid
    /// sounding), 43 submerged object (a feature's sounding). `swathclean clean` writes these classes (with 2, ground, for accepted
    /// points and 1, unclassified, for a feature's in formats 0-5, where 40 and 43 do not fit).
    pub fn las_class(self, residual_m: f64) -> u8 {
        match self {
            Self::Accepted => 40,
            Self::NoiseAbove => 18,
            Self::NoiseBelow | Self::Invalid => 7,
            Self::Outlier if residual_m < 0.0 => 7,
            Self::Outlier => 18,
            Self::Feature => 43,
        }
    }

    /// An MB-System style beam flag byte: 0 for a good beam, else the flag and filter bits. A
    /// feature's sounding is a good beam: a true return, which a shoal-biased product must
    /// keep (never deleting a possible hazard).
    pub fn mb_flag(self) -> u8 {
        match self {
            Self::Accepted | Self::Feature => 0,
            Self::Invalid => MB_FLAG_NULL,
            Self::NoiseAbove | Self::NoiseBelow | Self::Outlier => MB_FLAG_FLAG | MB_FLAG_FILTER,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for f in Flag::ALL {
            assert_eq!(Flag::from_code(f as u8), f);
        }
        for c in CellClass::ALL {
            assert_eq!(CellClass::from_code(c as u8), c);
        }
    }

    #[test]
    fn las_classes_are_the_known_ones() {
        assert_eq!(Flag::Accepted.las_class(0.0), 40);
        assert_eq!(Flag::NoiseAbove.las_class(3.0), 18);
        assert_eq!(Flag::NoiseBelow.las_class(-3.0), 7);
        assert_eq!(Flag::Outlier.las_class(12.0), 18);
        assert_eq!(Flag::Outlier.las_class(-12.0), 7);
        assert_eq!(Flag::Invalid.las_class(f64::NAN), 7);
        assert_eq!(Flag::Feature.las_class(1.0), 43);
        assert_eq!(Flag::Accepted.mb_flag(), 0);
        assert_eq!(Flag::Feature.mb_flag(), 0);
        assert!(Flag::Feature.is_rejected() && !Flag::Feature.is_withheld());
        assert!(Flag::Outlier.is_withheld() && !Flag::Accepted.is_withheld());
        assert_ne!(Flag::NoiseBelow.mb_flag(), 0);
    }

    /// The bytes MB-System's `mb_status.h` gives: `MB_FLAG_FLAG` 0x01, `MB_FLAG_NULL` 0x01,
    /// `MB_FLAG_MANUAL` 0x04, `MB_FLAG_FILTER` 0x08, `MB_FLAG_FILTER2` 0x10, and
    /// `mb_beam_set_flag_filter(F)` = `F | 0x09`; `mb_beam_ok(F)` is `!(F & MB_FLAG_FLAG)`.
    #[test]
    fn mb_flags_are_mb_status_h_values() {
        assert_eq!(
            (MB_FLAG_FLAG, MB_FLAG_NULL, MB_FLAG_FILTER),
            (0x01, 0x01, 0x08)
        );
        for f in [Flag::NoiseAbove, Flag::NoiseBelow, Flag::Outlier] {
            assert_eq!(f.mb_flag(), 0x09, "{f:?}: an automatic filter's reject");
        }
        assert_eq!(Flag::Invalid.mb_flag(), 0x01);
        // Every rejected, non-feature verdict is a beam MB-System ignores.
        for f in Flag::ALL {
            let ignored = f.mb_flag() & MB_FLAG_FLAG != 0;
            assert_eq!(ignored, f.is_withheld(), "{f:?}");
        }
    }
}
