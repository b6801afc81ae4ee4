//! `loco-eval report`: which evaluations the shipped policies get, and the
//! markdown of docs/results.md (tables shaped like the paper's, the paper's
//! numbers beside ours).

use std::path::Path;

use loco_policy::Manifest;
use loco_sim::TerrainClass;

use crate::metrics::SpeedSummary;
use crate::sweep::SweepResult;

/// The paper's sweep Table (share of commands tracked, %, at delta 0.25 and 0.50):
/// (terrain, generalist, specialist).
pub const PAPER_SWEEP: [(TerrainClass, [f64; 2], [f64; 2]); 5] = [
    (TerrainClass::Flat, [80.4, 93.1], [90.1, 94.7]),
    (TerrainClass::FlatOil, [31.9, 47.1], [65.9, 77.9]),
    (TerrainClass::Waves, [47.5, 66.8], [58.3, 76.2]),
    (TerrainClass::Boxes, [54.0, 76.6], [69.0, 84.7]),
    (TerrainClass::SteppingStones, [66.7, 84.3], [76.4, 90.6]),
];

/// One row of the paper's multi-terrain Table: success %, tracking error
/// (mean, std), total distance (mean, std), fail distance (mean, std).
#[derive(Clone, Copy, Debug)]
pub struct PaperTrackRow {
    pub success: f64,
    pub error: (f64, f64),
    pub distance: (f64, f64),
    pub fail_distance: (f64, f64),
}

const fn row(success: f64, e: f64, es: f64, d: f64, ds: f64, f: f64, fs: f64) -> PaperTrackRow {
    PaperTrackRow { success, error: (e, es), distance: (d, ds), fail_distance: (f, fs) }
}

/// (speed, generalist, specialized) of the paper's multi-terrain Table.
pub const PAPER_TRACK: [(f64, PaperTrackRow, PaperTrackRow); 5] = [
    (0.5, row(76.0, 0.165, 0.194, 53.14, 12.71, 31.43, 7.28), row(96.0, 0.053, 0.091, 58.58, 6.95, 24.53, 0.0)),
    (1.0, row(92.0, 0.123, 0.259, 58.55, 4.91, 41.92, 0.15), row(88.0, 0.167, 0.307, 54.94, 13.71, 17.83, 0.0)),
    (1.5, row(96.0, 0.126, 0.281, 58.53, 7.19, 23.31, 0.0), row(84.0, 0.301, 0.523, 54.62, 12.32, 26.80, 1.09)),
    (2.0, row(40.0, 1.256, 0.912, 55.42, 7.10, 54.91, 3.27), row(76.0, 0.561, 0.809, 54.55, 11.44, 41.44, 8.94)),
    (2.5, row(4.0, 2.411, 0.436, 42.89, 13.44, 45.48, 11.04), row(44.0, 1.469, 1.163, 39.43, 22.69, 46.69, 17.56)),
];

/// What the report runs for a manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportPlan {
    /// (policy, terrain): each specialist on its own class; the generalist (when
    /// shipped) on every class that has a specialist to compare with.
    pub sweeps: Vec<(String, TerrainClass)>,
    /// `selector` when any specialist is shipped (and [`SPECIALISTS_SELECTOR`] beside it when
    /// the manifest's `[selection]` runs another policy than the specialist on some class), the
    /// blind selector when an estimator is shipped, the generalist when shipped; with no
    /// generalist, the manifest's default policy alone as the single-policy baseline.
    pub track_controllers: Vec<String>,
    pub generalist: Option<String>,
}

pub fn plan(manifest: &Manifest) -> ReportPlan {
    let generalist = manifest.policies.iter().find(|p| p.terrain == "all").map(|p| p.name.clone());
    let specialists: Vec<(String, TerrainClass)> =
        manifest.policies.iter().filter_map(|p| TerrainClass::from_name(&p.terrain).map(|c| (p.name.clone(), c))).collect();
    let mut sweeps = Vec::new();
    for c in TerrainClass::ALL {
        for (name, _) in specialists.iter().filter(|(_, sc)| *sc == c) {
            sweeps.push((name.clone(), c));
        }
        if let Some(g) = &generalist {
            if specialists.iter().any(|(_, sc)| *sc == c) {
                sweeps.push((g.clone(), c));
            }
        }
    }
    let mut track_controllers = Vec::new();
    if !specialists.is_empty() {
        track_controllers.push("selector".to_string());
        let table_differs =
            TerrainClass::ALL.iter().any(|&c| manifest.policy_for(c).map(|p| &p.name) != manifest.specialist_for(c).map(|p| &p.name));
        if table_differs {
            track_controllers.push(SPECIALISTS_SELECTOR.to_string());
        }
        if manifest.estimator.is_some() {
            track_controllers.push(BLIND_SELECTOR.to_string());
        }
    }
    match &generalist {
        Some(g) => track_controllers.push(g.clone()),
        None => {
            if let Some(d) = manifest.default_policy.clone().or_else(|| manifest.policies.first().map(|p| p.name.clone())) {
                track_controllers.push(d);
            }
        }
    }
    ReportPlan { sweeps, track_controllers, generalist }
}

/// The track controller of the blind selection: the selector on the library's estimator.
pub const BLIND_SELECTOR: &str = "selector_proprioceptive";
/// The track controller of the paper's selection: every class its specialist, the
/// manifest's `[selection]` table ignored ([`Manifest::specialists_only`]).
pub const SPECIALISTS_SELECTOR: &str = "selector_specialists";

pub struct TrackView<'a> {
    pub controller: &'a str,
    pub speeds: &'a [SpeedSummary],
    pub switching: &'a crate::track::SwitchingSummary,
    pub wall_s: f64,
}

pub struct RunInfo<'a> {
    pub command: &'a str,
    pub quick: bool,
    pub seed: u64,
    pub trials: usize,
    pub threads: usize,
    pub wall_s: f64,
    pub out_dir: &'a Path,
    pub markdown: &'a Path,
}

fn pct(x: f64) -> String {
    format!("{:.1}%", 100.0 * x)
}

/// Path of `file` relative to the markdown's directory (for links).
fn rel_link(markdown: &Path, out_dir: &Path, file: &str) -> String {
    let md_dir = markdown.parent().unwrap_or(Path::new(""));
    match out_dir.strip_prefix(md_dir) {
        Ok(r) => r.join(file).display().to_string(),
        Err(_) => out_dir.join(file).display().to_string(),
    }
}

pub fn markdown(manifest: &Manifest, plan: &ReportPlan, sweeps: &[SweepResult], tracks: &[TrackView], info: &RunInfo) -> String {
    let mut s = String::new();
    s += "# Results: the paper's two evaluations on the shipped policies\n\n";
    s += "Written by `loco-eval report` (do not edit by hand; rerun it). Command:\n\n";
    s += &format!("```\n{}\n```\n\n", info.command);
    s += &format!(
        "{} on {} threads, seed {}, {:.1} min wall-clock. Protocol and choices: `docs/evaluation.md`; the CSV, JSON and PNG files are in `{}`.\n\n",
        if info.quick { "**Quick protocol (reduced grid and trials: not comparable with the paper)**" } else { "Full protocol" },
        info.threads,
        info.seed,
        info.wall_s / 60.0,
        info.out_dir.display()
    );
    s += "## Policies\n\n| policy | serves | iterations | samples | vx range | wz range |\n|---|---|---|---|---|---|\n";
    for p in &manifest.policies {
        s += &format!(
            "| {} | {} | {} | {:.2} M | [{}, {}] | [{}, {}] |\n",
            p.name,
            p.terrain,
            p.iterations,
            p.samples as f64 / 1e6,
            p.vx_range[0],
            p.vx_range[1],
            p.wz_range[0],
            p.wz_range[1]
        );
    }
    if !manifest.selection.is_empty() {
        s += &format!(
            "\nSelection (the manifest's `[selection]`: the policy `selector` runs on each class): {}. `{SPECIALISTS_SELECTOR}` runs every class's specialist instead (the paper's selection).\n",
            manifest.selection_summary()
        );
    }
    if plan.generalist.is_none() {
        s += "\nNo generalist is shipped yet, so the specialist-vs-generalist rows of the paper's tables have only the specialist side, and the track compares the selector with the default policy alone.\n";
    }

    s += "\n## 1. Velocity sweep per terrain (paper: Tracking Performance of Locomotion Policies)\n\n";
    let (g, t, w, sv) =
        sweeps.first().map(|r| (r.config.grid_n, r.config.trials, r.config.warmup, r.config.steps)).unwrap_or((41, 5, 50, 900));
    s += &format!(
        "vx, wz in [-5, 5] on a {g} x {g} grid, {t} trials x {sv} steps per command, first {w} discarded. A command counts as tracked on an axis when its mean per-step |error| is under delta; a cell is the mean of the linear and the angular share (the paper's Table note). The paper does not say whether its error is per step or of the mean velocity; the second (what our curriculum thresholds) ignores the within-stride swing of the base velocity and is given beside. The policy is given the command clamped to its trained range, as the controller node does; the error is against the command asked.\n\n"
    );
    s += "| terrain | model | delta 0.25 | delta 0.50 | linear / angular at 0.25 | error of the mean velocity: 0.25 / 0.50 | paper 0.25 | paper 0.50 | falls | heatmap |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for r in sweeps {
        let is_gen = plan.generalist.as_deref() == Some(r.policy.as_str());
        let paper = PAPER_SWEEP.iter().find(|p| p.0 == r.config.terrain).map(|p| if is_gen { p.1 } else { p.2 });
        let (p25, p50) = paper.map(|p| (format!("{:.1}%", p[0]), format!("{:.1}%", p[1]))).unwrap_or(("-".into(), "-".into()));
        let stem = format!("sweep_{}_{}", r.config.terrain.name(), r.policy);
        s += &format!(
            "| {} | {} ({}) | {} | {} | {} / {} | {} / {} | {} | {} | {:.1}% of rollouts | [png]({}) |\n",
            r.config.terrain.name(),
            if is_gen { "generalist" } else { "specialist" },
            r.policy,
            pct(r.shares[0].tracked),
            pct(r.shares[1].tracked),
            pct(r.shares[0].tracked_lin),
            pct(r.shares[0].tracked_ang),
            pct(r.shares[0].tracked_of_mean),
            pct(r.shares[1].tracked_of_mean),
            p25,
            p50,
            100.0 * r.fall_rate,
            rel_link(info.markdown, info.out_dir, &format!("{stem}.png"))
        );
    }
    s += "\nThe share of the [-5, 5]^2 grid a policy can track is bounded by its trained range: a policy trained on |vx| <= 2.75 cannot track vx = 5 (error >= 2.25 m/s), so the sweep measures the curriculum's reach as much as the tracking inside it.\n";
    s += "\n### The same sweeps inside the curriculum space and the trained range\n\n";
    let outside = sweeps.first().and_then(|r| Some((r.regions.first()?.commands, r.regions.get(1)?.commands)));
    if let Some((all, inner)) = outside {
        s += &format!(
            "The paper's 66-90% cannot be compared with the full [-5, 5]^2 grid: {:.1}% of its commands ({} of {}: |vx| or |wz| > 3) lie outside the [-3, 3]^2 space of the training curriculum (Algorithm 1), where no policy was ever asked to walk. Below, the same commands scored inside [-3, 3]^2 and inside each policy's own trained range (its manifest `vx_range` x `wz_range`), linear and angular shares apart (mean per-step error).\n\n",
            100.0 * (all - inner) as f64 / all.max(1) as f64,
            all - inner,
            all
        );
    }
    s += "| terrain | policy | region | commands | delta 0.25: both / linear / angular | delta 0.50: both / linear / angular |\n|---|---|---|---|---|---|\n";
    for r in sweeps {
        for region in r.regions.iter().skip(1) {
            let (a, b) = (&region.shares[0], &region.shares[1]);
            s += &format!(
                "| {} | {} | {} vx [{}, {}], wz [{}, {}] | {} | {} / {} / {} | {} / {} / {} |\n",
                r.config.terrain.name(),
                r.policy,
                region.region,
                region.vx[0],
                region.vx[1],
                region.wz[0],
                region.wz[1],
                region.commands,
                pct(a.tracked),
                pct(a.tracked_lin),
                pct(a.tracked_ang),
                pct(b.tracked),
                pct(b.tracked_lin),
                pct(b.tracked_ang),
            );
        }
    }

    s += "\n## 2. Multi-terrain track (paper: Performance Comparison ... on Continuous Multi-Terrain)\n\n";
    s += &format!(
        "The 65 m, 13-segment course of `assets/tracks/multi_terrain.toml`; constant vx per trial, {} trials per speed (start offset up to +-10 cm, +-0.1 rad), heading P controller on the centre line, the selector on the privileged class. Success: the finish reached without a fall and without leaving the course (the base centre past its side edge). Tracking error: mean |vx_cmd - vx| over the time the commanded speed needs for the course, every step after a fall counting the full command (the paper's rule). Fail distance: mean distance of the trials that fell or left the course; left: how many left it; stuck: how many neither fell nor left but had not reached the finish after twice the nominal time plus 10 s.\n\n",
        info.trials
    );
    s += "| vx (m/s) | controller | success | tracking error (m/s) | total distance (m) | fail distance (m) | left | stuck | paper success | paper error | paper distance | paper fail distance |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let speeds: Vec<f64> = tracks.first().map(|t| t.speeds.iter().map(|x| x.vx_cmd).collect()).unwrap_or_default();
    for v in speeds {
        for t in tracks {
            let Some(x) = t.speeds.iter().find(|x| x.vx_cmd == v) else {
                continue;
            };
            let is_gen = plan.generalist.as_deref() == Some(t.controller);
            let paper = PAPER_TRACK.iter().find(|p| (p.0 - v).abs() < 1e-9).map(|p| if is_gen { p.1 } else { p.2 });
            // The paper's rows are "Specialized" (the selector, ours with its table or with
            // every specialist) and "Generalist"; a lone default policy has no paper row.
            let paper = if t.controller == "selector" || t.controller == SPECIALISTS_SELECTOR || is_gen { paper } else { None };
            let pcols = match paper {
                Some(p) => format!(
                    "{}% | {:.3} +- {:.3} | {:.2} +- {:.2} | {:.2} +- {:.2}",
                    p.success, p.error.0, p.error.1, p.distance.0, p.distance.1, p.fail_distance.0, p.fail_distance.1
                ),
                None => "- | - | - | -".into(),
            };
            s += &format!(
                "| {v:.1} | {} | {} | {:.3} +- {:.3} | {:.2} +- {:.2} | {} | {} | {} | {pcols} |\n",
                t.controller,
                pct(x.success_rate),
                x.tracking_error_mean,
                x.tracking_error_std,
                x.distance_mean_m,
                x.distance_std_m,
                x.fail_distance_mean_m.map(|d| format!("{d:.2} +- {:.2}", x.fail_distance_std_m.unwrap_or(0.0))).unwrap_or("-".into()),
                x.left_course,
                x.stuck,
            );
        }
    }
    let total: Vec<String> = tracks
        .iter()
        .map(|t| {
            let n: usize = t.speeds.iter().map(|x| x.trials).sum();
            let ok: f64 = t.speeds.iter().map(|x| x.success_rate * x.trials as f64).sum();
            format!("{} {:.1}%", t.controller, 100.0 * ok / n.max(1) as f64)
        })
        .collect();
    s += &format!("\nSuccess over all trials: {} (paper: specialized 77.6%, generalist 61.6%).\n\n", total.join(", "));
    let selectors: Vec<&TrackView> = tracks.iter().filter(|t| t.switching.class_accuracy.is_some()).collect();
    if !selectors.is_empty() {
        s += &format!(
            "Switching (issue 17): `selector` chooses on the privileged class, `{BLIND_SELECTOR}` on the blind estimator (`policies/manifest.toml` `[estimator]`, smoothed with hysteresis; while its class's smoothed probability is under {} the default policy serves). Class right: share of steps whose class (before the dwell) was the class under the feet. Unsure: share of steps the default policy served because the estimate was unsure. A fall after a switch: the trial fell within {} s of the first step of the new policy.\n\n",
            loco_policy::estimate::DEFAULT_MIN_CONFIDENCE,
            crate::track::SWITCH_FALL_WINDOW_S
        );
        s += "| controller | class right | unsure | switches | falls within 1 s | share | by speed (switches / falls) | most frequent pairs (switches / falls) |\n|---|---|---|---|---|---|---|---|\n";
        for t in selectors {
            let w = t.switching;
            let by_speed: Vec<String> = w.by_speed.iter().map(|(v, c)| format!("{v:.1}: {}/{}", c.switches, c.falls_within)).collect();
            let pairs: Vec<String> =
                w.by_pair.iter().take(4).map(|(f, to, c)| format!("{f}->{to} {}/{}", c.switches, c.falls_within)).collect();
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                t.controller,
                w.class_accuracy.map(pct).unwrap_or("-".into()),
                w.unsure_share.map(pct).unwrap_or("-".into()),
                w.total.switches,
                w.total.falls_within,
                w.total.fall_share().map(pct).unwrap_or("-".into()),
                by_speed.join(", "),
                pairs.join(", ")
            );
        }
        s += "\n";
    }
    s += &format!(
        "![success]({}) ![tracking error]({})\n",
        rel_link(info.markdown, info.out_dir, "track_success.png"),
        rel_link(info.markdown, info.out_dir, "track_tracking_error.png")
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_policy::Contract;
    use loco_sim::ActuatorConfig;

    fn manifest(entries: &[(&str, &str)]) -> Manifest {
        let mut m = Manifest::default();
        for (name, terrain) in entries {
            m.policies.push(Contract::current(&ActuatorConfig::default()).entry(name, terrain, &format!("{name}.onnx")));
        }
        m.default_policy = entries.first().map(|e| e.0.to_string());
        m
    }

    #[test]
    fn specialists_only_compare_the_selector_with_the_default_policy() {
        let p = plan(&manifest(&[("flat", "flat"), ("flat_oil", "flat_oil")]));
        assert_eq!(p.sweeps, vec![("flat".into(), TerrainClass::Flat), ("flat_oil".into(), TerrainClass::FlatOil)]);
        assert_eq!(p.track_controllers, vec!["selector".to_string(), "flat".into()]);
        assert_eq!(p.generalist, None);
    }

    #[test]
    fn a_generalist_is_swept_wherever_a_specialist_is() {
        let p = plan(&manifest(&[("generalist", "all"), ("flat", "flat"), ("boxes", "boxes")]));
        assert_eq!(
            p.sweeps,
            vec![
                ("flat".into(), TerrainClass::Flat),
                ("generalist".into(), TerrainClass::Flat),
                ("boxes".into(), TerrainClass::Boxes),
                ("generalist".into(), TerrainClass::Boxes)
            ]
        );
        assert_eq!(p.track_controllers, vec!["selector".to_string(), "generalist".into()]);
    }

    #[test]
    fn a_selection_table_adds_the_specialists_selector_beside_it() {
        let mut m = manifest(&[("generalist", "all"), ("flat", "flat"), ("boxes", "boxes")]);
        m.selection.insert("boxes".into(), "boxes".into());
        assert_eq!(plan(&m).track_controllers, vec!["selector".to_string(), "generalist".into()], "the table changes nothing");
        m.selection.insert("flat".into(), "generalist".into());
        assert_eq!(plan(&m).track_controllers, vec!["selector".to_string(), SPECIALISTS_SELECTOR.into(), "generalist".into()]);
    }
}
