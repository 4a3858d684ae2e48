//! Faults injected on purpose into the `#MRZ` partitions `kmall-replay` sends: dropped,
//! truncated, duplicated and reordered ones, every Nth or at random with a seed, each counted
//! so that a test can compare the driver's counts with what was done.
//!
//! Only `#MRZ` partitions are touched; every other datagram passes as it is. In the order of
//! the file, each partition is first dropped, or else truncated, or else sent, and a sent one
//! may be duplicated (its copy right behind it); then, in the order of what is sent, a
//! partition picked for reordering is held back and sent after the next one. So:
//! - a ping with a dropped or truncated partition never completes (`pings_incomplete`);
//! - a truncated partition is malformed on arrival (`truncated`);
//! - each copy is a duplicate (`duplicated`);
//! - each swap of two different partitions makes exactly one of them arrive after a partition
//!   that follows it in the file (`reordered`), since the file's partitions are in time order
//!   and swaps never overlap.

use std::collections::HashSet;

/// When one kind of fault strikes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Every {
    /// Never.
    #[default]
    Never,
    /// The Nth, 2Nth, ... partition (counted from 1 in the order the fault sees them).
    Nth(u64),
    /// Each partition with this probability, drawn from the plan's seed.
    Fraction(f64),
}

impl std::str::FromStr for Every {
    type Err = String;

    /// `N` (an integer, 0 for never) or `F` (a fraction between 0 and 1, with a decimal point).
    fn from_str(s: &str) -> Result<Self, String> {
        if let Ok(n) = s.parse::<u64>() {
            return Ok(if n == 0 { Self::Never } else { Self::Nth(n) });
        }
        match s.parse::<f64>() {
            Ok(f) if (0.0..1.0).contains(&f) => Ok(Self::Fraction(f)),
            _ => Err(format!(
                "{s:?} is neither a whole number N (every Nth) nor a fraction in [0, 1)"
            )),
        }
    }
}

/// What to do to the partitions.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultPlan {
    /// Partitions not sent.
    pub drop: Every,
    /// Partitions sent cut to half their length.
    pub truncate: Every,
    /// Partitions sent twice.
    pub duplicate: Every,
    /// Partitions held back and sent after the next one.
    pub reorder: Every,
    /// Seed of the draws of `Every::Fraction`.
    pub seed: u64,
}

/// What the injector did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultCounts {
    /// `#MRZ` partitions offered.
    pub partitions: u64,
    /// Partitions not sent.
    pub dropped: u64,
    /// Partitions sent truncated.
    pub truncated: u64,
    /// Extra copies sent.
    pub duplicated: u64,
    /// Swaps of two different partitions.
    pub reordered: u64,
    /// Pings with at least one partition dropped or truncated.
    pub pings_incomplete: u64,
}

/// A small seeded generator (SplitMix64): the draws need to be repeatable, not good.
#[derive(Debug, Clone)]
struct SplitMix(u64);

impl SplitMix {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One kind of fault's counter and draws.
#[derive(Debug, Clone)]
struct Trigger {
    every: Every,
    seen: u64,
    rng: SplitMix,
}

impl Trigger {
    fn new(every: Every, seed: u64, salt: u64) -> Self {
        Self {
            every,
            seen: 0,
            rng: SplitMix(seed ^ salt.wrapping_mul(0xA24B_AED4_963E_E407)),
        }
    }

    fn fires(&mut self) -> bool {
        self.seen += 1;
        match self.every {
            Every::Never => false,
            Every::Nth(n) => self.seen.is_multiple_of(n),
            Every::Fraction(f) => self.rng.unit() < f,
        }
    }
}

/// Applies a `FaultPlan` to a stream of datagrams, one at a time.
#[derive(Debug, Clone)]
pub struct Injector {
    drop: Trigger,
    truncate: Trigger,
    duplicate: Trigger,
    reorder: Trigger,
    held: Option<Vec<u8>>,
    hit: HashSet<[u8; 12]>,
    counts: FaultCounts,
}

impl Injector {
    /// An injector following `plan`.
    pub fn new(plan: FaultPlan) -> Self {
        Self {
            drop: Trigger::new(plan.drop, plan.seed, 1),
            truncate: Trigger::new(plan.truncate, plan.seed, 2),
            duplicate: Trigger::new(plan.duplicate, plan.seed, 3),
            reorder: Trigger::new(plan.reorder, plan.seed, 4),
            held: None,
            hit: HashSet::new(),
            counts: FaultCounts::default(),
        }
    }

    /// What has been done so far.
    pub fn counts(&self) -> FaultCounts {
        self.counts
    }

    /// Takes the next datagram of the file (`mrz_partition`: whether it is an `#MRZ`
    /// partition, or a whole one) and appends what is to be sent now to `out`.
    pub fn push(&mut self, mut datagram: Vec<u8>, mrz_partition: bool, out: &mut Vec<Vec<u8>>) {
        if !mrz_partition {
            out.push(datagram);
            return;
        }
        self.counts.partitions += 1;
        if self.drop.fires() {
            self.counts.dropped += 1;
            self.spoil(&datagram);
            return;
        }
        if self.truncate.fires() {
            self.counts.truncated += 1;
            self.spoil(&datagram);
            datagram.truncate(datagram.len() / 2);
            out.push(datagram);
            return;
        }
        let copies = if self.duplicate.fires() {
            self.counts.duplicated += 1;
            2
        } else {
            1
        };
        for _ in 0..copies {
            let copy = datagram.clone();
            if let Some(held) = self.held.take() {
                if held != copy {
                    self.counts.reordered += 1;
                }
                out.push(copy);
                out.push(held);
            } else if self.reorder.fires() {
                self.held = Some(copy);
            } else {
                out.push(copy);
            }
        }
    }

    /// Appends a partition still held back to `out`, at the end of the file.
    pub fn finish(&mut self, out: &mut Vec<Vec<u8>>) {
        out.extend(self.held.take());
    }

    /// Notes the ping of a dropped or truncated partition as incomplete.
    fn spoil(&mut self, datagram: &[u8]) {
        // Version, system, sounder and header time: one ping's partitions share them.
        let mut key = [0u8; 12];
        if let Some(bytes) = datagram.get(8..20) {
            key.copy_from_slice(bytes);
        }
        if self.hit.insert(key) {
            self.counts.pings_incomplete += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake partition `part` of ping `ping` (only bytes 8..20 and the last byte matter here).
    fn partition(ping: u8, part: u8) -> Vec<u8> {
        let mut d = vec![0u8; 24];
        d[12] = ping;
        d[23] = part;
        d
    }

    /// Runs `plan` over `pings` pings of `parts` partitions with a non-MRZ datagram between
    /// pings; checks the counts and returns what was sent.
    #[track_caller]
    fn check(plan: FaultPlan, pings: u8, parts: u8, expected: FaultCounts) -> Vec<Vec<u8>> {
        let mut injector = Injector::new(plan);
        let mut out = Vec::new();
        for ping in 0..pings {
            for part in 1..=parts {
                injector.push(partition(ping, part), true, &mut out);
            }
            injector.push(b"#SPO".to_vec(), false, &mut out);
        }
        injector.finish(&mut out);
        assert_eq!(injector.counts(), expected);
        out
    }

    #[test]
    fn every_nth_fault_is_done_and_counted() {
        let none = check(
            FaultPlan::default(),
            3,
            4,
            FaultCounts {
                partitions: 12,
                ..FaultCounts::default()
            },
        );
        assert_eq!(none.len(), 15);
        // 12 partitions: 4, 8 and 12 dropped (pings 0, 1, 2 incomplete); of the 9 left, the
        // 3rd, 6th and 9th offered to `duplicate` are sent twice.
        let out = check(
            FaultPlan {
                drop: Every::Nth(4),
                duplicate: Every::Nth(3),
                ..FaultPlan::default()
            },
            3,
            4,
            FaultCounts {
                partitions: 12,
                dropped: 3,
                duplicated: 3,
                pings_incomplete: 3,
                ..FaultCounts::default()
            },
        );
        assert_eq!(out.len(), 9 + 3 + 3);
        // Every 4th sent partition held back behind the next (across a ping's end too); the
        // 12th truncated, so it is not offered for reordering.
        let out = check(
            FaultPlan {
                reorder: Every::Nth(4),
                truncate: Every::Nth(12),
                ..FaultPlan::default()
            },
            3,
            4,
            FaultCounts {
                partitions: 12,
                truncated: 1,
                reordered: 2,
                pings_incomplete: 1,
                ..FaultCounts::default()
            },
        );
        let order: Vec<(u8, u8)> = out
            .iter()
            .filter(|d| d.len() == 24)
            .map(|d| (d[12], d[23]))
            .collect();
        assert_eq!(
            order,
            [
                (0, 1),
                (0, 2),
                (0, 3),
                (1, 1),
                (0, 4),
                (1, 2),
                (1, 3),
                (1, 4),
                (2, 2),
                (2, 1),
                (2, 3)
            ]
        );
        assert!(
            out.iter().any(|d| d.len() == 12),
            "the truncated one is sent"
        );
    }

    #[test]
    fn fractions_are_repeatable_with_a_seed() {
        let plan = FaultPlan {
            drop: Every::Fraction(0.1),
            duplicate: Every::Fraction(0.2),
            reorder: Every::Fraction(0.2),
            seed: 7,
            ..FaultPlan::default()
        };
        let run = |plan: FaultPlan| {
            let mut injector = Injector::new(plan);
            let mut out = Vec::new();
            for ping in 0..50 {
                for part in 1..=4 {
                    injector.push(partition(ping, part), true, &mut out);
                }
            }
            injector.finish(&mut out);
            (injector.counts(), out)
        };
        let (a, out_a) = run(plan);
        let (b, out_b) = run(plan);
        assert_eq!((a, &out_a), (b, &out_b));
        assert!(
            a.dropped > 5 && a.duplicated > 10 && a.reordered > 10,
            "{a:?}"
        );
        assert_eq!(out_a.len() as u64, 200 - a.dropped + a.duplicated);
        let (c, _) = run(FaultPlan { seed: 8, ..plan });
        assert_ne!(a, c);
    }

    #[test]
    fn the_every_option_parses() {
        assert_eq!("0".parse(), Ok(Every::Never));
        assert_eq!("7".parse(), Ok(Every::Nth(7)));
        assert_eq!("0.25".parse(), Ok(Every::Fraction(0.25)));
        assert!("1.5".parse::<Every>().is_err());
        assert!("often".parse::<Every>().is_err());
    }
}
