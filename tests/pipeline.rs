//! The onboard pipeline as real processes over real iceoryx2 shared memory: `it-service`
//! (swathclean serve), `it-fake-sonar` and `it-tile-tap`, each test under its own prefix.
//! Nothing here depends on timing: every wait has a generous deadline and waits for a condition.

use client::subscriber::{StatusSubscriber, TileEvent};
use shared::config::IpcConfig;
use std::time::Duration;
use tests::procs::{ChildGuard, Driver, LONG, TestPipeline, args, wait_for, wait_status};

const SERVICE: &str = env!("CARGO_BIN_EXE_it-service");
const SONAR: &str = env!("CARGO_BIN_EXE_it-fake-sonar");
const TAP: &str = env!("CARGO_BIN_EXE_it-tile-tap");

pub(crate) const PINGS: usize = 160;
const BEAMS: usize = 96;

fn service(p: &TestPipeline) -> ChildGuard {
    let config = p.service_config(48, 8);
    ChildGuard::spawn(
        "service",
        SERVICE,
        &args(&["serve", "--config", config.to_str().unwrap()]),
        &p.dir,
    )
}

fn tap(p: &TestPipeline, name: &str, extra: &[&str]) -> ChildGuard {
    let mut list = args(&["--prefix", &p.prefix, "--quiet", "--idle-timeout-s", "600"]);
    list.extend(args(&["--expect-pings", &PINGS.to_string()]));
    list.extend(args(&[
        "--cells-csv",
        p.path(&format!("{name}-cells.csv")).to_str().unwrap(),
    ]));
    list.extend(args(&[
        "--summary",
        p.path(&format!("{name}-summary.json")).to_str().unwrap(),
    ]));
    list.extend(args(extra));
    ChildGuard::spawn(name, TAP, &list, &p.dir)
}

fn sonar(p: &TestPipeline, rate: &str, tile_subscribers: usize) -> ChildGuard {
    let scene = p.scene(PINGS, BEAMS, 3);
    ChildGuard::spawn(
        "sonar",
        SONAR,
        &args(&[
            "--prefix",
            &p.prefix,
            "--scene",
            scene.to_str().unwrap(),
            "--rate",
            rate,
            "--wait-service",
            "--wait-tile-subscribers",
            &tile_subscribers.to_string(),
            "--wait-timeout-s",
            "600",
            "--truth",
            p.path("truth.json").to_str().unwrap(),
        ]),
        &p.dir,
    )
}

pub(crate) fn summary(p: &TestPipeline, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(p.path(&format!("{name}-summary.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn cells(p: &TestPipeline, name: &str) -> Vec<String> {
    std::fs::read_to_string(p.path(&format!("{name}-cells.csv")))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

/// Runs service, one tap and the sonar at `rate` to the end; returns the tap's cells CSV.
fn run_once(p: &TestPipeline, rate: &str) -> Vec<String> {
    run_to_end(p, service(p), &[], rate);
    cells(p, "tap")
}

/// With `service` started: runs a tap named "tap" (with `tap_extra` arguments) and the sonar
/// at `rate` to the end, then stops the service, which must exit 0.
pub(crate) fn run_to_end(
    p: &TestPipeline,
    mut service: ChildGuard,
    tap_extra: &[&str],
    rate: &str,
) {
    let mut tap = tap(p, "tap", tap_extra);
    let mut sonar = sonar(p, rate, 1);
    assert!(sonar.wait(LONG).success());
    assert!(tap.wait(LONG).success());
    assert!(
        service.stop(LONG).is_some_and(|s| s.success()),
        "service exits 0 on SIGTERM"
    );
}

#[test]
fn three_processes_end_to_end_against_truth() {
    let p = TestPipeline::new("e2e");
    let mut service = service(&p);
    let truth = p.path("truth.json");
    let mut tap = tap(&p, "tap", &["--truth", truth.to_str().unwrap()]);
    let mut sonar = sonar(&p, "max", 1);
    assert!(sonar.wait(LONG).success());
    assert!(tap.wait(LONG).success());
    let status = service.stop(LONG);
    assert!(
        status.is_some_and(|s| s.success()),
        "service exits 0 on SIGTERM: {status:?}"
    );

    let s = summary(&p, "tap");
    assert_eq!(s["pings_published"], PINGS as u64);
    assert_eq!(s["pings_received"], PINGS as u64);
    assert_eq!(
        s["pings_in_tiles"], PINGS as u64,
        "every ping in exactly one tile: {s}"
    );
    assert_eq!(s["pings_rejected"], 0);
    assert_eq!(s["dropped_overload"], 0);
    assert_eq!(s["sequence_gaps"], 0);
    assert_eq!(s["tiles_missed"], 0);
    let rmse = s["rmse_z_m"].as_f64().unwrap();
    // Generous: this checks the pipeline carries the truth through, not the core's accuracy.
    assert!(
        rmse.is_finite() && rmse < 3.0,
        "tile z RMSE against truth {rmse}"
    );
    let recall = s["outlier_recall"].as_f64().unwrap();
    assert!(recall > 0.3, "outlier recall {recall}");
    same_as_the_batch_path(&p, &cells(&p, "tap"));
}

/// The tiles equal what the batch code path (the same assembler and `block::clean_block`, no
/// IPC) makes of the same simulated pings.
#[track_caller]
fn same_as_the_batch_path(p: &TestPipeline, tile_cells: &[String]) {
    let config = shared::config::ServiceConfig::load(&p.path("service.toml")).unwrap();
    let truth = swathclean_sim::truth::TruthFile::load(&p.path("truth.json")).unwrap();
    let survey = swathclean_sim::simulate(&truth.scene);
    let mut assembler =
        swathclean_core::swath::Assembler::new(swathclean_core::swath::SwathParams {
            block_pings: config.swath.block_pings,
            overlap_pings: config.swath.overlap_pings,
        });
    let mut blocks = Vec::new();
    for ping in survey.pings {
        blocks.extend(assembler.push(ping));
    }
    blocks.extend(assembler.flush());
    let params = service::run::block_params(&config);
    let mut expected: Vec<(u64, usize, f64, &str)> = Vec::new();
    for block in &blocks {
        let cleaned = swathclean_core::block::clean_block(&block.pings, &params, &mut |_| true);
        for row in block.publish.clone() {
            for bin in 0..cleaned.n_bins {
                let cell = &cleaned.cells[row * cleaned.n_bins + bin];
                expected.push((block.pings[row].header.seq, bin, cell.z, cell.class.name()));
            }
        }
    }
    assert_eq!(
        tile_cells.len() - 1,
        expected.len(),
        "as many cells as the batch path"
    );
    for (line, (seq, bin, z, class)) in tile_cells[1..].iter().zip(&expected) {
        // tile_seq,ping_seq,bin,x,y,z,sigma_z,class,n_soundings
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(
            (f[1].parse::<u64>().unwrap(), f[2].parse::<usize>().unwrap()),
            (*seq, *bin)
        );
        let tile_z: f64 = f[5].parse().unwrap();
        // The tile carries z as an f32 offset and the CSV rounds to the millimetre.
        assert!(
            (tile_z - z).abs() < 2e-3,
            "ping {seq} bin {bin}: tile z {tile_z}, batch z {z}"
        );
        assert_eq!(f[7], *class, "ping {seq} bin {bin}");
    }
}

#[test]
fn two_subscribers_get_the_same_tiles() {
    let p = TestPipeline::new("two");
    let mut service = service(&p);
    let mut a = tap(&p, "a", &[]);
    let mut b = tap(&p, "b", &[]);
    let mut sonar = sonar(&p, "max", 2);
    assert!(sonar.wait(LONG).success());
    assert!(a.wait(LONG).success());
    assert!(b.wait(LONG).success());
    service.stop(LONG);
    let (cells_a, cells_b) = (cells(&p, "a"), cells(&p, "b"));
    assert!(cells_a.len() > 1);
    assert_eq!(cells_a, cells_b);
    assert_eq!(summary(&p, "a")["pings_in_tiles"], PINGS as u64);
}

#[test]
fn late_subscriber_gets_every_later_tile() {
    let p = TestPipeline::new("late");
    let mut service = service(&p);
    let mut early = tap(&p, "early", &[]);
    // Paced, so that there is time to join between tiles.
    let mut sonar = sonar(&p, "40", 1);
    let mut status =
        StatusSubscriber::create(&IpcConfig::with_prefix(&p.prefix), "test-status").unwrap();
    wait_for("the first tile", LONG, || {
        status
            .wait(Duration::from_millis(100))
            .unwrap()
            .is_some_and(|s| s.tiles_published >= 1)
    });
    let mut late = tap(&p, "late", &[]);
    assert!(sonar.wait(LONG).success());
    assert!(early.wait(LONG).success());
    assert!(late.wait(LONG).success());
    service.stop(LONG);

    let early_cells = cells(&p, "early");
    let late_cells = cells(&p, "late");
    let tile_of = |line: &String| line.split(',').next().unwrap().parse::<u64>().unwrap();
    let first_late = tile_of(&late_cells[1]);
    assert!(first_late >= 1, "the late subscriber joined after tile 0");
    let expected: Vec<String> = early_cells[1..]
        .iter()
        .filter(|l| tile_of(l) >= first_late)
        .cloned()
        .collect();
    assert_eq!(
        late_cells[1..].to_vec(),
        expected,
        "every tile after joining, identical"
    );
    assert_eq!(summary(&p, "late")["tiles_missed"], 0);
}

#[test]
fn paced_and_as_fast_as_possible_give_the_same_tiles() {
    let paced = TestPipeline::new("paced");
    let paced_cells = run_once(&paced, "100");
    let fast = TestPipeline::new("fast");
    let fast_cells = run_once(&fast, "max");
    assert!(paced_cells.len() > 1);
    assert_eq!(paced_cells, fast_cells);
}

pub(crate) fn service_with(p: &TestPipeline, config: &std::path::Path) -> ChildGuard {
    ChildGuard::spawn(
        "service",
        SERVICE,
        &args(&["serve", "--config", config.to_str().unwrap()]),
        &p.dir,
    )
}

fn accounted(s: &shared::wire::ServiceStatus) -> u64 {
    s.pings_accounted()
}

#[test]
fn bad_frames_are_counted_and_every_ping_accounted_for() {
    use swathclean_core::verdict::Flag;
    let p = TestPipeline::new("bad");
    let mut tiles = client::subscriber::TileSubscriber::create(
        &IpcConfig::with_prefix(&p.prefix),
        "test-tiles",
    )
    .unwrap();
    let mut status =
        StatusSubscriber::create(&IpcConfig::with_prefix(&p.prefix), "test-status").unwrap();
    let config = p.service_config(24, 4);
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    let mut driver = Driver::new(&p);

    // Fewer frames than the service's frame buffer holds, so none can be overwritten unread.
    let (a, b) = (0xA, 0xB);
    for seq in 0..30 {
        driver.send(a, seq, 1_000 + seq, None);
    }
    driver.send(a, 29, 2_000, None); // duplicate
    driver.send(a, 28, 2_001, None); // out of order
    driver.send(a, 33, 2_002, None); // 30, 31, 32 never sent: a gap of 3
    driver.send(a, 34, 1_500, None); // timestamp runs backwards
    let mut bad_beams = Driver::beams(35);
    bad_beams[3].dz_m = f32::NAN;
    bad_beams[9].dy_m = 1.0e9;
    driver.send(a, 35, 2_003, Some(bad_beams));
    for seq in 0..20 {
        driver.send(b, seq, 3_000 + seq, None); // a restarted driver: new session, seq from 0
    }
    let published = 30 + 5 + 20;

    let s = wait_status(&mut status, "every ping accounted for", |s| {
        s.pings_received == published && accounted(s) == published
    });
    assert_eq!(s.rejected_out_of_order, 2, "{s:?}");
    assert_eq!(s.rejected_malformed, 0, "{s:?}");
    assert_eq!(s.sequence_gaps, 3, "{s:?}");
    assert_eq!(s.time_reversals, 1, "{s:?}");
    assert_eq!(s.sessions, 2, "{s:?}");
    assert_eq!(s.beams_invalid, 2, "{s:?}");
    assert_eq!(s.pings_in_tiles, published - 2, "{s:?}");
    assert_eq!(s.dropped_overload, 0, "{s:?}");

    // The tiles hold each accepted ping once, and the two bad beams are flagged invalid.
    let mut seen: Vec<(u64, u64)> = Vec::new();
    let mut invalid: Vec<(u64, u32)> = Vec::new();
    while seen.len() < (published - 2) as usize {
        let tile = tiles
            .next_tile(LONG)
            .unwrap()
            .expect("a tile before the deadline");
        let h = tile.header;
        let (_, verdicts) = tile.flags.expect("verdicts with every tile");
        let mut pings: Vec<u64> = verdicts.iter().map(|v| v.ping_seq).collect();
        pings.dedup();
        assert_eq!(
            pings.len(),
            h.n_pings as usize,
            "every ping of the tile has verdicts"
        );
        assert_eq!(
            (pings[0], *pings.last().unwrap()),
            (h.first_ping_seq, h.last_ping_seq)
        );
        seen.extend(pings.iter().map(|&seq| (h.session_id, seq)));
        invalid.extend(
            verdicts
                .iter()
                .filter(|v| Flag::from_code(v.flag) == Flag::Invalid)
                .map(|v| (v.ping_seq, v.beam)),
        );
    }
    let mut expected: Vec<(u64, u64)> = (0..30).chain(33..36).map(|s| (a, s)).collect();
    expected.extend((0..20).map(|s| (b, s)));
    assert_eq!(seen, expected);
    assert_eq!(invalid, vec![(35, 3), (35, 9)]);
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
}

#[test]
fn no_ping_is_lost_across_a_stop() {
    let p = TestPipeline::new("stop");
    let mut tiles = client::subscriber::TileSubscriber::create(
        &IpcConfig::with_prefix(&p.prefix),
        "test-tiles",
    )
    .unwrap();
    let mut status =
        StatusSubscriber::create(&IpcConfig::with_prefix(&p.prefix), "test-status").unwrap();
    // A silence deadline far beyond the test, so only the stop can flush the partial block.
    let config = p.service_config_with_silence(48, 8, 3_600_000);
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);
    let mut driver = Driver::new(&p);
    let session = 0x5709;
    let published = 100;
    for seq in 0..published {
        driver.send(session, seq, 1_000 + seq, None);
        if seq % 40 == 39 {
            // Stay well inside the service's frame buffer.
            wait_status(&mut status, "the service to take the pings", |s| {
                s.pings_received > seq
            });
        }
    }
    let s = wait_status(&mut status, "every ping received", |s| {
        s.pings_received == published
    });
    assert!(
        s.pings_in_tiles < published,
        "some pings wait in the partial block: {s:?}"
    );

    // Take the tiles published so far while the service is surely alive: iceoryx2 maps a
    // publisher's segment on the first receive, and cannot once the publisher is gone.
    let mut seqs: Vec<u64> = Vec::new();
    let mut last = None;
    let mut take = |event: TileEvent, last: &mut Option<shared::wire::ServiceStatus>| match event {
        TileEvent::Tile(tile) => {
            seqs.extend(tile.header.first_ping_seq..=tile.header.last_ping_seq)
        }
        TileEvent::Status(s) if s.state == 2 => *last = Some(s),
        TileEvent::Status(_) => {}
    };
    // 100 pings in blocks of 48 overlapping by 8 fill two blocks (0..48, 40..88); 88..100 wait.
    wait_for("the two full blocks' tiles", LONG, || {
        if let Some(event) = tiles.next_event(Duration::from_millis(100)).unwrap() {
            take(event, &mut last);
        }
        tiles.stats().tiles == 2
    });

    service.terminate();
    wait_for("the final status", LONG, || {
        if let Some(event) = tiles.next_event(Duration::from_millis(100)).unwrap() {
            take(event, &mut last);
        }
        last.is_some()
    });
    // The final tile precedes the final status, so it is already queued.
    while let Some(event) = tiles.next_event(Duration::from_millis(500)).unwrap() {
        take(event, &mut last);
    }
    let last = last.unwrap();
    assert!(
        service.wait(LONG).success(),
        "the service exits 0 on SIGTERM"
    );
    assert_eq!(last.pings_received, published, "{last:?}");
    assert_eq!(
        last.pings_in_tiles, published,
        "the partial block was flushed: {last:?}"
    );
    assert_eq!(
        last.dropped_overload + last.rejected_malformed + last.rejected_out_of_order,
        0
    );
    assert_eq!(
        seqs,
        (0..published).collect::<Vec<_>>(),
        "every ping in exactly one tile"
    );
}

#[test]
fn malformed_frames_from_a_foreign_publisher_are_rejected_and_counted() {
    use iceoryx2::prelude::*;
    use shared::wire::{Beam, MAX_BEAMS, PingHeader};
    let p = TestPipeline::new("malformed");
    let ipc = IpcConfig::with_prefix(&p.prefix);
    let mut status = StatusSubscriber::create(&ipc, "test-status").unwrap();
    let config = p.service_config(24, 4);
    let mut service = service_with(&p, &config);
    wait_status(&mut status, "the service's first status", |_| true);

    // A raw iceoryx2 publisher that, unlike `PingPublisher`, writes whatever header it likes
    // and may loan more beams than a frame may hold.
    let node = NodeBuilder::new()
        .config(&ipc.iceoryx2_config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let frames = ServiceName::new(&ipc.service_name(shared::topics::FRAMES)).unwrap();
    let publisher = node
        .service_builder(&frames)
        .publish_subscribe::<[Beam]>()
        .user_header::<PingHeader>()
        .open()
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(MAX_BEAMS + 1)
        .create()
        .unwrap();
    let notifier = node
        .service_builder(&frames)
        .event()
        .open()
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let send = |header: PingHeader, n_slice: usize| {
        let beams: Vec<Beam> = (0..n_slice).map(|b| Driver::beams(0)[b % 16]).collect();
        let mut sample = publisher.loan_slice_uninit(n_slice).unwrap();
        *sample.user_header_mut() = header;
        sample.write_from_slice(&beams).send().unwrap();
        notifier.notify().unwrap();
    };
    let good = |seq: u64| {
        let mut h = PingHeader::new(0xF0, seq, 1_000 + seq, [500_000.0, 4.0e6, 0.0]);
        h.n_beams = 16;
        h
    };
    let mut wrong_version = good(0);
    wrong_version.layout_version = 99;
    send(wrong_version, 16);
    let mut wrong_count = good(0);
    wrong_count.n_beams = 7; // the slice holds 16
    send(wrong_count, 16);
    send(good(0), 16);
    let mut too_many = good(1);
    too_many.n_beams = (MAX_BEAMS + 1) as u32;
    send(too_many, MAX_BEAMS + 1);
    send(good(1), 16);

    let s = wait_status(&mut status, "every frame accounted for", |s| {
        s.pings_received == 5 && accounted(s) == 5
    });
    assert_eq!(s.rejected_malformed, 3, "{s:?}");
    assert_eq!(s.pings_in_tiles, 2, "{s:?}");
    assert_eq!(
        (s.rejected_out_of_order, s.sequence_gaps, s.sessions),
        (0, 0, 1),
        "{s:?}"
    );
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
}

#[test]
fn a_killed_driver_is_noticed_and_a_restarted_one_resumes() {
    let p = TestPipeline::new("killed");
    let mut status =
        StatusSubscriber::create(&IpcConfig::with_prefix(&p.prefix), "test-status").unwrap();
    let mut service = service(&p);
    wait_status(&mut status, "the service's first status", |_| true);
    // Paced, so that it is killed in the middle of a block (blocks of 48 overlapping by 8);
    // at 10 Hz the 100 pings after the 60th leave the test 10 s to act.
    let mut first = sonar(&p, "10", 0);
    let before = wait_status(&mut status, "pings in the second block", |s| {
        s.pings_received >= 60
    });
    assert!(
        before.pings_received < PINGS as u64,
        "killed before the end: {before:?}"
    );
    first.kill();
    // The partial block is flushed (silence deadline or dead-node event): nothing pending.
    let flushed = wait_status(&mut status, "the partial block flushed", |s| {
        s.pings_received > 0 && s.pings_in_tiles == s.pings_received
    });
    assert_eq!(accounted(&flushed), flushed.pings_received, "{flushed:?}");

    // A restarted driver: a new session whose sequence starts again at 0.
    let mut second = sonar(&p, "max", 0);
    assert!(second.wait(LONG).success());
    let last = wait_status(&mut status, "the new session's pings in tiles", |s| {
        s.pings_in_tiles == flushed.pings_received + PINGS as u64
    });
    assert_eq!(last.sessions, 2, "{last:?}");
    assert_eq!(
        last.pings_received,
        flushed.pings_received + PINGS as u64,
        "{last:?}"
    );
    assert_eq!(
        last.rejected_out_of_order + last.rejected_malformed + last.dropped_overload,
        0
    );
    assert_eq!(last.sequence_gaps, 0, "{last:?}");
    assert!(service.stop(LONG).is_some_and(|s| s.success()));
}

#[test]
fn a_recorded_run_replays_to_the_same_tiles() {
    // Live: sonar -> service + recorder -> tap.
    let live = TestPipeline::new("record");
    let log = live.path("pings.log");
    let mut service_live = service(&live);
    let mut recorder = ChildGuard::spawn(
        "recorder",
        SERVICE,
        &args(&[
            "record",
            "--out",
            log.to_str().unwrap(),
            "--prefix",
            &live.prefix,
            "--max-pings",
            &PINGS.to_string(),
        ]),
        &live.dir,
    );
    // The recorder logs "recording" once its frames subscriber exists.
    wait_for("the recorder to subscribe", LONG, || {
        std::fs::read_to_string(live.path("recorder.log")).is_ok_and(|l| l.contains("recording"))
    });
    let mut tap_live = tap(&live, "tap", &[]);
    let mut sonar = sonar(&live, "100", 1);
    assert!(sonar.wait(LONG).success());
    assert!(
        recorder.wait(LONG).success(),
        "the recorder stops after --max-pings"
    );
    assert!(tap_live.wait(LONG).success());
    assert!(service_live.stop(LONG).is_some_and(|s| s.success()));
    let recorded = std::fs::read_to_string(live.path("recorder.log")).unwrap();
    assert!(
        recorded.contains(&format!("swathclean record: {PINGS} pings"))
            && recorded.contains(" 0 missed by sequence gaps"),
        "{recorded}"
    );

    // Replay the log as fast as a fresh service takes it.
    let replay = TestPipeline::new("replay");
    let mut service_replay = service(&replay);
    let mut tap_replay = tap(&replay, "tap", &[]);
    let mut replayer = ChildGuard::spawn(
        "replayer",
        SERVICE,
        &args(&[
            "replay",
            log.to_str().unwrap(),
            "--prefix",
            &replay.prefix,
            "--speed",
            "max",
            "--wait-service",
            "--wait-tile-subscribers",
            "1",
            "--wait-timeout-s",
            "600",
        ]),
        &replay.dir,
    );
    assert!(replayer.wait(LONG).success());
    assert!(tap_replay.wait(LONG).success());
    // The same log a second time into the same service: a new driver session, cleaned again
    // (issue 26), not rejected as out of order.
    let mut status =
        StatusSubscriber::create(&IpcConfig::with_prefix(&replay.prefix), "test-status").unwrap();
    let mut again = ChildGuard::spawn(
        "replayer-again",
        SERVICE,
        &args(&[
            "replay",
            log.to_str().unwrap(),
            "--prefix",
            &replay.prefix,
            "--speed",
            "max",
            "--wait-service",
            "--wait-timeout-s",
            "600",
        ]),
        &replay.dir,
    );
    assert!(again.wait(LONG).success());
    let twice = wait_status(&mut status, "both passes accounted for", |s| {
        s.pings_accounted() >= 2 * PINGS as u64
    });
    assert_eq!(
        (
            twice.pings_in_tiles,
            twice.rejected_out_of_order,
            twice.sessions
        ),
        (2 * PINGS as u64, 0, 2),
        "{twice:?}"
    );
    assert!(service_replay.stop(LONG).is_some_and(|s| s.success()));
    let replayed = std::fs::read_to_string(replay.path("replayer.log")).unwrap();
    assert!(
        replayed.contains(&format!("published {PINGS} of {PINGS} pings"))
            && replayed.contains("no torn tail"),
        "{replayed}"
    );

    let live_cells = cells(&live, "tap");
    assert!(live_cells.len() > 1);
    assert_eq!(
        live_cells,
        cells(&replay, "tap"),
        "replayed tiles equal the live ones"
    );
}
