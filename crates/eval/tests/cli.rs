//! `loco-eval` end to end, as a user runs it: the --quick protocol of every
//! subcommand on the shipped policies, the files it writes, and clear errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(args).output().unwrap()
}

fn out_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

#[test]
fn quick_track_run_writes_summary_csv_and_plots() {
    let d = out_dir("track_quick");
    let o = eval(&["track", "--quick", "--controller", "flat", "--speeds", "0.5", "--json", "--no-progress", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let s = &v["speeds"][0];
    assert_eq!(s["trials"], 2);
    for k in ["success_rate", "tracking_error_mean", "tracking_error_std", "distance_mean_m", "distance_std_m"] {
        assert!(s[k].is_number(), "{k} missing: {v}");
    }
    assert!(s["distance_mean_m"].as_f64().unwrap() > 1.0, "{v}");
    let csv = std::fs::read_to_string(d.join("track_flat.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    for f in ["track_flat.json", "track_flat_success.png", "track_flat_tracking_error.png"] {
        assert!(d.join(f).is_file(), "{f} not written");
    }
}

/// `track --record-view`: one replay page per trial, with the run's frames, the track's
/// ground and the policy that ran (the page itself is checked in a browser by
/// tests/ros/test_visualization.py).
#[test]
fn quick_track_run_records_a_replay_page_per_trial() {
    let d = out_dir("track_view");
    let pages = d.join("pages");
    let o = eval(&[
        "track",
        "--quick",
        "--controller",
        "flat",
        "--speeds",
        "0.5",
        "--no-progress",
        "--out",
        d.to_str().unwrap(),
        "--record-view",
        pages.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    if err.contains("built without three.js") {
        eprintln!("skipped: {err}");
        return;
    }
    assert!(o.status.success(), "{err}");
    for k in 0..2 {
        let html = std::fs::read_to_string(pages.join(format!("track_flat_v0.5_{k}.html"))).unwrap();
        let data = html.split("<script id=\"run-data\" type=\"application/json\">").nth(1).unwrap().split("</script>").next().unwrap();
        let v: serde_json::Value = serde_json::from_str(&data.replace("<\\/", "</")).unwrap();
        let frames = v["frames"].as_array().unwrap();
        assert!(frames.len() > 100, "{} frames", frames.len());
        assert_eq!(frames[0].as_array().unwrap().len(), 7 * v["links"].as_array().unwrap().len());
        assert_eq!(v["timeline"]["policies"], serde_json::json!(["flat"]));
        assert!(v["ground"]["boxes"].as_array().unwrap().len() > 100 && !v["ground"]["meshes"].as_array().unwrap().is_empty());
        // The base walks forward: its x at the end is past its x at the start.
        let x = |f: &serde_json::Value| f[0].as_f64().unwrap();
        assert!(x(frames.last().unwrap()) > x(&frames[0]) + 1.0);
    }
}

#[test]
fn sweep_shards_merge_into_the_single_run_bit_for_bit() {
    // The single run on 2 threads; 3 shards on 1 thread each, run one after the other (as
    // on 3 machines); merged: the same CSV and the same JSON but for the wall time.
    let (single, shards, merged) = (out_dir("sweep_single"), out_dir("sweep_shards"), out_dir("sweep_merged"));
    let base = ["sweep", "--terrain", "flat", "--policy", "flat", "--quick", "--json", "--no-progress"];
    let o = eval(&[&base[..], &["--threads", "2", "--out", single.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let mut files = vec![];
    for k in 0..3 {
        let shard = format!("{k}/3");
        let o = eval(&[&base[..], &["--threads", "1", "--shard", &shard, "--out", shards.to_str().unwrap()]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        files.push(v["shard"].as_str().unwrap().to_string());
    }
    assert!(files[0].ends_with("sweep_flat_flat.shard-0-of-3.json"), "{files:?}");
    // Missing a shard: refused, naming what is there.
    let o = eval(&["merge", &files[0], &files[2], "--out", merged.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("shards [0, 2] of 3"), "{}", stderr(&o));
    let o = eval(&["merge", &files[2], &files[0], &files[1], "--out", merged.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_eq!(read(&merged, "sweep_flat_flat.csv"), read(&single, "sweep_flat_flat.csv"));
    let json = |d: &Path| {
        let mut v: serde_json::Value = serde_json::from_str(&read(d, "sweep_flat_flat.json")).unwrap();
        v.as_object_mut().unwrap().remove("wall_s");
        v
    };
    assert_eq!(json(&merged), json(&single));
    assert!(merged.join("sweep_flat_flat.png").is_file());
    let o = eval(&["sweep", "--terrain", "flat", "--policy", "flat", "--quick", "--shard", "3/3"]);
    assert!(!o.status.success() && stderr(&o).contains("expected K/N"), "{}", stderr(&o));
}

#[test]
fn track_shards_merge_into_the_single_run_bit_for_bit() {
    let (single, shards, merged) = (out_dir("track_single"), out_dir("track_shards"), out_dir("track_merged"));
    let base = ["track", "--quick", "--controller", "flat", "--speeds", "0.5", "--json", "--no-progress"];
    let o = eval(&[&base[..], &["--out", single.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let mut files = vec![];
    for k in 0..2 {
        let shard = format!("{k}/2");
        let o = eval(&[&base[..], &["--threads", "1", "--shard", &shard, "--out", shards.to_str().unwrap()]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["trials"], 1, "{v}");
        files.push(v["shard"].as_str().unwrap().to_string());
    }
    let o = eval(&["merge", &files[1], &files[0], "--out", merged.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_eq!(read(&merged, "track_flat.csv"), read(&single, "track_flat.csv"));
    let json = |d: &Path| {
        let mut v: serde_json::Value = serde_json::from_str(&read(d, "track_flat.json")).unwrap();
        v.as_object_mut().unwrap().remove("wall_s");
        v
    };
    assert_eq!(json(&merged), json(&single));
    // A shard of another run (another seed) is refused.
    let other = out_dir("track_other");
    let o = eval(&[&base[..], &["--seed", "5", "--shard", "0/2", "--out", other.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = eval(&["merge", &files[1], other.join("track_flat.shard-0-of-2.json").to_str().unwrap(), "--out", merged.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("shards of different track runs"), "{}", stderr(&o));
}

#[test]
fn quick_sweep_scores_every_grid_command() {
    let d = out_dir("sweep_quick");
    let o = eval(&["sweep", "--terrain", "flat", "--policy", "flat", "--quick", "--json", "--no-progress", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["grid_n"], 5);
    let shares = v["shares"].as_array().unwrap();
    assert_eq!(shares.len(), 2);
    let (s25, s50) = (shares[0]["tracked"].as_f64().unwrap(), shares[1]["tracked"].as_f64().unwrap());
    // A walking policy tracks the commands near zero, and no policy trained on
    // |vx| <= 3 tracks vx = +-5; a looser threshold never tracks fewer.
    assert!(s25 > 0.0 && s50 < 1.0 && s50 >= s25, "{v}");
    let csv = std::fs::read_to_string(d.join("sweep_flat_flat.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 25);
    // Commands beyond the policy's range were given the clamped command.
    assert!(csv.lines().any(|l| l.starts_with("5,0,2.75,0,")), "{csv}");
    assert!(d.join("sweep_flat_flat.png").is_file());
}

#[test]
fn quick_report_writes_the_results_page() {
    let d = out_dir("report_quick");
    let md = d.join("results.md");
    let o = eval(&["report", "--quick", "--no-progress", "--out", d.to_str().unwrap(), "--markdown", md.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&md).unwrap();
    assert!(text.contains("Quick protocol"), "{text}");
    assert!(text.contains("| flat | specialist (flat) |"), "{text}");
    assert!(text.contains("| 0.5 | selector |"), "{text}");
    assert!(text.contains("| 0.5 | selector_proprioceptive |") && text.contains("Switching (issue 17)"), "{text}");
    for f in [
        "summary.json",
        "track_success.png",
        "track_tracking_error.png",
        "sweep_flat_flat.csv",
        "track_selector.csv",
        "track_selector_proprioceptive.csv",
    ] {
        assert!(d.join(f).is_file(), "{f} not written");
    }
}

/// Blind selection on the track: the closed loop of the shipped estimator, its switching
/// figures; and a library without an estimator is refused before any trial runs.
#[test]
fn blind_selection_runs_the_manifest_estimator_and_needs_one() {
    let d = out_dir("track_blind");
    let args =
        ["track", "--quick", "--estimator", "proprioceptive", "--speeds", "1.0", "--json", "--no-progress", "--out", d.to_str().unwrap()];
    let o = eval(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["controller"], "selector_proprioceptive", "{v}");
    let acc = v["switching"]["class_accuracy"].as_f64().unwrap();
    assert!(acc > 0.3, "the class under the feet right in {acc} of the steps: {v}");
    assert!(v["switching"]["total"]["switches"].as_u64().unwrap() >= 1, "{v}");
    let csv = std::fs::read_to_string(d.join("track_selector_proprioceptive.csv")).unwrap();
    assert!(csv.starts_with(
        "vx_cmd,trial,success,tracking_error,distance_m,fail_distance_m,left_course,switches,falls_within_1s_of_a_switch,class_accuracy,final_policy\n"
    ));
    // Each trial names the policy that ran its last step, one of the library's.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies/manifest.toml");
    let names: Vec<String> = loco_policy::Manifest::load(&shipped).unwrap().policies.into_iter().map(|p| p.name).collect();
    for row in csv.lines().skip(1) {
        let last = row.rsplit(',').next().unwrap();
        assert!(names.iter().any(|n| n == last), "final_policy '{last}' in row '{row}'");
    }
    // The trials file holds the same trials, with their switches.
    let trials: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(d.join("track_selector_proprioceptive_trials.json")).unwrap()).unwrap();
    assert_eq!(trials.len(), csv.lines().count() - 1);
    let switches: usize = trials.iter().map(|t| t["switches"].as_array().unwrap().len()).sum();
    assert_eq!(switches as u64, v["switching"]["total"]["switches"].as_u64().unwrap(), "{trials:?}");
    for t in &trials {
        let last = t["switches"].as_array().unwrap().last().map(|s| s["to"].clone());
        assert!(last.is_none_or(|to| to == t["final_policy"]), "the last switch leads to the final policy: {t}");
    }
    // The shipped library, less its estimator.
    let lib = out_dir("library_without_estimator");
    std::fs::create_dir_all(&lib).unwrap();
    let policies = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../policies");
    let mut m: toml::Table = toml::from_str(&std::fs::read_to_string(policies.join("manifest.toml")).unwrap()).unwrap();
    assert!(m.remove("estimator").is_some(), "the shipped library has an [estimator]");
    for p in m["policy"].as_array().unwrap() {
        let f = p["file"].as_str().unwrap();
        std::os::unix::fs::symlink(policies.join(f).canonicalize().unwrap(), lib.join(f)).unwrap();
    }
    std::fs::write(lib.join("manifest.toml"), toml::to_string(&m).unwrap()).unwrap();
    let lib_manifest = lib.join("manifest.toml");
    let o = eval(&["track", "--quick", "--estimator", "proprioceptive", "--manifest", lib_manifest.to_str().unwrap(), "--no-progress"]);
    assert!(
        !o.status.success() && stderr(&o).contains("has no [estimator]: train one with `loco-train estimator --install`"),
        "{}",
        stderr(&o)
    );
}

/// `--blend-steps`: the selector's trials run with the action blended after each switch.
#[test]
fn the_selector_runs_with_blending_after_switches() {
    let d = out_dir("track_blend");
    let o = eval(&["track", "--quick", "--blend-steps", "5", "--speeds", "1.0", "--json", "--no-progress", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["switching"]["total"]["switches"].as_u64().unwrap() >= 1, "{v}");
    assert!(v["speeds"][0]["distance_mean_m"].as_f64().unwrap() > 5.0, "{v}");
}

/// `--seed` changes the trials' start offsets (until 2026-12-17 every seed ran seed 0's).
#[test]
fn another_seed_runs_other_track_trials() {
    let run = |seed: &str| {
        let d = out_dir(&format!("track_seed_{seed}"));
        let o = eval(&["track", "--quick", "--controller", "flat", "--seed", seed, "--no-progress", "--out", d.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read_to_string(d.join("track_flat.csv")).unwrap()
    };
    let (a, b) = (run("0"), run("1"));
    assert_ne!(a, b, "seed 1 ran the trials of seed 0");
    assert_eq!(a, run("0"));
}

/// A report shard alone does not make a report: the merge names what is missing.
#[test]
fn a_report_merge_refuses_an_incomplete_set_of_shards() {
    let d = out_dir("report_shard");
    let o = eval(&["report", "--quick", "--no-progress", "--threads", "1", "--shard", "1/2", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let shard = d.join("report.shard-1-of-2.json");
    assert!(shard.is_file());
    let md = d.join("merged.md");
    let o = eval(&["merge", shard.to_str().unwrap(), "--out", d.join("merged").to_str().unwrap(), "--markdown", md.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("shards [1] of 2"), "{}", stderr(&o));
    assert!(!md.exists(), "no report from half the shards");
}

#[test]
fn unknown_inputs_are_clear_errors() {
    let cases: &[(&[&str], &str)] = &[
        (&["track", "--controller", "nope", "--quick"], "unknown controller 'nope'"),
        (&["track", "--track", "/no/such.toml", "--quick"], "/no/such.toml"),
        (&["sweep", "--terrain", "lava", "--policy", "flat", "--quick"], "unknown terrain 'lava'"),
        (&["sweep", "--terrain", "flat", "--policy", "nope", "--quick"], "unknown policy 'nope'"),
        (&["track", "--manifest", "/no/manifest.toml", "--quick"], "/no/manifest.toml"),
        (&["track", "--lookahead", "NaN", "--quick"], "--lookahead must be in [0, 5] m, got NaN"),
        (&["track", "--lookahead=-1", "--quick"], "--lookahead must be in [0, 5] m, got -1"),
        (&["view", "/no/such/bag"], "/no/such/bag"),
        (&["track", "--estimator", "oracle", "--quick"], "unknown --estimator 'oracle': privileged or proprioceptive"),
        (&["track", "--estimator", "proprioceptive", "--lookahead", "0.3", "--quick"], "--lookahead is the privileged selector's"),
        (&["track", "--estimator", "proprioceptive", "--hysteresis", "1.5", "--quick"], "hysteresis must be in [0, 1)"),
        (&["track", "--estimator", "proprioceptive", "--min-confidence", "1", "--quick"], "minimum confidence must be in [0, 1), got 1"),
        (&["track", "--blend-steps", "51", "--quick"], "--blend-steps must be at most 50"),
        (
            &["track", "--estimator", "proprioceptive", "--filter-by", "terrain", "--quick"],
            "--filter-by: filter by 'terrain': expected 'policy' or 'class'",
        ),
        (&["track", "--dwell-s", "NaN", "--quick"], "--dwell-s must be in [0, 5] s, got NaN"),
    ];
    for (args, want) in cases {
        let o = eval(args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    }
}
