//! `loco-eval`: the paper's evaluations. So far: `track` (in-process, the
//! multi-terrain course). `sweep`, `bag` and `report` are the next steps (issue 5).

use std::path::PathBuf;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use loco_eval::metrics::{summarize, trial_metrics, TrialMetrics};
use loco_eval::track::{run_episode, Controller};
use loco_policy::{Contract, Manifest};
use loco_sim::{ActuatorConfig, RobotModel, Track};
use rayon::prelude::*;

#[derive(Parser)]
#[command(name = "loco-eval", about = "The paper's evaluations: multi-terrain track (in-process)")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Constant-speed trials on a track: success rate, tracking error, distances.
    Track(TrackArgs),
}

#[derive(clap::Args)]
struct TrackArgs {
    #[arg(long, default_value = "assets/tracks/multi_terrain.toml")]
    track: PathBuf,
    /// `selector` (specialists by privileged class) or a policy name.
    #[arg(long, default_value = "selector")]
    controller: String,
    #[arg(long, default_value = "policies/manifest.toml")]
    manifest: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "0.5,1.0,1.5,2.0,2.5")]
    speeds: Vec<f64>,
    #[arg(long, default_value_t = 25)]
    trials: usize,
    /// 1 speed x 2 trials (tests).
    #[arg(long)]
    quick: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    json: bool,
}

fn main() {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Track(a) => track(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn track(a: TrackArgs) -> Result<(), String> {
    let root = loco_sim::repo_root();
    let abs = |p: &PathBuf| if p.is_absolute() { p.clone() } else { root.join(p) };
    let track = Track::from_file(abs(&a.track)).map_err(|e| e.to_string())?;
    let manifest = Manifest::load(&abs(&a.manifest)).map_err(|e| e.to_string())?;
    let contract = Contract::current(&ActuatorConfig::default());
    for e in &manifest.policies {
        contract.check(e).map_err(|e| e.to_string())?;
    }
    let controller = match a.controller.as_str() {
        "selector" => Controller::Selector,
        name if manifest.get(name).is_some() => Controller::Fixed(name.to_string()),
        name => return Err(format!("unknown controller '{name}': 'selector' or a policy of the manifest")),
    };
    let model = Arc::new(RobotModel::anymal_d().map_err(|e| e.to_string())?);
    let (speeds, trials) = if a.quick { (vec![a.speeds[0]], 2) } else { (a.speeds.clone(), a.trials) };
    let jobs: Vec<(f64, usize)> = speeds.iter().flat_map(|&v| (0..trials).map(move |k| (v, k))).collect();
    let results: Vec<(f64, TrialMetrics)> = jobs
        .par_iter()
        .map(|&(v, k)| {
            // Trial variety: a small start offset per trial (the sim is deterministic).
            let u = |i: u64| (((a.seed * 1000 + k as u64 * 7 + i) * 2654435761 % 1000) as f32 / 1000.0) - 0.5;
            let ep = run_episode(model.clone(), &track, &manifest, &controller, v, (0.2 * u(1), 0.2 * u(2)), a.seed + k as u64)?;
            Ok((v, trial_metrics(&ep.trial, loco_sim::spec::POLICY_DT as f64)))
        })
        .collect::<Result<_, String>>()?;
    let summaries: Vec<_> = speeds
        .iter()
        .map(|&v| summarize(v, &results.iter().filter(|(s, _)| *s == v).map(|(_, m)| *m).collect::<Vec<_>>()))
        .collect();
    let out = serde_json::json!({"track": a.track, "controller": a.controller, "speeds": summaries});
    if a.json {
        println!("{out}");
    } else {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
    }
    Ok(())
}
