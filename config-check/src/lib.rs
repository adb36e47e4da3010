//! Range checks for configuration files, shared by the ECU configuration, the rig calibration
//! and the plant scenarios. Every error names the file (origin), the dotted key, the value and
//! what is allowed:
//!
//! ```
//! use config_check::{Checker, Range};
//! let c = Checker::new("ecu/config/car.toml").section("controller");
//! let e = c.f64("k1", -3.0, Range::open_closed(0.0, 1e6)).unwrap_err();
//! assert_eq!(e.to_string(), "ecu/config/car.toml: controller.k1 = -3: must be in 0 < x <= 1e6");
//! ```
#![deny(missing_docs)]

use std::fmt;
use thiserror::Error;

/// A value that is not allowed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{origin}: {key} = {value}: must be {allowed}")]
pub struct Invalid {
    /// Where the value came from (a file name, or a preset's file).
    pub origin: String,
    /// Dotted key, e.g. `controller.k1`.
    pub key: String,
    /// The offending value.
    pub value: String,
    /// What is allowed, in words (`in 0 < x <= 1e6`, or a rule).
    pub allowed: String,
}

/// A number a [`Range`] can bound.
pub trait Number: Copy + PartialOrd {
    /// Whether the value is a number at all (NaN and infinities are never allowed).
    fn is_finite(self) -> bool;
    /// Writes the value compactly (`1e6`, not `1000000`).
    fn write(self, f: &mut fmt::Formatter<'_>) -> fmt::Result;
}

impl Number for f64 {
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    fn write(self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.abs();
        if a.is_finite() && a != 0.0 && !(1e-3..1e5).contains(&a) {
            write!(f, "{self:e}")
        } else {
            write!(f, "{self}")
        }
    }
}

macro_rules! integer {
    ($($t:ty),*) => {$(
        impl Number for $t {
            fn is_finite(self) -> bool {
                true
            }
            fn write(self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{self}")
            }
        }
    )*};
}
integer!(u8, u16, u32, u64, i32, i64);

/// One end of a [`Range`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum End<T> {
    Open(T),
    Closed(T),
    None,
}

/// An allowed interval; it displays as `lo <= x <= hi`, `lo < x <= hi`, `x >= lo`, ...
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range<T> {
    lo: End<T>,
    hi: End<T>,
}

impl<T: Number> Range<T> {
    /// `lo <= x <= hi`.
    pub const fn closed(lo: T, hi: T) -> Self {
        Self {
            lo: End::Closed(lo),
            hi: End::Closed(hi),
        }
    }
    /// `lo < x <= hi`.
    pub const fn open_closed(lo: T, hi: T) -> Self {
        Self {
            lo: End::Open(lo),
            hi: End::Closed(hi),
        }
    }
    /// `lo < x < hi`.
    pub const fn open(lo: T, hi: T) -> Self {
        Self {
            lo: End::Open(lo),
            hi: End::Open(hi),
        }
    }
    /// `x >= lo`.
    pub const fn at_least(lo: T) -> Self {
        Self {
            lo: End::Closed(lo),
            hi: End::None,
        }
    }
    /// `x > lo`.
    pub const fn above(lo: T) -> Self {
        Self {
            lo: End::Open(lo),
            hi: End::None,
        }
    }
    /// `x < hi`.
    pub const fn below(hi: T) -> Self {
        Self {
            lo: End::None,
            hi: End::Open(hi),
        }
    }

    /// Whether `v` is finite and inside.
    pub fn contains(&self, v: T) -> bool {
        let lo = match self.lo {
            End::Open(l) => v > l,
            End::Closed(l) => v >= l,
            End::None => true,
        };
        let hi = match self.hi {
            End::Open(h) => v < h,
            End::Closed(h) => v <= h,
            End::None => true,
        };
        v.is_finite() && lo && hi
    }
}

impl<T: Number> fmt::Display for Range<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (op_lo, lo) = match self.lo {
            End::Open(l) => (" < ", Some(l)),
            End::Closed(l) => (" <= ", Some(l)),
            End::None => ("", None),
        };
        let (op_hi, hi) = match self.hi {
            End::Open(h) => (" < ", Some(h)),
            End::Closed(h) => (" <= ", Some(h)),
            End::None => ("", None),
        };
        match (lo, hi) {
            (Some(l), Some(h)) => {
                l.write(f)?;
                write!(f, "{op_lo}x{op_hi}")?;
                h.write(f)
            }
            (Some(l), None) => {
                f.write_str(if op_lo == " < " { "x > " } else { "x >= " })?;
                l.write(f)
            }
            (None, Some(h)) => {
                write!(f, "x{op_hi}")?;
                h.write(f)
            }
            (None, None) => f.write_str("any number"),
        }
    }
}

struct Shown<T>(T);

impl<T: Number> fmt::Display for Shown<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.write(f)
    }
}

/// Checks values of one origin, optionally under a key prefix (a TOML table).
#[derive(Debug, Clone)]
pub struct Checker<'a> {
    origin: &'a str,
    prefix: String,
}

impl<'a> Checker<'a> {
    /// Checks for values read from `origin`.
    pub fn new(origin: &'a str) -> Self {
        Self {
            origin,
            prefix: String::new(),
        }
    }

    /// A checker for the keys of table `name` (nested under this one's).
    pub fn section(&self, name: &str) -> Checker<'a> {
        Checker {
            origin: self.origin,
            prefix: self.key(name),
        }
    }

    /// The dotted key of `name` under this checker's table.
    pub fn key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// An error for `name` = `value` with a rule in words (`allowed` follows "must be").
    pub fn invalid(
        &self,
        name: &str,
        value: impl fmt::Display,
        allowed: impl fmt::Display,
    ) -> Invalid {
        Invalid {
            origin: self.origin.to_string(),
            key: self.key(name),
            value: value.to_string(),
            allowed: allowed.to_string(),
        }
    }

    /// `name` = `v` must lie in `range` (and be finite).
    pub fn check<T: Number>(&self, name: &str, v: T, range: Range<T>) -> Result<(), Invalid> {
        if range.contains(v) {
            Ok(())
        } else {
            Err(self.invalid(name, Shown(v), format_args!("in {range}")))
        }
    }

    /// [`Self::check`] for a real number.
    pub fn f64(&self, name: &str, v: f64, range: Range<f64>) -> Result<(), Invalid> {
        self.check(name, v, range)
    }

    /// [`Self::check`] for an integer (any unsigned width, widened).
    pub fn int(&self, name: &str, v: impl Into<u64>, range: Range<u64>) -> Result<(), Invalid> {
        self.check(name, v.into(), range)
    }

    /// An optional value is either absent or in `range`.
    pub fn optional(&self, name: &str, v: Option<f64>, range: Range<f64>) -> Result<(), Invalid> {
        v.map_or(Ok(()), |v| self.f64(name, v, range))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_names_origin_key_value_and_range() {
        let c = Checker::new("ecu/config/car.toml").section("controller");
        let e = c.f64("k1", -3.0, Range::open_closed(0.0, 1e6)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "ecu/config/car.toml: controller.k1 = -3: must be in 0 < x <= 1e6"
        );
        assert_eq!(e.key, "controller.k1");
    }

    #[test]
    fn non_finite_values_are_outside_every_range() {
        let c = Checker::new("t");
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(c.f64("a", v, Range::at_least(f64::MIN)).is_err());
        }
        let e = c.f64("a", f64::NAN, Range::above(0.0)).unwrap_err();
        assert_eq!(e.to_string(), "t: a = NaN: must be in x > 0");
    }

    #[test]
    fn ends_are_inclusive_or_exclusive_as_named() {
        assert!(Range::closed(1.0, 2.0).contains(1.0) && Range::closed(1.0, 2.0).contains(2.0));
        assert!(!Range::open_closed(1.0, 2.0).contains(1.0));
        assert!(!Range::open(1.0, 2.0).contains(2.0));
        assert!(Range::at_least(0u64).contains(0) && !Range::above(0u64).contains(0));
        assert!(!Range::below(0.0).contains(0.0) && Range::below(0.0).contains(-1e300));
    }

    #[test]
    fn ranges_display_compactly() {
        assert_eq!(Range::closed(0.001, 1e7).to_string(), "0.001 <= x <= 1e7");
        assert_eq!(Range::closed(1e-6, 1e5).to_string(), "1e-6 <= x <= 1e5");
        assert_eq!(Range::open(0.0, 1.0).to_string(), "0 < x < 1");
        assert_eq!(Range::at_least(1u64).to_string(), "x >= 1");
        assert_eq!(Range::above(0.0).to_string(), "x > 0");
        assert_eq!(Range::below(0.0).to_string(), "x < 0");
        assert_eq!(Range::closed(1u64, 10_000).to_string(), "1 <= x <= 10000");
    }

    #[test]
    fn sections_nest_and_integers_widen() {
        let c = Checker::new("x.toml")
            .section("road_servo")
            .section("motor");
        let e = c.int("n", 0u32, Range::closed(1, 5)).unwrap_err();
        assert_eq!(e.key, "road_servo.motor.n");
        assert_eq!(e.value, "0");
        assert!(c.optional("lag_s", None, Range::above(0.0)).is_ok());
    }
}
