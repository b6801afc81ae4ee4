//! The trainer end to end, small: a 2-iteration training run, exact resume,
//! export checked through ONNX Runtime, play, and the bad-input paths of the CLI.
//! Needs the onnxruntime wheel in .venv (launch_scripts/setup_venv.sh).

use std::path::{Path, PathBuf};
use std::process::Command;

use loco_train::checkpoint::Checkpoint;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_loco-train"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("loco-train-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(cmd: &mut Command) -> (bool, String, String) {
    let o = cmd.output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

fn train(out: &Path, iterations: u64, resume: bool) -> (bool, String, String) {
    let mut c = bin();
    c.args(["train", "--terrain", "flat", "--envs", "4", "--steps", "8", "--checkpoint-every", "1", "--no-progress"])
        .args(["--iterations", &iterations.to_string(), "--out"])
        .arg(out);
    if resume {
        c.arg("--resume");
    }
    run(&mut c)
}

#[test]
fn smoke_train_resume_export_play() {
    let dir = tmp("pipeline");
    let out = dir.join("run");
    let (ok, _, err) = train(&out, 2, false);
    assert!(ok, "train failed: {err}");
    for f in ["checkpoint.bin", "train_log.csv", "return.png", "curriculum.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let ck2 = Checkpoint::load(&out.join("checkpoint.bin")).unwrap();
    assert_eq!(ck2.header.iteration, 2);
    assert_eq!(ck2.header.samples, 2 * 4 * 8);

    // A second run into the same directory without --resume is refused.
    let (ok, _, err) = train(&out, 3, false);
    assert!(!ok && err.contains("--resume"), "{err}");

    // Resume: same iteration count, curriculum, normaliser, network, optimiser.
    let resumed = loco_train::trainer::Trainer::resume(
        std::sync::Arc::new(loco_sim::RobotModel::anymal_d().unwrap()),
        Checkpoint::load(&out.join("checkpoint.bin")).unwrap(),
    )
    .unwrap();
    let again = resumed.checkpoint();
    assert_eq!(again.header.iteration, 2);
    assert_eq!(again.header.curriculum, ck2.header.curriculum);
    assert_eq!(again.header.normalizer, ck2.header.normalizer);
    assert_eq!(again.ppo.ac, ck2.ppo.ac);
    assert_eq!(again.ppo.adam_actor, ck2.ppo.adam_actor);
    assert_eq!(again.ppo.learning_rate, ck2.ppo.learning_rate);
    let (ok, _, err) = train(&out, 3, true);
    assert!(ok, "resume failed: {err}");
    let ck3 = Checkpoint::load(&out.join("checkpoint.bin")).unwrap();
    assert_eq!(ck3.header.iteration, 3);
    assert_eq!(ck3.header.samples, 3 * 4 * 8);
    let log = std::fs::read_to_string(out.join("train_log.csv")).unwrap();
    let iters: Vec<&str> = log.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(iters, ["1", "2", "3"]);

    // Export: ONNX + manifest + the run's evidence; checked through ort. A run that goes
    // on training logs past its checkpoint: the shipped log stops at the exported iteration.
    let mut log_past = std::fs::read_to_string(out.join("train_log.csv")).unwrap();
    let last_row = log_past.lines().last().unwrap().to_string();
    log_past.push_str(&last_row.replacen("3,", "4,", 1));
    log_past.push('\n');
    std::fs::write(out.join("train_log.csv"), log_past).unwrap();
    let policies = dir.join("policies");
    let (ok, stdout, err) = run(bin().args(["export", "--checkpoint"]).arg(out.join("checkpoint.bin")).arg("--policies").arg(&policies));
    assert!(ok, "export failed: {err}");
    let rep: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert!(rep["max_abs_diff"].as_f64().unwrap() <= 1e-5);
    assert_eq!(rep["checked_observations"].as_u64().unwrap(), 4);
    assert!(policies.join("flat.onnx").is_file() && policies.join("flat/train_log.csv").is_file());
    let shipped = std::fs::read_to_string(policies.join("flat/train_log.csv")).unwrap();
    let shipped_iters: Vec<&str> = shipped.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(shipped_iters, ["1", "2", "3"], "the shipped log must end at the checkpoint's iteration");
    // The equality check does catch a network that differs from the file.
    let mut other = Checkpoint::load(&out.join("checkpoint.bin")).unwrap();
    assert!(loco_train::export::max_abs_diff(&policies.join("flat.onnx"), &other).unwrap() <= 1e-5);
    let last = other.ppo.ac.actor.params.len() - 1;
    other.ppo.ac.actor.params[last] += 1e-3; // one output bias
    let d = loco_train::export::max_abs_diff(&policies.join("flat.onnx"), &other).unwrap();
    assert!(d > 1e-5, "a changed network went unnoticed ({d})");
    let m = loco_policy::Manifest::load(&policies.join("manifest.toml")).unwrap();
    let e = m.get("flat").unwrap();
    assert_eq!((e.terrain.as_str(), e.iterations, e.obs_dim), ("flat", 3, 509));
    assert!(e.training_command.contains("train --terrain flat"));

    // Play prints every field DESIGN.md lists.
    let (ok, stdout, err) = run(bin().args(["play", "--policy"]).arg(policies.join("flat.onnx")).args([
        "--terrain",
        "flat",
        "--vx",
        "0.5",
        "--wz",
        "0.0",
        "--seconds",
        "2",
        "--json",
    ]));
    assert!(ok, "play failed: {err}");
    let p: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for k in ["mean_abs_err_vx", "mean_abs_err_wz", "distance_m", "fell", "time_to_fall_s", "foot_slip_mps", "non_foot_contact_frac"] {
        assert!(p.get(k).is_some(), "play JSON lacks {k}: {stdout}");
    }
    assert_eq!(p["contact_frac"].as_array().unwrap().len(), 4);
    assert_eq!(p["touchdowns_per_s"].as_array().unwrap().len(), 4);

    // The flat run under another name keeps its training class, which the library's
    // 'flat' already serves: refused, nothing written; --terrain says which class it serves.
    let manifest_before = std::fs::read_to_string(policies.join("manifest.toml")).unwrap();
    let (ok, _, err) = run(bin()
        .args(["export", "--checkpoint"])
        .arg(out.join("checkpoint.bin"))
        .args(["--name", "flat_oil", "--policies"])
        .arg(&policies));
    assert!(!ok && err.contains("already has 'flat' as its flat specialist") && err.contains("--terrain"), "{err}");
    assert!(!policies.join("flat_oil.onnx").exists());
    assert_eq!(std::fs::read_to_string(policies.join("manifest.toml")).unwrap(), manifest_before);
    let (ok, _, err) = run(bin()
        .args(["export", "--checkpoint"])
        .arg(out.join("checkpoint.bin"))
        .args(["--name", "flat_oil", "--terrain", "flat_oil", "--policies"])
        .arg(&policies));
    assert!(ok, "export --terrain failed: {err}");
    let m = loco_policy::Manifest::load(&policies.join("manifest.toml")).unwrap();
    assert_eq!(m.specialist_for(loco_sim::TerrainClass::FlatOil).unwrap().name, "flat_oil");
    assert_eq!(m.specialist_for(loco_sim::TerrainClass::Flat).unwrap().name, "flat");
    let (ok, _, err) = run(bin()
        .args(["export", "--checkpoint"])
        .arg(out.join("checkpoint.bin"))
        .args(["--terrain", "lava", "--policies"])
        .arg(&policies));
    assert!(!ok && err.contains("unknown terrain 'lava'"), "{err}");

    // A manifest entry of the same name with another contract: refused, nothing overwritten.
    let manifest_path = policies.join("manifest.toml");
    let text = std::fs::read_to_string(&manifest_path).unwrap().replace("kp = 80.0", "kp = 40.0");
    std::fs::write(&manifest_path, &text).unwrap();
    let onnx_before = std::fs::read(policies.join("flat.onnx")).unwrap();
    let (ok, _, err) = run(bin().args(["export", "--checkpoint"]).arg(out.join("checkpoint.bin")).arg("--policies").arg(&policies));
    assert!(!ok && err.contains("another contract") && err.contains("kp 40"), "{err}");
    assert_eq!(std::fs::read_to_string(&manifest_path).unwrap(), text);
    assert_eq!(std::fs::read(policies.join("flat.onnx")).unwrap(), onnx_before);
    // ... and play refuses the mismatched policy, saying what differs.
    let (ok, _, err) = run(bin().args(["play", "--policy"]).arg(policies.join("flat.onnx")).args(["--seconds", "1"]));
    assert!(!ok && err.contains("PD gains"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tmp("bad");
    let (ok, _, err) = run(bin().args(["train", "--terrain", "lava", "--out"]).arg(dir.join("x")));
    assert!(!ok && err.contains("unknown terrain 'lava'") && err.contains("flat_oil"), "{err}");
    let (ok, _, err) = run(bin().args(["train", "--terrain", "flat", "--resume", "--out"]).arg(dir.join("none")));
    assert!(!ok && err.contains("--resume") && err.contains("checkpoint.bin"), "{err}");
    let missing = dir.join("missing.bin");
    let (ok, _, err) = run(bin().args(["export", "--checkpoint"]).arg(&missing).arg("--policies").arg(dir.join("p")));
    assert!(!ok && err.contains("missing.bin"), "{err}");
    let corrupt = dir.join("corrupt.bin");
    std::fs::write(&corrupt, b"LOCOCKPT\x01\0\0\0garbage").unwrap();
    let (ok, _, err) = run(bin().args(["export", "--checkpoint"]).arg(&corrupt).arg("--policies").arg(dir.join("p")));
    assert!(!ok && err.contains("corrupt.bin") && err.contains("truncated"), "{err}");
    std::fs::write(&corrupt, b"not a checkpoint at all").unwrap();
    let (ok, _, err) = run(bin().args(["export", "--checkpoint"]).arg(&corrupt).arg("--policies").arg(dir.join("p")));
    assert!(!ok && err.contains("bad magic"), "{err}");
    assert!(!dir.join("p").exists(), "a failed export must not create the policy library");
    let (ok, _, err) = run(bin().args(["play", "--policy"]).arg(dir.join("nope.onnx")));
    assert!(!ok && err.contains("manifest"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn truncated_checkpoint_is_refused() {
    let dir = tmp("trunc");
    let out = dir.join("run");
    let (ok, _, err) = train(&out, 1, false);
    assert!(ok, "{err}");
    let path = out.join("checkpoint.bin");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
    let e = Checkpoint::load(&path).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    let (ok, _, err) = train(&out, 2, true);
    assert!(!ok && err.contains("truncated"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn resuming_with_an_edited_recipe_is_refused_with_what_changed() {
    // A recipe is the run's record: a [task] or [ppo] edited after the run started would be
    // silently ignored by --resume (the checkpoint's settings win), so it is refused.
    let dir = tmp("recipe_resume");
    let (recipe, out) = (dir.join("train.toml"), dir.join("run"));
    let write = |extra: &str| {
        std::fs::write(&recipe, format!("terrain = \"flat\"\nenvs = 4\nsteps = 8\niterations = 3\n{extra}")).unwrap();
    };
    let train = |resume: bool| {
        let mut c = bin();
        c.args(["train", "--config"]).arg(&recipe).arg("--out").arg(&out).arg("--no-progress");
        if resume {
            c.arg("--resume");
        }
        run(&mut c)
    };
    write("iterations_note = 1\n");
    let (ok, _, err) = train(false);
    assert!(!ok && err.contains("iterations_note"), "unknown keys are still refused: {err}");
    write("[task]\ncommand_sampling = \"bounding_box\"\n");
    let (ok, _, err) = train(false);
    assert!(ok, "{err}");
    // Unchanged (a default written out counts as unchanged): resumes.
    let (ok, _, err) = train(true);
    assert!(ok, "{err}");
    write("[task]\ncommand_sampling = \"unlocked_cells\"\n[ppo]\nmirror_augmentation = true\n");
    let (ok, _, err) = train(true);
    assert!(!ok, "an edited recipe resumed");
    assert!(err.contains("task.command_sampling \"bounding_box\" -> \"unlocked_cells\""), "{err}");
    assert!(err.contains("ppo.mirror_augmentation false -> true"), "{err}");
}

#[test]
fn a_phase_boundary_crossed_in_one_run_equals_a_stop_and_resume_there() {
    // [[phase]] is how a recipe records settings that changed mid-run (the physics default
    // under a run in progress). Crossing the boundary inside one invocation must give the
    // same run, bit for bit, as stopping there and resuming with the recipe.
    let dir = tmp("phase");
    let recipe = |iterations: u64, settings: &str| {
        let path = dir.join(format!("train_{iterations}_{}.toml", settings.len()));
        std::fs::write(
            &path,
            format!("terrain = \"flat\"\nenvs = 4\nsteps = 8\ncheckpoint_every = 1\niterations = {iterations}\n{settings}"),
        )
        .unwrap();
        path
    };
    let phase = "[[phase]]\nuntil_iteration = 1\n[phase.task.env.solver]\nimplicit_coriolis = true\n";
    // How a run in progress is migrated: its recipe said so for the whole run, and gains
    // the phase when the default changes.
    let before = "[task.env.solver]\nimplicit_coriolis = true\n";
    let train = |recipe: &Path, out: &Path, resume: bool| {
        let mut c = bin();
        c.args(["train", "--config"]).arg(recipe).arg("--out").arg(out).arg("--no-progress");
        if resume {
            c.arg("--resume");
        }
        run(&mut c)
    };
    let once = dir.join("once");
    let (ok, _, err) = train(&recipe(2, phase), &once, false);
    assert!(ok, "{err}");
    assert!(err.contains("iteration 1: a phase of the recipe ends; from here: task.env.solver.implicit_coriolis true -> false"), "{err}");
    let a = Checkpoint::load(&once.join("checkpoint.bin")).unwrap();
    assert_eq!(a.header.iteration, 2);
    assert!(!a.header.config.task.env.solver.implicit_coriolis);
    let json = |t: &loco_train::task::TaskConfig| serde_json::to_string(t).unwrap();
    // Stopped at the boundary by the recipe with the phase, or by the recipe from before it.
    for (k, first) in [recipe(1, phase), recipe(1, before)].into_iter().enumerate() {
        let out = dir.join(format!("stopped_{k}"));
        let (ok, _, err) = train(&first, &out, false);
        assert!(ok, "{err}");
        let (ok, _, err) = train(&recipe(2, phase), &out, true);
        assert!(ok, "{err}");
        let b = Checkpoint::load(&out.join("checkpoint.bin")).unwrap();
        assert_eq!(b.header.iteration, 2);
        assert_eq!(json(&a.header.config.task), json(&b.header.config.task));
        assert_eq!(a.header.curriculum, b.header.curriculum);
        assert_eq!(a.header.normalizer, b.header.normalizer);
        assert_eq!(a.ppo.ac, b.ppo.ac, "the networks differ after the boundary (stopped by recipe {k})");
        assert_eq!(a.ppo.adam_actor, b.ppo.adam_actor);
    }
    // Without the phase, the recipe does not describe a run stopped before the change.
    let out = dir.join("no_phase");
    let (ok, _, err) = train(&recipe(1, before), &out, false);
    assert!(ok, "{err}");
    let (ok, _, err) = train(&recipe(3, ""), &out, true);
    assert!(!ok && err.contains("implicit_coriolis true -> false"), "{err}");
}

/// `loco-train estimator`, small: the shipped library walks random courses, the classifier
/// is trained, exported, and its ONNX file checked through ONNX Runtime against it.
#[test]
fn the_estimator_is_trained_exported_and_checked() {
    let dir = tmp("estimator");
    let manifest = loco_sim::repo_root().join("policies/manifest.toml");
    let (ok, stdout, err) = run(bin()
        .args(["estimator", "--episodes", "4", "--holdout", "2", "--segments", "3", "--epochs", "1", "--threads", "1", "--manifest"])
        .arg(&manifest)
        .arg("--out")
        .arg(&dir));
    assert!(ok, "estimator failed: {err}");
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert!(r["onnx_max_abs_diff"].as_f64().unwrap() <= 1e-4, "{r}");
    assert!(r["rows"].as_u64().unwrap() > 100 && r["held_out"]["episodes"] == 2, "{r}");
    // The rows the run time acts on (walking), of them the settled ones, and those by the
    // ground's severity: each a subset of the one before.
    let h = &r["held_out"];
    let count = |k: &str| h[k].as_u64().unwrap();
    assert!(count("settled_rows") <= count("walking_rows") && count("walking_rows") <= count("rows"), "{h}");
    let binned: u64 = h["by_severity"].as_array().unwrap().iter().map(|b| b["rows"].as_u64().unwrap()).sum();
    assert_eq!(binned, count("settled_rows"), "{h}");
    assert_eq!(h["settle_steps"], 15, "the span of the default window (15 frames, stride 1): {h}");
    for f in ["terrain_estimator.onnx", "report.json", "confusion.csv"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // The file loads as an estimator, not as a policy (other output), and says why.
    let err = match loco_policy::OnnxPolicy::load(&dir.join("terrain_estimator.onnx"), 1) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("an estimator loaded as a policy"),
    };
    assert!(err.contains("class_probs") && err.contains("actions"), "{err}");
    let (ok, _, err) = run(bin().args(["estimator", "--episodes", "1"]));
    assert!(!ok && err.contains("at least 2"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `loco-train estimator --torques` (and `--torques --feet`): an estimator that reads the
/// joint torques too is installed with its layout in the manifest, and at run time it
/// refuses a step without torques (a driver that leaves /joint_states effort empty), naming
/// the field.
#[test]
fn an_estimator_of_the_torque_layout_is_installed_and_needs_torques() {
    installed_estimator_needs_torques("estimator_torques", &["--torques"], loco_policy::FrameLayout::ProprioAndTorques);
}

#[test]
fn an_estimator_of_the_feet_layout_is_installed_and_needs_torques() {
    installed_estimator_needs_torques("estimator_feet", &["--torques", "--feet"], loco_policy::FrameLayout::ProprioTorquesFeet);
    let (ok, _, err) = run(bin().args(["estimator", "--feet"]));
    assert!(!ok && err.contains("--torques"), "the feet come with the torques: {err}");
}

fn installed_estimator_needs_torques(name: &str, flags: &[&str], layout: loco_policy::FrameLayout) {
    let dir = tmp(name);
    let policies = loco_sim::repo_root().join("policies");
    let lib = dir.join("lib");
    std::fs::create_dir_all(&lib).unwrap();
    for entry in std::fs::read_dir(&policies).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "onnx" || e == "toml") {
            std::fs::copy(&path, lib.join(path.file_name().unwrap())).unwrap();
        }
    }
    let (ok, stdout, err) = run(bin()
        .args(["estimator", "--episodes", "4", "--holdout", "2", "--segments", "3", "--epochs", "1", "--threads", "1"])
        .args(["--window", "4", "--stride", "2", "--install"])
        .args(flags)
        .arg("--manifest")
        .arg(lib.join("manifest.toml"))
        .arg("--out")
        .arg(lib.join("estimator")));
    assert!(ok, "estimator failed: {err}");
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert!(r["onnx_max_abs_diff"].as_f64().unwrap() <= 1e-4, "{r}");
    let manifest = loco_policy::Manifest::load(&lib.join("manifest.toml")).unwrap();
    assert_eq!(manifest.estimator().unwrap().frame_layout, layout.name());
    let mut estimator = loco_policy::estimate::BlindEstimator::load(&manifest, 1).unwrap();
    assert_eq!(estimator.layout(), layout);
    let state = loco_sim::RobotState { projected_gravity: [0.0, 0.0, -1.0], ..Default::default() };
    let mut sensed = loco_policy::SensedFrame::from_state(&state);
    sensed.joint_torque = None;
    let e = estimator.observe(&sensed).unwrap_err().to_string();
    assert!(e.contains("joint torques") && e.contains("effort"), "{e}");
    assert!(estimator.probabilities().is_err(), "a refused step is not observed");
    estimator.observe(&loco_policy::SensedFrame::from_state(&state)).unwrap();
    let p = estimator.probabilities().unwrap();
    assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{p:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The blind driver (`--drivers` fourth weight) walks the courses in the closed loop of the
/// library's installed estimator, and the report names that estimator; a library without
/// one is refused before any collection, naming the driver.
#[test]
fn the_blind_driver_walks_with_the_installed_estimator_and_needs_one() {
    let dir = tmp("estimator_blind");
    let policies = loco_sim::repo_root().join("policies");
    let (ok, stdout, err) = run(bin()
        .args(["estimator", "--episodes", "2", "--holdout", "2", "--segments", "3", "--epochs", "1", "--threads", "1"])
        .args(["--drivers", "0,0,0,1", "--manifest"])
        .arg(policies.join("manifest.toml"))
        .arg("--out")
        .arg(dir.join("out")));
    assert!(ok, "estimator failed: {err}");
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["drivers"], serde_json::json!([0, 0, 0, 1]), "{r}");
    assert_eq!(r["blind_driver_estimator"]["file"], "estimator/terrain_estimator.onnx", "{r}");
    assert!(r["rows"].as_u64().unwrap() > 100, "{r}");
    // The same library without its [estimator] entry.
    let lib = dir.join("lib");
    std::fs::create_dir_all(&lib).unwrap();
    let text = std::fs::read_to_string(policies.join("manifest.toml")).unwrap();
    let cut = text.find("[estimator]").expect("the shipped manifest has an estimator");
    std::fs::write(lib.join("manifest.toml"), &text[..cut]).unwrap();
    for entry in std::fs::read_dir(&policies).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "onnx") {
            std::fs::copy(&path, lib.join(path.file_name().unwrap())).unwrap();
        }
    }
    let (ok, _, err) = run(bin()
        .args(["estimator", "--episodes", "2", "--threads", "1", "--drivers", "2,1,1,1", "--manifest"])
        .arg(lib.join("manifest.toml"))
        .arg("--out")
        .arg(dir.join("out2")));
    assert!(!ok && err.contains("blind driver") && err.contains("estimator"), "{err}");
    let (ok, _, err) = run(bin().args(["estimator", "--drivers", "1,1"]));
    assert!(!ok && err.contains("three or four weights"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `policies/<name>/train.toml` reproduces the shipped policy only while it still describes
/// the run: a default changed since the run trained (stone gaps, the Coriolis terms, the
/// analytic wave contact all did on 2026-12-16) silently changes what the recipe trains. So
/// every shipped recipe must resume its own shipped checkpoint (the check `--resume` makes
/// against every `[task]` / `[ppo]` setting), and its iteration target is the checkpoint's.
#[test]
fn every_shipped_recipe_describes_its_checkpoint() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap();
    let dir = tmp("shipped_recipes");
    let mut checked = vec![];
    for entry in std::fs::read_dir(root.join("policies")).unwrap() {
        let policy = entry.unwrap().path();
        let (recipe, checkpoint) = (policy.join("train.toml"), policy.join("checkpoint.bin"));
        if !recipe.is_file() || !checkpoint.is_file() {
            continue;
        }
        let name = policy.file_name().unwrap().to_string_lossy().to_string();
        let out = dir.join(&name);
        std::fs::create_dir_all(&out).unwrap();
        std::fs::copy(&checkpoint, out.join("checkpoint.bin")).unwrap();
        let mut resume = bin();
        resume.current_dir(&root).args(["train", "--config"]).arg(&recipe).arg("--out").arg(&out);
        let (ok, _, err) = run(resume.args(["--resume", "--minutes", "0", "--threads", "1", "--no-progress"]));
        assert!(ok, "{name}: policies/{name}/train.toml does not describe policies/{name}/checkpoint.bin: {err}");
        let target = loco_train::recipe::Recipe::load(&recipe).unwrap().iterations;
        let done = Checkpoint::load(&checkpoint).unwrap().header.iteration;
        assert_eq!(target, Some(done), "{name}: the recipe's iteration target is not the shipped checkpoint's iteration");
        checked.push(name);
    }
    checked.sort();
    assert_eq!(checked, ["boxes", "flat", "flat_oil", "generalist", "stepping_stones", "waves"]);
}

/// `loco-train average`: a checkpoint averaged with itself is itself (the networks to
/// within float rounding, everything else the last checkpoint's), checkpoints of two
/// shipped policies average into one that exports, and the average is never written over
/// one of its inputs.
#[test]
fn averaged_checkpoints_are_the_mean_network_and_export() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap();
    let dir = tmp("average");
    let (flat, boxes) = (root.join("policies/flat/checkpoint.bin"), root.join("policies/boxes/checkpoint.bin"));
    let same = dir.join("same.bin");
    let list = |a: &Path, b: &Path| format!("{},{}", a.display(), b.display());
    let (ok, _, err) = run(bin().args(["average", "--checkpoints", &list(&flat, &flat), "--out"]).arg(&same));
    assert!(ok, "{err}");
    let (a, b) = (Checkpoint::load(&flat).unwrap(), Checkpoint::load(&same).unwrap());
    let close = |x: &[f32], y: &[f32]| x.len() == y.len() && x.iter().zip(y).all(|(x, y)| (x - y).abs() <= 1e-6 * (1.0 + x.abs()));
    assert!(close(&a.ppo.ac.actor.params, &b.ppo.ac.actor.params) && close(&a.ppo.ac.critic.params, &b.ppo.ac.critic.params));
    assert!(close(&a.ppo.ac.log_std, &b.ppo.ac.log_std));
    assert_eq!((b.header.iteration, b.header.normalizer.mean.clone()), (a.header.iteration, a.header.normalizer.mean.clone()));
    let mixed = dir.join("mixed.bin");
    let (ok, _, err) = run(bin().args(["average", "--checkpoints", &list(&flat, &boxes), "--out"]).arg(&mixed));
    assert!(ok, "{err}");
    let m = Checkpoint::load(&mixed).unwrap();
    assert_eq!(m.header.iteration, Checkpoint::load(&boxes).unwrap().header.iteration, "the last checkpoint's counters");
    let lib = dir.join("lib");
    std::fs::create_dir_all(&lib).unwrap();
    let (ok, _, err) =
        run(bin().args(["export", "--name", "soup", "--terrain", "boxes", "--checkpoint"]).arg(&mixed).arg("--policies").arg(&lib));
    assert!(ok, "{err}");
    assert!(lib.join("soup.onnx").is_file());
    let before = std::fs::read(&same).unwrap();
    let (ok, _, err) = run(bin().args(["average", "--checkpoints", &list(&flat, &same), "--out"]).arg(&same));
    assert!(!ok && err.contains("is one of the checkpoints averaged"), "{err}");
    assert_eq!(std::fs::read(&same).unwrap(), before, "the input is untouched");
}
