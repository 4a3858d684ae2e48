//! `tile-tap`'s second subscriber: the stream's cleaned pings from `<prefix>/sonar/pings-clean`,
//! received on a thread of its own so that each ping's arrival is timed when it happens, not
//! when the next tile wakes the tile subscriber.
//!
//! The thread keeps one `StreamPing` per ping (its header and when it arrived; its soundings
//! only if asked, so that memory stays small over a long survey) and hands them back when
//! stopped. The benchmark uses it too, keeping the soundings to score them.

use anyhow::Context as _;
use client::process::now_ns;
use client::subscriber::{CleanPingStats, CleanPingSubscriber};
use shared::config::IpcConfig;
use shared::wire::{CleanPingHeader, CleanSounding};
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// One cleaned ping as received.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamPing {
    /// Its header.
    pub header: CleanPingHeader,
    /// When it arrived here, ns since the Unix epoch.
    pub received_ns: u64,
    /// Its soundings, if the tap keeps them (`StreamTap::start`), else empty.
    pub soundings: Vec<CleanSounding>,
}

impl StreamPing {
    /// The ping's stamp to its arrival here, milliseconds.
    pub fn latency_ms(&self) -> f64 {
        self.received_ns.saturating_sub(self.header.ping_time_ns) as f64 / 1e6
    }
}

/// What the thread received.
#[derive(Debug, Clone, Default)]
pub struct StreamRecord {
    /// Every cleaned ping, in arrival order.
    pub pings: Vec<StreamPing>,
    /// The subscriber's counters (gaps, pings out of order).
    pub stats: CleanPingStats,
}

/// The receiving thread (see the module docs).
#[derive(Debug)]
pub struct StreamTap {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<anyhow::Result<StreamRecord>>,
}

/// How long the thread waits, once asked to stop, for pings still on their way.
const LINGER: Duration = Duration::from_secs(5);

impl StreamTap {
    /// Starts the thread and returns once its subscriber exists (so that a publisher that
    /// waits for this process's tile subscriber, created after, finds this one too). Once
    /// stopped, the thread waits up to `LINGER` for pings still on their way while it has fewer
    /// than `expect`. With `keep_soundings` each ping keeps its soundings.
    pub fn start(
        ipc: &IpcConfig,
        expect: Option<u64>,
        keep_soundings: bool,
    ) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let (ipc, thread_stop) = (ipc.clone(), Arc::clone(&stop));
        let handle = std::thread::Builder::new()
            .name("tile-tap-pings".to_string())
            .spawn(move || receive(&ipc, expect, keep_soundings, &thread_stop, &ready_tx))
            .context("spawning the clean-ping thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { stop, handle }),
            Ok(Err(e)) => anyhow::bail!("subscribing to the cleaned pings: {e}"),
            Err(_) => match handle.join() {
                Ok(Err(e)) => Err(e),
                _ => anyhow::bail!("the clean-ping thread ended before subscribing"),
            },
        }
    }

    /// Stops the thread (see `start`) and returns what it received.
    pub fn finish(self) -> anyhow::Result<StreamRecord> {
        self.stop.store(true, Ordering::SeqCst);
        match self.handle.join() {
            Ok(record) => record,
            Err(_) => anyhow::bail!("the clean-ping thread panicked"),
        }
    }
}

fn receive(
    ipc: &IpcConfig,
    expect: Option<u64>,
    keep_soundings: bool,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<(), String>>,
) -> anyhow::Result<StreamRecord> {
    let mut subscriber = match CleanPingSubscriber::create(ipc, "stream-tap") {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e.into());
        }
    };
    let _ = ready.send(Ok(()));
    let mut record = StreamRecord::default();
    let mut stopping_since: Option<Instant> = None;
    loop {
        if stopping_since.is_none() && stop.load(Ordering::SeqCst) {
            stopping_since = Some(Instant::now());
        }
        if stopping_since.is_some_and(|t| t.elapsed() > LINGER) || subscriber.stopped() {
            break;
        }
        let wait = if stopping_since.is_some() {
            Duration::from_millis(50)
        } else {
            Duration::from_millis(200)
        };
        match subscriber
            .next_ping(wait)
            .context("receiving a cleaned ping")?
        {
            Some(ping) => {
                let received_ns = now_ns();
                record.pings.push(StreamPing {
                    header: ping.header,
                    received_ns,
                    soundings: if keep_soundings {
                        ping.soundings
                    } else {
                        Vec::new()
                    },
                });
                // Once stopping, every ping that comes renews the wait.
                if stopping_since.is_some() {
                    stopping_since = Some(Instant::now());
                }
            }
            // Stopping, and nothing more is expected.
            None if stopping_since.is_some()
                && expect.is_none_or(|n| record.pings.len() as u64 >= n) =>
            {
                break;
            }
            None => {}
        }
    }
    record.stats = subscriber.stats();
    Ok(record)
}

/// Writes one line per cleaned ping:
/// `session_id,ping_seq,bootstrap,n_soundings,rejected,rank,solve_us,ping_to_clean_ms`.
pub fn write_csv(path: &Path, record: &StreamRecord) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(
        out,
        "session_id,ping_seq,bootstrap,n_soundings,rejected,rank,solve_us,ping_to_clean_ms"
    )?;
    for p in &record.pings {
        let h = &p.header;
        writeln!(
            out,
            "{:#x},{},{},{},{},{},{},{:.3}",
            h.session_id,
            h.ping_seq,
            h.bootstrap,
            h.n_soundings,
            h.soundings_per_flag[1..4].iter().sum::<u32>(),
            h.rank,
            h.solve_us,
            p.latency_ms()
        )?;
    }
    out.flush()?;
    Ok(())
}
