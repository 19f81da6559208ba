//! Mutation fuzzing of every input demcal reads: targets, studies, experiment files, module
//! files and command lines. Each case mutates a shipped file (numbers swapped for extreme
//! ones, lines dropped or doubled, text cut short); whatever comes out, parsing must not
//! panic, a refused input must be one line naming the file, and on the command line a bad
//! input must exit 2 within a time limit and leave no database behind.
//!
//! The cases are drawn from a fixed seed, so a failure repeats. `DEMCAL_FUZZ_CASES` sets how
//! many in-process cases each parser gets (default 2000) and `DEMCAL_FUZZ_PROCESSES` how many
//! command lines are run (default 100); a longer campaign is
//! `DEMCAL_FUZZ_CASES=20000 DEMCAL_FUZZ_PROCESSES=2000 cargo test --release fuzz`.

use demcal::calibration::study::Study;
use demcal::calibration::target::Target;
use demcal::run::ExperimentFile;
use demcal::specimen::module::Module;
use glam::DVec3;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// xorshift64*: a small deterministic generator, so that every run draws the same cases.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.below(xs.len())]
    }
}

fn env_count(key: &str, default: usize) -> usize {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Values that broke or stretched parsers before: extremes, non-numbers, wrong types.
const EXTREMES: &[&str] = &[
    "0",
    "-1",
    "1",
    "2",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "1e12",
    "1000000000",
    "18446744073709551615",
    "9223372036854775807",
    "576460752303423488",
    "0.0",
    "\"\"",
    "\"x\\ny\"",
    "[]",
    "{}",
    "[1e308, 1.0, 1.0]",
    "[1e-300, 1.0, 1.0]",
    "true",
];

/// Byte ranges of the numbers in `text` (a digit, with its sign, point and exponent).
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit()
            && (i == 0 || !b[i - 1].is_ascii_alphanumeric() && b[i - 1] != b'_')
        {
            let start = if i > 0 && b[i - 1] == b'-' { i - 1 } else { i };
            let mut j = i;
            while j < b.len() && (b[j].is_ascii_digit() || b".eE+-_".contains(&b[j])) {
                j += 1;
            }
            spans.push((start, j));
            i = j;
        } else {
            i += 1;
        }
    }
    spans
}

/// One to three mutations of `text`.
fn mutate(text: &str, rng: &mut Rng) -> String {
    let mut s = text.to_string();
    for _ in 0..1 + rng.below(3) {
        match rng.below(6) {
            0..=2 => {
                let spans = numbers(&s);
                if !spans.is_empty() {
                    let (a, b) = *rng.pick(&spans);
                    let value: &str = rng.pick::<&str>(EXTREMES);
                    s.replace_range(a..b, value);
                }
            }
            3 => {
                let mut lines: Vec<&str> = s.lines().collect();
                if !lines.is_empty() {
                    let k = rng.below(lines.len());
                    lines.remove(k);
                }
                s = lines.join("\n");
            }
            4 => {
                let mut lines: Vec<String> = s.lines().map(String::from).collect();
                if !lines.is_empty() {
                    let k = rng.below(lines.len());
                    let copy = lines[k].clone();
                    lines.insert(k, copy);
                }
                s = lines.join("\n");
            }
            _ => {
                let mut cut = rng.below(s.len() + 1);
                while !s.is_char_boundary(cut) {
                    cut -= 1;
                }
                s.truncate(cut);
            }
        }
    }
    s
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn read(path: &str) -> String {
    std::fs::read_to_string(repo(path)).unwrap()
}

/// Run `parse` on `text`; it must not panic, and a refusal must be one line naming `file`.
fn parses_or_refuses<T, E: std::fmt::Display>(
    what: &str,
    text: &str,
    file: &Path,
    parse: impl FnOnce() -> Result<T, E>,
) -> Option<T> {
    match catch_unwind(AssertUnwindSafe(parse)) {
        Err(_) => panic!("{what}: the parser panicked on:\n{text}"),
        Ok(Ok(v)) => Some(v),
        Ok(Err(e)) => {
            let message = e.to_string();
            assert!(
                !message.contains('\n') && message.contains(&file.display().to_string()),
                "{what}: not one line naming the file: {message:?}\nfor:\n{text}"
            );
            None
        }
    }
}

#[test]
fn mutated_targets_studies_and_experiment_files_parse_or_are_refused_in_one_line() {
    let cases = env_count("DEMCAL_FUZZ_CASES", 2000);
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    // In targets/, so that a target's measured specimens (targets/data/) are found.
    let file = Path::new("targets/fuzzed.input");
    let steel = Target::parse(&read("targets/steel.json"), file).unwrap();
    let targets = [
        read("targets/steel.json"),
        read("targets/glass.json"),
        read("targets/alumina-on-glass.json"),
    ];
    let study = read("calibration/default.toml");
    let experiments: Vec<String> = [
        "examples/tensile-steel.toml",
        "examples/drop-steel.toml",
        "examples/shear-steel.toml",
        "examples/oblique-steel.toml",
        "examples/tensile-din50125-full.toml",
    ]
    .iter()
    .map(|p| read(p))
    .collect();
    let (mut accepted, mut refused) = (0, 0);
    for _ in 0..cases {
        let text = mutate(rng.pick::<String>(&targets), &mut rng);
        let ok = parses_or_refuses("target", &text, file, || Target::parse(&text, file));
        let text = mutate(&study, &mut rng);
        let ok2 = parses_or_refuses("study", &text, file, || Study::parse(&text, file, &steel));
        let text = mutate(rng.pick::<String>(&experiments), &mut rng);
        let ok3 = parses_or_refuses("experiment", &text, file, || {
            ExperimentFile::parse(&text, file)
        });
        for ok in [ok.is_some(), ok2.is_some(), ok3.is_some()] {
            if ok {
                accepted += 1;
            } else {
                refused += 1;
            }
        }
    }
    eprintln!("fuzzed parsers: {accepted} inputs accepted, {refused} refused");
    // The mutations are strong enough to break most inputs, and mild enough to leave some.
    assert!(refused > accepted / 4 && accepted > 0);
}

/// A module file's bytes around `header` (JSON) and `spheres` (x y z r records), with the
/// checksum made to match, so that the loader's checks past the checksum are exercised.
fn module_bytes(header: &[u8], spheres: &[f64]) -> Vec<u8> {
    let mut buf = b"DEMCALMD".to_vec();
    buf.extend_from_slice(&1u32.to_le_bytes());
    buf.extend_from_slice(&(header.len() as u32).to_le_bytes());
    buf.extend_from_slice(header);
    for v in spheres {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in &buf {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    buf.extend_from_slice(&h.to_le_bytes());
    buf
}

/// A valid eight-sphere module, as its header JSON and sphere records.
fn small_module(dir: &Path) -> (String, Vec<f64>) {
    let positions: Vec<DVec3> = (0..8)
        .map(|k| DVec3::new((k & 1) as f64, (k >> 1 & 1) as f64, (k >> 2) as f64) * 2e-3)
        .collect();
    let module = Module::new(
        positions.clone(),
        vec![1e-3; 8],
        [DVec3::splat(-1e-3), DVec3::splat(3e-3)],
        serde_json::json!({ "lattice": "sc" }),
    );
    let path = dir.join("seed.dem");
    module.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let header = String::from_utf8(bytes[16..16 + hlen].to_vec()).unwrap();
    let spheres = bytes[16 + hlen..bytes.len() - 8]
        .chunks(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (header, spheres)
}

const SPHERE_EXTREMES: &[f64] = &[
    f64::NAN,
    f64::INFINITY,
    -1e308,
    1e308,
    0.0,
    -1e-3,
    1e-320,
    1e6,
];

#[test]
fn mutated_module_files_load_or_are_refused_in_one_line() {
    let cases = env_count("DEMCAL_FUZZ_CASES", 2000);
    let dir = tempfile::tempdir().unwrap();
    let (header, spheres) = small_module(dir.path());
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let path = dir.path().join("fuzzed.dem");
    for _ in 0..cases {
        let header = mutate(&header, &mut rng);
        let mut spheres = spheres.clone();
        for _ in 0..rng.below(3) {
            let k = rng.below(spheres.len());
            spheres[k] = *rng.pick(SPHERE_EXTREMES);
        }
        spheres.truncate(spheres.len() - 4 * rng.below(2));
        let mut bytes = module_bytes(header.as_bytes(), &spheres);
        if rng.below(8) == 0 {
            let k = rng.below(bytes.len());
            bytes[k] ^= 1 << rng.below(8);
        }
        std::fs::write(&path, &bytes).unwrap();
        if let Some(m) = parses_or_refuses("module", &header, &path, || Module::load(&path)) {
            assert_eq!(m.positions.len(), m.radii.len());
            assert!(m.positions.iter().all(|p| p.is_finite()));
            assert!(m.radii.iter().all(|r| r.is_finite() && *r > 0.0));
        }
    }
}

/// Run demcal in `dir`, killing it after `limit`: (exit code, stderr); a hang fails.
fn run_with_limit(args: &[&str], dir: &Path, limit: Duration) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_demcal"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            return (
                status.code(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            );
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("demcal {args:?} still ran after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Exit 2, one line of error, naming `needle`.
fn refused(args: &[&str], dir: &Path, needle: &str, input: &str) {
    let (code, err) = run_with_limit(args, dir, Duration::from_secs(60));
    assert_eq!(code, Some(2), "demcal {args:?}: {err}\nfor:\n{input}");
    assert_eq!(err.trim().lines().count(), 1, "demcal {args:?}: {err}");
    assert!(err.contains(needle), "demcal {args:?}: {err} (no {needle})");
}

#[test]
fn bad_inputs_on_the_command_line_exit_2_in_one_line_and_write_no_database() {
    let processes = env_count("DEMCAL_FUZZ_PROCESSES", 100);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut rng = Rng(0x853c_49e6_748f_ea9b);
    let file = Path::new("x");
    let targets = [
        read("targets/steel.json"),
        read("targets/glass.json"),
        read("targets/alumina-on-glass.json"),
    ];
    let experiments = [
        read("examples/tensile-steel.toml"),
        read("examples/drop-steel.toml"),
    ];
    let (header, spheres) = small_module(d);
    // The steel target's measured specimens, where its file in `d` looks for them.
    let data = d.join("data/steel-1045-normalized");
    std::fs::create_dir_all(&data).unwrap();
    for k in 1..=3 {
        let name = format!("specimen-{k}.csv");
        std::fs::copy(
            format!("targets/data/steel-1045-normalized/{name}"),
            data.join(&name),
        )
        .unwrap();
    }
    let target_file = d.join("t.json");
    let bad_particles = ["0", "-1", "1e12", "nan", "x", "18446744073709551616"];
    let bad_radius = ["0", "-1e-3", "nan", "inf", "1e308", "1e-320"];
    let bad_aspect = [
        "1e308,1,1",
        "1e-300,1,1",
        "0,1,1",
        "1,1",
        "a,b,c",
        "nan,1,1",
    ];
    let bad_threads = ["0", "1000000000", "-2"];
    // Database paths and URLs that name no usable database (a blank, stdin's dash, an
    // option's dashes, another server, a URL without a host).
    let bad_databases = [
        "  ",
        "\t",
        "-",
        "--",
        "sqlite:",
        "sqlite: ",
        "mysql://u@h/d",
        "postgres://",
        "postgres://u:pw@/d",
        "a\nb.sqlite",
    ];
    let bad_worker_flags = [
        ("--threads", "0"),
        ("--threads", "1000000000"),
        ("--lease", "-1"),
        ("--lease", "nan"),
        ("--lease", "1e300"),
        ("--idle-exit", "-1"),
        ("--idle-exit", "nan"),
        ("--max-trials", "0"),
    ];
    let steel = read("targets/steel.json");
    let specimen = read("targets/data/steel-1045-normalized/specimen-2.csv");
    let fifo = d.join("pipe");
    let has_fifo = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    // clap's own errors are one line too, and keep what they list (a missing argument).
    refused(&["bench", "--particles", "200"], d, "--steps", "");
    refused(&["pack", "--partcles", "3"], d, "--particles", "");
    let mut run = 0;
    while run < processes {
        match rng.below(9) {
            // A target the parser refuses: calibrate exits 2 and makes no database.
            0 => {
                let text = mutate(rng.pick::<String>(&targets), &mut rng);
                if Target::parse(&text, &target_file).is_ok() {
                    continue;
                }
                std::fs::write(&target_file, &text).unwrap();
                let args = ["calibrate", "--target", "t.json", "--db", "f.sqlite"];
                refused(&args, d, "t.json", &text);
                assert!(
                    !d.join("f.sqlite").exists(),
                    "a database was written for:\n{text}"
                );
            }
            // An experiment file the parser refuses: run exits 2 and makes no run folder.
            1 => {
                let text = mutate(rng.pick::<String>(&experiments), &mut rng);
                if ExperimentFile::parse(&text, file).is_ok() {
                    continue;
                }
                std::fs::write(d.join("e.toml"), &text).unwrap();
                refused(&["run", "e.toml", "--out", "runs"], d, "e.toml", &text);
                assert!(
                    !d.join("runs").exists()
                        || std::fs::read_dir(d.join("runs")).unwrap().next().is_none()
                );
            }
            // A module the loader refuses: info and cut exit 2.
            2 => {
                let text = mutate(&header, &mut rng);
                let bytes = module_bytes(text.as_bytes(), &spheres);
                std::fs::write(d.join("m.dem"), bytes).unwrap();
                if Module::load(&d.join("m.dem")).is_ok() {
                    continue;
                }
                refused(&["info", "m.dem"], d, "m.dem", &text);
                refused(
                    &["cut", "m.dem", "--shape", "sphere", "--out", "c.dem"],
                    d,
                    "m.dem",
                    &text,
                );
            }
            // One bad number among good ones: pack and bench exit 2 naming the option.
            3 => {
                let (option, value) = match rng.below(3) {
                    0 => ("--particles", *rng.pick(&bad_particles)),
                    1 => ("--mean-radius", *rng.pick(&bad_radius)),
                    _ => ("--aspect", *rng.pick(&bad_aspect)),
                };
                let mut args: Vec<&str> = ["pack", "--out", "p.dem"].to_vec();
                for (o, v) in [("--particles", "200"), ("--mean-radius", "1e-3")] {
                    if o != option {
                        args.extend([o, v]);
                    }
                }
                let with = format!("{option}={value}");
                args.push(&with);
                refused(&args, d, option.trim_start_matches('-'), &with);
                assert!(!d.join("p.dem").exists());
            }
            // A measured specimen curve mutated under the steel target: refused in one line
            // naming the target, no database.
            5 => {
                let text = mutate(&specimen, &mut rng);
                let csv = data.join("specimen-2.csv");
                std::fs::write(&csv, &text).unwrap();
                std::fs::write(&target_file, &steel).unwrap();
                let loaded = Target::load(&target_file);
                if loaded.is_err() {
                    let args = ["calibrate", "--target", "t.json", "--db", "f.sqlite"];
                    refused(&args, d, "t.json", &text);
                    assert!(!d.join("f.sqlite").exists(), "a database for:\n{text}");
                }
                std::fs::write(&csv, &specimen).unwrap();
                if loaded.is_ok() {
                    continue;
                }
            }
            // A database that is no database: every command that takes --db refuses it.
            6 => {
                let db = *rng.pick(&bad_databases);
                let with = format!("--db={db}");
                let command = *rng.pick(&["history", "resume", "worker"]);
                let mut args = vec![command, with.as_str()];
                if command == "resume" {
                    args.push("s");
                }
                refused(&args, d, "--db", &with);
                let left: Vec<_> = std::fs::read_dir(d)
                    .unwrap()
                    .filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.trim().is_empty() || n.starts_with('-'))
                    .collect();
                assert!(left.is_empty(), "{with} made {left:?}");
            }
            // Worker flags out of range: exit 2 naming the flag, before any database.
            7 => {
                let (flag, value) = *rng.pick(&bad_worker_flags);
                let with = format!("{flag}={value}");
                refused(&["worker", "--db", "w.sqlite", &with], d, flag, &with);
                assert!(!d.join("w.sqlite").exists(), "{with} made a database");
            }
            // Special files as inputs: refused at once, never read.
            8 => {
                let special = if has_fifo && rng.below(2) == 0 {
                    fifo.display().to_string()
                } else {
                    "/dev/zero".to_string()
                };
                if !Path::new(&special).exists() {
                    continue;
                }
                let args: Vec<&str> = match rng.below(3) {
                    0 => vec!["run", &special, "--out", "runs"],
                    1 => vec!["calibrate", "--target", &special, "--db", "f.sqlite"],
                    _ => vec!["info", &special],
                };
                refused(&args, d, "not a regular file", &special);
                assert!(!d.join("f.sqlite").exists());
            }
            // Threads no machine has.
            _ => {
                let value = *rng.pick(&bad_threads);
                let with = format!("--threads={value}");
                refused(
                    &["bench", "--particles", "200", "--steps", "10", &with],
                    d,
                    "threads",
                    &with,
                );
            }
        }
        run += 1;
    }
}
