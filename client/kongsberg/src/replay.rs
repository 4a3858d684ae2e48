//! `kmall-replay`: sends the datagrams of a `.kmall` file over UDP as a Kongsberg processing
//! unit would, at the recorded rate, a scaled one or with a fixed gap, splitting each `#MRZ`
//! larger than `--max-datagram-bytes` into partitions (`partition::split_mrz`). For tests it
//! drops, truncates, duplicates and reorders partitions on purpose (`inject`), and prints
//! (and with `--summary` writes) what it did, so the driver's counts can be compared with it.
#![allow(
    clippy::print_stdout,
    reason = "a command-line tool that reports what it sent on stdout"
)]

use anyhow::Context as _;
use clap::Parser;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use crate::inject::{Every, FaultPlan, Injector};
use crate::partition::{KmallDatagrams, UDP_MAX_PAYLOAD, split_mrz};

/// Send a .kmall file's datagrams over UDP as a Kongsberg processing unit does.
///
/// Paced at the recorded ping rate (each #MRZ at its header time's offset from the first,
/// scaled by --rate-scale), or with a fixed gap between datagrams (--gap-ms). `#MRZ`
/// datagrams larger than --max-datagram-bytes are split into partitions (numOfDgms/dgmNum
/// after the header, the common part repeated from version 3 on). The fault options take N (every Nth `#MRZ` partition) or a fraction F in [0, 1)
/// (each partition with that probability, drawn from --seed); they touch `#MRZ` partitions
/// only.
#[derive(Debug, Parser)]
#[command(name = "kmall-replay", version)]
struct Args {
    /// The .kmall file.
    file: PathBuf,
    /// Where to send, ADDR:PORT (unicast or a multicast group).
    #[arg(long, value_name = "ADDR:PORT")]
    to: SocketAddr,
    /// Speed-up of the recorded rate: 2 sends twice as fast, 0.5 at half speed.
    #[arg(long, default_value_t = 1.0)]
    rate_scale: f64,
    /// Ignore the recorded times and send one datagram every this many milliseconds.
    #[arg(long)]
    gap_ms: Option<f64>,
    /// Largest datagram sent, bytes; larger `#MRZ` are split into partitions (a processing
    /// unit keeps each under 64 kB, the UDP limit).
    #[arg(long, default_value_t = 64_000)]
    max_datagram_bytes: usize,
    /// Time to live of multicast datagrams, hops.
    #[arg(long, default_value_t = 1)]
    multicast_ttl: u32,
    /// The local interface address to send multicast datagrams from (the kernel's choice
    /// without it; 127.0.0.1 keeps them on this host).
    #[arg(long, value_name = "ADDR")]
    multicast_interface: Option<std::net::Ipv4Addr>,
    /// Drop `#MRZ` partitions: N for every Nth, F for a fraction.
    #[arg(long, default_value = "0")]
    drop_every: Every,
    /// Send `#MRZ` partitions cut to half their length.
    #[arg(long, default_value = "0")]
    truncate_every: Every,
    /// Send `#MRZ` partitions twice.
    #[arg(long, default_value = "0")]
    duplicate_every: Every,
    /// Send `#MRZ` partitions after the one that follows them.
    #[arg(long, default_value = "0")]
    reorder_every: Every,
    /// Seed of the fractions' draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write what was done here (`name = value` lines).
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
}

/// Entry point of `kmall-replay` (the binary and the tests' shim both call it).
pub fn main() -> ExitCode {
    client::process::init_logging();
    crate::exit_code("kmall-replay", run(Args::parse()))
}

/// `s` seconds (0 or more), saturating at the longest `Duration` rather than panicking.
fn seconds(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::MAX)
}

/// The datagram's header time, ns since the epoch.
fn header_time_ns(d: &[u8]) -> Option<u64> {
    let word = |at: usize| Some(u32::from_le_bytes(d.get(at..at + 4)?.try_into().ok()?));
    Some(u64::from(word(12)?) * 1_000_000_000 + u64::from(word(16)?))
}

fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.rate_scale.is_finite() && args.rate_scale > 0.0,
        "--rate-scale must be a positive number, not {}",
        args.rate_scale
    );
    anyhow::ensure!(
        args.gap_ms.is_none_or(|g| g.is_finite() && g >= 0.0),
        "--gap-ms must be a number of milliseconds, 0 or more"
    );
    anyhow::ensure!(
        args.max_datagram_bytes <= UDP_MAX_PAYLOAD,
        "--max-datagram-bytes {} is above the {UDP_MAX_PAYLOAD} bytes of a UDP datagram",
        args.max_datagram_bytes
    );
    let file = std::fs::File::open(&args.file)
        .with_context(|| format!("opening {}", args.file.display()))?;
    let any: SocketAddr = if args.to.is_ipv4() {
        "0.0.0.0:0".parse()?
    } else {
        "[::]:0".parse()?
    };
    let socket = UdpSocket::bind(any).context("binding a UDP socket to send from")?;
    if args.to.ip().is_multicast() && args.to.is_ipv4() {
        socket
            .set_multicast_ttl_v4(args.multicast_ttl)
            .context("setting the multicast TTL")?;
        if let Some(interface) = args.multicast_interface {
            // std has no IP_MULTICAST_IF; socket2 sets it on the same socket.
            socket2::SockRef::from(&socket)
                .set_multicast_if_v4(&interface)
                .with_context(|| format!("sending multicast from {interface}"))?;
        }
    }
    let mut injector = Injector::new(FaultPlan {
        drop: args.drop_every,
        truncate: args.truncate_every,
        duplicate: args.duplicate_every,
        reorder: args.reorder_every,
        seed: args.seed,
    });

    let start = Instant::now();
    let mut first_time: Option<u64> = None;
    let mut due = Duration::ZERO;
    let (mut datagrams, mut mrz, mut partitions, mut sent, mut send_failed) = (0u64, 0, 0, 0, 0);
    let mut out = Vec::new();
    let mut send = |batch: &mut Vec<Vec<u8>>, due: Duration| {
        for d in batch.drain(..) {
            let wait = due.saturating_sub(start.elapsed());
            if !wait.is_zero() {
                std::thread::sleep(wait);
            }
            match socket.send_to(&d, args.to) {
                Ok(_) => sent += 1,
                Err(e) => {
                    send_failed += 1;
                    tracing::warn!(bytes = d.len(), error = %e, "datagram not sent");
                }
            }
        }
    };
    for datagram in KmallDatagrams::new(std::io::BufReader::new(file)) {
        let datagram = datagram.with_context(|| format!("reading {}", args.file.display()))?;
        datagrams += 1;
        let is_mrz = datagram.get(4..8) == Some(b"#MRZ".as_slice());
        // When this datagram is due. The recorded rate is the ping rate: each #MRZ at its
        // header time's offset from the first one's, scaled (a file's setup datagrams carry
        // times of their own, out of order with the pings); every other datagram as soon as
        // the one before it.
        due = match args.gap_ms {
            Some(gap) => due.saturating_add(seconds(gap / 1e3)),
            None if is_mrz => {
                let t = header_time_ns(&datagram).unwrap_or(0);
                let t0 = *first_time.get_or_insert(t);
                let offset = t.saturating_sub(t0) as f64 / 1e9 / args.rate_scale;
                due.max(seconds(offset))
            }
            None => due,
        };
        if is_mrz {
            mrz += 1;
            let parts = split_mrz(&datagram, args.max_datagram_bytes).with_context(|| {
                format!("splitting #MRZ number {mrz} of {}", args.file.display())
            })?;
            partitions += parts.len() as u64;
            for p in parts {
                injector.push(p, true, &mut out);
            }
        } else {
            injector.push(datagram, false, &mut out);
        }
        send(&mut out, due);
    }
    injector.finish(&mut out);
    send(&mut out, due);

    let f = injector.counts();
    let named = [
        ("datagrams_read", datagrams),
        ("mrz", mrz),
        ("mrz_partitions", partitions),
        ("sent", sent),
        ("send_failed", send_failed),
        ("dropped", f.dropped),
        ("truncated", f.truncated),
        ("duplicated", f.duplicated),
        ("reordered", f.reordered),
        ("pings_incomplete", f.pings_incomplete),
    ];
    if let Some(path) = &args.summary {
        crate::summary::write(path, &named)?;
    }
    println!(
        "kmall-replay: {} to {} in {:.1} s: {}",
        args.file.display(),
        args.to,
        start.elapsed().as_secs_f64(),
        crate::summary::line(&named)
    );
    Ok(())
}
