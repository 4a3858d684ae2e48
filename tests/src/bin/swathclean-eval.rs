//! `swathclean-eval [--quick] --out DIR [--seeds N]`: the paper's Table 1 and Table 2 with our
//! results beside every baseline, rough-terrain rows and the singular-value spectrum, written to
//! DIR/eval.md, DIR/eval.json and one PNG per scenario. Progress goes to stderr.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use anyhow::Context;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use tests::eval::{self, EvalParams};

/// Evaluate swathclean against the baselines on simulated scenes with ground truth.
#[derive(Debug, Parser)]
struct Args {
    /// 3 seeds of 128 x 192 scenes: about a minute on 2 cores with `--without ours-detail`, a
    /// few minutes with it (without: 5 seeds of 256 x 256, about 35 minutes).
    #[arg(long)]
    quick: bool,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Seeds per table cell (default 3 with --quick, else 5).
    #[arg(long)]
    seeds: Option<usize>,
    /// Only these scenarios (names as in eval.json, comma separated).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Leave out these variants of ours (e.g. `ours-detail`, much the slowest); `ours` itself
    /// always runs.
    #[arg(long, value_delimiter = ',')]
    without: Vec<String>,
    /// Start every variant of ours from this initial rank instead of its default (an
    /// experiment: the header of eval.md says so).
    #[arg(long)]
    init_rank: Option<usize>,
    /// Evaluate on the real files of this folder instead (one CSV per sub-folder, as in
    /// `/work/shared/realdata`): faults planted into real soundings (`tests::real`), written to
    /// DIR/eval-real.md and DIR/eval-real.json, with the simulator's default survey beside
    /// them (one block of smooth and one of rough terrain, its range noise only). With
    /// `--quick`, the first 256 pings of each.
    #[arg(long)]
    real: Option<PathBuf>,
    /// Evaluate the streaming solve beside the blocks instead (`tests::stream_eval`): verdict
    /// agreement and z RMSE on the simulator, and on the real files of `--real DIR` if given,
    /// and the cost per ping; printed and written to DIR/stream.md.
    #[arg(long)]
    stream: bool,
    /// Worker threads (the tables do not depend on it).
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// The command line as typed, for the page's opening.
fn command_line() -> String {
    std::env::args()
        .skip(1)
        .fold(String::from("swathclean-eval"), |a, b| a + " " + &b)
}

/// `md` with a paragraph after its title: the command that wrote it and the machine's
/// yardstick (sequential faer GEMM 384³, GFLOP/s, at the start and the end of the run), so a
/// reader can tell a slow machine from a slow method.
fn with_opening(md: &str, gflops: (f64, f64)) -> String {
    let (title, rest) = md.split_once('\n').unwrap_or((md, ""));
    format!(
        "{title}\n\nWritten by `{}` on {} cores; yardstick (sequential faer GEMM 384³): {:.1} \
         GFLOP/s at the start, {:.1} at the end.\n{rest}",
        command_line(),
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        gflops.0,
        gflops.1
    )
}

fn run_real(args: &Args, dir: &std::path::Path) -> anyhow::Result<()> {
    let params = if args.quick {
        tests::real::RealParams::quick()
    } else {
        tests::real::RealParams::default()
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let dir_read = tests::real::read_dir(dir, params.max_pings)?;
    // What the readers could not read or noted, at the end of the page and in its JSON.
    let read_md = dir_read.markdown();
    let mut read_json = serde_json::json!({});
    dir_read.add_to_json(&mut read_json);
    let mut files = dir_read.files;
    // The simulator's default survey beside them, one block of each terrain, and again with
    // the noise and the rough texture fitted to the target real file.
    let calibration_params = tests::sim_calibration::CalibrationParams::default();
    let calibration =
        tests::sim_calibration::fit_to_files(&files, params.block_pings, &calibration_params);
    if calibration.is_none() {
        eprintln!(
            "no {} among the files: no real-like simulator rows",
            calibration_params.target_file
        );
    }
    files.extend(tests::real::simulated_files(
        params.block_pings,
        calibration.map(|c| (c.noise, c.texture)),
    ));
    let results = tests::real::run(&files, &params, &|line| eprintln!("{line}"));
    let mut md = tests::real::markdown(&command_line(), &results);
    let mut json = tests::real::json(&results);
    if let Some(c) = &calibration {
        md.push_str(&tests::sim_calibration::markdown(c, &calibration_params));
        json["real_like_noise_shape"] = tests::sim_calibration::json(c);
    }
    md.push_str(&read_md);
    if let serde_json::Value::Object(read) = read_json {
        for (k, v) in read {
            json[k] = v;
        }
    }
    let json = serde_json::to_string_pretty(&json).context("encoding eval-real.json")?;
    for (name, bytes) in [
        ("eval-real.md", md.as_bytes()),
        ("eval-real.json", json.as_bytes()),
    ] {
        let path = args.out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }
    for r in &results {
        if let Some(png) = &r.picture {
            let path = args.out.join(tests::real::picture_file(&r.name));
            std::fs::write(&path, png).with_context(|| format!("writing {}", path.display()))?;
        }
    }
    eprintln!("wrote {}", args.out.join("eval-real.md").display());
    Ok(())
}

fn run(args: &Args) -> anyhow::Result<()> {
    if args.stream {
        let gflops_start = tests::bench::gemm_gflops(384, 5);
        let report = tests::stream_eval::report(args.real.as_deref())?;
        let md = with_opening(&report, (gflops_start, tests::bench::gemm_gflops(384, 5)));
        print!("{md}");
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        let path = args.out.join("stream.md");
        std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
        return Ok(());
    }
    if let Some(dir) = &args.real {
        return run_real(args, dir);
    }
    let mut params = if args.quick {
        EvalParams::quick()
    } else {
        EvalParams::full()
    };
    if let Some(seeds) = args.seeds {
        params.seeds = seeds.max(1);
    }
    params.threads = args.threads.max(1);
    params.only.clone_from(&args.only);
    params.init_rank = args.init_rank;
    for name in &args.without {
        match tests::baselines::Method::from_name(name) {
            Some(m) if m.is_ours() && m != tests::baselines::Method::Ours => params.without.push(m),
            _ => anyhow::bail!(
                "--without {name:?}: not a variant of ours (ours-detail, ours-pooled-noise, ours-gamma-prior, ours-no-S)"
            ),
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let started = std::time::Instant::now();
    let gflops_start = tests::bench::gemm_gflops(384, 5);
    let report = eval::run(&params, &|line| eprintln!("{line}"));
    let gflops = (gflops_start, tests::bench::gemm_gflops(384, 5));
    let md = with_opening(&eval::markdown(&params, &report), gflops);
    let write = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        let path = args.out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
    };
    write("eval.md", md.as_bytes())?;
    let json = serde_json::to_string_pretty(&eval::json(&params, &report))
        .context("encoding eval.json")?;
    write("eval.json", json.as_bytes())?;
    for p in &report.pictures {
        write(&p.file, &p.png)?;
    }
    eprintln!(
        "wrote {} ({} scenarios, {} pictures) in {:.0} s",
        args.out.join("eval.md").display(),
        report.results.len(),
        report.pictures.len(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swathclean-eval: {e:#}");
            ExitCode::FAILURE
        }
    }
}
