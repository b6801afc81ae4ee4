//! `export`: checkpoint -> `policies/<name>.onnx` + its `manifest.toml` entry (+ the
//! run's log, plots and checkpoint under `policies/<name>/`).
//!
//! Nothing is overwritten until everything checked out: the ONNX file is written
//! to a temporary name, run through ONNX Runtime on the checkpoint's recorded
//! observations and compared with the training network (max |diff| <= 1e-5); a
//! manifest entry of the same name with another contract is an error.

use std::path::{Path, PathBuf};

use loco_policy::runtime::{INPUT_NAME, OUTPUT_NAME};
use loco_policy::{Contract, Manifest, OnnxPolicy, OBS_DIM};
use loco_sim::spec::NUM_JOINTS;
use loco_sim::TerrainClass;
use serde::Serialize;

use crate::checkpoint::Checkpoint;
use crate::curriculum::Bounds;
use crate::difficulty::DifficultyConfig;
use crate::onnx::export_actor;

/// The commands a run trained on: the velocity grid's unlocked range, and with the
/// difficulty curriculum's `grid_at_top_level` also the box its envs below the top level
/// walk (`climb_command`). A stones run whose grid never left (0, 0) still walked +-1 m/s
/// on easier stones; exporting the grid alone made the controller clamp every command to
/// zero.
pub fn trained_command_range(grid: &Bounds, d: &DifficultyConfig) -> Bounds {
    if !(d.levels > 0 && d.grid_at_top_level) {
        return *grid;
    }
    let [cvx, cwz] = d.climb_command;
    Bounds { vx: [grid.vx[0].min(-cvx), grid.vx[1].max(cvx)], wz: [grid.wz[0].min(-cwz), grid.wz[1].max(cwz)] }
}

/// Largest allowed |ONNX - training network| over the recorded observations.
pub const EXPORT_TOLERANCE: f32 = 1e-5;

#[derive(Debug, Serialize)]
pub struct ExportReport {
    pub name: String,
    pub onnx: PathBuf,
    pub manifest: PathBuf,
    pub checked_observations: usize,
    pub max_abs_diff: f32,
    pub vx_range: [f32; 2],
    pub wz_range: [f32; 2],
    pub iteration: u64,
}

/// Largest |ONNX action - training network action| over the checkpoint's recorded
/// observations, running the file through ONNX Runtime.
pub fn max_abs_diff(onnx: &Path, ck: &Checkpoint) -> Result<f32, String> {
    let rows = ck.obs_sample.len() / OBS_DIM;
    let mut rt = OnnxPolicy::load(onnx, 1).map_err(|e| e.to_string())?;
    let got = rt.run(&ck.obs_sample).map_err(|e| e.to_string())?;
    let mut normed = ck.obs_sample.clone();
    ck.header.normalizer.apply(&mut normed);
    let want = ck.ppo.ac.actor.predict(&normed, rows);
    Ok(got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max))
}

pub fn export(checkpoint: &Path, policies_dir: &Path, name: &str, terrain: Option<&str>) -> Result<ExportReport, String> {
    let ck = Checkpoint::load(checkpoint).map_err(|e| e.to_string())?;
    let h = &ck.header;
    let ac = &ck.ppo.ac;
    if h.config.ppo.privileged_actor {
        return Err(format!(
            "{} is a privileged teacher (`[ppo] privileged_actor`: its actor reads the ground around the feet, which the robot does not sense); it is not a policy to ship. Distil it into a blind student (name it in a recipe's [distill.teachers]) and export that",
            checkpoint.display()
        ));
    }
    if ac.actor.dims[0] != OBS_DIM || ac.act_dim() != NUM_JOINTS {
        return Err(format!(
            "checkpoint network is [{} -> {}], this build's contract is [{OBS_DIM} -> {NUM_JOINTS}]",
            ac.actor.dims[0],
            ac.act_dim()
        ));
    }
    let contract = Contract::current(&h.config.task.env.actuator);
    let manifest_path = policies_dir.join("manifest.toml");
    let mut manifest = Manifest::load_or_empty(&manifest_path).map_err(|e| e.to_string())?;
    let terrain = terrain.map(str::to_string).unwrap_or_else(|| match h.config.task.terrain {
        Some(c) => c.name().to_string(),
        None => loco_policy::manifest::GENERALIST_TERRAIN.to_string(),
    });
    // One specialist per class: the selector runs the first entry that claims a class, so a
    // second one would sit in the library unused (and the class meant for it would run
    // whichever policy claimed it first).
    if let Some(other) = manifest.policies.iter().find(|p| p.name != name && p.terrain == terrain && p.terrain_class().is_some()) {
        return Err(format!(
            "{} already has '{}' as its {terrain} specialist; exporting '{name}' for terrain '{terrain}' (the checkpoint's \
             training terrain unless --terrain says otherwise) would leave one of them unused by the selector; nothing was \
             written. Pass --terrain CLASS for the class '{name}' is to serve, or export it as --name {}.",
            manifest_path.display(),
            other.name,
            other.name
        ));
    }
    if let Some(old) = manifest.get(name) {
        let diff = contract.differences(old);
        if !diff.is_empty() {
            return Err(format!(
                "{} already has a policy '{name}' with another contract; nothing was written. Differences:\n  {}\n\
                 Export under another --name, or remove that entry first.",
                manifest_path.display(),
                diff.join("\n  ")
            ));
        }
    }
    let rows = ck.obs_sample.len() / OBS_DIM;
    if rows == 0 {
        return Err(format!("{}: the checkpoint holds no recorded observations to check the export on", checkpoint.display()));
    }
    let (offset, divisor) = h.normalizer.affine();
    let bounds = trained_command_range(&h.curriculum.bounds(), &h.config.task.difficulty);
    let meta = vec![
        ("policy_name".to_string(), name.to_string()),
        ("terrain".to_string(), terrain.clone()),
        ("obs_layout".to_string(), contract.obs_layout.clone()),
        ("joint_order".to_string(), contract.joint_order.join(",")),
        ("iteration".to_string(), h.iteration.to_string()),
    ];
    let bytes = export_actor(&ac.actor, &offset, &divisor, INPUT_NAME, OUTPUT_NAME, &meta);
    std::fs::create_dir_all(policies_dir).map_err(|e| format!("{}: {e}", policies_dir.display()))?;
    let onnx_path = policies_dir.join(format!("{name}.onnx"));
    let tmp = policies_dir.join(format!(".{name}.onnx.tmp"));
    std::fs::write(&tmp, &bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    let check = max_abs_diff(&tmp, &ck);
    let max_abs_diff = match check {
        Ok(d) if d <= EXPORT_TOLERANCE => d,
        Ok(d) => {
            std::fs::remove_file(&tmp).ok();
            return Err(format!("exported ONNX differs from the training network by {d} (> {EXPORT_TOLERANCE}); nothing was written"));
        }
        Err(e) => {
            std::fs::remove_file(&tmp).ok();
            return Err(format!("exported ONNX could not be checked ({e}); nothing was written"));
        }
    };
    std::fs::rename(&tmp, &onnx_path).map_err(|e| e.to_string())?;
    let mut entry = contract.entry(name, &terrain, &format!("{name}.onnx"));
    entry.vx_range = bounds.vx;
    entry.wz_range = bounds.wz;
    entry.training_command = h.config.command_line.clone();
    entry.git_revision = h.config.git_revision.clone();
    entry.iterations = h.iteration;
    // A fine-tuned policy counts its base run's compute too: what it cost to get here.
    let (base_samples, base_wall) = h.config.init_from.as_ref().map_or((0, 0.0), |b| (b.samples, b.wall_clock_s));
    entry.samples = h.samples + base_samples;
    entry.wall_clock_s = ((h.wall_clock_s + base_wall) * 10.0).round() / 10.0;
    manifest.upsert(entry);
    if terrain == loco_policy::manifest::GENERALIST_TERRAIN {
        manifest.default_policy = Some(name.to_string());
    }
    manifest.save(&manifest_path).map_err(|e| e.to_string())?;
    // A specialist the table passes over is never selected: say so, and how to change it.
    if let Some(c) = TerrainClass::from_name(&terrain) {
        if let Some(p) = manifest.policy_for(c).filter(|p| p.name != name) {
            eprintln!(
                "note: {}'s [selection] runs '{}' on {terrain}, not '{name}': the selector runs '{name}' there once that \
                 line is deleted (or with the selector's `selection: specialists`)",
                manifest_path.display(),
                p.name
            );
        }
    }
    // Ship the run's evidence beside the policy: log, plots, latest checkpoint.
    let report_dir = policies_dir.join(name);
    std::fs::create_dir_all(&report_dir).map_err(|e| e.to_string())?;
    let run_dir = checkpoint.parent().unwrap_or(Path::new("."));
    for f in ["train_log.csv", "return.png", "curriculum.png"] {
        let src = run_dir.join(f);
        if src.exists() && src.canonicalize().ok() != report_dir.join(f).canonicalize().ok() {
            if f == "train_log.csv" {
                // A run still training has logged past its checkpoint: ship the rows of
                // the exported iterations only.
                let text = std::fs::read_to_string(&src).map_err(|e| format!("{}: {e}", src.display()))?;
                let kept: Vec<&str> = text
                    .lines()
                    .enumerate()
                    .filter(|(i, line)| {
                        *i == 0 || line.split(',').next().and_then(|v| v.parse::<u64>().ok()).is_some_and(|it| it <= h.iteration)
                    })
                    .map(|(_, line)| line)
                    .collect();
                std::fs::write(report_dir.join(f), kept.join("\n") + "\n").map_err(|e| e.to_string())?;
            } else {
                std::fs::copy(&src, report_dir.join(f)).map_err(|e| format!("{}: {e}", src.display()))?;
            }
        }
    }
    if checkpoint.canonicalize().ok() != report_dir.join("checkpoint.bin").canonicalize().ok() {
        std::fs::copy(checkpoint, report_dir.join("checkpoint.bin")).map_err(|e| e.to_string())?;
    }
    Ok(ExportReport {
        name: name.to_string(),
        onnx: onnx_path,
        manifest: manifest_path,
        checked_observations: rows,
        max_abs_diff,
        vx_range: bounds.vx,
        wz_range: bounds.wz,
        iteration: h.iteration,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_difficulty_run_trained_the_climb_box_too() {
        let grid = Bounds { vx: [0.0, 0.0], wz: [0.0, 0.0] };
        let off = DifficultyConfig::default();
        assert_eq!(trained_command_range(&grid, &off), grid, "no difficulty curriculum: the grid");
        let on = DifficultyConfig { levels: 10, ..Default::default() };
        assert_eq!(trained_command_range(&grid, &on), Bounds { vx: [-1.0, 1.0], wz: [-1.0, 1.0] });
        let wide = Bounds { vx: [-2.5, 2.75], wz: [-0.5, 3.0] };
        assert_eq!(trained_command_range(&wide, &on), Bounds { vx: [-2.5, 2.75], wz: [-1.0, 3.0] });
    }
}
