//! The command line: bad input is one line naming the argument, exit code 2.

use crate::util::demcal;

fn assert_bad(args: &[&str], needle: &str) {
    let out = demcal(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: one line, got {err:?}"
    );
    assert!(err.contains(needle), "{args:?}: '{needle}' not in {err:?}");
}

#[test]
fn options_are_refused_as_options_and_numbers_and_names_stay_short_and_on_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("s.sqlite");
    let db = db.to_str().unwrap();
    let target = concat!(env!("CARGO_MANIFEST_DIR"), "/targets/glass.json");
    // A worker count is the command line's, not the target file's.
    for (option, value) in [("--workers", "100000"), ("--threads-per-worker", "100000")] {
        let out = demcal(&["calibrate", "--target", target, "--db", db, option, value]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.starts_with(&format!("demcal: {option}: ")),
            "{option}: {err:?}"
        );
        assert!(!err.contains("glass.json"), "{err:?}");
    }
    assert!(
        !std::path::Path::new(db).exists(),
        "no database for bad options"
    );
    // A study name with a line break is refused, and its message stays one line.
    assert_bad(
        &[
            "calibrate",
            "--target",
            target,
            "--db",
            db,
            "--study",
            "a\nb",
        ],
        "study",
    );
    std::fs::write(db, "").unwrap();
    assert_bad(&["resume", "a\nb", "--db", db], "a\\nb");
    std::fs::remove_file(db).unwrap();
    // −1e308 written out is 310 characters; the message prints it in exponent form.
    let experiment = dir.path().join("e.toml");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/drop-steel.toml"
    ))
    .unwrap()
    .replace("height_mm = 10.0", "height_mm = -1e308");
    std::fs::write(&experiment, text).unwrap();
    let out = demcal(&[
        "run",
        experiment.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("-1e308") && err.len() < 200, "{err:?}");
}

#[test]
fn bad_arguments_are_one_line_errors_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.dem");
    let o = out.to_str().unwrap();
    assert_bad(
        &[
            "pack",
            "--particles",
            "100",
            "--mean-radius",
            "-1e-3",
            "--out",
            o,
        ],
        "--mean-radius",
    );
    assert_bad(
        &[
            "pack",
            "--particles",
            "100",
            "--mean-radius",
            "1e-3",
            "--spread",
            "1",
            "--out",
            o,
        ],
        "--spread",
    );
    assert_bad(
        &[
            "pack",
            "--particles",
            "0",
            "--mean-radius",
            "1e-3",
            "--out",
            o,
        ],
        "--particles",
    );
    assert_bad(
        &[
            "pack",
            "--particles",
            "ten",
            "--mean-radius",
            "1e-3",
            "--out",
            o,
        ],
        "--particles",
    );
    assert_bad(
        &[
            "pack",
            "--particles",
            "100",
            "--mean-radius",
            "1e-3",
            "--lattice",
            "hcp",
            "--out",
            o,
        ],
        "expected one of: sc, fcc",
    );
    assert_bad(
        &["history", "--format", "xml"],
        "expected one of: table, json, csv",
    );
    assert_bad(
        &[
            "bench",
            "--particles",
            "100",
            "--steps",
            "1",
            "--threads",
            "1000000000",
        ],
        "--threads",
    );
    assert_bad(
        &[
            "bench",
            "--particles",
            "100",
            "--steps",
            "1",
            "--repeat",
            "1000000000",
        ],
        "--repeat",
    );
    // Sizes the machine cannot hold are refused with the estimate, not aborted on.
    assert_bad(
        &[
            "pack",
            "--particles",
            "1000000000000",
            "--mean-radius",
            "1e-3",
            "--out",
            o,
        ],
        "GiB",
    );
    assert_bad(
        &[
            "pack",
            "--particles",
            "200",
            "--mean-radius",
            "1e-3",
            "--aspect",
            "1e308,1,1",
            "--out",
            o,
        ],
        "--aspect",
    );
    assert_bad(
        &["info", "/nonexistent/module.dem"],
        "/nonexistent/module.dem",
    );
    assert_bad(&["bench", "--particles", "100", "--steps", "0"], "--steps");
    assert_bad(
        &[
            "bench",
            "--particles",
            "100",
            "--steps",
            "5",
            "--repeat",
            "0",
        ],
        "--repeat",
    );
    // A real module for the cut errors.
    let ok = demcal(&[
        "pack",
        "--particles",
        "1000",
        "--mean-radius",
        "1e-3",
        "--lattice",
        "sc",
        "--out",
        o,
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let spec = dir.path().join("s.dem");
    let s = spec.to_str().unwrap();
    assert_bad(&["cut", o, "--shape", "teapot", "--out", s], "teapot");
    assert_bad(
        &[
            "cut",
            o,
            "--shape",
            "sphere",
            "--dims",
            "diameter=3",
            "--out",
            s,
        ],
        "diameter",
    );
    assert_bad(
        &[
            "cut",
            o,
            "--shape",
            "sphere",
            "--dims",
            "radius_mm=30",
            "--out",
            s,
        ],
        "sticks out by",
    );
    std::fs::write(&spec, b"garbage").unwrap();
    assert_bad(&["info", s], "not a demcal module");
    // A worker's numbers are checked before it opens (or creates) a database.
    let db = dir.path().join("w.sqlite");
    let w = db.to_str().unwrap();
    for (option, value) in [
        ("--threads", "0"),
        ("--threads", "100000"),
        ("--lease", "nan"),
        ("--lease", "0.1"),
        ("--lease", "1e9"),
        ("--idle-exit", "-1"),
        ("--lease", "-5"),
        ("--idle-exit", "inf"),
        ("--max-trials", "0"),
    ] {
        assert_bad(&["worker", "--db", w, option, value], option);
    }
    assert_bad(&["worker", "--db", "postgres://u:pw@/d"], "--db");
    assert_bad(&["worker", "--db", "mysql://u@h/d"], "--db");
    assert!(!db.exists(), "a database was made for bad worker options");
}

#[test]
fn pack_cut_and_info_work_together() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.dem");
    let s = dir.path().join("ball.dem");
    let run = |args: &[&str]| {
        let out = demcal(args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    run(&[
        "pack",
        "--particles",
        "1500",
        "--mean-radius",
        "5e-4",
        "--seed",
        "4",
        "--out",
        m.to_str().unwrap(),
    ]);
    run(&[
        "cut",
        m.to_str().unwrap(),
        "--shape",
        "sphere",
        "--dims",
        "radius_mm=3",
        "--rotate",
        "x:30",
        "--out",
        s.to_str().unwrap(),
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&run(&["info", s.to_str().unwrap(), "--json"])).unwrap();
    for key in [
        "particles",
        "mean_radius",
        "min_radius",
        "max_radius",
        "solid_fraction",
        "max_overlap_ratio",
        "coordination",
        "bounds",
    ] {
        assert!(json.get(key).is_some(), "info --json lacks {key}");
    }
    let bounds = json["bounds"].as_array().unwrap();
    assert!(
        (bounds[1][0].as_f64().unwrap() - 3e-3).abs() < 1e-12,
        "sphere bounds ±3 mm"
    );
    let n = json["particles"].as_u64().unwrap() as f64;
    // About φ · (4/3 π R³) / (4/3 π r̄³) = 0.63 · 6³ spheres.
    assert!(
        (n / (0.63 * 216.0) - 1.0).abs() < 0.15,
        "{n} spheres in the ball"
    );
    let m_json: serde_json::Value =
        serde_json::from_str(&run(&["info", m.to_str().unwrap(), "--json"])).unwrap();
    assert!(m_json["solid_fraction"].as_f64().unwrap() > 0.6);
}

/// Every file that a subcommand's help names as an example (targets, studies, experiment
/// files of this repository) exists, so that a user can paste the example.
#[test]
fn help_examples_name_files_that_exist() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut named = 0;
    for cmd in [
        "pack",
        "cut",
        "info",
        "bench",
        "run",
        "calibrate",
        "resume",
        "history",
        "show",
    ] {
        let out = demcal(&[cmd, "--help"]);
        assert!(out.status.success(), "{cmd} --help");
        let text = String::from_utf8_lossy(&out.stdout);
        for word in text.split_whitespace() {
            let word = word.trim_matches(|c: char| "()[],;:'`\"".contains(c));
            if ["targets/", "calibration/", "examples/"]
                .iter()
                .any(|d| word.starts_with(d))
            {
                named += 1;
                assert!(
                    root.join(word).exists(),
                    "`demcal {cmd} --help` names {word}, which does not exist"
                );
            }
        }
    }
    assert!(
        named >= 3,
        "the help names the shipped files it uses ({named})"
    );
}
