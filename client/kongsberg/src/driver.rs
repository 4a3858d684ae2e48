//! `swathclean-kongsberg`: the Kongsberg driver. It listens on UDP (unicast, or a multicast
//! group it joins) for the `.kmall` datagrams a processing unit sends, reassembles partitioned
//! `#MRZ` datagrams with `MrzAssembler`, georeferences each complete ping with the formats
//! crate's `LocalFrame` (the code path of `swathclean clean` on a `.kmall` file) and publishes
//! it on `<prefix>/sonar/frames` through `client::publisher`, as `fake-sonar` does: a new
//! random session at every start, sequence numbers from 0, one per published ping.
//!
//! A ping's time stamp is the sonar's own (the `#MRZ` header time); its position is the
//! `#MRZ`'s own, or else the last `#SPO` fix. Nothing a datagram holds can stop the driver:
//! malformed or truncated datagrams, duplicates, partitions out of order and pings whose
//! partitions never all arrive (dropped after `assembly.partition-timeout-ms`) are counted,
//! logged in a periodic status line and at exit. Only SIGTERM and SIGINT stop it (a signal
//! that merely interrupts a receive is retried).
#![allow(
    clippy::print_stdout,
    reason = "a command-line tool that reports its counts on stdout at exit"
)]

use anyhow::Context as _;
use clap::Parser;
use client::publisher::PingPublisher;
use shared::config::kongsberg::KongsbergConfig;
use shared::wire;
use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use swathclean_formats::sonar::kmall::{MrzAssembler, MrzPing, RxFans, decode_spo};
use swathclean_formats::sonar::{LocalFrame, RawPing};

use crate::partition::mrz_partition;

/// Receive `.kmall` datagrams of a Kongsberg processing unit over UDP and publish each ping
/// on `<prefix>/sonar/frames` for `swathclean serve`.
///
/// Settings come from `--config FILE` (see deploy/config/kongsberg.toml); the flags below
/// override the file. Counts of what was received, reassembled, published and refused are
/// logged every `status.every-ms` and printed at exit.
#[derive(Debug, Parser)]
#[command(name = "swathclean-kongsberg", version)]
struct Args {
    /// The driver's config (TOML); the defaults without it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Address to listen on, or a multicast group to join (overrides `udp.address`).
    #[arg(long)]
    address: Option<IpAddr>,
    /// UDP port (overrides `udp.port`).
    #[arg(long)]
    port: Option<u16>,
    /// Local interface address for an IPv4 multicast group (overrides `udp.interface`).
    #[arg(long)]
    interface: Option<Ipv4Addr>,
    /// iceoryx2 namespace of the pipeline (overrides `ipc.prefix`).
    #[arg(long)]
    prefix: Option<String>,
    /// iceoryx2 config file (overrides `ipc.iceoryx2-config`).
    #[arg(long, value_name = "FILE")]
    iceoryx2_config: Option<PathBuf>,
    /// Drop a ping whose partitions are not all in this long after its first, milliseconds
    /// (overrides `assembly.partition-timeout-ms`).
    #[arg(long)]
    partition_timeout_ms: Option<u64>,
    /// Log the counters every this long, milliseconds (overrides `status.every-ms`).
    #[arg(long)]
    status_every_ms: Option<u64>,
    /// Exit after publishing this many pings (for tests).
    #[arg(long)]
    max_pings: Option<u64>,
    /// Exit once no datagram has arrived for this long after the first one, milliseconds
    /// (for tests; partial pings still held then count as incomplete).
    #[arg(long)]
    idle_exit_ms: Option<u64>,
    /// Write the final counts here (`name = value` lines).
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
    /// Check the config and the flags, print the settings and exit.
    #[arg(long)]
    check: bool,
}

/// Entry point of `swathclean-kongsberg` (the binary and the tests' shim both call it).
pub fn main() -> ExitCode {
    client::process::init_logging();
    crate::exit_code("swathclean-kongsberg", run(Args::parse()))
}

/// What the driver has received and done.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriverCounts {
    /// UDP datagrams received.
    pub datagrams: u64,
    /// Well-framed `#MRZ` datagrams or partitions received.
    pub mrz_partitions: u64,
    /// `#SPO` position fixes decoded.
    pub positions: u64,
    /// Well-framed datagrams of other types, ignored.
    pub ignored: u64,
    /// Datagrams refused: bad framing (truncated on the way included), inconsistent partition
    /// numbers, or a body that does not decode.
    pub malformed: u64,
    /// Partitions, or whole pings, received a second time, ignored.
    pub duplicates: u64,
    /// `#MRZ` partitions that arrived after one later in (ping time, rx fan, partition number).
    pub out_of_order: u64,
    /// `#MRZ` complete (all their partitions in): one per ping, or one per rx fan.
    pub pings_complete: u64,
    /// Pings dropped with partitions missing: timed out, pushed out by newer partial pings, or
    /// still partial at exit.
    pub pings_incomplete: u64,
    /// Pings published on the frames topic.
    pub pings_published: u64,
    /// Pings the publisher could not send (counted by it too).
    pub publish_failed: u64,
    /// Complete pings older than the one published before them (published all the same).
    pub pings_time_reversed: u64,
    /// Pings positioned by the last `#SPO` fix because their `#MRZ` had no position.
    pub pings_positioned_by_spo: u64,
    /// Pings without any position (published with a NaN origin: the service marks their
    /// beams invalid).
    pub pings_without_position: u64,
    /// Receive calls that failed other than by a timeout or an interrupting signal.
    pub receive_errors: u64,
}

impl DriverCounts {
    /// Every count by name, in a fixed order.
    pub fn named(&self) -> [(&'static str, u64); 15] {
        [
            ("datagrams", self.datagrams),
            ("mrz_partitions", self.mrz_partitions),
            ("positions", self.positions),
            ("ignored", self.ignored),
            ("malformed", self.malformed),
            ("duplicates", self.duplicates),
            ("out_of_order", self.out_of_order),
            ("pings_complete", self.pings_complete),
            ("pings_incomplete", self.pings_incomplete),
            ("pings_published", self.pings_published),
            ("publish_failed", self.publish_failed),
            ("pings_time_reversed", self.pings_time_reversed),
            ("pings_positioned_by_spo", self.pings_positioned_by_spo),
            ("pings_without_position", self.pings_without_position),
            ("receive_errors", self.receive_errors),
        ]
    }
}

/// Whole pings remembered to recognise a repeated unpartitioned `#MRZ`.
const RECENT_PINGS: usize = 32;

/// The driver's handling of datagrams, without sockets or IPC: datagrams in, complete and
/// positioned pings out, everything counted.
///
/// The `#MRZ` of the rx fans of one ping (rxFansPerPing > 1, a dual-head EM2040) are merged
/// into one ping by the formats crate's `RxFans`, as the file reader merges them; a ping whose
/// fans do not all arrive within the partition timeout is published with those that did.
pub struct Receiver {
    assembler: MrzAssembler,
    fans: RxFans,
    /// When the fans held now started to arrive.
    fans_since: Option<u64>,
    timeout_ns: u64,
    /// (header time, rx fan, partition number) of the latest partition in order.
    latest: Option<(u64, u8, u16)>,
    /// Header time and rx fan of the pings completed lately.
    recent: VecDeque<(u64, u8, u8)>,
    last_fix: Option<(f64, f64)>,
    last_time_ns: Option<u64>,
    counts: DriverCounts,
}

impl Receiver {
    /// A receiver dropping partial pings `partition_timeout` after their first partition,
    /// holding at most `max_pending` of them.
    pub fn new(partition_timeout: Duration, max_pending: usize) -> Self {
        let timeout_ns = u64::try_from(partition_timeout.as_nanos()).unwrap_or(u64::MAX);
        Self {
            assembler: MrzAssembler::new(timeout_ns).with_max_pending(max_pending),
            fans: RxFans::default(),
            fans_since: None,
            timeout_ns,
            latest: None,
            recent: VecDeque::new(),
            last_fix: None,
            last_time_ns: None,
            counts: DriverCounts::default(),
        }
    }

    /// The counts so far, the assembler's included.
    pub fn counts(&self) -> DriverCounts {
        let stats = self.assembler.stats();
        DriverCounts {
            pings_incomplete: stats.expired + stats.evicted,
            duplicates: self.counts.duplicates + stats.duplicates,
            ..self.counts
        }
    }

    /// Partial pings held.
    pub fn pending(&self) -> usize {
        self.assembler.pending()
    }

    /// Takes one datagram received at `now_ns` (a monotonic clock); returns the pings it
    /// completes, positioned (none, one, or an unfinished ping of rx fans and this one).
    pub fn push(&mut self, datagram: &[u8], now_ns: u64) -> Vec<RawPing> {
        self.counts.datagrams += 1;
        let mut pings = Vec::new();
        if let Some(mrz) = self.take(datagram, now_ns) {
            let merged = self.fans.add(&mrz);
            pings.extend(merged.into_iter().map(|p| self.positioned(p)));
            if self.fans.is_empty() {
                self.fans_since = None;
            } else {
                self.fans_since.get_or_insert(now_ns);
            }
        }
        pings.extend(self.expire(now_ns));
        pings
    }

    /// Drops partial pings past the timeout at `now_ns`; returns a ping of rx fans that waited
    /// past it for its other fans, with those it has.
    pub fn expire(&mut self, now_ns: u64) -> Option<RawPing> {
        let dropped = self.assembler.expire(now_ns);
        if dropped > 0 {
            tracing::warn!(dropped, "partial pings timed out");
        }
        let waited = self
            .fans_since
            .is_some_and(|t| now_ns.saturating_sub(t) > self.timeout_ns);
        if waited { self.flush_fans() } else { None }
    }

    /// Drops every partial ping (at exit); returns how many there were, and the ping of rx
    /// fans still held, if any.
    pub fn expire_all(&mut self) -> (usize, Option<RawPing>) {
        (self.assembler.expire(u64::MAX), self.flush_fans())
    }

    fn flush_fans(&mut self) -> Option<RawPing> {
        self.fans_since = None;
        let ping = self.fans.flush()?;
        Some(self.positioned(ping))
    }

    /// Counts a published ping, or one the publisher refused.
    pub fn note_published(&mut self, ok: bool) {
        if ok {
            self.counts.pings_published += 1;
        } else {
            self.counts.publish_failed += 1;
        }
    }

    /// Counts a failed receive call.
    pub fn note_receive_error(&mut self) {
        self.counts.receive_errors += 1;
    }

    fn take(&mut self, datagram: &[u8], now_ns: u64) -> Option<MrzPing> {
        let n = datagram.len();
        let framed = n >= 24
            && datagram.get(..4) == Some((n as u32).to_le_bytes().as_slice())
            && datagram.get(n - 4..) == Some((n as u32).to_le_bytes().as_slice())
            && datagram[4] == b'#';
        if !framed {
            self.counts.malformed += 1;
            tracing::debug!(bytes = n, "datagram with bad framing");
            return None;
        }
        match &datagram[4..8] {
            b"#MRZ" => self.mrz(datagram, now_ns),
            b"#SPO" => {
                match decode_spo(datagram) {
                    Ok(fix) if fix.lat_deg.is_finite() && fix.lon_deg.is_finite() => {
                        self.counts.positions += 1;
                        self.last_fix = Some((fix.lat_deg, fix.lon_deg));
                    }
                    Ok(_) => self.counts.ignored += 1,
                    Err(what) => {
                        self.counts.malformed += 1;
                        tracing::debug!(%what, "#SPO refused");
                    }
                }
                None
            }
            _ => {
                self.counts.ignored += 1;
                None
            }
        }
    }

    fn mrz(&mut self, datagram: &[u8], now_ns: u64) -> Option<MrzPing> {
        self.counts.mrz_partitions += 1;
        if let Some((_, part)) = mrz_partition(datagram) {
            // The rx fan is in every partition from version 3 on (the common part is repeated),
            // so the partitions of a ping's two fans, sent one fan after the other, are in
            // order; before version 3 only the first partition has it.
            let fan = match datagram.get(29) {
                Some(&fan) if datagram[8] >= 3 => fan,
                _ => 0,
            };
            let key = (header_time_ns(datagram), fan, part);
            match self.latest {
                Some(latest) if key < latest => self.counts.out_of_order += 1,
                _ => self.latest = Some(key),
            }
        }
        let mrz = match self.assembler.push_mrz(datagram, now_ns) {
            Ok(Some(mrz)) => mrz,
            Ok(None) => return None,
            Err(e) => {
                self.counts.malformed += 1;
                tracing::debug!(error = %e, "#MRZ refused");
                return None;
            }
        };
        let key = (mrz.time_ns, mrz.system_id, mrz.rx_fan_index);
        if self.recent.contains(&key) {
            self.counts.duplicates += 1;
            return None;
        }
        if self.recent.len() == RECENT_PINGS {
            self.recent.pop_front();
        }
        self.recent.push_back(key);
        self.counts.pings_complete += 1;
        Some(mrz)
    }

    fn positioned(&mut self, mut ping: RawPing) -> RawPing {
        if !(ping.lat_deg.is_finite() && ping.lon_deg.is_finite()) {
            match self.last_fix {
                Some((lat, lon)) => {
                    (ping.lat_deg, ping.lon_deg) = (lat, lon);
                    self.counts.pings_positioned_by_spo += 1;
                }
                None => self.counts.pings_without_position += 1,
            }
        }
        if self.last_time_ns.is_some_and(|t| ping.time_ns < t) {
            self.counts.pings_time_reversed += 1;
        }
        self.last_time_ns = Some(ping.time_ns);
        ping
    }
}

/// The header time of a `.kmall` datagram at least 20 bytes long, ns since the epoch.
fn header_time_ns(d: &[u8]) -> u64 {
    let word = |at: usize| u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]]);
    u64::from(word(12)) * 1_000_000_000 + u64::from(word(16))
}

/// The wire form of a georeferenced ping: the same fields as `service::frame::WireFrame`
/// carries, through the wire types' own constructors.
fn wire_ping(
    frame: &mut LocalFrame,
    raw: &RawPing,
    session_id: u64,
    seq: u64,
) -> (wire::PingHeader, Vec<wire::Beam>) {
    let ping = frame.ping(raw, seq);
    let h = &ping.header;
    let header = wire::PingHeader {
        heading_rad: h.heading_rad,
        ..wire::PingHeader::new(
            session_id,
            seq,
            h.time_ns,
            [h.origin_x_m, h.origin_y_m, h.origin_z_m],
        )
    };
    let beams = ping
        .beams
        .iter()
        .map(|b| wire::Beam {
            intensity: b.intensity,
            quality: b.quality,
            ..wire::Beam::new(b.beam, b.across_m, [b.dx_m, b.dy_m, b.dz_m])
        })
        .collect();
    (header, beams)
}

/// Publishes one ping, numbered by the pings published before it, and counts it.
fn publish(
    publisher: &mut PingPublisher,
    receiver: &mut Receiver,
    frame: &mut LocalFrame,
    raw: &RawPing,
    session_id: u64,
) {
    let seq = receiver.counts().pings_published;
    let (header, beams) = wire_ping(frame, raw, session_id, seq);
    let sent = publisher.publish(&header, &beams);
    if let Err(e) = &sent {
        tracing::warn!(seq, error = %e, "ping not published");
    }
    receiver.note_published(sent.is_ok());
}

/// The config of the file, if any, with the flags on top, validated.
fn settings(args: &Args) -> anyhow::Result<KongsbergConfig> {
    let mut config = match &args.config {
        Some(path) => KongsbergConfig::load(path)?,
        None => {
            tracing::info!("no --config: the defaults and the flags");
            KongsbergConfig::default()
        }
    };
    if let Some(address) = args.address {
        config.udp.address = address;
    }
    if let Some(port) = args.port {
        config.udp.port = port;
    }
    if let Some(interface) = args.interface {
        config.udp.interface = interface;
    }
    if let Some(prefix) = &args.prefix {
        config.ipc.prefix.clone_from(prefix);
    }
    if let Some(path) = &args.iceoryx2_config {
        config.ipc.iceoryx2_config.clone_from(path);
    }
    if let Some(ms) = args.partition_timeout_ms {
        config.assembly.partition_timeout_ms = ms;
    }
    if let Some(ms) = args.status_every_ms {
        config.status.every_ms = ms;
    }
    config.validate()?;
    Ok(config)
}

/// Binds the socket with the receive buffer asked for, and joins the group of a multicast
/// address (beside any other listener of the group on this host).
fn listen(config: &KongsbergConfig) -> anyhow::Result<UdpSocket> {
    use socket2::{Domain, Protocol, Socket, Type};
    let udp = &config.udp;
    let at = SocketAddr::new(udp.address, udp.port);
    let socket = Socket::new(Domain::for_address(at), Type::DGRAM, Some(Protocol::UDP))
        .context("creating a UDP socket")?;
    if udp.address.is_multicast() {
        socket
            .set_reuse_address(true)
            .context("setting SO_REUSEADDR")?;
    }
    if let Err(e) = socket.set_recv_buffer_size(udp.receive_buffer_bytes) {
        tracing::warn!(error = %e, "the receive buffer size was refused");
    }
    let granted = socket.recv_buffer_size().unwrap_or(0);
    // Linux reports twice what it grants (the rest is its bookkeeping).
    if granted < udp.receive_buffer_bytes {
        tracing::warn!(
            asked = udp.receive_buffer_bytes,
            granted,
            "receive buffer smaller than asked (net.core.rmem_max)"
        );
    }
    socket
        .bind(&at.into())
        .with_context(|| format!("binding UDP {at}"))?;
    let socket = UdpSocket::from(socket);
    match udp.address {
        IpAddr::V4(group) if group.is_multicast() => socket
            .join_multicast_v4(&group, &udp.interface)
            .with_context(|| format!("joining multicast group {group} on {}", udp.interface))?,
        IpAddr::V6(group) if group.is_multicast() => socket
            .join_multicast_v6(&group, 0)
            .with_context(|| format!("joining multicast group {group}"))?,
        _ => {}
    }
    // A short timeout so that the partition timeout, the status line and a stop request are
    // served while the sonar is silent.
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .context("setting the socket's read timeout")?;
    tracing::info!(receive_buffer_bytes = granted, "socket ready");
    Ok(socket)
}

fn run(args: Args) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let config = settings(&args)?;
    if args.check {
        println!("swathclean-kongsberg: config ok: {config:?}");
        return Ok(());
    }
    client::process::watch_termination().map_err(anyhow::Error::msg)?;
    let socket = listen(&config)?;
    let mut publisher = PingPublisher::create(&config.ipc, "swathclean-kongsberg")?;
    // A new session per start, as fake-sonar draws one.
    let session_id: u64 = (client::process::now_ns() ^ (u64::from(std::process::id()) << 40)) | 1;
    let local = socket
        .local_addr()
        .context("reading the socket's address")?;
    tracing::info!(
        %local,
        prefix = config.ipc.prefix,
        partition_timeout_ms = config.assembly.partition_timeout_ms,
        session_id,
        "listening"
    );

    let start = Instant::now();
    let clock = || u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
    let mut receiver = Receiver::new(
        Duration::from_millis(config.assembly.partition_timeout_ms),
        config.assembly.max_pending,
    );
    let mut frame = LocalFrame::default();
    let status_every = Duration::from_millis(config.status.every_ms);
    let mut next_status = Instant::now() + status_every;
    let mut last_datagram: Option<Instant> = None;
    let mut buffer = vec![0u8; 1 << 16];
    let why = loop {
        if client::process::termination_requested() {
            break "signal";
        }
        if args
            .max_pings
            .is_some_and(|n| receiver.counts().pings_published >= n)
        {
            break "max pings";
        }
        if let (Some(ms), Some(last)) = (args.idle_exit_ms, last_datagram)
            && last.elapsed() >= Duration::from_millis(ms)
        {
            break "idle";
        }
        if Instant::now() >= next_status {
            next_status += status_every;
            let c = receiver.counts();
            tracing::info!(
                datagrams = c.datagrams,
                pings_published = c.pings_published,
                pings_incomplete = c.pings_incomplete,
                malformed = c.malformed,
                duplicates = c.duplicates,
                out_of_order = c.out_of_order,
                pending = receiver.pending(),
                "status"
            );
        }
        match socket.recv_from(&mut buffer) {
            Ok((n, _)) => {
                last_datagram = Some(Instant::now());
                for raw in receiver.push(&buffer[..n], clock()) {
                    publish(&mut publisher, &mut receiver, &mut frame, &raw, session_id);
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                if let Some(raw) = receiver.expire(clock()) {
                    publish(&mut publisher, &mut receiver, &mut frame, &raw, session_id);
                }
            }
            Err(e) => {
                receiver.note_receive_error();
                tracing::error!(error = %e, "receiving a datagram failed");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    };
    let (left, fans) = receiver.expire_all();
    if let Some(raw) = fans {
        publish(&mut publisher, &mut receiver, &mut frame, &raw, session_id);
    }
    if left > 0 {
        tracing::warn!(left, "partial pings dropped at exit");
    }
    let counts = receiver.counts();
    tracing::info!(why, "stopping");
    let named = counts.named();
    if let Some(path) = &args.summary {
        crate::summary::write(path, &named)?;
    }
    println!(
        "swathclean-kongsberg: stopped ({why}), session {session_id:#x}: {}",
        crate::summary::line(&named)
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inject::{Every, FaultPlan, Injector};
    use crate::partition::{KmallDatagrams, split_mrz, test_file};

    fn file() -> Vec<Vec<u8>> {
        let bytes = std::fs::read(test_file()).expect("readable");
        KmallDatagrams::new(&bytes[..])
            .collect::<Result<_, _>>()
            .expect("frames")
    }

    /// Sends the file split at `max_bytes` through `plan`, then into a receiver; returns what
    /// the injector did, the receiver's counts and the pings.
    fn check(
        max_bytes: usize,
        plan: FaultPlan,
    ) -> (crate::inject::FaultCounts, DriverCounts, Vec<RawPing>) {
        let mut injector = Injector::new(plan);
        let mut sent = Vec::new();
        for d in file() {
            if &d[4..8] == b"#MRZ" {
                for p in split_mrz(&d, max_bytes).expect("splits") {
                    injector.push(p, true, &mut sent);
                }
            } else {
                injector.push(d, false, &mut sent);
            }
        }
        injector.finish(&mut sent);
        let mut receiver = Receiver::new(Duration::from_nanos(1_000), 8);
        let mut pings = Vec::new();
        for (i, d) in sent.iter().enumerate() {
            pings.extend(receiver.push(d, i as u64));
        }
        pings.extend(receiver.expire_all().1);
        (injector.counts(), receiver.counts(), pings)
    }

    #[test]
    fn a_clean_stream_gives_every_ping_of_the_file() {
        let (_, counts, pings) = check(18_000, FaultPlan::default());
        let mut reader = swathclean_formats::sonar::kmall::KmallReader::new(
            std::fs::File::open(test_file()).expect("readable"),
        );
        let from_file: Vec<RawPing> = reader.by_ref().collect::<Result<_, _>>().expect("reads");
        assert_eq!(pings, from_file, "the same pings as the file reader's");
        assert_eq!(
            counts,
            DriverCounts {
                datagrams: 25 * 5 + 11,
                mrz_partitions: 125,
                positions: 2,
                ignored: 9,
                pings_complete: 25,
                ..DriverCounts::default()
            }
        );
    }

    #[test]
    fn injected_faults_are_counted_as_injected() {
        for plan in [
            FaultPlan {
                drop: Every::Nth(11),
                duplicate: Every::Nth(7),
                reorder: Every::Nth(5),
                truncate: Every::Nth(19),
                seed: 0,
            },
            FaultPlan {
                drop: Every::Fraction(0.05),
                duplicate: Every::Fraction(0.1),
                reorder: Every::Fraction(0.1),
                truncate: Every::Fraction(0.02),
                seed: 3,
            },
        ] {
            let (done, counts, pings) = check(18_000, plan);
            assert!(
                done.dropped > 0 && done.duplicated > 0 && done.reordered > 0,
                "{done:?}"
            );
            assert_eq!(counts.pings_incomplete, done.pings_incomplete, "{plan:?}");
            assert_eq!(counts.duplicates, done.duplicated, "{plan:?}");
            assert_eq!(counts.out_of_order, done.reordered, "{plan:?}");
            assert_eq!(counts.malformed, done.truncated, "{plan:?}");
            assert_eq!(counts.pings_complete, 25 - done.pings_incomplete);
            assert_eq!(pings.len() as u64, counts.pings_complete);
        }
    }

    #[test]
    fn garbage_is_counted_and_whole_pings_repeated_are_duplicates() {
        let mut receiver = Receiver::new(Duration::from_secs(1), 8);
        let whole = file()
            .into_iter()
            .find(|d| &d[4..8] == b"#MRZ")
            .expect("an MRZ");
        assert!(receiver.push(b"", 0).is_empty());
        assert!(receiver.push(&[0xAB; 100], 0).is_empty());
        let mut lying = whole.clone();
        lying[0] ^= 1;
        assert!(receiver.push(&lying, 0).is_empty());
        let mut bad_partition = whole.clone();
        bad_partition[22] = 9;
        assert!(receiver.push(&bad_partition, 0).is_empty());
        assert_eq!(receiver.push(&whole, 0).len(), 1);
        assert!(receiver.push(&whole, 0).is_empty());
        let c = receiver.counts();
        assert_eq!(
            (c.datagrams, c.malformed, c.duplicates, c.pings_complete),
            (6, 4, 1, 1)
        );
    }

    #[test]
    fn a_ping_without_a_position_takes_the_last_fix() {
        let datagrams = file();
        let spo = datagrams
            .iter()
            .find(|d| &d[4..8] == b"#SPO")
            .expect("an SPO");
        let mrz = datagrams
            .iter()
            .find(|d| &d[4..8] == b"#MRZ")
            .expect("an MRZ");
        let fix = decode_spo(spo).expect("decodes");
        let mut no_position = swathclean_formats::sonar::kmall::decode_mrz(mrz).expect("decodes");
        no_position.latitude_deg = f64::NAN;
        no_position.longitude_deg = f64::NAN;
        let mut receiver = Receiver::new(Duration::from_secs(1), 8);
        let ping = receiver.positioned(no_position.to_raw_ping());
        assert!(ping.lat_deg.is_nan());
        receiver.push(spo, 0);
        let ping = receiver.positioned(no_position.to_raw_ping());
        assert_eq!((ping.lat_deg, ping.lon_deg), (fix.lat_deg, fix.lon_deg));
        let c = receiver.counts();
        assert_eq!(
            (c.pings_without_position, c.pings_positioned_by_spo),
            (1, 1)
        );
    }

    /// Two copies of a real MRZ posing as the two rx fans of one ping, in partitions, the
    /// starboard fan first: one ping of 1024 beams. A lone fan is published with what it has
    /// once the partition timeout has passed.
    #[test]
    fn rx_fans_are_merged_into_one_ping() {
        let whole = file()
            .into_iter()
            .find(|d| &d[4..8] == b"#MRZ")
            .expect("an MRZ");
        let fan = |index: u8| {
            let mut d = whole.clone();
            d[28] = 2; // rxFansPerPing
            d[29] = index; // rxFanIndex
            split_mrz(&d, 18_000).expect("splits")
        };
        let mut receiver = Receiver::new(Duration::from_nanos(100), 8);
        let mut pings = Vec::new();
        for p in fan(0).iter().chain(&fan(1)) {
            pings.extend(receiver.push(p, 0));
        }
        assert_eq!(pings.len(), 1);
        assert_eq!(
            receiver.counts().out_of_order,
            0,
            "one fan after the other is in order"
        );
        let mut receiver = Receiver::new(Duration::from_nanos(100), 8);
        let mut pings = Vec::new();
        for p in fan(1).iter().chain(&fan(0)) {
            pings.extend(receiver.push(p, 0));
        }
        assert_eq!(pings.len(), 1);
        assert!(
            pings[0].beams.iter().map(|b| b.beam).eq(0..1024),
            "in fan order"
        );

        let mut later = fan(0);
        for p in &mut later {
            p[16] ^= 1; // another header time: another ping
        }
        for p in &later {
            assert!(
                receiver.push(p, 1_000).is_empty(),
                "waits for the other fan"
            );
        }
        assert!(receiver.expire(1_050).is_none());
        let lone = receiver.expire(1_101).expect("published after the timeout");
        assert_eq!(lone.beams.len(), 512);
        assert_eq!(receiver.counts().pings_complete, 3);
    }
}
