//! The typed config of `swathclean serve` (and the iceoryx2 settings every swathclean process
//! shares), read from one explicit TOML file such as `deploy/config/service.toml`.
//!
//! Every struct refuses unknown keys, so a typo fails at startup with the key's name, and
//! `ServiceConfig::validate` refuses out-of-range values. `Default` holds the documented
//! defaults; each field's doc comment states its unit.
//! The iceoryx2 config is loaded from an explicit path or built from defaults, never searched for
//! in the working directory (DESIGN.md section 8).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod kongsberg;

/// Why a config could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("reading {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML or has an unknown key or a wrong type (the message names it).
    // The TOML error (its `source`) already names the key and shows the line: `{e:#}` prints it
    // after this, so it is not repeated here.
    #[error("parsing {path}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML error, naming the key.
        #[source]
        source: toml::de::Error,
    },
    /// A value is outside its allowed range.
    #[error("{key} = {value} is out of range: {expected}")]
    OutOfRange {
        /// The dotted key.
        key: &'static str,
        /// The value found.
        value: String,
        /// What is allowed.
        expected: &'static str,
    },
    /// The worst-case memory of the configured blocks is above the budget.
    #[error(
        "the worst-case memory of swath.block-pings, workers.count, workers.queue-depth and the stream (stream.enabled, stream.queue-depth) is {worst_mib} MiB, above workers.memory-budget-mib = {budget_mib}: make the blocks smaller, the queues shorter, fewer workers or the stream off"
    )]
    OverBudget {
        /// `ServiceConfig::worst_case_memory_bytes`, mebibytes.
        worst_mib: u64,
        /// `workers.memory-budget-mib`, mebibytes.
        budget_mib: u64,
    },
    /// The iceoryx2 prefix is not a valid file name part.
    #[error("ipc.prefix {prefix:?} is not a valid file name (use letters, digits, '_' and '-')")]
    BadPrefix {
        /// The prefix found.
        prefix: String,
    },
    /// The iceoryx2 config file could not be loaded.
    #[error("loading the iceoryx2 config {path}: {reason:?}")]
    Iceoryx2 {
        /// The file.
        path: PathBuf,
        /// iceoryx2's error.
        reason: iceoryx2::config::ConfigCreationError,
    },
}

/// The whole `service.toml`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ServiceConfig {
    /// iceoryx2 settings shared with the other processes.
    pub ipc: IpcConfig,
    /// How pings are cut into blocks.
    pub swath: SwathConfig,
    /// The worker pool that cleans blocks.
    pub workers: WorkerConfig,
    /// Timers of the event loop.
    pub timing: TimingConfig,
    /// `[state]`: what a restarted service needs to know of the one before it.
    pub state: StateConfig,
    /// `[verdicts]`: the survey's IHO S-44 order and how the verdicts use it.
    pub verdicts: VerdictsConfig,
    /// `[stream]`: each ping cleaned on arrival and published on `sonar/pings-clean`.
    pub stream: StreamConfig,
}

/// The stream: each ping cleaned as it arrives from the last block's posterior, on a thread of
/// its own, and published on `sonar/pings-clean` (the navigation profile's output).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct StreamConfig {
    /// Whether pings are cleaned and published one by one as they arrive. Default true.
    pub enabled: bool,
    /// Pings waiting for the stream's thread, pings, 1 to 1024; a ping that finds the queue
    /// full is not streamed (its tile still carries it) and is counted
    /// (`stream_pings_dropped`). Default 64 (3.2 s of pings at 20 Hz: the bootstrap block is
    /// solved on the same thread).
    pub queue_depth: usize,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            queue_depth: 64,
        }
    }
}

/// The survey's IHO S-44 order (its TVU bounds the verdicts and the cells' uncertainty).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SurveyOrder {
    /// Exclusive order.
    #[serde(rename = "exclusive")]
    Exclusive,
    /// Special order.
    #[serde(rename = "special")]
    Special,
    /// Order 1a (the default).
    #[default]
    #[serde(rename = "1a")]
    Order1a,
    /// Order 1b.
    #[serde(rename = "1b")]
    Order1b,
    /// Order 2.
    #[serde(rename = "2")]
    Order2,
}

impl SurveyOrder {
    /// The name used in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Exclusive => "exclusive",
            Self::Special => "special",
            Self::Order1a => "1a",
            Self::Order1b => "1b",
            Self::Order2 => "2",
        }
    }
}

/// How the verdicts use the survey's order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct VerdictsConfig {
    /// The survey's IHO S-44 order: `"exclusive"`, `"special"`, `"1a"`, `"1b"` or `"2"`.
    /// Default `"1a"`.
    pub order: SurveyOrder,
    /// A sounding is rejected only if it stands off the surface by more than this fraction of
    /// the order's TVU at its depth (dimensionless, 0 to 1). Default 0.25.
    pub tvu_fraction: f64,
    /// A sounding is an outlier, whatever the fit's noise, beyond this many standard
    /// deviations of its residual under a survey that just meets the order (TVU / 1.96 and
    /// the surface's own uncertainty; dimensionless, at least 1). Default 3.
    pub order_sigmas: f64,
}

impl Default for VerdictsConfig {
    fn default() -> Self {
        Self {
            order: SurveyOrder::default(),
            tvu_fraction: 0.25,
            order_sigmas: 3.0,
        }
    }
}

/// Where the service keeps what a restarted service needs to know of the one before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct StateConfig {
    /// The state file: the driver session, its last published ping and the next tile number,
    /// rewritten atomically after each published tile, so that a restarted service counts the
    /// pings its predecessor never published (`pings_lost_restart`) and never repeats a tile
    /// number. A relative path is relative to the directory of the config file; empty for none.
    /// Default `/var/lib/swathclean/serve-state.json` (the unit's `StateDirectory=swathclean`).
    pub file: PathBuf,
}

impl Default for StateConfig {
    fn default() -> Self {
        Self {
            file: PathBuf::from("/var/lib/swathclean/serve-state.json"),
        }
    }
}

/// iceoryx2 settings: every process of one pipeline must use the same values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct IpcConfig {
    /// Namespace of the pipeline (no unit): iceoryx2's files are named `<prefix>_*` and the
    /// service names are `<prefix>/sonar/...`. Default `"swathclean"`.
    pub prefix: String,
    /// Path of an iceoryx2 config file (TOML); empty for iceoryx2's built-in defaults.
    /// A relative path is taken relative to the directory of the file that names it (by
    /// `ServiceConfig::load`), never to the working directory. Default empty.
    pub iceoryx2_config: PathBuf,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "swathclean".to_string(),
            iceoryx2_config: PathBuf::new(),
        }
    }
}

/// How the pings of the stream become blocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SwathConfig {
    /// Pings per block (M), pings. Default 256.
    pub block_pings: usize,
    /// Pings shared by consecutive blocks (K), pings, less than `block-pings`. Default 32.
    pub overlap_pings: usize,
    /// How soundings are binned across track: `"beam"` (by beam number) or `"across"` (by
    /// across-track distance, see `bin-width-m`). Default `"beam"`.
    pub bin_mode: BinMode,
    /// Across-track bin width for `bin-mode = "across"`, metres; 0 lets the core choose.
    /// Default 0.
    pub bin_width_m: f64,
}

impl Default for SwathConfig {
    fn default() -> Self {
        Self {
            block_pings: 256,
            overlap_pings: 32,
            bin_mode: BinMode::Beam,
            bin_width_m: 0.0,
        }
    }
}

/// How soundings are binned across track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BinMode {
    /// One column per beam number.
    Beam,
    /// Columns of equal across-track width.
    Across,
}

/// The worker pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct WorkerConfig {
    /// Worker threads cleaning blocks, threads, 1 to 64. Default 2.
    pub count: usize,
    /// Blocks waiting for a worker, blocks, at least 1; a block that finds the queue full is
    /// dropped and counted. Default 4.
    pub queue_depth: usize,
    /// Compute deadline per block, milliseconds; 0 for none. Default 0. It bounds the
    /// iteration and the steps after it (the local detail, the hole fill): a block past it is
    /// published with the fit it has and `stop_reason` = deadline.
    pub block_deadline_ms: u64,
    /// Most VB iterations per block, iterations; 0 for the core's own cap. Default 0.
    pub iteration_cap: usize,
    /// Memory the blocks and the stream may take at worst, mebibytes
    /// (`ServiceConfig::worst_case_memory_bytes`); a config whose worst case is above it is
    /// refused. Default 2048, the unit's `MemoryMax=2G`.
    pub memory_budget_mib: u64,
}

/// Bytes a block being cleaned holds per grid cell, bytes, beside `SOLVE_BYTES_PER_ROW`:
/// measured, not estimated. `swathclean-bench --memory` (`docs/bench/memory.md`, and the same
/// table in `docs/bench/bench.md`) takes the peak resident memory of one solve (`clean_block`,
/// default knobs, R0 = 16, one sounding per cell, its output included) of blocks from 64 x 512
/// to 256 x 4096: the rows follow about 240 B per cell and 11 KiB per ping and per bin, and
/// these two constants round them up, so that the estimate is 9 to 11 % above every row. One
/// figure per cell cannot fit both a 32 x 4096 block (579 B per cell measured) and a 256 x 4096
/// one (281 B).
pub const SOLVE_BYTES_PER_CELL: u64 = 256;

/// Bytes a block being cleaned holds per ping and per bin, bytes (see `SOLVE_BYTES_PER_CELL`):
/// the factor rows and their R x R posterior covariances at the core's initial rank of 16.
pub const SOLVE_BYTES_PER_ROW: u64 = 12 * 1024;

/// The peak memory of cleaning one block of `pings` x `bins` cells, bytes (saturating):
/// `pings x bins x SOLVE_BYTES_PER_CELL + (pings + bins) x SOLVE_BYTES_PER_ROW`.
pub fn solve_bytes(pings: u64, bins: u64) -> u64 {
    pings
        .saturating_mul(bins)
        .saturating_mul(SOLVE_BYTES_PER_CELL)
        .saturating_add(
            pings
                .saturating_add(bins)
                .saturating_mul(SOLVE_BYTES_PER_ROW),
        )
}

/// Bytes a block being cleaned holds per sounding beyond one per cell, bytes: with `--bins
/// across` a cell gathers many soundings, and `solve_bytes`, measured with one sounding per
/// cell, does not see them. Counted from the code that sizes buffers by the soundings: the
/// gridding's per-sounding bin, cell, member index and offsets (52 B, `grid::tensorize`), the
/// verdict of each (40 B, `block::SoundingVerdict`) and the block's copy of its beams (28 B),
/// rounded up. Measured with `swathclean clean --bins across:10` on 256 pings of 256 and of 4096
/// soundings in 12 bins (`/usr/bin/time`): 193 B more peak per sounding in one block, of which
/// about 145 B, by the code, are the file's own (its columns and pings, held before the block,
/// and the verdicts kept after it).
pub const SOLVE_BYTES_PER_EXTRA_SOUNDING: u64 = 128;

/// Bytes a queued or filling block holds per beam, bytes: a `ping::Beam` (28 B) and its share
/// of the ping's header and vector, rounded up.
pub const QUEUED_BYTES_PER_BEAM: u64 = 32;

/// The longest bootstrap block the stream solves on its helper thread, pings
/// (`swathclean_core::stream::StreamParams::bootstrap_max_pings`, which a service test keeps
/// equal): a solve of `solve_bytes(STREAM_BOOTSTRAP_MAX_PINGS, bins)` beside the workers'.
/// Until a block's state reaches the stream, it solves one every half as many pings, so at
/// every session's start the last ones run while the first block solves on a worker.
pub const STREAM_BOOTSTRAP_MAX_PINGS: u64 = 64;

/// The session's first bootstrap block, pings (`StreamParams::bootstrap_pings`; the same
/// service test): the stream's results channel has room for it beside its queue.
pub const STREAM_BOOTSTRAP_PINGS: u64 = 24;

/// Pings the stream holds besides its queue, pings: the last `STREAM_BOOTSTRAP_MAX_PINGS` of
/// the session for its next bootstrap block, their copy on the helper thread, and the 64 a
/// state keeps for a catch-up (`StreamParams::replay_pings`; the same service test).
pub const STREAM_KEPT_PINGS: u64 = 2 * STREAM_BOOTSTRAP_MAX_PINGS + 64;

/// Bytes a cleaned ping waiting in the stream's results channel holds per beam, bytes: the
/// ping's beam (`QUEUED_BYTES_PER_BEAM`) and its result, a cell (40 B), a bin label (8 B)
/// and a sounding (48 B), by the code, rounded up.
pub const STREAM_DONE_BYTES_PER_BEAM: u64 = 160;

/// Bytes a stream state holds per bin, bytes: at the core's initial rank of 16 (the same
/// service test), the row of the across-track factor, its packed second moment, precision and
/// linear term, the noise and outlier terms and the detail's walks (about 330 values of 8 B,
/// by the code), rounded up.
pub const STREAM_STATE_BYTES_PER_BIN: u64 = 3 * 1024;

/// States the stream's side holds beside one per worker, count: its own, the newest waiting in
/// the slot, the one waiting for the helper, and the helper's being caught up.
pub const STREAM_STATES: u64 = 4;

/// Bytes in a mebibyte.
const MIB: u64 = 1 << 20;

/// The longest block deadline, milliseconds (ten minutes).
pub const MAX_DEADLINE_MS: u64 = 600_000;

/// The longest sonar silence before the partial swath is flushed, milliseconds (an hour: a
/// vehicle may hold a survey that long, and a longer one is a typo).
pub const MAX_SILENCE_MS: u64 = 3_600_000;

/// The longest housekeeping period, milliseconds: dead-node cleanup and the status that
/// `fake-sonar --wait-service` waits for must come within seconds.
pub const MAX_HOUSEKEEPING_MS: u64 = 10_000;

impl Default for WorkerConfig {
    fn default() -> Self {
        Self {
            count: 2,
            queue_depth: 4,
            block_deadline_ms: 0,
            iteration_cap: 0,
            memory_budget_mib: 2048,
        }
    }
}

/// Timers of the event loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct TimingConfig {
    /// Silence on the frames topic after which the sonar counts as stopped and the partial block
    /// is flushed, milliseconds, at least 10. Default 2000.
    pub sonar_silence_ms: u64,
    /// Period of housekeeping (dead-node cleanup) and of the status sample, milliseconds, at
    /// least 10. Default 500.
    pub housekeeping_ms: u64,
    /// Also publish a status sample every this many received pings, pings; 0 for only on the
    /// housekeeping period and per tile. Default 16 (lets `fake-sonar --rate max` pace itself).
    pub status_every_pings: u64,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            sonar_silence_ms: 2000,
            housekeeping_ms: 500,
            status_every_pings: 16,
        }
    }
}

impl ServiceConfig {
    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigLoadError> {
        let mut config: Self = read_toml(path)?;
        // A relative iceoryx2 config path names a file beside this one (never the working
        // directory), so `/etc/swathclean/service.toml` finds `/etc/swathclean/iceoryx2.toml`.
        resolve_beside(path, &mut config.ipc.iceoryx2_config);
        resolve_beside(path, &mut config.state.file);
        config.validate()?;
        Ok(config)
    }

    /// The most memory the configured blocks can take, bytes: with every ping of `wire::MAX_BEAMS`
    /// beams (the most a frame may carry), `workers.count` blocks being cleaned at
    /// `solve_bytes(block-pings, MAX_BEAMS)` each (measured, see `SOLVE_BYTES_PER_CELL`), and
    /// `workers.queue-depth` queued blocks plus the one filling at `QUEUED_BYTES_PER_BEAM`:
    /// `count x solve_bytes(block-pings, MAX_BEAMS) + (queue-depth + 1) x block-pings x
    /// MAX_BEAMS x QUEUED_BYTES_PER_BEAM`; and with the stream enabled, what it may hold at
    /// once (`stream_memory_bytes`). Saturates rather than overflows.
    pub fn worst_case_memory_bytes(&self) -> u64 {
        let pings = self.swath.block_pings as u64;
        let beams = crate::wire::MAX_BEAMS as u64;
        let solving = (self.workers.count as u64).saturating_mul(solve_bytes(pings, beams));
        let queued = (self.workers.queue_depth as u64)
            .saturating_add(1)
            .saturating_mul(pings.saturating_mul(beams))
            .saturating_mul(QUEUED_BYTES_PER_BEAM);
        let stream = if self.stream.enabled {
            self.stream_memory_bytes()
        } else {
            0
        };
        solving.saturating_add(queued).saturating_add(stream)
    }

    /// The most memory the stream may hold at once, bytes, with every ping of `MAX_BEAMS`
    /// beams: its bootstrap block being solved (`solve_bytes(STREAM_BOOTSTRAP_MAX_PINGS,
    /// MAX_BEAMS)`); its queue and the pings it keeps (`stream.queue-depth` +
    /// `STREAM_KEPT_PINGS`, at `QUEUED_BYTES_PER_BEAM`); its results channel
    /// (`stream.queue-depth` + `STREAM_BOOTSTRAP_PINGS`, at `STREAM_DONE_BYTES_PER_BEAM`);
    /// `workers.count` + `STREAM_STATES` states at `STREAM_STATE_BYTES_PER_BIN`; and the
    /// verdicts the I/O thread keeps to compare with the tiles' (a byte per beam of
    /// (`workers.queue-depth` + `workers.count` + 2) blocks of pings). Saturates rather than
    /// overflows.
    pub fn stream_memory_bytes(&self) -> u64 {
        let beams = crate::wire::MAX_BEAMS as u64;
        let queue = self.stream.queue_depth as u64;
        let workers = self.workers.count as u64;
        let bootstrap = solve_bytes(STREAM_BOOTSTRAP_MAX_PINGS, beams);
        let held = queue
            .saturating_add(STREAM_KEPT_PINGS)
            .saturating_mul(beams)
            .saturating_mul(QUEUED_BYTES_PER_BEAM);
        let done = queue
            .saturating_add(STREAM_BOOTSTRAP_PINGS)
            .saturating_mul(beams)
            .saturating_mul(STREAM_DONE_BYTES_PER_BEAM);
        let states = workers
            .saturating_add(STREAM_STATES)
            .saturating_mul(beams)
            .saturating_mul(STREAM_STATE_BYTES_PER_BIN);
        let verdicts = (self.workers.queue_depth as u64)
            .saturating_add(workers)
            .saturating_add(2)
            .saturating_mul(self.swath.block_pings as u64)
            .saturating_mul(beams);
        [held, done, states, verdicts]
            .into_iter()
            .fold(bootstrap, u64::saturating_add)
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigLoadError> {
        fn range<T: PartialOrd + ToString>(
            key: &'static str,
            value: T,
            ok: bool,
            expected: &'static str,
        ) -> Result<(), ConfigLoadError> {
            if ok {
                Ok(())
            } else {
                Err(ConfigLoadError::OutOfRange {
                    key,
                    value: value.to_string(),
                    expected,
                })
            }
        }
        self.ipc.validate()?;
        let s = &self.swath;
        range(
            "swath.block-pings",
            s.block_pings,
            (2..=4096).contains(&s.block_pings),
            "2 to 4096",
        )?;
        range(
            "swath.overlap-pings",
            s.overlap_pings,
            s.overlap_pings < s.block_pings,
            "less than swath.block-pings",
        )?;
        range(
            "swath.bin-width-m",
            s.bin_width_m,
            s.bin_width_m.is_finite() && s.bin_width_m >= 0.0,
            "finite and >= 0",
        )?;
        let v = &self.verdicts;
        range(
            "verdicts.tvu-fraction",
            v.tvu_fraction,
            (0.0..=1.0).contains(&v.tvu_fraction),
            "0 to 1",
        )?;
        range(
            "verdicts.order-sigmas",
            v.order_sigmas,
            v.order_sigmas.is_finite() && v.order_sigmas >= 1.0,
            "finite and >= 1",
        )?;
        let w = &self.workers;
        range(
            "workers.count",
            w.count,
            (1..=64).contains(&w.count),
            "1 to 64",
        )?;
        range(
            "workers.queue-depth",
            w.queue_depth,
            (1..=1024).contains(&w.queue_depth),
            "1 to 1024",
        )?;
        range(
            "workers.block-deadline-ms",
            w.block_deadline_ms,
            w.block_deadline_ms <= MAX_DEADLINE_MS,
            "0 to 600000 (ten minutes)",
        )?;
        range(
            "stream.queue-depth",
            self.stream.queue_depth,
            (1..=1024).contains(&self.stream.queue_depth),
            "1 to 1024",
        )?;
        // After the ranges of what it counts, so that a value out of range is named as such.
        let worst = self.worst_case_memory_bytes();
        if worst > w.memory_budget_mib.saturating_mul(MIB) {
            return Err(ConfigLoadError::OverBudget {
                worst_mib: worst.div_ceil(MIB),
                budget_mib: w.memory_budget_mib,
            });
        }
        let t = &self.timing;
        range(
            "timing.sonar-silence-ms",
            t.sonar_silence_ms,
            (10..=MAX_SILENCE_MS).contains(&t.sonar_silence_ms),
            "10 to 3600000 (an hour)",
        )?;
        range(
            "timing.housekeeping-ms",
            t.housekeeping_ms,
            (10..=MAX_HOUSEKEEPING_MS).contains(&t.housekeeping_ms),
            "10 to 10000",
        )?;
        Ok(())
    }
}

/// Reads the TOML file `path` into a config type; the errors name the file (and the TOML
/// parser's the key, the line and the column).
pub(crate) fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigLoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    toml::from_str(&text).map_err(|source| ConfigLoadError::Parse {
        path: path.to_path_buf(),
        source,
    })
}

/// Makes a relative, non-empty `file` named in the config file `path` relative to that file's
/// directory (never to the working directory).
pub(crate) fn resolve_beside(path: &Path, file: &mut PathBuf) {
    if !file.as_os_str().is_empty() && file.is_relative() {
        let dir = path.parent().unwrap_or_else(|| Path::new(""));
        *file = dir.join(&*file);
    }
}

impl IpcConfig {
    /// Settings for the given prefix and iceoryx2's built-in defaults.
    pub fn with_prefix(prefix: &str) -> Self {
        Self {
            prefix: prefix.to_string(),
            ..Self::default()
        }
    }

    /// Checks that the prefix can name files.
    pub fn validate(&self) -> Result<(), ConfigLoadError> {
        let ok = !self.prefix.is_empty()
            && self.prefix.len() <= 64
            && self
                .prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(())
        } else {
            Err(ConfigLoadError::BadPrefix {
                prefix: self.prefix.clone(),
            })
        }
    }

    /// The prefix of iceoryx2's file names: `<prefix>_`.
    pub fn file_prefix(&self) -> String {
        format!("{}_", self.prefix)
    }

    /// The iceoryx2 config to hand to `NodeBuilder::config`: the explicit file (or iceoryx2's
    /// defaults) with the global prefix set to `file_prefix()`.
    pub fn iceoryx2_config(&self) -> Result<iceoryx2::config::Config, ConfigLoadError> {
        use iceoryx2::prelude::{FileName, FilePath};
        self.validate()?;
        let mut config = if self.iceoryx2_config.as_os_str().is_empty() {
            iceoryx2::config::Config::default()
        } else {
            let path = self.iceoryx2_config.to_string_lossy();
            let file =
                FilePath::try_from(path.as_ref()).map_err(|_| ConfigLoadError::Iceoryx2 {
                    path: self.iceoryx2_config.clone(),
                    reason: iceoryx2::config::ConfigCreationError::ConfigFileDoesNotExist,
                })?;
            iceoryx2::config::Config::from_file(&file).map_err(|reason| {
                ConfigLoadError::Iceoryx2 {
                    path: self.iceoryx2_config.clone(),
                    reason,
                }
            })?
        };
        config.global.prefix = FileName::try_from(self.file_prefix().as_str()).map_err(|_| {
            ConfigLoadError::BadPrefix {
                prefix: self.prefix.clone(),
            }
        })?;
        Ok(config)
    }

    /// The iceoryx2 service name of `topic` (one of `crate::topics`) in this pipeline.
    pub fn service_name(&self, topic: &str) -> String {
        crate::topics::scoped(&self.prefix, topic)
    }
}

/// The iceoryx2 quality-of-service numbers of the swathclean services.
///
/// Every process opens the services with exactly these values, so whichever process starts first
/// creates a service that the others can open.
pub mod qos {
    /// Frames: samples a subscriber buffers (the service drains them on every wake-up), samples.
    pub const FRAMES_BUFFER: usize = 64;
    /// Frames: subscribers at most (the service plus a recorder), subscribers.
    pub const FRAMES_MAX_SUBSCRIBERS: usize = 3;
    /// Frames: publishers at most (one driver, a second while a restarted one comes up), publishers.
    pub const FRAMES_MAX_PUBLISHERS: usize = 2;
    /// Tiles and flags: samples a subscriber buffers before the oldest is overwritten, samples.
    pub const TILES_BUFFER: usize = 16;
    /// Tiles, flags and status: subscribers at most, subscribers.
    pub const TILES_MAX_SUBSCRIBERS: usize = 8;
    /// Tiles: initial slice capacity in cells (grown by powers of two as needed), cells.
    pub const TILES_INITIAL_CELLS: usize = 256 * 256;
    /// Flags: initial slice capacity in verdicts (grown by powers of two as needed), verdicts.
    pub const FLAGS_INITIAL_SOUNDINGS: usize = 256 * 512;
    /// Cleaned pings: samples a subscriber buffers before the oldest is overwritten (3 s of
    /// pings at 20 Hz), samples.
    pub const CLEAN_PINGS_BUFFER: usize = 64;
    /// Cleaned pings: initial slice capacity in soundings (grown by powers of two as needed),
    /// soundings.
    pub const CLEAN_PINGS_INITIAL_SOUNDINGS: usize = 512;
    /// Status: samples a subscriber buffers, samples.
    pub const STATUS_BUFFER: usize = 64;
    /// Status: history a late subscriber receives (the last status), samples.
    pub const STATUS_HISTORY: usize = 1;
    /// Nodes per service at most, nodes.
    pub const MAX_NODES: usize = 16;
    /// Event services: listeners and notifiers at most, ports.
    pub const EVENT_MAX_PORTS: usize = 16;
    /// Event id a notifier sends when it dies (its node is found dead).
    pub const EVENT_NOTIFIER_DEAD: usize = 1;
    /// Event id of an ordinary "new sample" notification.
    pub const EVENT_SAMPLE: usize = 0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worst_case_counts_the_stream_when_it_is_enabled() {
        let mut c = ServiceConfig::default();
        let with = c.worst_case_memory_bytes();
        // 64 x 4096 x 256 B + 4160 x 12 KiB, (64 + 192) x 4096 x 32 B, (64 + 24) x 4096 x
        // 160 B, (2 + 4) x 4096 x 3 KiB, (4 + 2 + 2) x 256 x 4096 x 1 B.
        let stream = 67_108_864 + 51_118_080 + 33_554_432 + 57_671_680 + 75_497_472 + 8_388_608;
        assert_eq!(c.stream_memory_bytes(), stream);
        c.stream.enabled = false;
        assert_eq!(with - c.worst_case_memory_bytes(), stream);
        // The shipped defaults (two workers, 256-ping blocks, four queued) fit the unit's
        // budget with it: 1053.75 of 2048 MiB.
        assert_eq!(with, 643_825_664 + 167_772_160 + stream);
    }

    #[track_caller]
    fn check(toml_text: &str, expected: Result<(), &str>) {
        let parsed: Result<ServiceConfig, _> = toml::from_str(toml_text);
        let result = parsed
            .map_err(|e| e.to_string())
            .and_then(|c| c.validate().map_err(|e| e.to_string()));
        match (result, expected) {
            (Ok(()), Ok(())) => {}
            (Err(got), Err(want)) => assert!(got.contains(want), "{got:?} lacks {want:?}"),
            (got, want) => panic!("got {got:?}, want {want:?}"),
        }
    }

    #[test]
    fn empty_file_is_the_defaults() {
        let parsed: ServiceConfig = toml::from_str("").expect("empty parses");
        assert_eq!(parsed, ServiceConfig::default());
        check("", Ok(()));
    }

    #[test]
    fn the_order_is_one_of_s44s() {
        for (name, order) in [
            ("exclusive", SurveyOrder::Exclusive),
            ("special", SurveyOrder::Special),
            ("1a", SurveyOrder::Order1a),
            ("1b", SurveyOrder::Order1b),
            ("2", SurveyOrder::Order2),
        ] {
            let c: ServiceConfig =
                toml::from_str(&format!("[verdicts]\norder = \"{name}\"\n")).expect("parses");
            assert_eq!((c.verdicts.order, order.name()), (order, name));
        }
        assert_eq!(
            ServiceConfig::default().verdicts.order,
            SurveyOrder::Order1a
        );
        check("[verdicts]\norder = \"3\"\n", Err("unknown variant"));
        check(
            "[verdicts]\ntvu-fraction = 1.5\n",
            Err("verdicts.tvu-fraction"),
        );
        check(
            "[verdicts]\norder = \"special\"\ntvu-fraction = 0.5\n",
            Ok(()),
        );
        check(
            "[verdicts]\norder-sigmas = 0.5\n",
            Err("verdicts.order-sigmas"),
        );
        check("[verdicts]\norder-sigmas = 4\n", Ok(()));
    }

    #[test]
    fn unknown_key_is_named() {
        check("[swath]\nblock-ping = 3\n", Err("block-ping"));
        check("[nonsense]\n", Err("nonsense"));
    }

    #[test]
    fn out_of_range_is_named() {
        check(
            "[swath]\nblock-pings = 8\noverlap-pings = 8\n",
            Err("swath.overlap-pings"),
        );
        check("[workers]\ncount = 0\n", Err("workers.count"));
        check("[ipc]\nprefix = \"a/b\"\n", Err("ipc.prefix"));
        check("[stream]\nqueue-depth = 0\n", Err("stream.queue-depth"));
        check("[stream]\nenabled = \"yes\"\n", Err("invalid type"));
        check("[stream]\nenabled = false\nqueue-depth = 4\n", Ok(()));
        assert!(ServiceConfig::default().stream.enabled);
    }

    #[test]
    fn iceoryx2_config_gets_the_prefix() {
        let ipc = IpcConfig::with_prefix("t1");
        let config = ipc.iceoryx2_config().expect("defaults load");
        assert_eq!(config.global.prefix.to_string(), "t1_");
        assert_eq!(ipc.service_name(crate::topics::TILES), "t1/sonar/tiles");
    }
}
