//! Test support: finds the shared real-data folder, loads the reference
//! CSVs, compares pings with them, mutates files for the robustness tests
//! and counts heap use, so the reader tests can stay short.

use std::path::{Path, PathBuf};

use super::raw::RawPing;
use swathclean_core::ping::Ping;

/// The folder `shared/realdata/<name>`, searched from the crate upwards: as
/// `<ancestor>/shared/realdata` or `<ancestor>/../shared/realdata`, so a
/// checkout's `service/formats` finds the `shared/realdata` beside the
/// checkout. Panics if absent: the real files are part of the tests, and a test that skips
/// without them would pass having checked nothing.
pub(crate) fn realdata(name: &str) -> Option<PathBuf> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let found = manifest.ancestors().find_map(|a| {
        [a.join("shared/realdata"), a.join("../shared/realdata")]
            .into_iter()
            .map(|root| root.join(name))
            .find(|dir| dir.is_dir())
    });
    assert!(
        found.is_some(),
        "shared/realdata/{name} not found above {}",
        manifest.display()
    );
    found
}

/// The one file in `dir` ending in `.ext`.
pub(crate) fn file_with_ext(dir: &Path, ext: &str) -> PathBuf {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("data folder readable")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    found.sort();
    found
        .into_iter()
        .next()
        .expect("a file with that extension")
}

/// One CSV row: the leading columns, then every column by name.
#[derive(Debug)]
pub(crate) struct Row {
    pub(crate) ping: usize,
    pub(crate) beam: usize,
    pub(crate) x: f64,
    pub(crate) y: f64,
    pub(crate) z: f64,
    values: Vec<f64>,
    names: std::rc::Rc<Vec<String>>,
}

impl Row {
    /// A column by name.
    pub(crate) fn value(&self, name: &str) -> f64 {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .expect("column exists");
        self.values[i]
    }

    /// An integer flag column.
    pub(crate) fn flag(&self, name: &str) -> u16 {
        self.value(name) as u16
    }
}

/// A reference CSV (`ping,beam,x,y,z,...`).
pub(crate) struct Csv {
    pub(crate) rows: Vec<Row>,
}

impl Csv {
    pub(crate) fn load(path: &Path) -> Csv {
        let text = std::fs::read_to_string(path).expect("csv readable");
        let mut lines = text.lines();
        let names: Vec<String> = lines
            .next()
            .expect("header")
            .split(',')
            .map(str::to_owned)
            .collect();
        assert_eq!(names[..5], ["ping", "beam", "x", "y", "z"]);
        let names = std::rc::Rc::new(names);
        let rows = lines
            .map(|l| {
                let values: Vec<f64> = l
                    .split(',')
                    .map(|v| v.parse().expect("numeric csv"))
                    .collect();
                Row {
                    ping: values[0] as usize,
                    beam: values[1] as usize,
                    x: values[2],
                    y: values[3],
                    z: values[4],
                    values,
                    names: names.clone(),
                }
            })
            .collect();
        Csv { rows }
    }
}

/// Difference between a beam and its CSV row.
#[derive(Debug)]
pub(crate) struct Residual {
    #[expect(dead_code, reason = "read through Debug in assertion messages")]
    pub(crate) ping: usize,
    #[expect(dead_code, reason = "read through Debug in assertion messages")]
    pub(crate) beam: usize,
    pub(crate) dx: f64,
    pub(crate) dy: f64,
    pub(crate) dz: f64,
    /// Horizontal distance of the beam from the ping's reference point, m.
    pub(crate) offset: f64,
}

/// Georeferences every beam around the first ping's position (as the CSVs
/// do) and subtracts the CSV; rows must come in the same ping/beam order.
pub(crate) fn residuals(pings: &[RawPing], csv: &Csv) -> Vec<Residual> {
    let (lat0, lon0) = (pings[0].lat_deg, pings[0].lon_deg);
    let beams = pings
        .iter()
        .enumerate()
        .flat_map(|(i, p)| p.beams.iter().map(move |b| (i, p, b)));
    let out: Vec<Residual> = beams
        .zip(&csv.rows)
        .map(|((i, p, b), r)| {
            assert_eq!((r.ping, r.beam), (i, b.beam as usize));
            let (x, y) = super::raw::georef(p, b, lat0, lon0);
            Residual {
                ping: i,
                beam: r.beam,
                dx: x - r.x,
                dy: y - r.y,
                dz: f64::from(b.depth_m) - r.z,
                offset: f64::from(b.along_m).hypot(f64::from(b.across_m)),
            }
        })
        .collect();
    assert_eq!(out.len(), csv.rows.len(), "one row per sounding");
    out
}

/// Offsets of the `.all` datagrams of a type (0 = every type).
pub(crate) fn all_offsets(bytes: &[u8], kind: u8) -> Vec<usize> {
    let mut out = Vec::new();
    let mut o = 0;
    while o + 6 <= bytes.len() {
        if kind == 0 || bytes[o + 5] == kind {
            out.push(o);
        }
        o += 4 + super::kongsberg::u32_at(bytes, o).expect("length") as usize;
    }
    out
}

/// Offsets of the `.kmall` datagrams of a type.
pub(crate) fn kmall_offsets(bytes: &[u8], kind: &[u8; 4]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut o = 0;
    while o + 8 <= bytes.len() {
        if &bytes[o + 4..o + 8] == kind {
            out.push(o);
        }
        o += super::kongsberg::u32_at(bytes, o).expect("length") as usize;
    }
    out
}

/// A small deterministic generator (xorshift64*).
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Rng {
        Rng(seed | 1)
    }
    pub(crate) fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub(crate) fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Shuffles in place (Fisher-Yates).
pub(crate) fn shuffle<T>(v: &mut [T], seed: u64) {
    let mut rng = Rng::new(seed);
    for i in (1..v.len()).rev() {
        v.swap(i, rng.below(i + 1));
    }
}

/// Applies `edits` random damages: flipped bytes, zeroed runs, a lying
/// length field at one of `offsets` (datagram starts), or truncation.
pub(crate) fn mutate(bytes: &mut Vec<u8>, seed: u64, edits: usize, offsets: &[usize]) {
    let mut rng = Rng::new(seed);
    for _ in 0..edits {
        if bytes.is_empty() {
            return;
        }
        match rng.below(10) {
            0..=4 => {
                let i = rng.below(bytes.len());
                bytes[i] ^= 1 << rng.below(8);
            }
            5 => {
                let i = rng.below(bytes.len());
                let n = rng.below(64).min(bytes.len() - i);
                bytes[i..i + n].fill(0);
            }
            6..=8 if !offsets.is_empty() => {
                let o = offsets[rng.below(offsets.len())];
                if o + 4 <= bytes.len() {
                    let old = super::kongsberg::u32_at(bytes, o).unwrap_or(0);
                    let lie = match rng.below(4) {
                        0 => rng.next() as u32,
                        1 => u32::MAX,
                        2 => old.wrapping_add(rng.below(64) as u32).wrapping_sub(32),
                        _ => old / 2,
                    };
                    bytes[o..o + 4].copy_from_slice(&lie.to_le_bytes());
                }
            }
            _ => {
                let at = rng.below(bytes.len());
                bytes.truncate(at);
            }
        }
    }
}

/// Runs a reader to the end, keeping its pings and errors.
pub(crate) fn collect<I, E>(reader: &mut I) -> (Vec<RawPing>, Vec<E>)
where
    I: Iterator<Item = Result<RawPing, E>>,
{
    let mut pings = Vec::new();
    let mut errors = Vec::new();
    for item in reader {
        match item {
            Ok(p) => pings.push(p),
            Err(e) => errors.push(e),
        }
    }
    (pings, errors)
}

/// Runs a reader to the end, counting pings and errors without keeping them.
pub(crate) fn drain<I, E>(reader: &mut I) -> (usize, usize)
where
    I: Iterator<Item = Result<RawPing, E>>,
{
    reader.fold(
        (0, 0),
        |(p, e), item| if item.is_ok() { (p + 1, e) } else { (p, e + 1) },
    )
}

/// Heap accounting for the allocation-bound tests: a global allocator that
/// tracks, per thread, the bytes live and their peak. The project's one
/// unsafe module, compiled for this crate's tests only.
///
/// Invariants that make it sound:
/// * every `alloc` and `dealloc` is forwarded unchanged, with the caller's
///   pointer and layout, to the system allocator, so the allocation contract
///   is `System`'s own (`realloc` and `alloc_zeroed` are the trait's defaults,
///   built on these two);
/// * the bookkeeping allocates nothing: it touches only `const`-initialised
///   thread-local `Cell`s, through `try_with`, which fails quietly instead of
///   panicking while a thread is being torn down;
/// * the counts are per thread and only ever read by the thread that made
///   them, so no test's figures include another test's allocations.
#[allow(unsafe_code)]
pub(crate) mod alloc {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        static LIVE: Cell<usize> = const { Cell::new(0) };
        static PEAK: Cell<usize> = const { Cell::new(0) };
    }

    struct Counting;

    // SAFETY: every call is forwarded unchanged to the system allocator; the
    // bookkeeping only touches const-initialised thread-locals (no
    // allocation, and `try_with` tolerates thread teardown).
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            // SAFETY: same layout contract as the caller's.
            let ptr = unsafe { System.alloc(layout) };
            // A refused allocation holds nothing and is never freed: only what was granted
            // is counted (a test asking for more than any memory must not overflow the count).
            if !ptr.is_null() {
                let _ = LIVE.try_with(|l| {
                    let now = l.get().saturating_add(layout.size());
                    l.set(now);
                    let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
                });
            }
            ptr
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            let _ = LIVE.try_with(|l| l.set(l.get().saturating_sub(layout.size())));
            // SAFETY: `ptr` came from `System.alloc` with this layout.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Starts a measurement: the peak is reset to the bytes live now, which
    /// are returned.
    pub(crate) fn reset() -> usize {
        let live = LIVE.with(Cell::get);
        PEAK.with(|p| p.set(live));
        live
    }

    /// Highest bytes live on this thread since the last [`reset`].
    pub(crate) fn peak() -> usize {
        PEAK.with(Cell::get)
    }
}

/// Asserts that each `(k, f)` of `at` puts ping `k` of `pings` at the fraction `f` of the way
/// from the local frame's origin to `(bx, by)`, metres, to within 1 µm: the interpolated (or
/// held) positions of the position tests.
pub(crate) fn assert_origins_at(pings: &[Ping], (bx, by): (f64, f64), at: &[(usize, f64)]) {
    for &(k, f) in at {
        let h = &pings[k].header;
        assert!(
            (h.origin_x_m - f * bx).abs() < 1e-6 && (h.origin_y_m - f * by).abs() < 1e-6,
            "ping {k}: {} {} against {} {}",
            h.origin_x_m,
            h.origin_y_m,
            f * bx,
            f * by
        );
    }
}
