//! The `demcal` command line: parse, call the library, print.

use clap::{Parser, Subcommand};
use demcal::calibration::history::Format;
use demcal::calibration::progress;
use demcal::specimen::lattice::LatticeKind;
use demcal::specimen::module::Module;
use demcal::specimen::packing::PackSpec;
use demcal::specimen::recipe;
use demcal::specimen::shapes::{cut, Shape};
use glam::DVec3;
use std::io::IsTerminal as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

/// Print a line to stdout; a closed pipe (`demcal info m.dem | head -1`) is not an error.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

#[derive(Parser)]
#[command(
    name = "demcal",
    version,
    about = "Calibrate bonded-sphere DEM models of solid materials"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Pack a box-shaped module of polydisperse spheres (or a regular lattice).
    #[command(
        after_help = "Examples:\n  demcal pack --particles 20000 --mean-radius 5e-4 --spread 0.05 --seed 1 --out module.dem\n  demcal pack --particles 1000 --mean-radius 1e-3 --lattice sc --out sc.dem"
    )]
    Pack(PackArgs),
    /// Cut a standard specimen out of a module.
    #[command(
        after_help = "Shapes: din50125-b, iso527-1a, iso527-5, sphere, shear-block, charpy, charpy-u.\nDimensions are metres, or millimetres for keys ending in _mm.\n\nExamples:\n  demcal cut module.dem --shape din50125-b --out bar.dem\n  demcal cut module.dem --shape sphere --dims radius_mm=10 --at 0.02,0.02,0.02 --out ball.dem\n  demcal cut module.dem --shape iso527-5 --rotate x:30 --out dogbone.dem"
    )]
    Cut(CutArgs),
    /// Print statistics of a module or specimen file.
    #[command(after_help = "Example:\n  demcal info module.dem --json")]
    Info(InfoArgs),
    /// Time engine steps on a bonded random bar under a small tensile load.
    #[command(
        after_help = "Examples:\n  demcal bench --particles 20000 --steps 500 --threads 2 --json\n  demcal bench --particles 100000 --steps 300 --repeat 5 --threads 2 --json"
    )]
    Bench(BenchArgs),
    /// Run experiment files (tensile, drop, shear or oblique impact test); each makes a
    /// numbered run folder.
    #[command(after_help = "Example:\n  demcal run examples/tensile-steel.toml --out runs")]
    Run(RunArgs),
    /// Export an experiment's bonded specimen and test for LAMMPS's BPM package (a data file
    /// and an input script), or its spheres alone; `--read` turns the curve of such a run
    /// into demcal's properties.
    #[command(
        after_help = "Examples:\n  demcal export examples/tensile-brittle.toml --format lammps --out lammps-tensile\n  demcal export --read lammps-tensile\n  demcal export --best alumina-on-glass --out lammps-alumina"
    )]
    Export(ExportArgs),
    /// Calibrate micro-parameters against a target material (continues a stored study of
    /// the same name and configuration).
    #[command(
        after_help = "Examples:\n  demcal calibrate --target targets/steel.json\n  \
        demcal calibrate --target targets/glass.json --config calibration/default.toml --workers 2\n  \
        demcal calibrate --target targets/steel.json --study steel-nm --config my-study.toml"
    )]
    Calibrate(CalibrateArgs),
    /// Continue an interrupted study from the database.
    #[command(after_help = "Example:\n  demcal resume steel")]
    Resume(ResumeArgs),
    /// List studies, or the trials of one study.
    #[command(
        after_help = "Examples:\n  demcal history\n  demcal history steel --best --format json"
    )]
    History(HistoryArgs),
    /// Print one trial in full; optionally export its curves as CSV.
    #[command(after_help = "Example:\n  demcal show 12 --curves out/")]
    Show(ShowArgs),
    /// Run queued trials of the studies in a shared database (started beside a
    /// `calibrate … --workers 0`, on this machine or others).
    #[command(
        after_help = "Examples:\n  demcal worker --db postgres://demcal@dbhost/studies --threads 4 --idle-exit 120\n  \
        DEMCAL_DATABASE_URL=postgres://demcal@dbhost/studies demcal worker --max-trials 10"
    )]
    Worker(WorkerArgs),
}

/// Arguments of `demcal worker`.
#[derive(clap::Args)]
struct WorkerArgs {
    /// Database: an SQLite file, or postgres://user@host/dbname (default: $DEMCAL_DATABASE_URL,
    /// else demcal.sqlite).
    #[arg(long)]
    db: Option<String>,
    /// Threads of this worker (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Exit after this many trials.
    #[arg(long)]
    max_trials: Option<u64>,
    /// Exit after this many seconds without a trial to run (default: wait for ever).
    #[arg(long, allow_negative_numbers = true)]
    idle_exit: Option<f64>,
    /// Lease on a running trial, s: a killed worker's trial is taken again this long after
    /// its last renewal.
    #[arg(long, default_value_t = 60.0, allow_negative_numbers = true)]
    lease: f64,
    /// Serve only this study (default: every running study in the database).
    #[arg(long)]
    study: Option<String>,
    /// No line per trial.
    #[arg(long)]
    quiet: bool,
}

/// Arguments of `demcal pack`.
#[derive(clap::Args)]
struct PackArgs {
    /// Number of spheres.
    #[arg(long)]
    particles: usize,
    /// Mean radius, m.
    #[arg(long, allow_hyphen_values = true)]
    mean_radius: f64,
    /// Uniform radius spread relative to the mean (0.05 = ±5 %; ignored for lattices).
    #[arg(long, default_value_t = 0.05, allow_hyphen_values = true)]
    spread: f64,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Regular lattice instead of a random packing.
    #[arg(long, value_enum)]
    lattice: Option<LatticeKind>,
    /// Box side ratios x,y,z.
    #[arg(long, default_value = "1,1,1")]
    aspect: String,
    /// Target solid fraction of the random packing.
    #[arg(long, default_value_t = 0.63, allow_hyphen_values = true)]
    fraction: f64,
    /// Output module file.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `demcal cut`.
#[derive(clap::Args)]
struct CutArgs {
    /// Module file to cut from.
    module: PathBuf,
    /// Shape name.
    #[arg(long)]
    shape: String,
    /// Dimensions, `key=value,…`.
    #[arg(long, default_value = "")]
    dims: String,
    /// Centre of the cut in the module, `x,y,z` in m (default: the module's centre).
    #[arg(long, allow_hyphen_values = true)]
    at: Option<String>,
    /// Rotate the module first, `axis:degrees` (repeatable).
    #[arg(long, allow_hyphen_values = true)]
    rotate: Vec<String>,
    /// Output specimen file.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `demcal info`.
#[derive(clap::Args)]
struct InfoArgs {
    /// Module file.
    file: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `demcal bench`.
#[derive(clap::Args)]
struct BenchArgs {
    /// Spheres in the bar.
    #[arg(long)]
    particles: usize,
    /// Steps to time, per run.
    #[arg(long)]
    steps: u64,
    /// Timed runs of --steps steps on the same bar; the JSON lists each run's rate and
    /// their median.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Packing seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Use this packed module instead of packing a bar.
    #[arg(long)]
    module: Option<PathBuf>,
    /// Bond law to time.
    #[arg(long, value_enum, default_value_t = demcal::bench::BenchLaw::Elastic)]
    law: demcal::bench::BenchLaw,
    /// Also write the workload as LAMMPS input (data file, bond coefficients, script) into
    /// this folder, to time LAMMPS's BPM package on the same bar (laws `elastic`:
    /// bpm/rotational, `central`: bpm/spring).
    #[arg(long)]
    lammps: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `demcal run`.
#[derive(clap::Args)]
struct RunArgs {
    /// Experiment files (TOML), run one after another.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Folder for the run folders.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// Arguments of `demcal export`.
#[derive(clap::Args)]
struct ExportArgs {
    /// Experiment file (TOML) to export.
    #[arg(required_unless_present_any = ["read", "trial", "best"], conflicts_with_all = ["read", "trial", "best"])]
    experiment: Option<PathBuf>,
    /// Export the experiments of this stored trial (its parameters set), one folder each
    /// under --out.
    #[arg(long, conflicts_with_all = ["read", "best"])]
    trial: Option<i64>,
    /// Export the experiments of this study's best finished trial, as --trial does.
    #[arg(long, conflicts_with = "read")]
    best: Option<String>,
    /// Database of --trial and --best: an SQLite file, or postgres://user@host/dbname
    /// (default: $DEMCAL_DATABASE_URL, else demcal.sqlite).
    #[arg(long)]
    db: Option<String>,
    /// Target engine (only `lammps`).
    #[arg(long, default_value = "lammps")]
    format: String,
    /// Folder for the exported files.
    #[arg(long, required_unless_present = "read")]
    out: Option<PathBuf>,
    /// The specimen's spheres alone (positions, radii, masses), for your own model.
    #[arg(long)]
    specimen_only: bool,
    /// Read the results an exported run wrote into this folder and print them (JSON, the
    /// keys of `summary.json`).
    #[arg(long)]
    read: Option<PathBuf>,
    /// Worker threads for packing (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// Arguments of `demcal calibrate`.
#[derive(clap::Args)]
struct CalibrateArgs {
    /// Target file (JSON).
    #[arg(long)]
    target: PathBuf,
    /// Study file (TOML; default: the built-in calibration/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Study name (default: the study file's name, else the target's file stem).
    #[arg(long)]
    study: Option<String>,
    #[command(flatten)]
    run: StudyRunArgs,
    /// Continue a stored study of this name even though its configuration changed.
    #[arg(long)]
    allow_changed_config: bool,
}

/// Arguments of `demcal resume`.
#[derive(clap::Args)]
struct ResumeArgs {
    /// Study name.
    study: String,
    #[command(flatten)]
    run: StudyRunArgs,
}

/// Arguments of `demcal history`.
#[derive(clap::Args)]
struct HistoryArgs {
    /// Study name (default: list the studies).
    study: Option<String>,
    /// Database: an SQLite file, or postgres://user@host/dbname (default: $DEMCAL_DATABASE_URL,
    /// else demcal.sqlite).
    #[arg(long)]
    db: Option<String>,
    /// Only the best finished trial.
    #[arg(long)]
    best: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

/// Arguments of `demcal show`.
#[derive(clap::Args)]
struct ShowArgs {
    /// Trial id (the `id` column of `demcal history STUDY`).
    trial: i64,
    /// Database: an SQLite file, or postgres://user@host/dbname (default: $DEMCAL_DATABASE_URL,
    /// else demcal.sqlite).
    #[arg(long)]
    db: Option<String>,
    /// Write the trial's curves as CSV files into this folder.
    #[arg(long)]
    curves: Option<PathBuf>,
}

/// Options shared by `calibrate` and `resume`.
#[derive(clap::Args, Debug)]
struct StudyRunArgs {
    /// Database: an SQLite file, or postgres://user@host/dbname (default: $DEMCAL_DATABASE_URL,
    /// else demcal.sqlite).
    #[arg(long)]
    db: Option<String>,
    /// Worker tasks: trials run at once (default: the study's, else 2).
    #[arg(long)]
    workers: Option<usize>,
    /// Threads of each worker (default: the cores shared among the workers).
    #[arg(long)]
    threads_per_worker: Option<usize>,
    /// Folder under which the report folder is made.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    report: Option<PathBuf>,
    /// No line per trial.
    #[arg(long)]
    quiet: bool,
}

impl StudyRunArgs {
    fn options(&self, allow_changed_config: bool) -> Result<demcal::calibration::Options, Failure> {
        if self.threads_per_worker == Some(0) {
            return Err(bad("--threads-per-worker: must be at least 1"));
        }
        Ok(demcal::calibration::Options {
            db: database(self.db.as_deref())?,
            workers: self.workers,
            threads_per_worker: self.threads_per_worker,
            out: self.out.clone(),
            report: self.report.clone(),
            allow_changed_config,
            observer: Some(if self.quiet {
                Arc::new(progress::Log)
            } else if std::io::stdout().is_terminal() {
                Arc::new(Bar::default())
            } else {
                Arc::new(Lines)
            }),
        })
    }
}

fn calibration_failure(e: demcal::calibration::CalibrateError) -> Failure {
    use demcal::calibration::CalibrateError;
    match e {
        CalibrateError::Input(c) => bad(c.to_string()),
        CalibrateError::Database(m) | CalibrateError::Usage(m) => bad(m),
        CalibrateError::Failed(m) => Failure {
            code: 1,
            message: m,
        },
    }
}

/// A study's progress as lines on stdout (when stdout is not a terminal: logs, pipes).
struct Lines;

impl progress::Observer for Lines {
    fn study_started(&self, s: &progress::StudyStart) {
        say!("{}", study_line(s));
    }

    fn trial_done(&self, t: &progress::TrialDone) {
        say!("{}", t.line());
    }
}

/// The study's first line, and a line for each note.
fn study_line(s: &progress::StudyStart) -> String {
    let workers = if s.workers == 0 {
        "no workers of its own".to_string()
    } else {
        format!("{} worker(s) × {} thread(s)", s.workers, s.threads)
    };
    let mut text = format!(
        "study {}: {} on {} parameter(s), {workers}, at most {} trials",
        s.name, s.method, s.parameters, s.max_trials
    );
    for note in &s.notes {
        text.push_str(&format!("\nnote: {note}"));
    }
    text
}

/// A study's progress on a terminal: a bar of trials against the budget with the best cost
/// and the time left, the trial lines printed above it.
#[derive(Default)]
struct Bar {
    bar: std::sync::Mutex<Option<(indicatif::ProgressBar, f64)>>,
}

impl progress::Observer for Bar {
    fn study_started(&self, s: &progress::StudyStart) {
        let bar = indicatif::ProgressBar::new(s.max_trials as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} trials, {msg}, {elapsed} (ETA {eta})",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(s.name.clone());
        bar.set_message("no cost yet");
        bar.println(study_line(s));
        *self.bar.lock().expect("lock") = Some((bar, f64::INFINITY));
    }

    fn trial_done(&self, t: &progress::TrialDone) {
        if let Some((bar, best)) = self.bar.lock().expect("lock").as_mut() {
            bar.println(t.line());
            bar.inc(1);
            if let Ok(c) = t.cost {
                if c < *best {
                    *best = c;
                    bar.set_message(format!("best cost {c:.3e}"));
                }
            }
        }
    }

    fn study_finished(&self) {
        if let Some((bar, _)) = self.bar.lock().expect("lock").take() {
            bar.finish_and_clear();
        }
    }
}

/// An error for the user: exit code 2 for bad input, 1 for a failed run.
struct Failure {
    code: u8,
    message: String,
}

fn bad(message: impl Into<String>) -> Failure {
    Failure {
        code: 2,
        message: message.into(),
    }
}

fn parse_vec3(arg: &str, s: &str) -> Result<DVec3, Failure> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(format!("{arg}: expected three numbers x,y,z, got '{s}'")))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        return Err(bad(format!(
            "{arg}: expected three finite numbers x,y,z, got '{s}'"
        )));
    }
    Ok(DVec3::new(v[0], v[1], v[2]))
}

fn load(path: &std::path::Path) -> Result<Module, Failure> {
    Module::load(path).map_err(|e| bad(e.to_string()))
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Pack(a) => pack_command(a),
        Command::Cut(a) => cut_command(a),
        Command::Info(a) => info_command(a),
        Command::Bench(a) => bench_command(a),
        Command::Run(a) => run_command(a),
        Command::Export(a) => export_command(a),
        Command::Calibrate(a) => calibrate_command(a),
        Command::Resume(a) => resume_command(a),
        Command::History(a) => history_command(a),
        Command::Show(a) => show_command(a),
        Command::Worker(a) => worker_command(a),
    }
}

/// The database of `--db`, else of `DEMCAL_DATABASE_URL`, else `demcal.sqlite`.
fn database(arg: Option<&str>) -> Result<demcal::store::Location, Failure> {
    demcal::store::Location::from_arg_or_env(arg).map_err(bad)
}

/// A failed run or write (exit code 1).
fn failed(message: impl ToString) -> Failure {
    Failure {
        code: 1,
        message: message.to_string(),
    }
}

fn pack_command(a: PackArgs) -> Result<(), Failure> {
    if a.particles == 0 {
        return Err(bad("--particles: must be at least 1"));
    }
    if !(a.mean_radius > 0.0 && a.mean_radius.is_finite()) {
        return Err(bad(format!(
            "--mean-radius: must be a positive length in m, got {}",
            a.mean_radius
        )));
    }
    if !(0.0..1.0).contains(&a.spread) {
        return Err(bad(format!(
            "--spread: must be in [0, 1), got {}",
            a.spread
        )));
    }
    let aspect = parse_vec3("--aspect", &a.aspect)?;
    let module = match a.lattice {
        Some(kind) => recipe::lattice_module(kind, a.particles, a.mean_radius, aspect.to_array())
            .map_err(|e| bad(format!("--{e}")))?,
        None => {
            let spec = PackSpec {
                particles: a.particles,
                mean_radius: a.mean_radius,
                spread: a.spread,
                seed: a.seed,
                aspect: aspect.to_array(),
                target_fraction: a.fraction,
                ..PackSpec::default()
            };
            spec.validate().map_err(|e| bad(format!("--{e}")))?;
            recipe::packed_module(&spec).map_err(failed)?
        }
    };
    module.save(&a.out).map_err(failed)?;
    let s = module.stats();
    say!(
        "{}: {} spheres, interior solid fraction {:.4}, largest overlap {:.4} r̄",
        a.out.display(),
        s.particles,
        s.solid_fraction,
        s.max_overlap_ratio
    );
    Ok(())
}

fn cut_command(a: CutArgs) -> Result<(), Failure> {
    let mut m = load(&a.module)?;
    let dims = recipe::parse_dims(&a.dims).map_err(|e| bad(format!("--dims: {e}")))?;
    let shape = Shape::from_name(&a.shape, &dims).map_err(|e| bad(format!("--{e}")))?;
    let rotations: Vec<recipe::Rotation> = a
        .rotate
        .iter()
        .map(|r| r.parse())
        .collect::<Result<_, String>>()
        .map_err(|e| bad(format!("--rotate: {e}")))?;
    recipe::rotate_all(&mut m, &rotations).map_err(|e| bad(format!("--{e}")))?;
    let at = match a.at {
        Some(s) => parse_vec3("--at", &s)?,
        None => m.centre(),
    };
    let specimen = cut(&m, &shape, at).map_err(|e| bad(format!("--shape: {e}")))?;
    specimen.save(&a.out).map_err(failed)?;
    say!(
        "{}: {} spheres cut as {}",
        a.out.display(),
        specimen.len(),
        shape.name()
    );
    Ok(())
}

fn info_command(a: InfoArgs) -> Result<(), Failure> {
    let m = load(&a.file)?;
    let s = m.stats();
    if a.json {
        say!(
            "{}",
            serde_json::to_string_pretty(&s).expect("stats serialise")
        );
        return Ok(());
    }
    say!("file             {}", a.file.display());
    say!("particles        {}", s.particles);
    say!(
        "mean radius      {:.6e} m (min {:.6e}, max {:.6e})",
        s.mean_radius,
        s.min_radius,
        s.max_radius
    );
    say!(
        "solid fraction   {:.4} (interior, 2 r̄ from the faces)",
        s.solid_fraction
    );
    say!("max overlap      {:.5} r̄", s.max_overlap_ratio);
    say!("coordination     {:.3}", s.coordination);
    say!("bounds           {:?} .. {:?} m", s.bounds[0], s.bounds[1]);
    let history = if s.history.is_empty() {
        "-".to_string()
    } else {
        s.history.join("; ")
    };
    say!("history          {history}");
    Ok(())
}

fn bench_command(a: BenchArgs) -> Result<(), Failure> {
    if a.particles < 2 {
        return Err(bad("--particles: must be at least 2"));
    }
    if a.steps == 0 {
        return Err(bad("--steps: must be at least 1"));
    }
    if a.repeat == 0 {
        return Err(bad("--repeat: must be at least 1"));
    }
    check_threads(a.threads)?;
    if a.repeat > 10_000 {
        return Err(bad(format!("--repeat: at most 10000, got {}", a.repeat)));
    }
    let module = a.module.as_deref().map(load).transpose()?;
    let report = demcal::bench::run(&demcal::bench::BenchSpec {
        particles: a.particles,
        steps: a.steps,
        repeat: a.repeat,
        threads: a.threads,
        seed: a.seed,
        module,
        law: a.law,
        lammps: a.lammps,
    })
    .map_err(failed)?;
    if a.json {
        say!(
            "{}",
            serde_json::to_string_pretty(&report).expect("report serialises")
        );
        return Ok(());
    }
    say!(
        "{} particles, {} bonds, {:?} bonds, {} threads: {} × {} steps in {:.3} s = {:.3e} particle-steps/s, {:.3e} bond updates/s (median of the runs {:.3e}; bond pass {:.3} s; dt {:.3e} s, peak RSS {:.1} MiB)",
        report.particles,
        report.bonds,
        report.law,
        report.threads,
        report.repeat,
        report.steps,
        report.seconds,
        report.particle_steps_per_s,
        report.bond_updates_per_s,
        report.bond_updates_per_s_median,
        report.pass_seconds.bonds,
        report.time_step_s,
        report.peak_rss_bytes.unwrap_or(0) as f64 / 1048576.0
    );
    Ok(())
}

/// `--threads`: at least one, at most four a core (enough to oversubscribe on purpose).
fn check_threads(threads: Option<usize>) -> Result<(), Failure> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match threads {
        Some(0) => Err(bad("--threads: must be at least 1")),
        Some(t) if t > 4 * cores => Err(bad(format!(
            "--threads: {t} on {cores} core(s): at most {}",
            4 * cores
        ))),
        _ => Ok(()),
    }
}

fn run_command(a: RunArgs) -> Result<(), Failure> {
    check_threads(a.threads)?;
    for file in &a.files {
        match demcal::run::run_file(file, &a.out, a.threads) {
            Ok(dir) => say!("{}: done, results in {}", file.display(), dir.display()),
            Err(demcal::run::RunError::Config(e)) => return Err(bad(e.to_string())),
            Err(e) => return Err(failed(e)),
        }
    }
    Ok(())
}

fn export_command(a: ExportArgs) -> Result<(), Failure> {
    use demcal::export::lammps;
    use demcal::run::RunError;
    check_threads(a.threads)?;
    let failure = |e: RunError| match e {
        RunError::Config(e) => bad(e.to_string()),
        e => failed(e),
    };
    if let Some(dir) = &a.read {
        let results = lammps::read(dir).map_err(failure)?;
        say!(
            "{}",
            serde_json::to_string_pretty(&results).map_err(failed)?
        );
        return Ok(());
    }
    if a.format != "lammps" {
        return Err(bad(format!(
            "--format: only lammps is built, got {}",
            a.format
        )));
    }
    let Some(out) = &a.out else {
        return Err(bad("--out: give the folder for the exported files"));
    };
    let choice = match (&a.experiment, a.trial, &a.best) {
        (Some(file), _, _) => {
            let written =
                lammps::export_file(file, out, a.specimen_only, a.threads).map_err(failure)?;
            say!("{}: {}", file.display(), written.summary);
            for f in &written.files {
                say!("  wrote {}", f.display());
            }
            return Ok(());
        }
        (None, Some(id), _) => demcal::calibration::history::TrialChoice::Id(id),
        (None, None, Some(study)) => {
            demcal::calibration::history::TrialChoice::BestOf(study.clone())
        }
        (None, None, None) => return Err(bad("give an experiment file, --trial or --best")),
    };
    let db = database(a.db.as_deref())?;
    let (id, experiments) =
        demcal::calibration::history::trial_experiments(&db, &choice).map_err(bad)?;
    // Each experiment into a folder of its own; one that does not map is skipped with its
    // reason, and only when none maps is it refused.
    let mut refused = Vec::new();
    let mut exported = 0;
    for (kind, cfg) in experiments {
        let label = PathBuf::from(format!("trial {id}, experiments.{kind}"));
        let dir = out.join(kind.name());
        match lammps::export_experiment(cfg, &label, &dir, a.specimen_only, a.threads) {
            Ok(written) => {
                exported += 1;
                say!("{}: {}", label.display(), written.summary);
                for f in &written.files {
                    say!("  wrote {}", f.display());
                }
            }
            Err(RunError::Config(e)) => refused.push(e.to_string()),
            Err(e) => return Err(failed(e)),
        }
    }
    if exported == 0 {
        return Err(bad(refused.join("; ")));
    }
    for r in refused {
        say!("not exported: {r}");
    }
    Ok(())
}

fn calibrate_command(a: CalibrateArgs) -> Result<(), Failure> {
    let opts = a.run.options(a.allow_changed_config)?;
    let report =
        demcal::calibration::calibrate(&a.target, a.config.as_deref(), a.study.as_deref(), &opts)
            .map_err(calibration_failure)?;
    say!("\n{}", report.table());
    Ok(())
}

fn resume_command(a: ResumeArgs) -> Result<(), Failure> {
    let opts = a.run.options(false)?;
    let report = demcal::calibration::resume(&a.study, &opts).map_err(calibration_failure)?;
    say!("\n{}", report.table());
    Ok(())
}

fn history_command(a: HistoryArgs) -> Result<(), Failure> {
    use demcal::calibration::history;
    let db = database(a.db.as_deref())?;
    let text = match &a.study {
        None => history::studies(&db, a.format),
        Some(s) => history::trials(&db, s, a.best, a.format),
    }
    .map_err(bad)?;
    say!("{}", text.trim_end());
    Ok(())
}

fn show_command(a: ShowArgs) -> Result<(), Failure> {
    let text = demcal::calibration::history::show(
        &database(a.db.as_deref())?,
        a.trial,
        a.curves.as_deref(),
    )
    .map_err(bad)?;
    say!("{text}");
    Ok(())
}

/// Connections of a `demcal worker` to a server database: one for the queue, one for the
/// lease renewals.
const WORKER_CONNECTIONS: u32 = 2;

fn worker_command(a: WorkerArgs) -> Result<(), Failure> {
    use demcal::calibration::worker::{self, WorkerOptions, MAX_LEASE_S, MIN_LEASE_S};
    let db = database(a.db.as_deref())?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = a.threads.unwrap_or(cores);
    if threads == 0 || threads > 4 * cores {
        return Err(bad(format!(
            "--threads: must be 1 to {} on {cores} core(s), got {threads}",
            4 * cores
        )));
    }
    if a.max_trials == Some(0) {
        return Err(bad("--max-trials: must be at least 1"));
    }
    if let Some(s) = a.idle_exit {
        if !(s.is_finite() && (0.0..=1e7).contains(&s)) {
            return Err(bad(format!("--idle-exit: must be 0 to 1e7 s, got {s}")));
        }
    }
    if !(a.lease.is_finite() && (MIN_LEASE_S..=MAX_LEASE_S).contains(&a.lease)) {
        return Err(bad(format!(
            "--lease: must be {MIN_LEASE_S} to {MAX_LEASE_S} s, got {}",
            a.lease
        )));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(failed)?;
    let name = demcal::store::this_process();
    let served = rt.block_on(async {
        let store = demcal::store::Store::open_with(&db, WORKER_CONNECTIONS)
            .await
            .map_err(|e| {
                if e.is_unusable() {
                    bad(e.to_string())
                } else {
                    failed(e)
                }
            })?;
        let study = match &a.study {
            None => None,
            Some(n) => Some(
                store
                    .study(n)
                    .await
                    .map_err(failed)?
                    .ok_or_else(|| bad(format!("{db}: no study named '{}'", n.escape_debug())))?
                    .id,
            ),
        };
        let report: Option<std::sync::Arc<dyn Fn(String) + Send + Sync>> = if a.quiet {
            None
        } else {
            let who = name.clone();
            Some(std::sync::Arc::new(move |line: String| {
                say!("worker {who}: {line}")
            }))
        };
        let options = WorkerOptions {
            name: name.clone(),
            threads,
            max_trials: a.max_trials,
            idle_exit_s: a.idle_exit,
            lease_s: a.lease,
            study,
            report,
        };
        // SIGTERM (preemption, scancel, the end of a batch job) or Ctrl-C: stop, and give a
        // running trial back to the queue.
        let (asked, stop) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            use tokio::signal::unix::{signal, SignalKind};
            if let Ok(mut term) = signal(SignalKind::terminate()) {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = tokio::signal::ctrl_c() => {}
                }
                let _ = asked.send(true);
            }
        });
        let served = worker::serve(store.clone(), options, None, stop)
            .await
            .map_err(failed);
        store.close().await;
        served
    })?;
    if !a.quiet {
        say!(
            "worker {name}: {} trial(s) stored, {} not stored (lease lost)",
            served.stored,
            served.discarded
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            // clap's message up to its usage block, on one line: a list such as the
            // missing arguments follows its first line.
            let text = e.to_string();
            let first = text
                .lines()
                .map(str::trim)
                .take_while(|l| !l.starts_with("Usage:"))
                .filter(|l| !l.is_empty())
                .collect::<Vec<_>>()
                .join(" ");
            let first = first.trim_start_matches("error: ");
            // Keep the error on one line, with the values an enumerated option takes.
            use clap::error::{ContextKind, ContextValue};
            match e.get(ContextKind::ValidValue) {
                Some(ContextValue::Strings(valid)) => {
                    eprintln!("demcal: {first} (expected one of: {})", valid.join(", "))
                }
                _ => eprintln!("demcal: {first}"),
            }
            return ExitCode::from(2);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("demcal: {}", demcal::util::one_line_message(&f.message));
            ExitCode::from(f.code)
        }
    }
}
