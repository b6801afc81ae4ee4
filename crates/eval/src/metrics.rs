//! Metrics of the paper's Experimental Results, as pure functions.

use serde::Serialize;

/// One sample of an episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub x: f64,
    pub vx: f64,
    pub wz: f64,
}

/// One track trial.
#[derive(Clone, Debug, Default)]
pub struct Trial {
    pub vx_cmd: f64,
    pub samples: Vec<Sample>,
    /// Time the trial failed: a fall, or the base leaving the course sideways.
    pub fell_at: Option<f64>,
    /// The failure was leaving the course (the base past its edge), not a fall.
    pub left_course: bool,
    /// x where the track ends (success = reached it without falling).
    pub end_x: f64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TrialMetrics {
    pub success: bool,
    /// Mean |vx_cmd - vx| over the nominal duration; after a fall every remaining
    /// sample counts as the full command error |vx_cmd|.
    pub tracking_error: f64,
    pub distance_m: f64,
    /// x travelled when it failed (None when it did not).
    pub fail_distance_m: Option<f64>,
    /// It failed by leaving the course sideways (walking beside the terrain is no traversal).
    #[serde(default)]
    pub left_course: bool,
}

/// Metrics of one trial. The nominal duration is the time the commanded speed
/// needs to cover the track from the start (`(end_x - x0) / vx_cmd`); samples of the
/// run up to the fall are used as they are, the rest of the nominal duration is
/// filled with the full command error (the paper: "failures to track were treated
/// as full command errors").
pub fn trial_metrics(tr: &Trial, dt: f64) -> TrialMetrics {
    let Some(first) = tr.samples.first() else {
        return TrialMetrics {
            success: false,
            tracking_error: tr.vx_cmd.abs(),
            distance_m: 0.0,
            fail_distance_m: Some(0.0),
            left_course: false,
        };
    };
    let last = tr.samples.last().unwrap();
    let distance = last.x - first.x;
    let reached = last.x >= tr.end_x;
    let success = tr.fell_at.is_none() && reached;
    let nominal_steps =
        if tr.vx_cmd.abs() > 1e-9 { ((tr.end_x - first.x) / tr.vx_cmd.abs() / dt).round() as usize } else { tr.samples.len() };
    let mut err_sum: f64 = tr.samples.iter().map(|s| (tr.vx_cmd - s.vx).abs()).sum();
    let mut n = tr.samples.len();
    if tr.fell_at.is_some() && nominal_steps > n {
        err_sum += (nominal_steps - n) as f64 * tr.vx_cmd.abs();
        n = nominal_steps;
    }
    TrialMetrics {
        success,
        tracking_error: err_sum / n.max(1) as f64,
        distance_m: distance,
        fail_distance_m: tr.fell_at.map(|_| distance),
        left_course: tr.fell_at.is_some() && tr.left_course,
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SpeedSummary {
    pub vx_cmd: f64,
    pub trials: usize,
    pub success_rate: f64,
    pub tracking_error_mean: f64,
    pub tracking_error_std: f64,
    pub distance_mean_m: f64,
    pub distance_std_m: f64,
    /// Mean and standard deviation over the trials that fell or left the course (None:
    /// none did).
    pub fail_distance_mean_m: Option<f64>,
    pub fail_distance_std_m: Option<f64>,
    /// Failed trials that left the course sideways.
    #[serde(default)]
    pub left_course: usize,
    /// Failed trials that neither fell nor left the course: stuck, the finish not reached
    /// within the trial's time limit (twice the nominal time plus 10 s), as a robot held at
    /// a box edge by a specialist that cannot climb it.
    #[serde(default)]
    pub stuck: usize,
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    (mean, (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt())
}

pub fn summarize(vx_cmd: f64, m: &[TrialMetrics]) -> SpeedSummary {
    let n = m.len().max(1) as f64;
    let (err, err_std) = mean_std(&m.iter().map(|t| t.tracking_error).collect::<Vec<_>>());
    let (dist, dist_std) = mean_std(&m.iter().map(|t| t.distance_m).collect::<Vec<_>>());
    let fails: Vec<f64> = m.iter().filter_map(|t| t.fail_distance_m).collect();
    let (fail, fail_std) = mean_std(&fails);
    SpeedSummary {
        vx_cmd,
        trials: m.len(),
        success_rate: m.iter().filter(|t| t.success).count() as f64 / n,
        tracking_error_mean: err,
        tracking_error_std: err_std,
        distance_mean_m: dist,
        distance_std_m: dist_std,
        fail_distance_mean_m: (!fails.is_empty()).then_some(fail),
        fail_distance_std_m: (!fails.is_empty()).then_some(fail_std),
        left_course: m.iter().filter(|t| t.left_course).count(),
        stuck: m.iter().filter(|t| !t.success && t.fail_distance_m.is_none()).count(),
    }
}

/// Sweep accounting, as the paper's sweep Table ("each cell reports the average
/// success rate for tracking linear and angular velocity commands"): the mean of
/// the share of commands whose linear error is under `delta` and the share whose
/// angular error is.
pub fn share_tracked(errors: &[(f64, f64)], delta: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    let n = errors.len() as f64;
    let lin = errors.iter().filter(|(el, _)| *el < delta).count() as f64 / n;
    let ang = errors.iter().filter(|(_, ea)| *ea < delta).count() as f64 / n;
    0.5 * (lin + ang)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(vx_cmd: f64, vx: f64, steps: usize, fall_after: Option<usize>, end_x: f64) -> Trial {
        let dt = 0.02;
        let n = fall_after.unwrap_or(steps);
        let samples = (0..n).map(|k| Sample { t: k as f64 * dt, x: k as f64 * dt * vx, vx, wz: 0.0 }).collect();
        Trial { vx_cmd, samples, fell_at: fall_after.map(|k| k as f64 * dt), left_course: false, end_x }
    }

    #[test]
    fn success_and_error_of_a_clean_run() {
        // 1 m/s commanded, 0.9 m/s walked over 12 s: reaches 10 m.
        let m = trial_metrics(&run(1.0, 0.9, 601, None, 10.0), 0.02);
        assert!(m.success);
        assert!((m.tracking_error - 0.1).abs() < 1e-9);
        assert!((m.distance_m - 10.8).abs() < 1e-9 && m.fail_distance_m.is_none());
    }

    #[test]
    fn a_fall_counts_full_command_error_for_the_rest() {
        // Perfect tracking for 2 s, then a fall; the track (10 m at 1 m/s) needs 10 s:
        // error = (0 * 100 + 1.0 * 400) / 500 = 0.8.
        let m = trial_metrics(&run(1.0, 1.0, 500, Some(100), 10.0), 0.02);
        assert!(!m.success);
        assert!((m.tracking_error - 0.8).abs() < 1e-9, "{}", m.tracking_error);
        assert!((m.fail_distance_m.unwrap() - 1.98).abs() < 1e-9);
        // Not reaching the end without falling (timeout) is no success either: stuck.
        let stuck = trial_metrics(&run(1.0, 0.5, 300, None, 10.0), 0.02);
        assert!(!stuck.success && stuck.fail_distance_m.is_none());
        let s = summarize(1.0, &[stuck, m]);
        assert_eq!((s.stuck, s.left_course, s.fail_distance_mean_m), (1, 0, Some(1.98)));
    }

    #[test]
    fn summary_and_sweep_thresholds() {
        let a = TrialMetrics { success: true, tracking_error: 0.1, distance_m: 10.0, fail_distance_m: None, left_course: false };
        let b = TrialMetrics { success: false, tracking_error: 0.5, distance_m: 4.0, fail_distance_m: Some(4.0), left_course: false };
        let s = summarize(1.0, &[a, b]);
        assert_eq!((s.trials, s.success_rate), (2, 0.5));
        assert!((s.tracking_error_mean - 0.3).abs() < 1e-12 && (s.tracking_error_std - 0.2).abs() < 1e-12);
        assert_eq!((s.fail_distance_mean_m, s.fail_distance_std_m), (Some(4.0), Some(0.0)));
        assert!((s.distance_mean_m - 7.0).abs() < 1e-12 && (s.distance_std_m - 3.0).abs() < 1e-12);
        let e = [(0.1, 0.2), (0.3, 0.3), (0.6, 0.2), (0.2, 0.29)];
        // delta 0.25: linear 2 of 4, angular 2 of 4; delta 0.5: linear 3, angular 4.
        assert_eq!(share_tracked(&e, 0.25), 0.5);
        assert_eq!(share_tracked(&e, 0.50), 0.875);
        assert_eq!(share_tracked(&[], 0.5), 0.0);
    }
}
