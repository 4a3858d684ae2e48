//! The stream of cleaned pings (`sonar/pings-clean`) across real processes: `it-service` with
//! the stream on or off, `it-fake-sonar` and `it-tile-tap`, which receives the cleaned pings on
//! a thread of its own and writes one CSV line per ping. The stream's queue holds every ping of
//! the run, so the service drops none however slow the machine, and every wait has a generous
//! deadline. The tap's subscriber buffers `qos::CLEAN_PINGS_BUFFER` pings before the oldest is
//! overwritten: where every ping must arrive the sonar runs at 20 Hz, which gives the tap 3 s of
//! slack; at `--rate max` the tests count what the tap missed instead.

use crate::pipeline::{PINGS, run_to_end, service_with, summary};
use tests::procs::TestPipeline;

/// `(session_id, ping_seq, bootstrap)` of every line of tile-tap's clean-pings CSV.
fn clean_pings(p: &TestPipeline, name: &str) -> Vec<(String, u64, bool)> {
    let text = std::fs::read_to_string(p.path(name)).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("session_id,ping_seq,bootstrap,n_soundings,rejected,rank,solve_us,ping_to_clean_ms")
    );
    lines
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            (f[0].to_string(), f[1].parse().unwrap(), f[2] == "1")
        })
        .collect()
}

/// Runs the service with `stream_toml`, a tap writing the cleaned pings, and the sonar to the
/// end at `rate` (`fake-sonar --rate`); returns the tap's summary.
fn run(p: &TestPipeline, stream_toml: &str, rate: &str) -> serde_json::Value {
    let config = p.service_config_with(48, 8, 500, stream_toml);
    let csv = p.path("clean-pings.csv");
    let tap_args = ["--clean-pings-csv", csv.to_str().unwrap()];
    run_to_end(p, service_with(p, &config), &tap_args, rate);
    summary(p, "tap")
}

#[test]
fn every_ping_is_streamed_once_in_order_and_compared_with_its_tile() {
    let p = TestPipeline::new("stream");
    // A queue longer than the run: no ping can find it full.
    let s = run(
        &p,
        &format!("[stream]\nqueue-depth = {}\n", 2 * PINGS),
        "20",
    );
    let pings = clean_pings(&p, "clean-pings.csv");
    let truth = swathclean_sim::truth::TruthFile::load(&p.path("truth.json")).unwrap();
    let session = format!("{:#x}", truth.session_id);
    assert!(pings.iter().all(|(s, _, _)| *s == session), "one session");
    let seqs: Vec<u64> = pings.iter().map(|(_, seq, _)| *seq).collect();
    assert_eq!(
        seqs,
        (0..PINGS as u64).collect::<Vec<_>>(),
        "every published ping once, in order"
    );
    // The first pings are the bootstrap block's and say so; once the stream follows a block,
    // no later ping of the session is bootstrap.
    let boot = swathclean_core::stream::StreamParams::default().bootstrap_pings;
    assert!(pings[..boot].iter().all(|(_, _, b)| *b), "{pings:?}");
    let n_boot = pings.iter().filter(|(_, _, b)| *b).count();
    assert!(
        pings[..n_boot].iter().all(|(_, _, b)| *b),
        "bootstrap pings come first: {pings:?}"
    );
    assert_eq!(s["clean_pings"], PINGS as u64, "{s}");
    assert_eq!(s["clean_pings_bootstrap"], n_boot as u64, "{s}");
    assert_eq!(s["pings_bootstrap"], n_boot as u64, "{s}");
    assert_eq!(s["pings_streamed"], PINGS as u64, "{s}");
    assert_eq!(s["stream_pings_dropped"], 0, "{s}");
    assert_eq!(s["clean_pings_missed"], 0, "{s}");
    assert_eq!(s["clean_pings_out_of_order"], 0, "{s}");
    // The tiles are still every ping's, and each was compared with the stream's verdicts.
    assert_eq!(s["pings_in_tiles"], PINGS as u64, "{s}");
    let compared = s["stream_verdicts_compared"].as_u64().unwrap();
    let disagreements = s["stream_verdict_disagreements"].as_u64().unwrap();
    assert!(compared > 0 && disagreements <= compared, "{s}");
    let agreement = s["stream_verdict_agreement"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&agreement), "{s}");
}

#[test]
fn a_service_with_the_stream_off_publishes_tiles_only() {
    let p = TestPipeline::new("nostream");
    let s = run(&p, "[stream]\nenabled = false\n", "max");
    assert!(clean_pings(&p, "clean-pings.csv").is_empty());
    assert_eq!(
        (
            &s["clean_pings"],
            &s["pings_streamed"],
            &s["stream_verdicts_compared"]
        ),
        (&0.into(), &0.into(), &0.into()),
        "{s}"
    );
    assert_eq!(s["pings_in_tiles"], PINGS as u64, "{s}");
}

#[test]
fn a_full_stream_queue_drops_pings_from_the_stream_counted_and_their_tiles_keep_them() {
    let p = TestPipeline::new("streamfull");
    // A queue of one ping, while the bootstrap block and the blocks' solves take the cores:
    // how many find it full depends on the machine, so only the accounting is asserted.
    let s = run(&p, "[stream]\nqueue-depth = 1\n", "max");
    let pings = clean_pings(&p, "clean-pings.csv");
    let streamed = s["pings_streamed"].as_u64().unwrap();
    let dropped = s["stream_pings_dropped"].as_u64().unwrap();
    eprintln!("stream queue of 1: {streamed} pings streamed, {dropped} dropped");
    assert_eq!(streamed + dropped, PINGS as u64, "{s}");
    // The tap counts a gap for a ping its buffer overwrote as for one the service dropped.
    let (arrived, missed) = (
        pings.len() as u64,
        s["clean_pings_missed"].as_u64().unwrap(),
    );
    assert!(
        arrived <= streamed && streamed - arrived <= missed,
        "every streamed ping arrived or shows as a gap the tap counted: {s}"
    );
    assert!(
        pings.windows(2).all(|w| w[0].1 < w[1].1),
        "in order, each once: {pings:?}"
    );
    assert_eq!(s["pings_in_tiles"], PINGS as u64, "{s}");
    assert_eq!(s["dropped_overload"], 0, "{s}");
}
