//! The end-to-end half of `swathclean-bench`: `service::run::serve` in a child process (the
//! whole onboard service: I/O thread, swath assembler, worker pool, publishers), fed by a
//! `client::publisher::PingPublisher` at a fixed ping rate from the benchmark process and read
//! back by a `client::subscriber::TileSubscriber` in the same thread, event-driven, and the
//! stream's cleaned pings by a `client::subscriber::CleanPingSubscriber` on a thread of its own
//! (`swathclean_tools::stream_tap`, scored in `super::stream`).
//!
//! Per ping, latency is the time from its send to the arrival of the tile that holds it; it
//! includes waiting for the rest of the block, by design (DESIGN.md section 5). The child's peak
//! resident memory (VmHWM) and the prefix's shared-memory files are read while it runs.

use super::ipc::unix_ns;
use anyhow::{Context, Result, bail};
pub use client::ports::remove_iceoryx2_files;
use client::publisher::PingPublisher;
use client::subscriber::TileSubscriber;
use serde::Serialize;
use shared::config::{IpcConfig, ServiceConfig};
use std::collections::HashMap;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The service settings of one end-to-end run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Profile {
    /// A short name for the tables ("mapping", "navigation").
    pub name: &'static str,
    /// Pings per block (M).
    pub block_pings: usize,
    /// Overlap of consecutive blocks (K).
    pub overlap_pings: usize,
    /// Worker threads.
    pub workers: usize,
}

/// The service config of `profile` under `prefix`: the documented defaults otherwise, with a
/// short sonar-silence deadline so that the last partial block is flushed soon after the run.
pub fn service_config(prefix: &str, profile: &Profile) -> ServiceConfig {
    let mut config = ServiceConfig {
        ipc: IpcConfig::with_prefix(prefix),
        ..ServiceConfig::default()
    };
    config.swath.block_pings = profile.block_pings;
    config.swath.overlap_pings = profile.overlap_pings;
    config.workers.count = profile.workers;
    config.timing.sonar_silence_ms = 1000;
    config
}

/// What one end-to-end run measured.
#[derive(Debug, Clone, Serialize)]
pub struct E2eResult {
    /// The profile.
    pub profile: Profile,
    /// Ping rate, Hz.
    pub rate_hz: f64,
    /// Beams per ping (before 20 % of them are dropped as missing).
    pub n_beams: usize,
    /// Pings sent.
    pub pings_sent: usize,
    /// Pings that arrived in a tile.
    pub pings_in_tiles: usize,
    /// Tiles received.
    pub tiles: usize,
    /// Pings the service dropped under overload (whole blocks), from its last status.
    pub pings_dropped: u64,
    /// Blocks the service dropped under overload, from its last status.
    pub blocks_dropped: u64,
    /// Send of a ping to arrival of its tile, ms, every ping in a tile.
    pub ping_to_tile_ms: Vec<f64>,
    /// Send of a tile's last ping to arrival of the tile, ms, per tile.
    pub last_ping_to_tile_ms: Vec<f64>,
    /// The service's own compute time per block (tile header), ms.
    pub compute_ms: Vec<f64>,
    /// VB iterations per tile.
    pub iterations: Vec<u32>,
    /// Resident memory of the service at each tile's arrival, kB.
    pub rss_kb_per_tile: Vec<u64>,
    /// Peak resident memory (VmHWM) of the service at the end, kB.
    pub service_hwm_kb: u64,
    /// Shared-memory files of the prefix while everything ran: bytes as sized, bytes committed.
    pub shm_bytes: (u64, u64),
    /// The stream's cleaned pings of the same run.
    pub stream: super::stream::StreamResult,
}

/// `(apparent, committed)` bytes of the `/dev/shm/<prefix>_*` files.
pub fn shm_footprint(prefix: &str) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt as _;
    let file_prefix = format!("{prefix}_");
    let mut total = (0, 0);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry
                .file_name()
                .to_string_lossy()
                .starts_with(&file_prefix)
                && let Ok(meta) = entry.metadata()
            {
                total.0 += meta.len();
                total.1 += meta.blocks() * 512;
            }
        }
    }
    total
}

/// A child process stopped with SIGTERM (then SIGKILL) and reaped on drop.
pub struct Reaped(pub Child);

impl Reaped {
    /// SIGTERM, up to `grace` to exit, then SIGKILL; reaps.
    pub fn stop(&mut self, grace: Duration) {
        client::process::terminate(&mut self.0, grace);
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            self.stop(Duration::from_secs(5));
        }
    }
}

/// Runs the service of `profile` in a child (`exe __serve PREFIX JSON`), feeds it `n_pings`
/// pings of `n_beams` beams at `rate_hz`, and collects the tiles.
pub fn measure(
    exe: &std::path::Path,
    prefix: &str,
    profile: &Profile,
    rate_hz: f64,
    n_pings: usize,
    n_beams: usize,
) -> Result<E2eResult> {
    let ipc = IpcConfig::with_prefix(prefix);
    let config = service_config(prefix, profile);
    // The service's malloc setting as deployed (`service::run::MALLOC_ARENA_MAX`).
    let (arena_var, arena_value) = service::run::MALLOC_ARENA_MAX;
    let child = Command::new(exe)
        .env(arena_var, arena_value)
        .arg("__serve")
        .arg(serde_json::to_string(&config)?)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("spawning the service child")?;
    let mut service = Reaped(child);
    let status_path = format!("/proc/{}/status", service.0.id());

    // The clean-ping subscriber first, so it exists before the first ping.
    let stream_tap =
        swathclean_tools::stream_tap::StreamTap::start(&ipc, Some(n_pings as u64), true)
            .context("clean-ping subscriber")?;
    let mut tap = TileSubscriber::create(&ipc, "bench-tap").context("tile subscriber")?;
    let mut driver = PingPublisher::create(&ipc, "bench-driver").context("ping publisher")?;
    let up = Instant::now();
    while driver.frame_subscribers() == 0 {
        if up.elapsed() > Duration::from_secs(15) {
            bail!("the service did not subscribe to frames within 15 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    let scene = swathclean_core::testing::scene(11, n_pings, n_beams, 0.2, 0.05);
    let session_id = u64::from(std::process::id()) << 16 | 0xbe;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut sent_at: HashMap<u64, Instant> = HashMap::with_capacity(n_pings);
    let mut out = E2eResult {
        profile: *profile,
        rate_hz,
        n_beams,
        pings_sent: 0,
        pings_in_tiles: 0,
        tiles: 0,
        pings_dropped: 0,
        blocks_dropped: 0,
        ping_to_tile_ms: Vec::new(),
        last_ping_to_tile_ms: Vec::new(),
        compute_ms: Vec::new(),
        iterations: Vec::new(),
        rss_kb_per_tile: Vec::new(),
        service_hwm_kb: 0,
        shm_bytes: (0, 0),
        stream: Default::default(),
    };
    // The tiles' z by (ping, beam), for the stream's score (beam bins: one bin per beam).
    let mut tile_z = vec![f64::NAN; n_pings * n_beams];
    let on_tile = |tile: client::subscriber::Tile,
                   sent_at: &HashMap<u64, Instant>,
                   out: &mut E2eResult,
                   tile_z: &mut Vec<f64>| {
        let now = Instant::now();
        let h = tile.header;
        if h.n_bins as usize == n_beams {
            for (i, c) in tile.cells.iter().enumerate() {
                let k = (h.first_ping_seq as usize + i / n_beams) * n_beams + i % n_beams;
                if let Some(z) = tile_z.get_mut(k) {
                    *z = h.origin_z_m + f64::from(c.dz_m);
                }
            }
        }
        for seq in h.first_ping_seq..=h.last_ping_seq {
            if let Some(t) = sent_at.get(&seq) {
                out.ping_to_tile_ms.push((now - *t).as_secs_f64() * 1e3);
                out.pings_in_tiles += 1;
            }
        }
        if let Some(t) = sent_at.get(&h.last_ping_seq) {
            out.last_ping_to_tile_ms
                .push((now - *t).as_secs_f64() * 1e3);
        }
        out.compute_ms.push(h.compute_us as f64 / 1e3);
        out.iterations.push(h.iterations);
        out.rss_kb_per_tile.push(super::status_kb(&status_path).1);
        out.tiles += 1;
    };

    let start = Instant::now();
    let progress_every = (n_pings / 4).max(1);
    for (k, ping) in scene.pings.iter().enumerate() {
        let tick = start + period.mul_f64(k as f64);
        // Sleep in the tile subscriber's WaitSet until the next ping is due.
        loop {
            let now = Instant::now();
            if now >= tick {
                break;
            }
            if let Some(tile) = tap.next_tile(tick - now).context("receiving a tile")? {
                on_tile(tile, &sent_at, &mut out, &mut tile_z);
            }
        }
        let mut frame = service::frame::WireFrame::from_core(ping);
        frame.header.session_id = session_id;
        frame.header.seq = k as u64;
        frame.header.time_ns = unix_ns();
        sent_at.insert(k as u64, Instant::now());
        if driver.publish(&frame.header, &frame.beams).is_ok() {
            out.pings_sent += 1;
        }
        if k == n_pings / 2 {
            out.shm_bytes = shm_footprint(prefix);
        }
        if (k + 1) % progress_every == 0 {
            eprintln!(
                "    {} profile: {} / {n_pings} pings sent, {} tiles back",
                profile.name,
                k + 1,
                out.tiles
            );
        }
    }
    // The rest: the blocks in flight and the partial block flushed after the silence deadline.
    // Stop when every ping is accounted for: in a tile, or counted by the service as dropped
    // under overload or rejected.
    let accounted = |tap: &TileSubscriber, out: &E2eResult| {
        let dropped = tap.last_status().map_or(0, |st| {
            st.dropped_overload + st.rejected_malformed + st.rejected_out_of_order
        });
        out.pings_in_tiles as u64 + dropped >= out.pings_sent as u64
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    while !accounted(&tap, &out) && Instant::now() < deadline {
        if let Some(tile) = tap
            .next_tile(Duration::from_millis(500))
            .context("receiving a tile")?
        {
            on_tile(tile, &sent_at, &mut out, &mut tile_z);
        }
    }
    let record = stream_tap.finish().context("the clean-ping subscriber")?;
    out.stream = super::stream::analyse(
        &record,
        tap.last_status().as_ref(),
        &scene.truth_z,
        &tile_z,
        n_beams,
    );
    if let Some(st) = tap.last_status() {
        out.pings_dropped = st.dropped_overload;
        out.blocks_dropped = st.blocks_dropped;
    }
    out.service_hwm_kb = super::status_kb(&status_path).0;
    service.stop(Duration::from_secs(10));
    Ok(out)
}
