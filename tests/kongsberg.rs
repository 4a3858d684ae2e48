//! The Kongsberg driver as real processes: `it-kmall-replay` sends the EM2040 `.kmall` file of
//! `shared/realdata` over loopback UDP to `it-kongsberg`, which publishes its pings into
//! `it-service` (swathclean serve), and `it-tile-tap` reads the tiles; each run under its own
//! iceoryx2 prefix and UDP port. A clean run puts every ping of the file in a tile; a run with
//! partitions dropped, truncated, duplicated and reordered on purpose shows the driver counting
//! exactly what the replay did. Every wait is on a count or an exit, with a generous deadline.

use client::subscriber::StatusSubscriber;
use shared::config::IpcConfig;
use std::path::PathBuf;
use tests::procs::{ChildGuard, LONG, TestPipeline, args, wait_for, wait_status};

const SERVICE: &str = env!("CARGO_BIN_EXE_it-service");
const TAP: &str = env!("CARGO_BIN_EXE_it-tile-tap");
const DRIVER: &str = env!("CARGO_BIN_EXE_it-kongsberg");
const REPLAY: &str = env!("CARGO_BIN_EXE_it-kmall-replay");

/// Pings in the file.
const PINGS: u64 = 25;

fn kmall_file() -> PathBuf {
    crate::realdata::realdata("em2040-kmall").join("em2040.kmall")
}

/// A UDP port nobody uses now: the kernel's choice for port 0, released at once.
fn free_port() -> u16 {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.local_addr().unwrap().port()
}

/// A `name = value` file the driver or the replay wrote with `--summary`.
fn counts(p: &TestPipeline, name: &str) -> toml::Table {
    let text = std::fs::read_to_string(p.path(name)).unwrap();
    toml::from_str(&text).unwrap()
}

fn count(table: &toml::Table, key: &str) -> u64 {
    let value = table.get(key).and_then(toml::Value::as_integer);
    u64::try_from(value.unwrap_or_else(|| panic!("{key} in {table:?}"))).unwrap()
}

/// The service, with blocks of 16 pings, and a status subscriber that has seen it up.
fn service(p: &TestPipeline) -> (ChildGuard, StatusSubscriber) {
    let config = p.service_config(16, 4);
    let service = ChildGuard::spawn(
        "service",
        SERVICE,
        &args(&["serve", "--config", config.to_str().unwrap()]),
        &p.dir,
    );
    let mut status = StatusSubscriber::create(&IpcConfig::with_prefix(&p.prefix), "test").unwrap();
    wait_status(&mut status, "the service's first status", |_| true);
    (service, status)
}

/// The driver on 127.0.0.1 `port`, exiting 3 s after the last datagram, once it listens.
fn driver(p: &TestPipeline, port: u16) -> ChildGuard {
    driver_with(p, port, &[])
}

/// The driver on `port` with `extra` flags (`--address` is 127.0.0.1 unless given there).
fn driver_with(p: &TestPipeline, port: u16, extra: &[&str]) -> ChildGuard {
    let mut list = args(extra);
    if !extra.contains(&"--address") {
        list.extend(args(&["--address", "127.0.0.1"]));
    }
    let mut driver = ChildGuard::spawn(
        "driver",
        DRIVER,
        &[
            list,
            args(&[
                "--prefix",
                &p.prefix,
                "--port",
                &port.to_string(),
                "--partition-timeout-ms",
                "1000",
                "--idle-exit-ms",
                "3000",
                "--summary",
                p.path("driver.toml").to_str().unwrap(),
            ]),
        ]
        .concat(),
        &p.dir,
    );
    wait_for("the driver to listen", LONG, || {
        let log = std::fs::read_to_string(p.path("driver.log")).unwrap_or_default();
        assert!(
            driver.running(),
            "the driver exited before listening: {log}"
        );
        log.contains("listening")
    });
    driver
}

/// Replays the file to 127.0.0.1 `port` in partitions of at most 18 kB (five per ping), with
/// `faults`; waits for it to finish.
fn replay(p: &TestPipeline, port: u16, faults: &[&str]) {
    replay_to(p, &format!("127.0.0.1:{port}"), faults);
}

/// Replays the file to `to` (ADDR:PORT) as `replay` does, with `extra` flags.
fn replay_to(p: &TestPipeline, to: &str, extra: &[&str]) {
    let mut list = args(&[
        kmall_file().to_str().unwrap(),
        "--to",
        to,
        "--max-datagram-bytes",
        "18000",
        "--gap-ms",
        "2",
        "--summary",
        p.path("replay.toml").to_str().unwrap(),
    ]);
    list.extend(args(extra));
    let mut replay = ChildGuard::spawn("replay", REPLAY, &list, &p.dir);
    assert!(replay.wait(LONG).success(), "kmall-replay exits 0");
}

#[test]
fn every_ping_of_a_kmall_file_sent_over_udp_ends_in_a_tile() {
    let p = TestPipeline::new("kongsberg");
    let (mut service, _status) = service(&p);
    let mut tap = ChildGuard::spawn(
        "tap",
        TAP,
        &args(&[
            "--prefix",
            &p.prefix,
            "--quiet",
            "--idle-timeout-s",
            "600",
            "--expect-pings",
            &PINGS.to_string(),
            "--summary",
            p.path("tap-summary.json").to_str().unwrap(),
        ]),
        &p.dir,
    );
    let port = free_port();
    let mut driver = driver(&p, port);
    replay(&p, port, &[]);
    assert!(driver.wait(LONG).success(), "the driver exits 0 when idle");
    assert!(tap.wait(LONG).success(), "tile-tap saw every expected ping");
    assert!(service.stop(LONG).is_some_and(|s| s.success()));

    let sent = counts(&p, "replay.toml");
    let got = counts(&p, "driver.toml");
    assert_eq!(count(&sent, "mrz"), PINGS);
    assert_eq!(count(&sent, "mrz_partitions"), 5 * PINGS);
    assert_eq!(
        count(&sent, "sent"),
        5 * PINGS + 11,
        "the partitions and 11 other datagrams"
    );
    assert_eq!(
        count(&got, "datagrams"),
        count(&sent, "sent"),
        "nothing lost on loopback"
    );
    for key in [
        "malformed",
        "duplicates",
        "out_of_order",
        "pings_incomplete",
    ] {
        assert_eq!(count(&got, key), 0, "{key}");
    }
    assert_eq!(count(&got, "pings_published"), PINGS);
    assert_eq!(count(&got, "positions"), 2, "the file's two #SPO");
    let tap: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p.path("tap-summary.json")).unwrap())
            .unwrap();
    assert_eq!(tap["pings_in_tiles"], PINGS, "{tap}");
    assert_eq!(tap["pings_received"], PINGS, "{tap}");
    assert_eq!(tap["pings_rejected"], 0, "{tap}");
    assert_eq!(tap["tiles_missed"], 0, "{tap}");
}

#[test]
fn the_driver_counts_exactly_the_faults_the_replay_injected() {
    let p = TestPipeline::new("kongsberg-faults");
    let (mut service, mut status) = service(&p);
    let port = free_port();
    let mut driver = driver(&p, port);
    replay(
        &p,
        port,
        &[
            "--drop-every",
            "11",
            "--truncate-every",
            "19",
            "--duplicate-every",
            "7",
            "--reorder-every",
            "5",
        ],
    );
    assert!(driver.wait(LONG).success(), "the driver exits 0 when idle");
    let sent = counts(&p, "replay.toml");
    let got = counts(&p, "driver.toml");
    eprintln!("replay: {sent:?}\ndriver: {got:?}");
    assert_eq!(
        count(&got, "datagrams"),
        count(&sent, "sent"),
        "nothing lost on loopback"
    );
    let injected = count(&sent, "pings_incomplete");
    // Every Nth of the 125 partitions, so the figures of tests/FAULTS.md.
    let done = [
        "dropped",
        "truncated",
        "duplicated",
        "reordered",
        "pings_incomplete",
        "sent",
    ];
    assert_eq!(done.map(|key| count(&sent, key)), [11, 6, 15, 15, 15, 140]);
    assert_eq!(count(&got, "pings_incomplete"), injected, "pings timed out");
    assert_eq!(count(&got, "malformed"), count(&sent, "truncated"));
    assert_eq!(count(&got, "duplicates"), count(&sent, "duplicated"));
    assert_eq!(count(&got, "out_of_order"), count(&sent, "reordered"));
    assert_eq!(count(&got, "pings_complete"), PINGS - injected);
    assert_eq!(count(&got, "pings_published"), PINGS - injected);

    // Every published ping is in a tile; the service saw one session without a gap.
    let published = PINGS - injected;
    let s = wait_status(&mut status, "every published ping in a tile", |s| {
        s.pings_in_tiles == published
    });
    assert_eq!(
        (
            s.pings_received,
            s.sessions,
            s.sequence_gaps,
            s.time_reversals
        ),
        (published, 1, 0, 0)
    );
    assert_eq!(s.rejected_malformed + s.rejected_out_of_order, 0);
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
}

#[test]
fn the_driver_joins_a_multicast_group() {
    let p = TestPipeline::new("kongsberg-multicast");
    let port = free_port();
    // A group of the organisation-local scope, on the loopback interface only.
    let group = "239.255.28.3";
    let mut driver = driver_with(&p, port, &["--address", group, "--interface", "127.0.0.1"]);
    replay_to(
        &p,
        &format!("{group}:{port}"),
        &["--multicast-interface", "127.0.0.1"],
    );
    assert!(driver.wait(LONG).success(), "the driver exits 0 when idle");
    let got = counts(&p, "driver.toml");
    assert_eq!(
        count(&got, "datagrams"),
        count(&counts(&p, "replay.toml"), "sent")
    );
    assert_eq!(count(&got, "pings_published"), PINGS);
}

#[test]
fn a_stopped_and_continued_driver_runs_on_and_sigterm_stops_it() {
    let p = TestPipeline::new("kongsberg-signals");
    let mut driver = driver_with(&p, free_port(), &["--status-every-ms", "100"]);
    wait_for("a status line", LONG, || {
        std::fs::read_to_string(p.path("driver.log")).is_ok_and(|log| log.contains(" status "))
    });
    driver.stop_and_continue();
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert!(
        driver.running(),
        "SIGSTOP and SIGCONT do not end the driver"
    );
    driver.terminate();
    assert!(driver.wait(LONG).success(), "SIGTERM ends it with 0");
    let log = std::fs::read_to_string(p.path("driver.log")).unwrap();
    assert!(log.contains("stopped (signal)"), "{log}");
    assert_eq!(count(&counts(&p, "driver.toml"), "datagrams"), 0);
}
