//! `loco-train`: train, export, play, bench. Run `loco-train <subcommand> --help`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use loco_policy::Command;
use loco_sim::{EnvConfig, RobotModel, TerrainClass};
use loco_train::checkpoint::Checkpoint;
use loco_train::plot;
use loco_train::ppo::PpoConfig;
use loco_train::recipe::Recipe;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{CsvLog, RunFiles, TrainConfig, Trainer};

#[derive(Parser)]
#[command(name = "loco-train", about = "Train, export, play and benchmark ANYmal-D locomotion policies (PPO, no ROS)")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a specialist (--terrain CLASS) or the generalist (--terrain all) with PPO.
    Train(TrainArgs),
    /// Export a checkpoint to policies/<name>.onnx and its manifest entry, checked through ONNX Runtime.
    Export(ExportArgs),
    /// Run an ONNX policy in-process on a terrain with a fixed command; report tracking and gait.
    Play(PlayArgs),
    /// Measure rollout samples/s and PPO update time.
    Bench(BenchArgs),
    /// (Re)draw a run directory's plots from its train_log.csv and checkpoint.bin.
    Plot(PlotArgs),
    /// Average the networks of checkpoints of one lineage (a model soup) into a checkpoint
    /// to export: the last one's normaliser, counters and optimiser state.
    Average(AverageArgs),
    /// Train the blind terrain estimator: the shipped library walks random multi-class
    /// courses, a classifier learns the class under the feet from the last proprioceptive
    /// frames.
    Estimator(EstimatorArgs),
    /// Step the training task with scripted actions and write what it returned (every
    /// observation, reward, termination) as JSON: the reference a binding of the task
    /// (the Python `loco_sim` VecEnv) is checked against step for step.
    Trace(TraceArgs),
}

#[derive(clap::Args)]
struct AverageArgs {
    /// The checkpoints, comma-separated (e.g. a run's checkpoints at 100, 150 and 200);
    /// the last one gives the normaliser and everything but the networks.
    #[arg(long, value_delimiter = ',', required = true)]
    checkpoints: Vec<PathBuf>,
    /// The averaged checkpoint to write (never one of the inputs).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct TraceArgs {
    /// Terrain class, or `all`.
    #[arg(long, default_value = "flat")]
    terrain: String,
    #[arg(long, default_value_t = 4)]
    envs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 50)]
    steps: usize,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct EstimatorArgs {
    /// Policy library whose policies walk the courses.
    #[arg(long, default_value = "policies/manifest.toml")]
    manifest: PathBuf,
    /// Episodes (random courses); every `--holdout`-th is held out for the figures.
    #[arg(long, default_value_t = 60)]
    episodes: usize,
    #[arg(long, default_value_t = 5)]
    holdout: usize,
    /// Segments per course (3-6 m each).
    #[arg(long, default_value_t = 10)]
    segments: usize,
    /// The courses' parameter ranges: a TOML file overriding the training defaults' fields
    /// (as a recipe's `[task.ranges]`: `[box_max_height]` `min = 0.06` `max = 0.16`).
    #[arg(long)]
    ranges: Option<PathBuf>,
    #[arg(long, default_value_t = 8)]
    epochs: usize,
    /// Hidden layer widths of the classifier, comma-separated.
    #[arg(long, default_value = "128,64", value_delimiter = ',')]
    hidden: Vec<usize>,
    /// Frames per input, oldest first (15 at stride 1 is the policy's own history).
    #[arg(long, default_value_t = 15)]
    window: usize,
    /// Policy steps (50 Hz) between two frames of the input: the input spans
    /// (window - 1) * stride + 1 steps.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Share of the episodes that begin standing still (zero command) for 0.5-2 s.
    #[arg(long, default_value_t = 0.0)]
    standing_start: f64,
    /// Read the measured joint torques too (frame layout anymal_d.proprio33.torque12.v1:
    /// /joint_states effort on the robot), not only the policy's 33 frame values.
    #[arg(long)]
    torques: bool,
    /// Read the feet too, by forward kinematics from the frames' joint positions (with the
    /// torques: frame layout anymal_d.proprio33.torque12.feet12.v1; the robot sends
    /// nothing more).
    #[arg(long, requires = "torques")]
    feet: bool,
    /// Who walks the courses, as weights of episodes: the selector on the privileged class,
    /// the default policy throughout, a random policy per segment, and (optional fourth)
    /// the selector on the blind estimate of the manifest's installed estimator, its own
    /// closed loop (comma-separated).
    #[arg(long, default_value = "2,1,1", value_delimiter = ',')]
    drivers: Vec<u32>,
    /// The constant speeds, m/s, an episode is driven at, one drawn per episode,
    /// comma-separated [default: the track protocol's 0.5,1.0,1.5,2.0,2.5].
    #[arg(long, value_delimiter = ',')]
    speeds: Vec<f64>,
    /// Make it the library's estimator: write the `[estimator]` entry of `--manifest`
    /// (`--out` must be inside the manifest's directory).
    #[arg(long)]
    install: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory: terrain_estimator.onnx, report.json, confusion.csv.
    #[arg(long, default_value = "policies/estimator")]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(clap::Args)]
struct PlotArgs {
    /// Run directory (holds checkpoint.bin and train_log.csv).
    #[arg(long)]
    run: PathBuf,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// A recipe (policies/<name>/train.toml) holding the run's settings: then only
    /// --out, --minutes, --resume, --threads and --no-progress may be given beside it.
    #[arg(long, conflicts_with_all = ["terrain", "name", "envs", "steps", "iterations", "checkpoint_every", "seed", "rewards", "init_from"])]
    config: Option<PathBuf>,
    /// Terrain class (flat, flat_oil, waves, stepping_stones, boxes) or `all` (the generalist).
    #[arg(long, required_unless_present = "config")]
    terrain: Option<String>,
    /// Run name (default: the terrain, or `generalist` for all).
    #[arg(long)]
    name: Option<String>,
    /// Output directory (default: runs/<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value_t = 512)]
    envs: usize,
    /// Steps per env per iteration.
    #[arg(long, default_value_t = 24)]
    steps: usize,
    /// Stop after this many iterations in total (a resumed run counts its past ones).
    #[arg(long, default_value_t = 1500)]
    iterations: u64,
    /// Stop after this much wall-clock time in this invocation, minutes.
    #[arg(long)]
    minutes: Option<f64>,
    #[arg(long, default_value_t = 25)]
    checkpoint_every: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Reward table: `paper` (shipped: air-time form of r_air), `as_written`, or
    /// `paper_foot_clearance` (paper plus a swing-height reward, crates/train/src/rewards.rs).
    #[arg(long, default_value = "paper")]
    rewards: String,
    /// Continue from <out>/checkpoint.bin.
    #[arg(long)]
    resume: bool,
    /// Start from another run's checkpoint (network, normaliser, learning rate) with a
    /// fresh curriculum on this terrain: fine-tune a specialist from a walking policy.
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bar (logs one line per iteration instead).
    #[arg(long)]
    no_progress: bool,
}

#[derive(clap::Args)]
struct ExportArgs {
    /// Checkpoint file (runs/<name>/checkpoint.bin).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Policy name (default: the run's name).
    #[arg(long)]
    name: Option<String>,
    /// Policy library directory.
    #[arg(long, default_value = "policies")]
    policies: PathBuf,
    /// The class the policy serves in the library (a terrain class, or `all` for a
    /// generalist); default: the class the checkpoint trained on. E.g. a flat policy
    /// exported as the library's flat_oil specialist: --name flat_oil --terrain flat_oil.
    #[arg(long)]
    terrain: Option<String>,
}

#[derive(clap::Args)]
struct PlayArgs {
    #[arg(long)]
    policy: PathBuf,
    #[arg(long, default_value = "flat")]
    terrain: String,
    #[arg(long, default_value_t = 1.0)]
    vx: f32,
    #[arg(long, default_value_t = 0.0)]
    wz: f32,
    #[arg(long, default_value_t = 20.0)]
    seconds: f32,
    /// Override the terrain's nominal friction.
    #[arg(long)]
    friction: Option<f32>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Tracking and gait are measured after this warm-up, s.
    #[arg(long, default_value_t = 1.0)]
    warmup: f32,
    /// One JSON line on stdout (otherwise a readable report).
    #[arg(long)]
    json: bool,
    /// Write every step's joint positions to this CSV (for parity checks).
    #[arg(long)]
    trajectory: Option<PathBuf>,
}

#[derive(clap::Args)]
struct BenchArgs {
    #[arg(long, default_value_t = 512)]
    envs: usize,
    #[arg(long, default_value_t = 24)]
    steps: usize,
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    #[arg(long, default_value = "flat")]
    terrain: String,
    #[arg(long)]
    threads: Option<usize>,
}

fn parse_terrain(s: &str) -> Result<Option<TerrainClass>, String> {
    if s == "all" {
        return Ok(None);
    }
    TerrainClass::from_name(s)
        .map(Some)
        .ok_or_else(|| format!("unknown terrain '{s}': expected one of {} or 'all'", TerrainClass::ALL.map(|c| c.name()).join(", ")))
}

fn load_model() -> Result<Arc<RobotModel>, String> {
    RobotModel::anymal_d().map(Arc::new).map_err(|e| e.to_string())
}

fn set_threads(t: Option<usize>) {
    if let Some(t) = t {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().ok();
    }
}

/// The PPO update allocates and frees tens of MB per minibatch (activations of 3,072
/// rows per layer, both networks). glibc gives such blocks back to the kernel when
/// they are freed (thread arenas are trimmed), so the next minibatch faults every page
/// in again: 6% of an iteration was spent in the kernel's page-fault path (`perf` on
/// `loco-train bench`, 2026-12-16), and end to end went 5,021 -> 5,509 and 5,071 ->
/// 5,925 samples/s with the same settings as glibc tunables. The working set is the
/// same every minibatch, so keeping it costs no memory that is not used again.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes glibc's thresholds; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
    }
}

fn main() {
    keep_freed_memory();
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Train(a) => train(a),
        Cmd::Export(a) => export(a),
        Cmd::Play(a) => play(a),
        Cmd::Bench(a) => bench(a),
        Cmd::Plot(a) => plot_run(a),
        Cmd::Average(a) => average(a),
        Cmd::Estimator(a) => estimator(a),
        Cmd::Trace(a) => trace(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn write_plots(files: &RunFiles, trainer: &Trainer) {
    let title = &trainer.cfg.name;
    let r = plot::read_return_curve(&files.log()).and_then(|pts| plot::plot_return_curve(&pts, title, &files.return_plot()));
    let c = plot::plot_curriculum(&trainer.task.curriculum, title, &files.curriculum_plot());
    for e in [r, c].into_iter().filter_map(Result::err) {
        eprintln!("warning: plot skipped: {e}");
    }
}

/// The recipe's settings in place of the command line's (where it names them).
fn apply_recipe(mut a: TrainArgs) -> Result<(TrainArgs, Option<Recipe>), String> {
    let Some(path) = a.config.clone() else {
        return Ok((a, None));
    };
    let r = Recipe::load(&path)?;
    a.terrain = Some(r.terrain.clone());
    a.name = r.name.clone().or(a.name);
    a.init_from = r.init_from.as_ref().map(|p| if p.is_absolute() { p.clone() } else { loco_sim::repo_root().join(p) });
    a.envs = r.envs.unwrap_or(a.envs);
    a.steps = r.steps.unwrap_or(a.steps);
    a.iterations = r.iterations.unwrap_or(a.iterations);
    a.seed = r.seed.unwrap_or(a.seed);
    a.rewards = r.rewards.clone().unwrap_or(a.rewards);
    a.checkpoint_every = r.checkpoint_every.unwrap_or(a.checkpoint_every);
    Ok((a, Some(r)))
}

/// The recipe's settings for the next iteration when `iteration` are done, and where
/// `task` and `ppo` differ from them (dotted paths, both values).
fn recipe_settings_at(
    recipe: &Recipe,
    base_task: &TaskConfig,
    iteration: u64,
    task: &TaskConfig,
    ppo: &PpoConfig,
) -> Result<(TaskConfig, PpoConfig, Vec<String>), String> {
    let (want_task, want_ppo) = (recipe.task_config_at(base_task, iteration)?, recipe.ppo_config_at(&PpoConfig::default(), iteration)?);
    let mut changed = config_differences("task", task, &want_task);
    changed.extend(config_differences("ppo", ppo, &want_ppo));
    Ok((want_task, want_ppo, changed))
}

/// Where the recipe's settings for the next iteration differ from the trainer's (a
/// `[[phase]]` ends here), the trainer goes on with them exactly as a resume from a
/// checkpoint taken now would: the same `Trainer::resume` on the same state with the new
/// settings, so a run that crossed the boundary in one invocation equals one stopped
/// there and resumed. The boundary's checkpoint is saved with the new settings.
fn enter_phase(
    trainer: Trainer,
    model: &Arc<RobotModel>,
    recipe: &Recipe,
    base_task: &TaskConfig,
    files: &RunFiles,
) -> Result<Trainer, String> {
    let (task, ppo, changed) = recipe_settings_at(recipe, base_task, trainer.iteration, &trainer.cfg.task, &trainer.cfg.ppo)?;
    if changed.is_empty() {
        return Ok(trainer);
    }
    eprintln!("iteration {}: a phase of the recipe ends; from here: {}", trainer.iteration, changed.join(", "));
    let mut ck = trainer.checkpoint();
    ck.header.config.task = task;
    ck.header.config.ppo = ppo;
    ck.save(&files.checkpoint()).map_err(|e| e.to_string())?;
    Trainer::resume(model.clone(), ck).map_err(|e| e.to_string())
}

/// The settings (dotted paths) where two configurations differ, with both values.
fn config_differences<T: serde::Serialize>(at: &str, old: &T, new: &T) -> Vec<String> {
    fn walk(at: String, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    let null = serde_json::Value::Null;
                    walk(format!("{at}.{k}"), x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null), out);
                }
            }
            _ if a != b => out.push(format!("{at} {a} -> {b}")),
            _ => {}
        }
    }
    let mut out = vec![];
    walk(at.to_string(), &serde_json::to_value(old).unwrap_or_default(), &serde_json::to_value(new).unwrap_or_default(), &mut out);
    out
}

fn train(a: TrainArgs) -> Result<(), String> {
    set_threads(a.threads);
    let (a, recipe) = apply_recipe(a)?;
    let terrain = parse_terrain(a.terrain.as_deref().unwrap_or_default())?;
    let rewards = RewardTable::by_name(&a.rewards).ok_or(format!(
        "unknown reward table '{}': one of {}",
        a.rewards,
        RewardTable::NAMES.join(", ")
    ))?;
    let rewards = match &recipe {
        Some(r) => r.reward_table(rewards)?,
        None => rewards,
    };
    let name = a.name.clone().unwrap_or_else(|| terrain.map(|c| c.name().to_string()).unwrap_or("generalist".into()));
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&name));
    let files = RunFiles { dir: out.clone() };
    let model = load_model()?;
    // What the recipe's overrides apply to (its phases change settings mid-run).
    let base_task = TaskConfig::new(a.envs, terrain, rewards);
    let mut trainer = if a.resume {
        let ck = Checkpoint::load(&files.checkpoint()).map_err(|e| format!("--resume: {e}"))?;
        let want = terrain;
        if ck.header.config.task.terrain != want {
            return Err(format!(
                "--resume: the checkpoint trains terrain {:?}, not {:?}",
                ck.header.config.task.terrain.map(|c| c.name()),
                want.map(|c| c.name())
            ));
        }
        if let Some(r) = &recipe {
            // The recipe must still describe the run: a [task] or [ppo] edited since it
            // started would otherwise be ignored without a word (the checkpoint's settings win).
            // Compared with the settings the checkpoint's last iteration ran with, or, for a
            // checkpoint taken where a phase ends, with the next ones (entered below).
            let done = ck.header.iteration;
            let differences = |at: u64| recipe_settings_at(r, &base_task, at, &ck.header.config.task, &ck.header.config.ppo).map(|d| d.2);
            let mut changed = differences(done.saturating_sub(1))?;
            if !changed.is_empty() && r.phase_ends_at(done) && differences(done)?.is_empty() {
                changed.clear();
            }
            changed.extend(config_differences("distill", &ck.header.config.distill, &r.distill));
            changed.extend(config_differences("handover", &ck.header.config.handover, &r.handover));
            if !changed.is_empty() {
                return Err(format!(
                    "--resume: the recipe no longer describes the run in {} (checkpoint -> recipe): {}; restore the recipe, or train the change as a new run (another --out)",
                    out.display(),
                    changed.join(", ")
                ));
            }
        }
        let trainer = Trainer::resume(model.clone(), ck).map_err(|e| e.to_string())?;
        match &recipe {
            Some(r) => enter_phase(trainer, &model, r, &base_task, &files)?,
            None => trainer,
        }
    } else {
        if files.checkpoint().exists() {
            return Err(format!("{} already holds a run; pass --resume to continue it or --out for a new directory", out.display()));
        }
        let (mut task, mut ppo) = (base_task.clone(), PpoConfig::default());
        if let Some(r) = &recipe {
            task = r.task_config_at(&task, 0)?;
            ppo = r.ppo_config_at(&ppo, 0)?;
        }
        let cfg = TrainConfig {
            name: name.clone(),
            task,
            ppo,
            steps_per_env: a.steps,
            checkpoint_every: a.checkpoint_every,
            seed: a.seed,
            command_line: std::env::args().collect::<Vec<_>>().join(" "),
            git_revision: loco_train::git_revision(),
            init_from: None,
            distill: recipe.as_ref().and_then(|r| r.distill.clone()),
            handover: recipe.as_ref().and_then(|r| r.handover.clone()),
        };
        match &a.init_from {
            Some(p) => {
                let base = Checkpoint::load(p).map_err(|e| format!("--init-from: {e}"))?;
                Trainer::from_base(model.clone(), cfg, &base, p).map_err(|e| e.to_string())?
            }
            None => Trainer::new(model.clone(), cfg).map_err(|e| e.to_string())?,
        }
    };
    trainer.cfg.ppo.validate()?;
    trainer.load_teachers()?;
    trainer.load_drivers()?;
    trainer.load_anchor()?;
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut log = CsvLog::open(&files.log(), &trainer.term_names, a.resume.then_some(trainer.iteration))
        .map_err(|e| format!("{}: {e}", files.log().display()))?;
    let start = Instant::now();
    let first = trainer.iteration;
    let total = a.iterations.max(first);
    let bar = if a.no_progress { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(ProgressStyle::with_template("{prefix} [{elapsed_precise} eta {eta_precise}] {bar:30} {pos}/{len} it  {msg}").unwrap());
    bar.set_prefix(trainer.cfg.name.clone());
    bar.set_position(first);
    eprintln!(
        "training '{}' on {} with {} envs x {} steps, {} parameters; output {}",
        trainer.cfg.name,
        a.terrain.as_deref().unwrap_or_default(),
        trainer.task.len(),
        trainer.cfg.steps_per_env,
        trainer.ppo.ac.num_params(),
        out.display()
    );
    while trainer.iteration < total {
        if a.minutes.is_some_and(|m| start.elapsed().as_secs_f64() > m * 60.0) {
            eprintln!("wall-clock budget of {} min reached", a.minutes.unwrap());
            break;
        }
        let l = trainer.iterate().map_err(|e| e.to_string())?;
        log.write(&l, &trainer.last_terms).map_err(|e| e.to_string())?;
        let terrain = if trainer.cfg.task.difficulty.enabled() {
            format!(" | terrain {:.2} ({:.0}% full)", l.mean_difficulty, 100.0 * l.full_difficulty_share)
        } else {
            String::new()
        };
        let learning = if l.imitation_loss > 0.0 {
            format!(
                "distil: teachers drive {:.0}%, imitation {:.4}, student error {:.4}",
                100.0 * l.teacher_share,
                l.imitation_loss,
                l.student_error
            )
        } else {
            format!("lr {:.1e} kl {:.4} std {:.2}", l.learning_rate, l.kl, l.action_std)
        };
        let msg = format!(
            "ret {:.2} len {:.1}s fall {:.2} err vx {:.2} wz {:.2} | cells {} vx [{:.2},{:.2}] wz [{:.2},{:.2}]{terrain} | {learning} | {:.0} samp/s",
            l.mean_return,
            l.mean_episode_s,
            l.fall_rate,
            l.vx_error,
            l.wz_error,
            l.unlocked_cells,
            l.vx_min,
            l.vx_max,
            l.wz_min,
            l.wz_max,
            l.samples_per_s
        );
        if a.no_progress {
            eprintln!("it {} {msg}", l.iteration);
        }
        bar.set_message(msg);
        bar.set_position(trainer.iteration);
        if trainer.iteration % trainer.cfg.checkpoint_every == 0 || trainer.iteration == total {
            trainer.checkpoint().save(&files.checkpoint()).map_err(|e| e.to_string())?;
            write_plots(&files, &trainer);
        }
        if let Some(r) = recipe.as_ref().filter(|r| r.phase_ends_at(trainer.iteration)) {
            let terms = trainer.term_names.clone();
            trainer = enter_phase(trainer, &model, r, &base_task, &files)?;
            if trainer.term_names != terms {
                log = CsvLog::open(&files.log(), &trainer.term_names, Some(trainer.iteration))
                    .map_err(|e| format!("{}: {e}", files.log().display()))?;
            }
        }
    }
    trainer.checkpoint().save(&files.checkpoint()).map_err(|e| e.to_string())?;
    write_plots(&files, &trainer);
    bar.finish();
    eprintln!(
        "done: {} iterations, {} samples, {:.1} min of training in total; checkpoint {}",
        trainer.iteration,
        trainer.samples,
        trainer.wall_clock_s / 60.0,
        files.checkpoint().display()
    );
    Ok(())
}

fn plot_run(a: PlotArgs) -> Result<(), String> {
    let files = RunFiles { dir: a.run.clone() };
    let ck = Checkpoint::load(&files.checkpoint()).map_err(|e| e.to_string())?;
    let title = &ck.header.config.name;
    let pts = plot::read_return_curve(&files.log())?;
    plot::plot_return_curve(&pts, title, &files.return_plot())?;
    plot::plot_curriculum(&ck.header.curriculum, title, &files.curriculum_plot())?;
    eprintln!("wrote {} and {}", files.return_plot().display(), files.curriculum_plot().display());
    Ok(())
}

fn estimator(a: EstimatorArgs) -> Result<(), String> {
    use loco_train::estimator::{evaluate, split_by_episode, Classifier, ClassifierConfig};
    if a.episodes < 2 || a.holdout < 2 || a.segments < 2 {
        return Err("--episodes, --holdout and --segments must each be at least 2".into());
    }
    if !(1..=loco_policy::manifest::MAX_ESTIMATOR_WINDOW).contains(&a.window) {
        return Err(format!("--window must be 1-{} frames, got {}", loco_policy::manifest::MAX_ESTIMATOR_WINDOW, a.window));
    }
    if !(1..=loco_policy::manifest::MAX_ESTIMATOR_STRIDE).contains(&a.stride) {
        return Err(format!("--stride must be 1-{} steps, got {}", loco_policy::manifest::MAX_ESTIMATOR_STRIDE, a.stride));
    }
    if !(0.0..=1.0).contains(&a.standing_start) {
        return Err(format!("--standing-start must be a share in [0, 1], got {}", a.standing_start));
    }
    let layout = match (a.torques, a.feet) {
        (true, true) => loco_policy::FrameLayout::ProprioTorquesFeet,
        (true, false) => loco_policy::FrameLayout::ProprioAndTorques,
        (false, _) => loco_policy::FrameLayout::Proprio,
    };
    let input = loco_train::estimator::InputShape { window: a.window, stride: a.stride, standing_start: a.standing_start, layout };
    let mut courses = loco_train::estimator::CourseSpec::new(a.segments);
    // Three weights leave the blind driver out (the form before it existed).
    courses.drivers = match *a.drivers.as_slice() {
        [selector, default, random] => [selector, default, random, 0],
        [selector, default, random, blind] => [selector, default, random, blind],
        _ => return Err(format!("--drivers needs three or four weights (selector, default, random[, blind]), got {:?}", a.drivers)),
    };
    if let Some(path) = &a.ranges {
        courses.ranges = loco_train::recipe::ranges_from_file(path).map_err(|e| format!("--ranges {e}"))?;
    }
    if !a.speeds.is_empty() {
        courses.speeds = a.speeds.clone();
    }
    courses.validate().map_err(|e| format!("--ranges / --drivers / --speeds: {e}"))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads.unwrap_or(0)).build().map_err(|e| e.to_string())?;
    let mut manifest = loco_policy::Manifest::load(&a.manifest).map_err(|e| e.to_string())?;
    // Where the entry will point, checked before the minutes of collection.
    let installed_file = if a.install {
        std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
        let out = a.out.canonicalize().map_err(|e| format!("{}: {e}", a.out.display()))?;
        let dir = manifest.dir.canonicalize().map_err(|e| format!("{}: {e}", manifest.dir.display()))?;
        let rel = out
            .strip_prefix(&dir)
            .map_err(|_| format!("--install: --out {} is not inside the manifest's directory {}", out.display(), dir.display()))?;
        Some(rel.join("terrain_estimator.onnx"))
    } else {
        None
    };
    // The blind driver walks with the estimator the manifest has now (the one this run
    // replaces when it installs), checked before the minutes of collection.
    let blind_driver_estimator = if courses.drivers[3] > 0 {
        let e = manifest.estimator().map_err(|e| format!("--drivers gives the blind driver weight {}: {e}", courses.drivers[3]))?;
        loco_policy::estimate::BlindEstimator::load(&manifest, 1).map_err(|e| format!("--drivers, the blind driver's estimator: {e}"))?;
        Some(serde_json::json!({ "file": e.file, "training_command": e.training_command, "held_out_accuracy": e.held_out_accuracy }))
    } else {
        None
    };
    let model = Arc::new(RobotModel::anymal_d().map_err(|e| e.to_string())?);
    let t0 = Instant::now();
    let data = pool.install(|| loco_train::estimator::collect(&model, &manifest, a.episodes, &courses, input, a.seed))?;
    let collect_s = t0.elapsed().as_secs_f64();
    let (train, test) = split_by_episode(&data, a.holdout);
    eprintln!("collected {} rows in {collect_s:.0} s ({} train, {} held out)", data.rows(), train.len(), test.len());
    if a.hidden.is_empty() || a.hidden.contains(&0) {
        return Err(format!("--hidden must be positive layer widths, got {:?}", a.hidden));
    }
    let cfg = ClassifierConfig { epochs: a.epochs, hidden: a.hidden.clone(), seed: a.seed, ..ClassifierConfig::default() };
    let t1 = Instant::now();
    let (classifier, losses) = pool.install(|| Classifier::train(&data, &train, &cfg));
    let train_s = t1.elapsed().as_secs_f64();
    // Settled: the window holds the new class's ground only.
    let settle_steps = loco_policy::estimate::span(a.window, a.stride);
    let report = pool.install(|| evaluate(&classifier, &data, &test, settle_steps));
    let pct =
        |v: &[Option<f64>]| v.iter().map(|a| a.map_or("-".to_string(), |a| format!("{:.1}", 100.0 * a))).collect::<Vec<_>>().join(" / ");
    eprintln!(
        "held out {:.1}% ({} by class); walking {:.1}% ({}); filtered {:.1}% ({}); settled {} steps after a boundary {:.1}% ({}); delay p50 / p90 {:?} / {:?} steps",
        100.0 * report.accuracy,
        pct(&report.class_accuracy),
        100.0 * report.walking_accuracy,
        pct(&report.walking_class_accuracy),
        100.0 * report.filtered_accuracy,
        pct(&report.filtered_class_accuracy),
        settle_steps,
        100.0 * report.settled_accuracy,
        pct(&report.settled_class_accuracy),
        report.delay_p50_steps,
        report.delay_p90_steps
    );
    // Courses from other ranges than training's: the figures on the training ranges too,
    // on as many fresh episodes as were held out (seeds after the data's), so that a narrower
    // draw is never judged only on its own easier ground.
    let default_ranges = loco_train::estimator::CourseSpec { ranges: Default::default(), ..courses.clone() };
    let held_out_default_ranges = if courses.ranges != default_ranges.ranges {
        let n = a.episodes / a.holdout;
        let fresh =
            pool.install(|| loco_train::estimator::collect(&model, &manifest, n, &default_ranges, input, a.seed + a.episodes as u64))?;
        let all: Vec<usize> = (0..fresh.rows()).collect();
        let r = pool.install(|| evaluate(&classifier, &fresh, &all, settle_steps));
        eprintln!("on {n} courses of the training ranges: {:.1}% right", 100.0 * r.accuracy);
        Some(r)
    } else {
        None
    };
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let onnx_path = a.out.join("terrain_estimator.onnx");
    let (offset, divisor) = classifier.normalizer.affine();
    let classes: Vec<&str> = TerrainClass::ALL.iter().map(|c| c.name()).collect();
    let metadata = vec![
        ("classes".to_string(), classes.join(",")),
        ("frame_layout".to_string(), layout.name().to_string()),
        ("window".to_string(), a.window.to_string()),
        ("stride".to_string(), a.stride.to_string()),
    ];
    let doc = format!(
        "ANYmal-D blind terrain estimator: frames [N, {}] ({} proprioceptive frames {} steps apart, oldest first{}) -> class_probs [N, 5] (normalisation baked in)",
        data.dim,
        a.window,
        a.stride,
        match layout {
            loco_policy::FrameLayout::Proprio => "",
            loco_policy::FrameLayout::ProprioAndTorques => ", then the joint torques of the same steps, oldest first",
            loco_policy::FrameLayout::ProprioTorquesFeet =>
                ", then the joint torques of the same steps, then their feet by forward kinematics in the levelled base frame, each oldest first",
        }
    );
    let bytes = loco_train::onnx::export_mlp(
        &classifier.net,
        &offset,
        &divisor,
        loco_policy::runtime::ESTIMATOR_INPUT_NAME,
        loco_policy::runtime::ESTIMATOR_OUTPUT_NAME,
        loco_train::onnx::Head::Softmax,
        &doc,
        &metadata,
    );
    std::fs::write(&onnx_path, bytes).map_err(|e| format!("{}: {e}", onnx_path.display()))?;
    // The file computes what the classifier does (through ONNX Runtime, on held-out rows).
    let mut ort = loco_policy::OnnxEstimator::load(&onnx_path, 1, a.window, layout).map_err(|e| e.to_string())?;
    let rows: Vec<usize> = test.iter().copied().step_by((test.len() / 256).max(1)).take(256).collect();
    let x = data.gather(&rows);
    let want = classifier.probabilities(&x);
    let got = ort.run(&x).map_err(|e| e.to_string())?;
    let max_abs_diff = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    if max_abs_diff > 1e-4 {
        return Err(format!("{}: ONNX Runtime's probabilities differ from the classifier's by {max_abs_diff}", onnx_path.display()));
    }
    // One inference as the 50 Hz loop runs it (one row, one thread): p50 / p99 over 2,000.
    let mut times: Vec<f64> = (0..2000)
        .map(|i| {
            let r = rows[i % rows.len()];
            let t = Instant::now();
            let _ = ort.run(data.row(r));
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(|a, b| a.total_cmp(b));
    let (inference_p50_us, inference_p99_us) = (times[1000], times[1980]);
    let mut csv = format!("true\\predicted,{}\n", classes.join(","));
    for (k, row) in report.confusion.iter().enumerate() {
        csv += &format!("{},{}\n", classes[k], row.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","));
    }
    std::fs::write(a.out.join("confusion.csv"), csv).map_err(|e| e.to_string())?;
    let summary = serde_json::json!({
        "onnx": onnx_path,
        "classes": classes,
        "episodes": a.episodes,
        "segments": a.segments,
        "rows": data.rows(),
        "train_rows": train.len(),
        "classifier": cfg,
        "input": input,
        "epoch_losses": losses,
        "collect_s": collect_s,
        "train_s": train_s,
        "onnx_max_abs_diff": max_abs_diff,
        "inference_p50_us": inference_p50_us,
        "inference_p99_us": inference_p99_us,
        "held_out": report,
        "ranges": courses.ranges,
        "speeds": courses.speeds,
        "drivers": courses.drivers,
        "blind_driver_estimator": blind_driver_estimator,
        "held_out_default_ranges": held_out_default_ranges,
        "command": std::env::args().collect::<Vec<_>>().join(" "),
    });
    std::fs::write(a.out.join("report.json"), serde_json::to_string_pretty(&summary).unwrap()).map_err(|e| e.to_string())?;
    if let Some(file) = installed_file {
        manifest.estimator = Some(loco_policy::EstimatorEntry {
            file: file.display().to_string(),
            frame_layout: layout.name().to_string(),
            window: a.window,
            stride: a.stride,
            classes: classes.iter().map(|c| c.to_string()).collect(),
            training_command: std::iter::once("loco-train".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" "),
            git_revision: loco_train::git_revision(),
            held_out_accuracy: report.accuracy,
        });
        manifest.save(&a.manifest).map_err(|e| e.to_string())?;
        eprintln!("installed as the estimator of {}", a.manifest.display());
    }
    println!("{summary}");
    Ok(())
}

/// The scripted action of `trace`: env `i`, joint `j`, step `k` (policy units).
fn trace_action(i: usize, j: usize, k: usize) -> f32 {
    1.5 * (0.15 * k as f32 + 0.7 * j as f32 + 1.3 * i as f32).sin()
}

fn trace(a: TraceArgs) -> Result<(), String> {
    if a.envs == 0 || a.steps == 0 {
        return Err("--envs and --steps must be at least 1".into());
    }
    let terrain = parse_terrain(&a.terrain)?;
    let cfg = TaskConfig::new(a.envs, terrain, RewardTable::paper());
    let mut task = loco_train::task::LocomotionTask::new(load_model()?, cfg, loco_train::curriculum::GridCurriculum::paper(), None, a.seed)
        .map_err(|e| e.to_string())?;
    let mut obs = Vec::new();
    task.observations(&mut obs);
    let mut steps = vec![serde_json::json!({ "obs": obs })];
    for k in 0..a.steps {
        let actions: Vec<f32> = (0..a.envs).flat_map(|i| (0..12).map(move |j| trace_action(i, j, k))).collect();
        let r = task.step(&actions).map_err(|e| e.to_string())?;
        task.observations(&mut obs);
        steps.push(serde_json::json!({ "actions": actions, "obs": obs, "rewards": r.rewards, "dones": r.dones, "timeouts": r.timeouts }));
    }
    let doc = serde_json::json!({
        "terrain": a.terrain, "envs": a.envs, "seed": a.seed,
        "action": "1.5 * sin(0.15 k + 0.7 j + 1.3 i): env i, joint j, step k",
        "steps": steps,
    });
    std::fs::write(&a.out, doc.to_string()).map_err(|e| format!("{}: {e}", a.out.display()))?;
    Ok(())
}

fn export(a: ExportArgs) -> Result<(), String> {
    let name = match a.name {
        Some(n) => n,
        None => Checkpoint::load(&a.checkpoint).map_err(|e| e.to_string())?.header.config.name,
    };
    if let Some(t) = &a.terrain {
        parse_terrain(t)?;
    }
    let r = loco_train::export::export(&a.checkpoint, &a.policies, &name, a.terrain.as_deref())?;
    println!("{}", serde_json::to_string(&r).unwrap());
    Ok(())
}

fn average(a: AverageArgs) -> Result<(), String> {
    if a.out.exists() && a.checkpoints.iter().any(|c| c.canonicalize().ok() == a.out.canonicalize().ok()) {
        return Err(format!("--out {} is one of the checkpoints averaged: write the average elsewhere", a.out.display()));
    }
    let cks = a.checkpoints.iter().map(|p| Checkpoint::load(p).map_err(|e| e.to_string())).collect::<Result<Vec<_>, _>>()?;
    let avg = loco_train::checkpoint::average(&cks)?;
    avg.save(&a.out).map_err(|e| e.to_string())?;
    let its: Vec<String> = cks.iter().map(|c| c.header.iteration.to_string()).collect();
    eprintln!("averaged {} checkpoints (iterations {}) into {}", cks.len(), its.join(", "), a.out.display());
    Ok(())
}

fn play(a: PlayArgs) -> Result<(), String> {
    let terrain = parse_terrain(&a.terrain)?.ok_or("play needs one terrain class, not 'all'")?;
    let cmd = Command { vx: a.vx, wz: a.wz };
    if !(cmd.vx.is_finite() && cmd.wz.is_finite()) {
        return Err("the command must be finite".into());
    }
    let args = loco_train::play::PlayArgs {
        policy: Path::new(&a.policy),
        terrain,
        friction: a.friction,
        command: cmd,
        seconds: a.seconds,
        seed: a.seed,
        warmup_s: a.warmup,
        trajectory: a.trajectory.as_deref(),
    };
    let r = loco_train::play::play(load_model()?, EnvConfig::default(), &args)?;
    if a.json {
        println!("{}", serde_json::to_string(&r).unwrap());
    } else {
        println!("{}", serde_json::to_string_pretty(&r).unwrap());
    }
    Ok(())
}

fn bench(a: BenchArgs) -> Result<(), String> {
    set_threads(a.threads);
    let terrain = parse_terrain(&a.terrain)?;
    let cfg = TrainConfig {
        name: "bench".into(),
        task: TaskConfig::new(a.envs, terrain, RewardTable::paper()),
        ppo: PpoConfig::default(),
        steps_per_env: a.steps,
        checkpoint_every: u64::MAX,
        seed: 7,
        command_line: String::new(),
        git_revision: String::new(),
        init_from: None,
        distill: None,
        handover: None,
    };
    let mut t = Trainer::new(load_model()?, cfg).map_err(|e| e.to_string())?;
    // One warm-up iteration (allocations, page faults), then measure.
    t.iterate().map_err(|e| e.to_string())?;
    let (mut c, mut u) = (0.0, 0.0);
    for _ in 0..a.iterations {
        c += t.collect().map_err(|e| e.to_string())?;
        u += t.update().1;
    }
    let n = a.iterations as f64;
    let samples = (a.envs * a.steps) as f64;
    let json = serde_json::json!({
        "envs": a.envs, "steps_per_env": a.steps, "samples_per_iteration": samples, "terrain": a.terrain,
        "threads": rayon::current_num_threads(),
        "rollout_samples_per_s": samples * n / c,
        "collect_s_per_iteration": c / n,
        "update_s_per_iteration": u / n,
        "collect_share": c / (c + u),
        "update_share": u / (c + u),
        "end_to_end_samples_per_s": samples * n / (c + u),
        "update": {"epochs": 5, "minibatches": 4, "params": t.ppo.ac.num_params()},
    });
    println!("{json}");
    Ok(())
}
