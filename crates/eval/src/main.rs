//! `loco-eval`: the paper's two evaluations (velocity sweep per terrain, the
//! multi-terrain track), the same track metrics from a recorded bag, and `report`,
//! which runs the whole protocol for every shipped policy and writes
//! docs/results.md. Progress goes to stderr; `--json` prints one summary line.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use loco_eval::bag::read_bag;
use loco_eval::metrics::{summarize, trial_metrics, SpeedSummary, TrialMetrics};
use loco_eval::plot;
use loco_eval::report;
use loco_eval::report::SPECIALISTS_SELECTOR;
use loco_eval::sweep::{plan_for, run_sweep, Shard, SweepConfig, SweepResult};
use loco_eval::track::{replay_episode, run_episode, switching_summary, ClassSource, Controller, SwitchingSummary, TrialResult};
use loco_policy::drive::TRACK_SPEEDS;
use loco_policy::{Contract, Manifest};
use loco_sim::spec::POLICY_DT;
use loco_sim::{ActuatorConfig, RobotModel, TerrainClass, Track};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;

#[derive(Parser)]
#[command(name = "loco-eval", about = "The paper's evaluations: velocity sweep, multi-terrain track, metrics from bags, full report")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Velocity-command sweep of one policy on one terrain (paper: 41 x 41, 5 x 900 steps).
    Sweep(SweepArgs),
    /// Constant-speed trials on a track: success rate, tracking error, distances.
    Track(TrackArgs),
    /// Track metrics of one run recorded to a rosbag2 (MCAP) bag.
    Bag(BagArgs),
    /// A recorded run as one self-contained HTML replay (robot, ground, timeline), offline.
    View(ViewArgs),
    /// The full protocol for every shipped policy: docs/results.md, CSV, JSON, plots.
    Report(ReportArgs),
    /// Combine the shards of a sweep (`sweep --shard K/N`, each on any machine) into the
    /// files one run writes: the same CSV, JSON and heatmap, bit for bit but `wall_s`.
    Merge(MergeArgs),
}

#[derive(clap::Args)]
struct MergeArgs {
    /// The shards' JSON files (`sweep_<terrain>_<policy>.shard-K-of-N.json`,
    /// `track_<controller>.shard-K-of-N.json` or `report.shard-K-of-N.json`).
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Report shards: the markdown report to write.
    #[arg(long, default_value = "docs/results.md")]
    markdown: PathBuf,
    /// Output directory (default docs/results).
    #[arg(long)]
    out: Option<PathBuf>,
    /// One JSON summary line on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Clone)]
struct Common {
    /// Policy library manifest.
    #[arg(long, default_value = "policies/manifest.toml")]
    manifest: PathBuf,
    /// Output directory (CSV, JSON, PNG).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Reduced protocol for tests (sweep: 5 x 5 grid, 1 trial of 150 steps; track: first speed, 2 trials).
    #[arg(long)]
    quick: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// One JSON summary line on stdout.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
}

#[derive(clap::Args)]
struct SweepArgs {
    /// Terrain class: flat, flat_oil, waves, stepping_stones, boxes.
    #[arg(long)]
    terrain: String,
    /// Policy name in the manifest.
    #[arg(long)]
    policy: String,
    /// Run only shard K of N of the grid (blocks of commands, `loco-eval merge` combines
    /// them): writes `sweep_<terrain>_<policy>.shard-K-of-N.json`.
    #[arg(long)]
    shard: Option<String>,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct TrackArgs {
    #[arg(long, default_value = "assets/tracks/multi_terrain.toml")]
    track: PathBuf,
    /// `selector` (the policy the manifest's `[selection]` names for the class, else its
    /// specialist), `selector_specialists` (every class its specialist, the table ignored: the
    /// paper's selection) or a policy name.
    #[arg(long, default_value = "selector")]
    controller: String,
    /// Commanded speeds, m/s, comma-separated [default: the paper's 0.5,1.0,1.5,2.0,2.5,
    /// `loco_policy::drive::TRACK_SPEEDS`].
    #[arg(long, value_delimiter = ',')]
    speeds: Vec<f64>,
    #[arg(long, default_value_t = 25)]
    trials: usize,
    /// Run only shard K of N of the trials (trial j of the speed x trial list when
    /// j % N == K; `loco-eval merge` combines them): writes `track_<controller>.shard-K-of-N.json`.
    #[arg(long)]
    shard: Option<String>,
    /// Selector only: where its class comes from: `privileged` (the simulator's class, the
    /// paper's setting) or `proprioceptive` (the manifest's blind estimator on the robot's
    /// frames, smoothed with hysteresis; results as controller `selector_proprioceptive`).
    #[arg(long, default_value = "privileged")]
    estimator: String,
    /// Privileged selector only: choose by the class this far ahead of the base along its
    /// heading, m (0: under the base, the paper's rule).
    #[arg(long, default_value_t = 0.0)]
    lookahead: f32,
    /// Selector: blend the action from the old policy's to the new one's over this many
    /// steps after a switch (0: switch at once, as the controller node does).
    #[arg(long, default_value_t = 0)]
    blend_steps: usize,
    /// Selector: how long a new class must persist before its policy takes over, s (the
    /// selector node's `dwell_s`).
    #[arg(long, default_value_t = loco_policy::selector::DEFAULT_DWELL_S)]
    dwell_s: f64,
    /// Proprioceptive selector: smoothing time constant of the class probabilities, s.
    #[arg(long, default_value_t = loco_policy::estimate::DEFAULT_SMOOTHING_S)]
    smoothing_s: f64,
    /// Proprioceptive selector: lead (smoothed probability) a new class needs over the
    /// current one.
    #[arg(long, default_value_t = loco_policy::estimate::DEFAULT_HYSTERESIS)]
    hysteresis: f32,
    /// Proprioceptive selector: the smoothed probability the estimated class needs for its
    /// policy (the manifest's `[selection]`, else its specialist) to be chosen; below it the
    /// default policy (the generalist) serves (0: always the estimated class's policy).
    #[arg(long, default_value_t = loco_policy::estimate::DEFAULT_MIN_CONFIDENCE)]
    min_confidence: f32,
    /// Proprioceptive selector: what the filter decides between: `policy` (the classes that
    /// select the same policy count as one, their probabilities summed) or `class`.
    #[arg(long, default_value = loco_policy::estimate::DEFAULT_FILTER_BY.name())]
    filter_by: String,
    /// Also write each trial as a replay page (`loco-eval view`'s HTML, from the
    /// simulator's own state): DIR/track_<controller>_v<speed>_<trial>.html, 4-13 MB each.
    #[arg(long)]
    record_view: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

/// A shard of a track run: the trials it ran and what the merge checks.
#[derive(Serialize, Deserialize)]
struct TrackShard {
    kind: String,
    controller: String,
    track: PathBuf,
    speeds: Vec<f64>,
    trials: usize,
    seed: u64,
    quick: bool,
    shard: Shard,
    /// The trials, in the order of the speed x trial list.
    results: Vec<TrialResult>,
    wall_s: f64,
}

impl TrackShard {
    /// The shard file of a track run's result.
    fn of(r: &TrackResult, track: &Path, speeds: &[f64], trials: usize, c: &Common, shard: Shard) -> Self {
        Self {
            kind: "track_shard".into(),
            controller: r.controller.clone(),
            track: track.to_path_buf(),
            speeds: speeds.to_vec(),
            trials,
            seed: c.seed,
            quick: c.quick,
            shard,
            results: r.trials.clone(),
            wall_s: r.wall_s,
        }
    }
}

#[derive(clap::Args)]
struct ViewArgs {
    /// rosbag2 directory (or one .mcap file) with /robot_description, /tf, /tf_static,
    /// /terrain/markers, /odom and /joint_targets (what `bag_recorder` records by default).
    bag: PathBuf,
    /// The HTML file to write (default: BAG.html beside the bag).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also render the replay to this video (.mp4, or .gif), headless: Chromium frames to
    /// ffmpeg (launch_scripts/setup_viewer.sh --browser installs both).
    #[arg(long)]
    video: Option<PathBuf>,
    /// Video frames per second of replay time.
    #[arg(long, default_value_t = 20.0)]
    fps: f64,
    /// Video: first and last second of the run to render (default: all of it).
    #[arg(long)]
    from: Option<f64>,
    #[arg(long)]
    to: Option<f64>,
    /// Video: `follow` (the robot) or `fixed` (an overview of its whole path).
    #[arg(long, default_value = "follow")]
    camera: String,
    /// One JSON summary line on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct BagArgs {
    /// rosbag2 directory (or one .mcap file) of one run.
    bag: PathBuf,
    /// The track the run was recorded on (for the fall check and the finish line).
    #[arg(long, default_value = "assets/tracks/multi_terrain.toml")]
    track: PathBuf,
    /// Also replay the run in-process with the bag's per-step policy and command
    /// (/joint_targets) and report both sets of metrics and their largest relative difference.
    #[arg(long)]
    replay: bool,
    /// Sim seed of the recorded run (sim_node --seed).
    #[arg(long, default_value_t = 0)]
    sim_seed: u64,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct ReportArgs {
    #[arg(long, default_value = "assets/tracks/multi_terrain.toml")]
    track: PathBuf,
    /// Trials per speed on the track (paper: 25).
    #[arg(long, default_value_t = 25)]
    trials: usize,
    /// The markdown report (the CSV, JSON and plots go to --out, default docs/results/).
    #[arg(long, default_value = "docs/results.md")]
    markdown: PathBuf,
    /// Run only shard K of N of every sweep and track (as `sweep`/`track --shard`): writes
    /// `report.shard-K-of-N.json`; `loco-eval merge` of all N writes the report
    /// (launch_scripts/eval_ray.py runs the shards as Ray tasks).
    #[arg(long)]
    shard: Option<String>,
    #[command(flatten)]
    common: Common,
}

fn main() {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Sweep(a) => sweep(a),
        Cmd::Merge(a) => merge(a),
        Cmd::Track(a) => track(a),
        Cmd::Bag(a) => bag(a),
        Cmd::View(a) => view(a),
        Cmd::Report(a) => report_cmd(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn view(a: ViewArgs) -> Result<(), String> {
    let data = loco_eval::view::view_from_bag(&a.bag)?;
    let html = loco_eval::view::render_html(&data)?;
    let out = a.out.unwrap_or_else(|| {
        let name = a.bag.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "bag".into());
        a.bag.with_file_name(format!("{name}.html"))
    });
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    // Write beside and rename: a failed write never leaves half a page where one was.
    let tmp = out.with_extension("html.part");
    std::fs::write(&tmp, &html).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &out).map_err(|e| format!("{}: {e}", out.display()))?;
    for w in &data.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(video) = &a.video {
        if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 120.0) {
            return Err(format!("--fps must be in (0, 120], got {}", a.fps));
        }
        if !matches!(a.camera.as_str(), "follow" | "fixed") {
            return Err(format!("--camera '{}': expected follow or fixed", a.camera));
        }
        let script = loco_sim::repo_root().join("viewer/render_video.mjs");
        let mut cmd = std::process::Command::new("node");
        cmd.arg(&script).arg(&out).arg(video).args(["--fps", &a.fps.to_string(), "--camera", &a.camera]);
        for (flag, v) in [("--from", a.from), ("--to", a.to)] {
            if let Some(v) = v {
                cmd.args([flag, &v.to_string()]);
            }
        }
        let status = cmd
            .stdout(std::process::Stdio::null())
            .status()
            .map_err(|e| format!("--video needs Node.js and viewer/node_modules (launch_scripts/setup_viewer.sh --browser): {e}"))?;
        if !status.success() {
            return Err(format!("rendering {} failed ({status}): see the messages above", video.display()));
        }
        eprintln!("{}: video of the replay", video.display());
    }
    let end = data.frame_t.last().copied().unwrap_or(0.0);
    eprintln!(
        "{}: {:.1} s, {} frames, {} ground boxes, {} meshes, {:.1} MB",
        out.display(),
        end,
        data.frames.len(),
        data.ground.boxes.len(),
        data.ground.meshes.len(),
        html.len() as f64 / 1e6
    );
    if a.json {
        println!(
            "{}",
            json!({"html": out, "frames": data.frames.len(), "duration_s": end, "links": data.links.len(), "ground_boxes": data.ground.boxes.len(), "ground_meshes": data.ground.meshes.len(), "policies": data.timeline.policies, "bytes": html.len(), "warnings": data.warnings})
        );
    }
    Ok(())
}

fn abs(p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        loco_sim::repo_root().join(p)
    }
}

fn setup(c: &Common) -> Result<(Manifest, Arc<RobotModel>), String> {
    if let Some(t) = c.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().ok();
    }
    let manifest = Manifest::load(&abs(&c.manifest)).map_err(|e| e.to_string())?;
    let contract = Contract::current(&ActuatorConfig::default());
    for e in &manifest.policies {
        contract.check(e).map_err(|e| e.to_string())?;
    }
    let model = Arc::new(RobotModel::anymal_d().map_err(|e| e.to_string())?);
    Ok((manifest, model))
}

fn out_dir(c: &Common, default: &str) -> Result<PathBuf, String> {
    let d = c.out.clone().unwrap_or_else(|| PathBuf::from(default));
    std::fs::create_dir_all(&d).map_err(|e| format!("--out {}: {e}", d.display()))?;
    Ok(d)
}

fn bar(c: &Common, len: u64, prefix: &str) -> ProgressBar {
    let b = if c.no_progress { ProgressBar::hidden() } else { ProgressBar::new(len) };
    b.set_style(ProgressStyle::with_template("{prefix} [{elapsed_precise} eta {eta_precise}] {bar:30} {percent}% {msg}").unwrap());
    b.set_prefix(prefix.to_string());
    b
}

fn write(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

fn parse_terrain(s: &str) -> Result<TerrainClass, String> {
    TerrainClass::from_name(s)
        .ok_or_else(|| format!("unknown terrain '{s}': expected one of {}", TerrainClass::ALL.map(|c| c.name()).join(", ")))
}

fn load_track(p: &Path) -> Result<Track, String> {
    Track::from_file(abs(p)).map_err(|e| e.to_string())
}

// ---------------------------------------------------------------- sweep

fn run_one_sweep(
    model: &Arc<RobotModel>,
    manifest: &Manifest,
    policy: &str,
    terrain: TerrainClass,
    c: &Common,
    shard: Option<Shard>,
) -> Result<SweepResult, String> {
    let entry = manifest.get(policy).ok_or_else(|| format!("unknown policy '{policy}': the manifest has {}", names(manifest)))?.clone();
    let cfg = if c.quick { SweepConfig::quick(terrain, c.seed) } else { SweepConfig::paper(terrain, c.seed) };
    let plan = plan_for(&entry, &cfg);
    // The work if nothing falls: distinct clamped commands x trials x steps.
    let total = (plan.pairs.len() * cfg.trials * cfg.steps) as u64;
    let b = bar(c, total, &format!("sweep {policy} on {}", terrain.name()));
    let r = run_sweep(model.clone(), &entry, &manifest.file_path(&entry), &cfg, &plan, shard, &|n| b.inc(n));
    b.finish_and_clear();
    r
}

fn write_sweep(r: &SweepResult, dir: &Path) -> Result<PathBuf, String> {
    let stem = format!("sweep_{}_{}", r.config.terrain.name(), r.policy);
    let mut csv = String::from("vx,wz,vx_given,wz_given,err_lin,err_ang,err_lin_of_mean,err_ang_of_mean,falls\n");
    for c in &r.commands {
        csv += &format!(
            "{},{},{},{},{:.5},{:.5},{:.5},{:.5},{}\n",
            c.vx, c.wz, c.vx_given, c.wz_given, c.err_lin, c.err_ang, c.err_lin_of_mean, c.err_ang_of_mean, c.falls
        );
    }
    write(&dir.join(format!("{stem}.csv")), &csv)?;
    let png = dir.join(format!("{stem}.png"));
    if let Err(e) = plot::sweep_heatmap(r, &png) {
        eprintln!("warning: heatmap skipped: {e}");
    }
    write(&dir.join(format!("{stem}.json")), &sweep_summary(r).to_string())?;
    Ok(png)
}

fn sweep_summary(r: &SweepResult) -> serde_json::Value {
    json!({
        "policy": r.policy, "terrain": r.config.terrain.name(), "grid_n": r.config.grid_n, "trials": r.config.trials,
        "steps": r.config.steps, "warmup": r.config.warmup, "seed": r.config.seed, "shares": r.shares, "regions": r.regions,
        "rollouts": r.rollouts, "policy_steps": r.policy_steps, "fall_rate": r.fall_rate, "wall_s": r.wall_s,
    })
}

fn merge(a: MergeArgs) -> Result<(), String> {
    let texts: Vec<String> =
        a.shards.iter().map(|p| std::fs::read_to_string(p).map_err(|e| format!("shard {}: {e}", p.display()))).collect::<Result<_, _>>()?;
    if texts.first().is_some_and(|t| t.starts_with("{\"kind\":\"report_shard\"")) {
        return merge_report(&a, &texts);
    }
    if texts.first().is_some_and(|t| t.contains("\"kind\":\"track_shard\"")) {
        return merge_track(&a, &texts);
    }
    let mut parts = Vec::new();
    for (p, text) in a.shards.iter().zip(&texts) {
        let r: SweepResult = serde_json::from_str(text).map_err(|e| format!("shard {}: not a sweep shard ({e})", p.display()))?;
        parts.push(r);
    }
    let r = loco_eval::sweep::merge(parts)?;
    let dir = a.out.clone().unwrap_or_else(|| PathBuf::from("docs/results"));
    std::fs::create_dir_all(&dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
    write_sweep(&r, &dir)?;
    let s = sweep_summary(&r);
    if a.json {
        println!("{s}");
    } else {
        println!(
            "merged {} shards: {} on {}, {} commands -> {}",
            a.shards.len(),
            r.policy,
            r.config.terrain.name(),
            r.commands.len(),
            dir.display()
        );
    }
    Ok(())
}

/// Track shards -> the files one `track` run writes (but `wall_s`, the shards' sum).
fn merge_track(a: &MergeArgs, texts: &[String]) -> Result<(), String> {
    let mut parts: Vec<TrackShard> = Vec::new();
    for (p, text) in a.shards.iter().zip(texts) {
        parts.push(serde_json::from_str(text).map_err(|e| format!("shard {}: not a track shard ({e})", p.display()))?);
    }
    let (track, n) = (parts[0].track.clone(), parts.len());
    let r = merge_track_parts(parts)?;
    let dir = a.out.clone().unwrap_or_else(|| PathBuf::from("docs/results"));
    std::fs::create_dir_all(&dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
    write_track(&r, &dir)?;
    track_plots(&[(r.controller.as_str(), &r.speeds)], &dir, &format!("track_{}", r.controller));
    if a.json {
        println!("{}", json!({"track": track, "controller": r.controller, "speeds": r.speeds, "wall_s": r.wall_s}));
    } else {
        println!("merged {n} shards: {} on {}, {} trials -> {}", r.controller, track.display(), r.trials.len(), dir.display());
    }
    Ok(())
}

/// The shards of one track run -> its result, as one run gives it.
fn merge_track_parts(parts: Vec<TrackShard>) -> Result<TrackResult, String> {
    let f = parts.first().ok_or("no track shards to merge")?;
    for p in &parts {
        if (&p.controller, &p.track, &p.speeds, p.trials, p.seed, p.quick, p.shard.count)
            != (&f.controller, &f.track, &f.speeds, f.trials, f.seed, f.quick, f.shard.count)
        {
            return Err(format!(
                "shards of different track runs: {} ({} trials at {:?}, seed {}) and {} ({} trials at {:?}, seed {})",
                f.controller, f.trials, f.speeds, f.seed, p.controller, p.trials, p.speeds, p.seed
            ));
        }
    }
    let count = f.shard.count;
    Shard::check_complete(parts.iter().map(|p| p.shard.index).collect(), count)?;
    let speeds = if f.quick { vec![f.speeds[0]] } else { f.speeds.clone() };
    let pos = |v: f64| speeds.iter().position(|&s| s.to_bits() == v.to_bits()).unwrap_or(usize::MAX);
    let mut trials: Vec<TrialResult> = parts.iter().flat_map(|p| p.results.iter().cloned()).collect();
    trials.sort_by_key(|t| (pos(t.vx), t.trial));
    Ok(TrackResult::new(f.controller.clone(), trials, &speeds, parts.iter().map(|p| p.wall_s).sum()))
}

fn sweep(a: SweepArgs) -> Result<(), String> {
    let terrain = parse_terrain(&a.terrain)?;
    let (manifest, model) = setup(&a.common)?;
    let shard = a.shard.as_deref().map(Shard::parse).transpose()?;
    let r = run_one_sweep(&model, &manifest, &a.policy, terrain, &a.common, shard)?;
    let dir = out_dir(&a.common, "results")?;
    if let Some(sh) = shard {
        // A shard's full result (every command it scored), for `loco-eval merge`.
        let path = dir.join(format!("sweep_{}_{}.shard-{}-of-{}.json", terrain.name(), r.policy, sh.index, sh.count));
        write(&path, &serde_json::to_string(&r).map_err(|e| e.to_string())?)?;
        if a.common.json {
            println!("{}", json!({ "shard": path, "commands": r.commands.len(), "rollouts": r.rollouts, "wall_s": r.wall_s }));
        } else {
            println!("shard {}/{}: {} commands, {} rollouts -> {}", sh.index, sh.count, r.commands.len(), r.rollouts, path.display());
        }
        return Ok(());
    }
    write_sweep(&r, &dir)?;
    let s = sweep_summary(&r);
    if a.common.json {
        println!("{s}");
    } else {
        for region in &r.regions {
            for sh in &region.shares {
                println!(
                    "{} on {}, {} (vx {:?}, wz {:?}, {} commands): tracked under delta {}: {:.1}% (linear {:.1}%, angular {:.1}%; error of the mean velocity: {:.1}%)",
                    r.policy, terrain.name(), region.region, region.vx, region.wz, region.commands, sh.delta,
                    100.0 * sh.tracked, 100.0 * sh.tracked_lin, 100.0 * sh.tracked_ang, 100.0 * sh.tracked_of_mean
                );
            }
        }
        println!(
            "{} rollouts, {} policy steps, fall rate {:.3}, {:.1} s; files in {}",
            r.rollouts,
            r.policy_steps,
            r.fall_rate,
            r.wall_s,
            dir.display()
        );
    }
    Ok(())
}

fn names(m: &Manifest) -> String {
    m.policies.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
}

// ---------------------------------------------------------------- track

pub struct TrackResult {
    pub controller: String,
    pub trials: Vec<TrialResult>,
    pub speeds: Vec<SpeedSummary>,
    pub switching: SwitchingSummary,
    pub wall_s: f64,
}

impl TrackResult {
    fn new(controller: String, trials: Vec<TrialResult>, speeds: &[f64], wall_s: f64) -> Self {
        let summaries =
            speeds.iter().map(|&v| summarize(v, &trials.iter().filter(|r| r.vx == v).map(|r| r.metrics).collect::<Vec<_>>())).collect();
        let switching = switching_summary(&trials, speeds);
        Self { controller, trials, speeds: summaries, switching, wall_s }
    }
}

fn controller_of(manifest: &Manifest, name: &str) -> Result<Controller, String> {
    match name {
        "selector" | SPECIALISTS_SELECTOR => Ok(Controller::Selector(ClassSource::Privileged { lookahead_m: 0.0 })),
        n if manifest.get(n).is_some() => Ok(Controller::Fixed(n.to_string())),
        n => {
            Err(format!("unknown controller '{n}': 'selector', '{SPECIALISTS_SELECTOR}' or a policy of the manifest ({})", names(manifest)))
        }
    }
}

/// The trials of a track run: `trials` per speed, or the part of them a shard owns.
struct TrialPlan<'a> {
    speeds: &'a [f64],
    trials: usize,
    shard: Option<Shard>,
    /// Write each trial's replay page into this directory.
    record_view: Option<&'a Path>,
    /// Where the selector's class comes from.
    source: ClassSource,
    /// Action blending after a switch, steps.
    blend_steps: usize,
    /// The selector's dwell, s.
    dwell_s: f64,
}

fn run_track(
    model: &Arc<RobotModel>,
    track: &Track,
    manifest: &Manifest,
    name: &str,
    plan: &TrialPlan,
    c: &Common,
) -> Result<TrackResult, String> {
    let specialists;
    let manifest = if name == SPECIALISTS_SELECTOR {
        specialists = manifest.specialists_only();
        &specialists
    } else {
        manifest
    };
    let (controller, label) = match controller_of(manifest, name)? {
        Controller::Selector(_) => {
            let label = match plan.source {
                ClassSource::Privileged { .. } => name.to_string(),
                ClassSource::Proprioceptive { .. } => format!("{name}_proprioceptive"),
            };
            (Controller::Selector(plan.source), label)
        }
        fixed => (fixed, name.to_string()),
    };
    if matches!(controller, Controller::Selector(ClassSource::Proprioceptive { .. })) {
        // Fail before the trials when the library has no usable estimator.
        loco_policy::estimate::BlindEstimator::load(manifest, 1).map_err(|e| e.to_string())?;
    }
    let shard = plan.shard;
    let (speeds, trials) = if c.quick { (vec![plan.speeds[0]], 2) } else { (plan.speeds.to_vec(), plan.trials) };
    // Each trial is its own episode (own simulator, own policy sessions, its seed): a
    // shard's trials are the single run's, bit for bit.
    let jobs: Vec<(f64, usize)> = speeds
        .iter()
        .flat_map(|&v| (0..trials).map(move |k| (v, k)))
        .enumerate()
        .filter(|(j, _)| shard.is_none_or(|s| s.owns_block(*j)))
        .map(|(_, job)| job)
        .collect();
    let t0 = std::time::Instant::now();
    let b = bar(c, jobs.len() as u64, &format!("track {label}"));
    let results: Vec<TrialResult> = jobs
        .par_iter()
        .map(|&(v, k)| {
            // Trial variety: a start offset of up to +-10 cm and +-0.1 rad per trial, drawn
            // from (seed, trial). (The seed's factor was 1000 until 2026-12-17, which the
            // "% 1000" cancelled: every seed ran seed 0's offsets. 1,000,003 keeps seed 0's.)
            let u = |i: u64| {
                (((c.seed.wrapping_mul(1_000_003).wrapping_add(k as u64 * 7 + i).wrapping_mul(2654435761)) % 1000) as f32 / 1000.0) - 0.5
            };
            let mut view = plan.record_view.map(|_| loco_eval::view::ViewRecorder::new(model)).transpose()?;
            let ep = run_episode(
                model.clone(),
                track,
                manifest,
                &controller,
                v,
                (0.2 * u(1), 0.2 * u(2)),
                c.seed + k as u64,
                plan.blend_steps,
                plan.dwell_s,
                view.as_mut(),
            )?;
            if let (Some(dir), Some(view)) = (plan.record_view, view) {
                let title = format!("track {} {label} {v} m/s trial {k}", track.name);
                let html = loco_eval::view::render_html(&view.finish(&track.terrain(), title))?;
                write(&dir.join(format!("track_{label}_v{v}_{k}.html")), &html)?;
            }
            b.inc(1);
            Ok(TrialResult {
                vx: v,
                trial: k,
                metrics: trial_metrics(&ep.trial, POLICY_DT as f64),
                switches: ep.switches,
                class_steps: ep.class_steps,
                class_right: ep.class_right,
                unsure_steps: ep.unsure_steps,
                final_policy: ep.final_policy,
            })
        })
        .collect::<Result<_, String>>()?;
    b.finish_and_clear();
    Ok(TrackResult::new(label, results, &speeds, t0.elapsed().as_secs_f64()))
}

fn write_track(r: &TrackResult, dir: &Path) -> Result<(), String> {
    let stem = format!("track_{}", r.controller);
    let mut csv = String::from(
        "vx_cmd,trial,success,tracking_error,distance_m,fail_distance_m,left_course,switches,falls_within_1s_of_a_switch,class_accuracy,final_policy\n",
    );
    for t in &r.trials {
        let m = &t.metrics;
        let fd = m.fail_distance_m.map(|d| format!("{d:.3}")).unwrap_or_default();
        let acc = if t.class_steps > 0 { format!("{:.4}", t.class_right as f64 / t.class_steps as f64) } else { String::new() };
        let falls = t.switches.iter().filter(|s| s.fell_within).count();
        csv += &format!(
            "{},{},{},{:.5},{:.3},{fd},{},{},{falls},{acc},{}\n",
            t.vx,
            t.trial,
            m.success,
            m.tracking_error,
            m.distance_m,
            m.left_course,
            t.switches.len(),
            t.final_policy
        );
    }
    write(&dir.join(format!("{stem}.csv")), &csv)?;
    write(&dir.join(format!("{stem}.json")), &track_summary(r).to_string())?;
    // Every trial with its switches (time, from, to), for a look at how each one failed.
    let trials = serde_json::to_string(&r.trials).map_err(|e| format!("track trials: {e}"))?;
    write(&dir.join(format!("{stem}_trials.json")), &trials)?;
    Ok(())
}

fn track_summary(r: &TrackResult) -> serde_json::Value {
    json!({"controller": r.controller, "speeds": r.speeds, "switching": r.switching, "wall_s": r.wall_s})
}

fn track_plots(curves: &[(&str, &[SpeedSummary])], dir: &Path, stem: &str) {
    let s = plot::success_vs_speed(curves, "multi-terrain track", &dir.join(format!("{stem}_success.png")));
    let e = plot::error_vs_speed(curves, "multi-terrain track", &dir.join(format!("{stem}_tracking_error.png")));
    for err in [s, e].into_iter().filter_map(Result::err) {
        eprintln!("warning: plot skipped: {err}");
    }
}

fn track(a: TrackArgs) -> Result<(), String> {
    let (manifest, model) = setup(&a.common)?;
    let track = load_track(&a.track)?;
    let speeds = if a.speeds.is_empty() { TRACK_SPEEDS.to_vec() } else { a.speeds.clone() };
    let shard = a.shard.as_deref().map(Shard::parse).transpose()?;
    if let Some(dir) = &a.record_view {
        std::fs::create_dir_all(dir).map_err(|e| format!("--record-view {}: {e}", dir.display()))?;
        // Fail before the trials, not after them, when the pages cannot be made.
        loco_eval::view::render_html(&Default::default())?;
    }
    if !(a.lookahead.is_finite() && (0.0..=5.0).contains(&a.lookahead)) {
        return Err(format!("--lookahead must be in [0, 5] m, got {}", a.lookahead));
    }
    let source = match a.estimator.as_str() {
        "privileged" => ClassSource::Privileged { lookahead_m: a.lookahead },
        "proprioceptive" if a.lookahead != 0.0 => {
            return Err("--lookahead is the privileged selector's (the blind estimator cannot see ahead)".into());
        }
        "proprioceptive" => {
            // The filter's own checks, before the trials.
            loco_policy::estimate::ClassFilter::new(a.smoothing_s, a.hysteresis)?.with_min_confidence(a.min_confidence)?;
            let by = loco_policy::estimate::FilterBy::parse(&a.filter_by).map_err(|e| format!("--filter-by: {e}"))?;
            ClassSource::Proprioceptive { smoothing_s: a.smoothing_s, hysteresis: a.hysteresis, min_confidence: a.min_confidence, by }
        }
        other => return Err(format!("unknown --estimator '{other}': privileged or proprioceptive")),
    };
    if a.blend_steps > 50 {
        return Err(format!("--blend-steps must be at most 50 (1 s), got {}", a.blend_steps));
    }
    if !(a.dwell_s.is_finite() && (0.0..=5.0).contains(&a.dwell_s)) {
        return Err(format!("--dwell-s must be in [0, 5] s, got {}", a.dwell_s));
    }
    let plan = TrialPlan {
        speeds: &speeds,
        trials: a.trials,
        shard,
        record_view: a.record_view.as_deref(),
        source,
        blend_steps: a.blend_steps,
        dwell_s: a.dwell_s,
    };
    let r = run_track(&model, &track, &manifest, &a.controller, &plan, &a.common)?;
    let dir = out_dir(&a.common, "results")?;
    if let Some(sh) = shard {
        let path = dir.join(format!("track_{}.shard-{}-of-{}.json", r.controller, sh.index, sh.count));
        let part = TrackShard::of(&r, &a.track, &speeds, a.trials, &a.common, sh);
        write(&path, &serde_json::to_string(&part).map_err(|e| e.to_string())?)?;
        if a.common.json {
            println!("{}", json!({ "shard": path, "trials": part.results.len(), "wall_s": part.wall_s }));
        } else {
            println!("shard {}/{}: {} trials -> {}", sh.index, sh.count, part.results.len(), path.display());
        }
        return Ok(());
    }
    write_track(&r, &dir)?;
    track_plots(&[(r.controller.as_str(), &r.speeds)], &dir, &format!("track_{}", r.controller));
    let s = json!({"track": a.track, "controller": r.controller, "speeds": r.speeds, "switching": r.switching, "wall_s": r.wall_s});
    if a.common.json {
        println!("{s}");
    } else {
        for x in &r.speeds {
            println!(
                "vx {:.1}: success {:.0}%  tracking error {:.3} +- {:.3}  distance {:.1} m  fail distance {}  left the course {}  stuck {}",
                x.vx_cmd,
                100.0 * x.success_rate,
                x.tracking_error_mean,
                x.tracking_error_std,
                x.distance_mean_m,
                x.fail_distance_mean_m.map(|d| format!("{d:.1} m")).unwrap_or("-".into()),
                x.left_course,
                x.stuck
            );
        }
        let sw = &r.switching;
        if sw.total.switches > 0 {
            println!(
                "switches {}: a fall within {} s after {} ({:.1}%){}",
                sw.total.switches,
                loco_eval::track::SWITCH_FALL_WINDOW_S,
                sw.total.falls_within,
                100.0 * sw.total.fall_share().unwrap_or(0.0),
                sw.class_accuracy.map(|a| format!("; class right under the feet in {:.1}% of steps", 100.0 * a)).unwrap_or_default()
                    + &sw
                        .unsure_share
                        .filter(|&u| u > 0.0)
                        .map(|u| format!("; the default policy served while unsure in {:.1}%", 100.0 * u))
                        .unwrap_or_default()
            );
        }
        println!("{:.1} s; files in {}", r.wall_s, dir.display());
    }
    Ok(())
}

// ---------------------------------------------------------------- bag

/// Largest relative difference between two trials' metrics (absolute below 1e-3,
/// where a relative figure means nothing).
fn max_rel_diff(a: &TrialMetrics, b: &TrialMetrics) -> f64 {
    let rel = |x: f64, y: f64| {
        let d = (x - y).abs();
        if x.abs().max(y.abs()) < 1e-3 {
            d
        } else {
            d / x.abs().max(y.abs())
        }
    };
    let mut m = rel(a.tracking_error, b.tracking_error).max(rel(a.distance_m, b.distance_m));
    m = m.max(if a.success == b.success && a.left_course == b.left_course { 0.0 } else { 1.0 });
    m.max(match (a.fail_distance_m, b.fail_distance_m) {
        (None, None) => 0.0,
        (Some(x), Some(y)) => rel(x, y),
        _ => 1.0,
    })
}

fn bag(a: BagArgs) -> Result<(), String> {
    let track = load_track(&a.track)?;
    let run = read_bag(&a.bag)?;
    if let Some((f, n)) = &run.truncated {
        eprintln!("warning: bag file {} ends early (a recorder killed mid-split): read its first {n} messages", f.display());
    }
    let ep = run.episode(&track)?;
    let m = trial_metrics(&ep.trial, POLICY_DT as f64);
    let mut out = json!({
        "bag": a.bag, "files": run.files.len(), "messages": run.messages, "vx_cmd": ep.trial.vx_cmd,
        "first_step": ep.first_step, "steps": ep.trial.samples.len(), "switches": ep.switches, "metrics": m,
        "truncated_file": run.truncated.as_ref().map(|(f, _)| f.display().to_string()),
    });
    if a.replay {
        let (manifest, model) = setup(&a.common)?;
        let last = ep.first_step + ep.trial.samples.len() as u64 - 1;
        let inputs = run.replay_inputs(last)?;
        let r = replay_episode(model, &track, &manifest, &inputs, ep.first_step as usize, ep.trial.vx_cmd, a.sim_seed)?;
        let rm = trial_metrics(&r.trial, POLICY_DT as f64);
        out["in_process"] = json!(rm);
        out["max_rel_diff"] = json!(max_rel_diff(&m, &rm));
    }
    if let Some(d) = &a.common.out {
        std::fs::create_dir_all(d).map_err(|e| format!("--out {}: {e}", d.display()))?;
        write(&d.join("bag_metrics.json"), &out.to_string())?;
    }
    if a.common.json {
        println!("{out}");
    } else {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
    }
    Ok(())
}

// ---------------------------------------------------------------- report

/// A shard of a `report` run: its part of every sweep and every track of the protocol.
#[derive(Serialize, Deserialize)]
struct ReportShard {
    kind: String,
    manifest: PathBuf,
    track: PathBuf,
    trials: usize,
    seed: u64,
    quick: bool,
    shard: Shard,
    /// In the order of the report's plan.
    sweeps: Vec<SweepResult>,
    tracks: Vec<TrackShard>,
    wall_s: f64,
}

fn report_cmd(a: ReportArgs) -> Result<(), String> {
    let t0 = std::time::Instant::now();
    let (manifest, model) = setup(&a.common)?;
    let track = load_track(&a.track)?;
    let shard = a.shard.as_deref().map(Shard::parse).transpose()?;
    let plan = report::plan(&manifest);
    let mut sweeps = Vec::new();
    for (policy, terrain) in &plan.sweeps {
        let r = run_one_sweep(&model, &manifest, policy, *terrain, &a.common, shard)?;
        eprintln!(
            "sweep {policy} on {}: {:.1}% / {:.1}% ({:.0} s)",
            terrain.name(),
            100.0 * r.shares[0].tracked,
            100.0 * r.shares[1].tracked,
            r.wall_s
        );
        sweeps.push(r);
    }
    let mut tracks = Vec::new();
    for name in &plan.track_controllers {
        let (controller, source) = if name == report::BLIND_SELECTOR {
            let p = ClassSource::Proprioceptive {
                smoothing_s: loco_policy::estimate::DEFAULT_SMOOTHING_S,
                hysteresis: loco_policy::estimate::DEFAULT_HYSTERESIS,
                min_confidence: loco_policy::estimate::DEFAULT_MIN_CONFIDENCE,
                by: loco_policy::estimate::DEFAULT_FILTER_BY,
            };
            ("selector", p)
        } else {
            (name.as_str(), ClassSource::Privileged { lookahead_m: 0.0 })
        };
        let plan = TrialPlan {
            speeds: &TRACK_SPEEDS,
            trials: a.trials,
            shard,
            record_view: None,
            source,
            blend_steps: 0,
            dwell_s: loco_policy::selector::DEFAULT_DWELL_S,
        };
        let r = run_track(&model, &track, &manifest, controller, &plan, &a.common)?;
        eprintln!("track {name}: {:.0} s", r.wall_s);
        tracks.push(r);
    }
    let dir = out_dir(&a.common, "docs/results")?;
    if let Some(sh) = shard {
        let part = ReportShard {
            kind: "report_shard".into(),
            manifest: abs(&a.common.manifest),
            track: a.track.clone(),
            trials: a.trials,
            seed: a.common.seed,
            quick: a.common.quick,
            shard: sh,
            sweeps,
            tracks: tracks.iter().map(|r| TrackShard::of(r, &a.track, &TRACK_SPEEDS, a.trials, &a.common, sh)).collect(),
            wall_s: t0.elapsed().as_secs_f64(),
        };
        let path = dir.join(format!("report.shard-{}-of-{}.json", sh.index, sh.count));
        write(&path, &serde_json::to_string(&part).map_err(|e| e.to_string())?)?;
        if a.common.json {
            println!("{}", json!({ "shard": path, "wall_s": part.wall_s }));
        } else {
            println!("report shard {}/{} -> {}", sh.index, sh.count, path.display());
        }
        return Ok(());
    }
    let out = ReportOut { dir: &dir, markdown: &a.markdown, json: a.common.json };
    let info = (a.common.quick, a.common.seed, a.trials);
    write_report(&manifest, &plan, &sweeps, &tracks, info, t0.elapsed().as_secs_f64(), &out)
}

/// Where a report goes.
struct ReportOut<'a> {
    dir: &'a Path,
    markdown: &'a Path,
    json: bool,
}

/// Every file of a report from its results: the sweeps' and tracks' CSV, JSON and plots,
/// summary.json and the markdown. `info` = (quick, seed, trials per speed).
fn write_report(
    manifest: &Manifest,
    plan: &report::ReportPlan,
    sweeps: &[SweepResult],
    tracks: &[TrackResult],
    info: (bool, u64, usize),
    wall: f64,
    out: &ReportOut,
) -> Result<(), String> {
    let (quick, seed, trials) = info;
    let dir = out.dir;
    std::fs::create_dir_all(dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
    for r in sweeps {
        write_sweep(r, dir)?;
    }
    for r in tracks {
        write_track(r, dir)?;
    }
    let curves: Vec<(&str, &[SpeedSummary])> = tracks.iter().map(|t| (t.controller.as_str(), t.speeds.as_slice())).collect();
    track_plots(&curves, dir, "track");
    // As a user types it (the binary's name, not the path it was started from).
    let cmdline = std::iter::once("loco-eval".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" ");
    let tracks_view: Vec<report::TrackView> = tracks
        .iter()
        .map(|t| report::TrackView { controller: &t.controller, speeds: &t.speeds, switching: &t.switching, wall_s: t.wall_s })
        .collect();
    let md = report::markdown(
        manifest,
        plan,
        sweeps,
        &tracks_view,
        &report::RunInfo {
            command: &cmdline,
            quick,
            seed,
            trials: if quick { 2 } else { trials },
            threads: rayon::current_num_threads(),
            wall_s: wall,
            out_dir: dir,
            markdown: out.markdown,
        },
    );
    let md_path = abs(out.markdown);
    write(&md_path, &md)?;
    let summary = json!({
        "sweeps": sweeps.iter().map(sweep_summary).collect::<Vec<_>>(),
        "tracks": tracks.iter().map(track_summary).collect::<Vec<_>>(),
        "wall_s": wall, "quick": quick, "seed": seed,
    });
    write(&dir.join("summary.json"), &summary.to_string())?;
    if out.json {
        println!("{summary}");
    } else {
        println!("wrote {} and {} in {:.1} min", md_path.display(), dir.display(), wall / 60.0);
    }
    Ok(())
}

/// Report shards -> the files one `report` run writes (the wall time: the shards' sum).
fn merge_report(a: &MergeArgs, texts: &[String]) -> Result<(), String> {
    let mut parts: Vec<ReportShard> = Vec::new();
    for (p, text) in a.shards.iter().zip(texts) {
        parts.push(serde_json::from_str(text).map_err(|e| format!("shard {}: not a report shard ({e})", p.display()))?);
    }
    let f = &parts[0];
    for p in &parts {
        if (&p.manifest, &p.track, p.trials, p.seed, p.quick, p.shard.count, p.sweeps.len(), p.tracks.len())
            != (&f.manifest, &f.track, f.trials, f.seed, f.quick, f.shard.count, f.sweeps.len(), f.tracks.len())
        {
            return Err(format!(
                "shards of different report runs: {} (seed {}, {} trials) and {} (seed {}, {} trials)",
                f.manifest.display(),
                f.seed,
                f.trials,
                p.manifest.display(),
                p.seed,
                p.trials
            ));
        }
    }
    Shard::check_complete(parts.iter().map(|p| p.shard.index).collect(), f.shard.count)?;
    let manifest = Manifest::load(&f.manifest).map_err(|e| e.to_string())?;
    let plan = report::plan(&manifest);
    if plan.sweeps.len() != f.sweeps.len() || plan.track_controllers.len() != f.tracks.len() {
        return Err(format!("{}: the library changed since the shards ran (its report plan differs)", f.manifest.display()));
    }
    let (n_sweeps, n_tracks) = (f.sweeps.len(), f.tracks.len());
    let (quick, seed, trials) = (f.quick, f.seed, f.trials);
    let wall: f64 = parts.iter().map(|p| p.wall_s).sum();
    let mut sweep_parts: Vec<Vec<SweepResult>> = vec![Vec::new(); n_sweeps];
    let mut track_parts: Vec<Vec<TrackShard>> = (0..n_tracks).map(|_| Vec::new()).collect();
    for p in parts {
        for (i, s) in p.sweeps.into_iter().enumerate() {
            sweep_parts[i].push(s);
        }
        for (i, t) in p.tracks.into_iter().enumerate() {
            track_parts[i].push(t);
        }
    }
    let sweeps = sweep_parts.into_iter().map(loco_eval::sweep::merge).collect::<Result<Vec<_>, _>>()?;
    let tracks = track_parts.into_iter().map(merge_track_parts).collect::<Result<Vec<_>, _>>()?;
    let dir = a.out.clone().unwrap_or_else(|| PathBuf::from("docs/results"));
    write_report(
        &manifest,
        &plan,
        &sweeps,
        &tracks,
        (quick, seed, trials),
        wall,
        &ReportOut { dir: &dir, markdown: &a.markdown, json: a.json },
    )
}
