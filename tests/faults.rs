//! Faults and overload as real processes over real iceoryx2 shared memory (issue 6): the service
//! killed and restarted, a tile subscriber killed and one that does not read, more pings than
//! the workers can clean, and the modes of the shared-memory files. Each test runs under its own
//! prefix. The assertions are on counts and accounting, never on durations; where an outcome
//! needs the machine to be slower at one thing than another, the margin is stated.

use crate::pipeline::{service_with, summary};
use client::subscriber::{StatusSubscriber, TileEvent, TileSubscriber};
use iceoryx2::prelude::*;
use shared::config::{IpcConfig, qos};
use shared::wire::{ServiceStatus, stop_reason};
use std::path::Path;
use std::time::Duration;
use tests::procs::{ChildGuard, Driver, LONG, TestPipeline, args, wait_for, wait_status};

const SERVICE: &str = env!("CARGO_BIN_EXE_it-service");
const SONAR: &str = env!("CARGO_BIN_EXE_it-fake-sonar");
const TAP: &str = env!("CARGO_BIN_EXE_it-tile-tap");

/// `fake-sonar` publishing `scene` once the service is up, with `extra` arguments.
fn sonar(p: &TestPipeline, name: &str, scene: &Path, extra: &[&str]) -> ChildGuard {
    let mut list = args(&["--prefix", &p.prefix, "--scene", scene.to_str().unwrap()]);
    list.extend(args(&["--wait-service", "--wait-timeout-s", "600"]));
    list.extend(args(extra));
    ChildGuard::spawn(name, SONAR, &list, &p.dir)
}

/// `tile-tap` writing `<name>-summary.json`, with `extra` arguments.
fn tap(p: &TestPipeline, name: &str, extra: &[&str]) -> ChildGuard {
    let summary = p.path(&format!("{name}-summary.json"));
    let mut list = args(&["--prefix", &p.prefix, "--quiet", "--idle-timeout-s", "600"]);
    list.extend(args(&["--summary", summary.to_str().unwrap()]));
    list.extend(args(extra));
    ChildGuard::spawn(name, TAP, &list, &p.dir)
}

/// Nodes of the test's prefix that iceoryx2 finds dead (process gone, resources not yet removed).
fn dead_nodes(p: &TestPipeline) -> usize {
    let config = IpcConfig::with_prefix(&p.prefix).iceoryx2_config().unwrap();
    let mut dead = 0;
    Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            dead += 1;
        }
        CallbackProgression::Continue
    })
    .unwrap();
    dead
}

/// Sends `seqs` of `session`, waiting every 32 pings until the service has taken them, so that
/// none is overwritten in its frame buffer.
fn send_paced(
    driver: &mut Driver,
    status: &mut StatusSubscriber,
    session: u64,
    seqs: std::ops::Range<u64>,
) {
    let base = status.latest().unwrap().unwrap_or_default().pings_received;
    for (sent, seq) in seqs.enumerate() {
        driver.send(session, seq, 1_000 + seq, None);
        if sent % 32 == 31 {
            let taken = base + sent as u64 + 1;
            wait_status(status, "the service to take the pings", |s| {
                s.pings_received >= taken
            });
        }
    }
}

/// Receives tiles until `seqs` holds `n` ping sequence numbers; adds their tile numbers to
/// `tile_seqs`.
fn take_pings(tiles: &mut TileSubscriber, seqs: &mut Vec<u64>, tile_seqs: &mut Vec<u64>, n: usize) {
    while seqs.len() < n {
        let tile = tiles
            .next_tile(LONG)
            .unwrap()
            .expect("a tile before the deadline");
        seqs.extend(tile.header.first_ping_seq..=tile.header.last_ping_seq);
        tile_seqs.push(tile.header.tile_seq);
    }
}

#[test]
fn a_killed_service_is_cleaned_up_and_a_restarted_one_resumes() {
    let p = TestPipeline::new("svc-killed");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut tiles = TileSubscriber::create(&ipc, "test-tiles").unwrap();
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    // A silence deadline beyond the test: the partial block is still pending when it is killed.
    let config = p.service_config_with_silence(48, 8, 3_600_000);
    let mut first = service_with(&p, &config);
    wait_status(&mut status, "the first service's first status", |_| true);
    let mut driver = Driver::new(&p);
    let session = 0x5e55;
    // A tile-tap expecting every ping: it must see the hole and fail.
    let mut tap = tap(&p, "tap", &["--expect-pings", "400"]);
    wait_for("the tile-tap to subscribe", LONG, || {
        driver.publisher.tile_subscribers() >= 2
    });

    // 100 pings in blocks of 48 overlapping by 8: two tiles, the last pings wait in the
    // partial block.
    send_paced(&mut driver, &mut status, session, 0..100);
    let before = wait_status(&mut status, "the first service's two tiles", |s| {
        s.pings_received == 100 && s.tiles_published == 2
    });
    let (mut seqs, mut tile_seqs) = (Vec::new(), Vec::new());
    // Taken while the service lives: iceoryx2 maps a publisher's segment on the first receive.
    take_pings(
        &mut tiles,
        &mut seqs,
        &mut tile_seqs,
        before.pings_in_tiles as usize,
    );
    first.kill();
    let dead = dead_nodes(&p);
    assert!(
        dead >= 1,
        "the killed service's nodes are seen dead: {dead}"
    );

    // No service: the driver goes on publishing and every call returns.
    let (mut ok, mut failed) = (0u64, 0u64);
    for seq in 100..300 {
        match driver.try_send(session, seq, 1_000 + seq, None) {
            Ok(()) => ok += 1,
            Err(_) => failed += 1,
        }
    }
    let stats = driver.publisher.stats();
    println!(
        "service killed: {dead} dead nodes; driver while it was down: {ok} sent, {failed} failed; {stats:?}"
    );
    assert_eq!((ok, failed), (200, 0), "{stats:?}");
    assert_eq!(stats.sent, 300, "{stats:?}");

    // A restarted service: its node creation removes what the dead one left, so it can create
    // the tiles publisher again (the services allow one) and subscribe to frames.
    let config = p.service_config_with_silence(48, 8, 500);
    let mut second = ChildGuard::spawn(
        "service-2",
        SERVICE,
        &args(&["serve", "--config", config.to_str().unwrap()]),
        &p.dir,
    );
    wait_status(&mut status, "the second service's first status", |s| {
        s.pings_received == 0
    });
    assert_eq!(
        dead_nodes(&p),
        0,
        "the dead service's nodes were cleaned up"
    );
    assert_eq!(
        driver.publisher.frame_subscribers(),
        1,
        "only the new service reads frames"
    );

    // The driver's session goes on; the silence deadline flushes the last partial block.
    send_paced(&mut driver, &mut status, session, 300..400);
    let after = wait_status(&mut status, "the second service's pings in tiles", |s| {
        s.pings_in_tiles == 100
    });
    take_pings(
        &mut tiles,
        &mut seqs,
        &mut tile_seqs,
        (before.pings_in_tiles + 100) as usize,
    );
    assert!(second.stop(LONG).is_some_and(|s| s.success()));

    let expected: Vec<u64> = (0..before.pings_in_tiles).chain(300..400).collect();
    assert_eq!(seqs, expected, "each ping in at most one tile, in order");
    assert_eq!(
        tile_seqs,
        (0..tile_seqs.len() as u64).collect::<Vec<_>>(),
        "no tile number repeats across the restart"
    );
    let t = tiles.stats();
    assert_eq!(t.service_restarts, 1, "one restart seen: {t:?}");
    assert_eq!(
        t.tiles_missed, 0,
        "the tile numbers go on from the first service's: {t:?}"
    );
    assert_eq!(
        (after.pings_received, after.sessions, after.sequence_gaps),
        (100, 1, 0),
        "the new service resumes the session from the state file: {after:?}"
    );
    assert_eq!(after.pings_accounted(), 100, "{after:?}");
    // Where the 400 pings went: 84 in the first service's tiles (0..44, 44..84), 16 pending in
    // its partial block when it was killed, 200 published while no service ran, 100 in the
    // second's tiles. The tiles show the loss as a hole in the session's ping sequence.
    let lost_pending = before.pings_received - before.pings_in_tiles;
    let lost_down = ok;
    assert_eq!(
        (before.pings_in_tiles, lost_pending),
        (84, 16),
        "{before:?}"
    );
    let sent = driver.publisher.stats().sent;
    assert_eq!(sent, 400);
    assert_eq!(
        before.pings_in_tiles + lost_pending + lost_down + after.pings_in_tiles,
        sent
    );
    let hole = 300 - before.pings_in_tiles;
    assert_eq!(hole, lost_pending + lost_down);
    assert_eq!(
        after.pings_lost_restart, hole,
        "the restarted service counts the pings nobody published: {after:?}"
    );
    assert_eq!(t.pings_missing, hole, "the subscriber sees the hole: {t:?}");
    assert_eq!(after.tiles_published, 3, "{after:?}");
    let status = tap.wait(LONG);
    assert!(
        !status.success(),
        "tile-tap --expect-pings fails: {status:?}"
    );
    let log = std::fs::read_to_string(p.path("tap.log")).unwrap();
    assert!(
        log.contains(&format!("{hole} pings are missing")) && log.contains("1 service restarts"),
        "{log}"
    );
    let r = summary(&p, "tap");
    assert_eq!(
        (r["pings_missing"].as_u64(), r["service_restarts"].as_u64()),
        (Some(hole), Some(1)),
        "{r}"
    );
    println!(
        "service killed and restarted: {} + {} pings in tiles, {lost_pending} lost pending, {lost_down} sent while down, hole in the ping sequence {hole}; subscriber {t:?}",
        before.pings_in_tiles, after.pings_in_tiles
    );
}

#[test]
fn a_killed_and_a_non_reading_tile_subscriber_cost_the_service_nothing() {
    const PINGS: u64 = 240;
    let p = TestPipeline::new("subs");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    // Reads the first tile, then nothing until the pipeline is done.
    let mut idle = TileSubscriber::create(&ipc, "test-idle").unwrap();
    let tiles_service = client::ports::tiles(idle.node(), &ipc).unwrap();
    let subscribers = || {
        use iceoryx2::service::port_factory::PortFactory as _;
        tiles_service.dynamic_config().number_of_subscribers()
    };
    // Blocks of 8 publish 6 pings each: 40 tiles, more than a subscriber's buffer of 16.
    let config = p.service_config(8, 2);
    let mut service = service_with(&p, &config);
    let first = wait_status(&mut status, "the service's first status", |_| true);
    let rss_kib = |pid: u32| tests::bench::status_kb(&format!("/proc/{pid}/status")).1;
    let rss_start = service.pid().map(rss_kib);
    let mut reader = tap(&p, "reader", &["--expect-pings", &PINGS.to_string()]);
    let mut doomed = tap(&p, "doomed", &[]);
    let scene = p.scene(PINGS as usize, 96, 5);
    // Fewer than 24 pings (4 blocks' worth) not yet in a tile: at most 3 blocks wait for a
    // worker when the next is dispatched, so the queue of 4 has room even if neither worker
    // has taken a job yet, and no block can be dropped.
    let mut sonar = sonar(
        &p,
        "sonar",
        &scene,
        &[
            "--rate",
            "max",
            "--max-in-flight",
            "24",
            "--wait-tile-subscribers",
            "3",
        ],
    );
    wait_for("three tile subscribers", LONG, || subscribers() == 3);

    let tile = idle.next_tile(LONG).unwrap().expect("the first tile");
    assert_eq!(tile.header.tile_seq, 0);
    // What the first read took from shared memory (tile 0, perhaps a few more).
    let early = idle.stats().tiles;
    wait_status(&mut status, "five tiles", |s| s.tiles_published >= 5);
    doomed.kill();
    // The service's housekeeping removes the dead subscriber's port.
    wait_for("the dead subscriber removed", LONG, || subscribers() == 2);

    assert!(sonar.wait(LONG).success());
    assert!(reader.wait(LONG).success());
    let last = wait_status(&mut status, "every ping in a tile", |s| {
        s.pings_in_tiles == PINGS
    });
    let rss_end = service.pid().map(rss_kib);
    let tiles = last.tiles_published;
    // Now the idle subscriber reads what its buffer kept: the newest tiles, the rest counted.
    let mut kept = 0u64;
    loop {
        let tile = idle.next_tile(LONG).unwrap().expect("a buffered tile");
        kept += 1;
        if tile.header.tile_seq + 1 == tiles {
            break;
        }
    }
    assert!(service.stop(LONG).is_some_and(|s| s.success()));

    let r = summary(&p, "reader");
    let s = idle.stats();
    println!(
        "subscribers: {tiles} tiles, reader {} pings in tiles and {} missed; idle subscriber read {} tiles, {} missed; service RSS {rss_start:?} -> {rss_end:?} KiB; {last:?}",
        r["pings_in_tiles"], r["tiles_missed"], s.tiles, s.tiles_missed
    );
    assert_eq!(r["pings_in_tiles"], PINGS, "{r}");
    assert_eq!(r["tiles_missed"], 0, "{r}");
    assert_eq!(last.pings_accounted(), PINGS, "{last:?}");
    assert_eq!(
        last.dropped_overload + last.sequence_gaps,
        0,
        "no block dropped, no frame overwritten: {last:?}"
    );
    assert_eq!(first.pings_received, 0);
    assert!(tiles > 1 + qos::TILES_BUFFER as u64, "{tiles} tiles");
    assert_eq!(s.tiles, 1 + kept, "{s:?}");
    assert_eq!(
        s.tiles + s.tiles_missed,
        tiles,
        "every tile read or counted: {s:?}"
    );
    assert!(
        s.tiles - early <= qos::TILES_BUFFER as u64 && s.tiles_missed > 0,
        "the buffer is bounded and the overwritten tiles counted: {early} early, {s:?}"
    );
}

/// Pings received but not yet in a tile or counted: what the service holds.
fn pending(s: &ServiceStatus) -> u64 {
    s.pings_received - s.pings_accounted()
}

#[test]
fn overload_drops_whole_blocks_counted_and_recovers() {
    const BLOCK: u64 = 48;
    const BLOCKS: u64 = 16;
    const CALM: u64 = 2;
    let p = TestPipeline::new("overload");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut events = TileSubscriber::create(&ipc, "test-events").unwrap();
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    // One worker and a queue of two: at most three blocks in the workers' hands. No overlap
    // and no silence flush, so that every block is whole. No stream: fake-sonar's `--rate
    // max` would pace itself to it, and the burst must outrun the worker.
    let config = p.service_config_with(
        BLOCK as usize,
        0,
        3_600_000,
        "[workers]\ncount = 1\nqueue-depth = 2\n[stream]\nenabled = false\n",
    );
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    // Bound on what the service may hold: a block cleaning, two queued, one filling.
    let bound = 4 * BLOCK;

    // Phase 1: 16 blocks of 256 beams as fast as the service's frame buffer takes them (the
    // driver keeps fewer than half its frames unread), far faster than one worker cleans them.
    let scene = p.scene((BLOCKS * BLOCK) as usize, 256, 11);
    let mut burst = sonar(
        &p,
        "burst",
        &scene,
        &["--rate", "max", "--max-in-flight", "1000000000"],
    );
    let (mut degraded, mut most_pending, mut samples) = (false, 0u64, 0u64);
    let mut observe = |events: &mut TileSubscriber| -> Option<ServiceStatus> {
        match events.next_event(Duration::from_millis(100)).unwrap() {
            Some(TileEvent::Status(s)) => {
                samples += 1;
                degraded |= s.state == 1;
                most_pending = most_pending.max(pending(&s));
                Some(s)
            }
            _ => None,
        }
    };
    let mut end_of_burst = None;
    wait_for("the burst accounted for", LONG, || {
        end_of_burst =
            observe(&mut events).filter(|s| s.pings_received == BLOCKS * BLOCK && pending(s) == 0);
        end_of_burst.is_some()
    });
    assert!(burst.wait(LONG).success());
    let b = end_of_burst.unwrap();
    println!(
        "overload burst: {} blocks, {} cleaned ({} pings in tiles), {} dropped ({} pings), {} at the deadline; status degraded: {degraded}; most pending {most_pending} of {samples} samples (bound {bound}); {b:?}",
        BLOCKS,
        b.tiles_published,
        b.pings_in_tiles,
        b.blocks_dropped,
        b.dropped_overload,
        b.blocks_deadline
    );
    // Accounting and bounds hold whatever the timing.
    assert_eq!(
        b.sequence_gaps + b.rejected_malformed + b.rejected_out_of_order,
        0
    );
    assert_eq!(
        b.pings_in_tiles + b.dropped_overload,
        BLOCKS * BLOCK,
        "{b:?}"
    );
    assert_eq!(b.tiles_published + b.blocks_dropped, BLOCKS, "{b:?}");
    assert_eq!(b.dropped_overload, b.blocks_dropped * BLOCK, "whole blocks");
    assert!(
        most_pending <= bound,
        "{most_pending} pending, bound {bound}"
    );
    // These need cleaning a block to take longer than receiving two: 48 pings of 256 beams
    // arrive in a few ms, a 48 x 256 block takes hundreds of ms to clean (2 of 24 blocks
    // cleaned when this was written), a margin of about 100x.
    assert!(b.blocks_dropped >= BLOCKS / 2, "{b:?}");
    assert!(degraded, "the status said degraded");

    // Phase 2: the rate falls to what the worker cleans: the driver waits while two blocks'
    // pings are not yet in a tile, so at most one block waits when the next is dispatched,
    // and the queue of two has room even if the worker has not taken it yet.
    let mut calm = sonar(
        &p,
        "calm",
        &scene,
        &[
            "--rate",
            "max",
            "--pings",
            &(CALM * BLOCK).to_string(),
            "--max-in-flight",
            &(2 * BLOCK).to_string(),
        ],
    );
    let c = wait_status(&mut status, "the calm pings in tiles", |s| {
        s.pings_in_tiles == b.pings_in_tiles + CALM * BLOCK
    });
    assert!(calm.wait(LONG).success());
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
    println!("overload recovered: {c:?}");
    assert_eq!(
        (c.dropped_overload, c.blocks_dropped),
        (b.dropped_overload, b.blocks_dropped),
        "nothing dropped once the rate fell: {c:?}"
    );
    assert_eq!(c.tiles_published, b.tiles_published + CALM);
    assert_eq!(c.pings_accounted(), c.pings_received);
    assert_eq!(c.sessions, 2);
}

#[test]
fn blocks_past_their_deadline_are_published_and_counted() {
    const BLOCK: u64 = 64;
    let p = TestPipeline::new("deadline");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut tiles = TileSubscriber::create(&ipc, "test-tiles").unwrap();
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    // A 20 ms deadline on blocks of 64 x 512 that take seconds to clean without one (about
    // 12 ms per iteration when this was written): a block stops after its first iterations, or
    // on a busy machine before the first, and is published either way.
    let config = p.service_config_with(
        BLOCK as usize,
        0,
        3_600_000,
        "[workers]\ncount = 1\nqueue-depth = 4\nblock-deadline-ms = 20\n",
    );
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    let scene = p.scene((3 * BLOCK) as usize, 512, 13);
    let mut driver = sonar(
        &p,
        "sonar",
        &scene,
        &["--rate", "max", "--max-in-flight", &(2 * BLOCK).to_string()],
    );
    let mut stops = Vec::new();
    let mut iterations = Vec::new();
    while stops.len() < 3 {
        let tile = tiles.next_tile(LONG).unwrap().expect("a tile");
        stops.push(tile.header.stop_reason);
        iterations.push(tile.header.iterations);
    }
    assert!(driver.wait(LONG).success());
    let s = wait_status(&mut status, "three tiles", |s| s.tiles_published == 3);
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
    println!("deadline: stop reasons {stops:?}, iterations {iterations:?}; {s:?}");
    assert_eq!(stops, vec![stop_reason::DEADLINE; 3]);
    assert_eq!(s.blocks_deadline, 3, "{s:?}");
    assert_eq!(s.pings_in_tiles, 3 * BLOCK, "{s:?}");
    assert_eq!(s.dropped_overload, 0, "{s:?}");
}

/// Files (not directories) named `<file_prefix>*` under `dir`, recursively, with their modes.
fn files_with_modes(dir: &Path, file_prefix: &str, out: &mut Vec<(String, u32)>) {
    use std::os::unix::fs::PermissionsExt as _;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(metadata) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if metadata.is_dir() {
            files_with_modes(&path, file_prefix, out);
        } else if entry.file_name().to_string_lossy().starts_with(file_prefix) {
            out.push((
                path.display().to_string(),
                metadata.permissions().mode() & 0o777,
            ));
        }
    }
}

#[test]
fn shared_memory_files_are_private_to_the_service_user() {
    let p = TestPipeline::new("modes");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut tiles = TileSubscriber::create(&ipc, "test-tiles").unwrap();
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    let config = p.service_config(24, 4);
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    let mut driver = Driver::new(&p);
    for seq in 0..30 {
        driver.send(0x3e, seq, 1_000 + seq, None);
    }
    tiles.next_tile(LONG).unwrap().expect("a tile");

    let mut files = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        files_with_modes(Path::new(dir), &ipc.file_prefix(), &mut files);
    }
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
    let open: Vec<&(String, u32)> = files.iter().filter(|(_, m)| m & 0o077 != 0).collect();
    println!(
        "shared-memory files: {} of the prefix, {} open to group or others: {open:?}",
        files.len(),
        open.len()
    );
    assert!(
        files.iter().any(|(f, _)| f.ends_with(".global_mgmt")),
        "the node-counter segment is among them: {files:?}"
    );
    assert!(open.is_empty(), "{open:?}");
}

/// Issue 26: SIGSTOP then SIGCONT (job control, a debugger or `strace` attaching) ends every
/// blocking wait with EINTR. The service, the recorder and a tile-tap each wait again; each
/// still stops on SIGTERM, also when a SIGCONT follows it at once (as systemd sends it).
#[test]
fn stop_and_continue_ends_no_process_and_sigterm_still_does() {
    let p = TestPipeline::new("sigcont");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    let config = p.service_config_with_silence(24, 4, 3_600_000);
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    let log = p.path("pings.log");
    let mut recorder = ChildGuard::spawn(
        "recorder",
        SERVICE,
        &args(&[
            "record",
            "--out",
            log.to_str().unwrap(),
            "--prefix",
            &p.prefix,
        ]),
        &p.dir,
    );
    wait_for("the recorder to subscribe", LONG, || {
        std::fs::read_to_string(p.path("recorder.log")).is_ok_and(|l| l.contains("recording"))
    });
    let mut tap = tap(&p, "tap", &[]);
    let mut driver = Driver::new(&p);
    wait_for("the tile-tap to subscribe", LONG, || {
        driver.publisher.tile_subscribers() >= 1
    });

    let continued_ns = client::process::now_ns();
    for child in [&service, &recorder, &tap] {
        child.stop_and_continue();
    }
    // The first status the service publishes after the SIGCONT: a housekeeping sample of a
    // running service, not the final one (state 2) of a service that took EINTR for SIGTERM.
    let after = wait_status(&mut status, "a status after the SIGCONT", |s| {
        s.time_ns > continued_ns
    });
    assert_ne!(after.state, 2, "the service stopped on SIGCONT: {after:?}");

    // Pings sent now reach the service, the recorder and the tap, which all carry on.
    send_paced(&mut driver, &mut status, 0x51c, 0..48);
    wait_status(&mut status, "the pings' tiles", |s| {
        s.pings_received == 48 && s.tiles_published >= 1
    });

    // SIGTERM with a SIGCONT right behind it, as `systemctl stop` sends them.
    for child in [&tap, &recorder, &service] {
        child.signal("TERM");
        child.signal("CONT");
    }
    assert!(
        service.wait(LONG).success(),
        "the service exits 0 on SIGTERM"
    );
    assert!(
        recorder.wait(LONG).success(),
        "the recorder exits 0 on SIGTERM"
    );
    assert!(tap.wait(LONG).success(), "the tile-tap exits 0 on SIGTERM");
    let last = wait_status(&mut status, "the final status", |s| s.state == 2);
    assert_eq!(last.pings_in_tiles, 48, "{last:?}");
    let recorded = std::fs::read_to_string(p.path("recorder.log")).unwrap();
    assert!(
        recorded.contains("swathclean record: 48 pings"),
        "the recorder logged every ping: {recorded}"
    );
    let tapped = std::fs::read_to_string(p.path("tap.log")).unwrap();
    assert!(
        tapped.contains("stopped: signal"),
        "the tile-tap stopped on the signal: {tapped}"
    );
    assert!(summary(&p, "tap")["tiles"].as_u64().unwrap() >= 1);
}
