//! Blind terrain estimation (issue 17): a classifier of the terrain class under the feet
//! from the robot's last proprioceptive frames (the policy's 33 values per step: joint
//! positions and velocities, projected gravity, base velocities), so that a robot without
//! the simulator's privileged class can choose its specialist.
//!
//! - [`random_course`]: courses of random segments (every class, sampled parameters at full
//!   difficulty), so that the data holds class boundaries.
//! - [`collect`]: the shipped library walks them as on the track (centre-line heading
//!   controller, constant vx per episode, `--standing-start` of them standing for 0.5-2 s
//!   first); every step's window of frames is a row,
//!   labelled with the class under the feet (the majority of the four, ties to the class
//!   under the base). Which policy walks is drawn per episode ([`Driver`]): the selector on
//!   the privileged class, the generalist throughout, a random policy per segment, or the
//!   blind selection of the library's installed estimator (its own closed loop). With
//!   the selector alone the active policy would name the class, and a classifier could
//!   learn to recognise the policy's gait instead of the ground: in closed loop, where its
//!   own estimate picks the policy, it would then confirm itself. The input holds neither
//!   the command nor the previous action (the controller's, not the robot's), so the
//!   `terrain_estimator` node needs the sensor topics alone.
//! - [`Classifier`]: normaliser + MLP with a softmax head, trained by cross-entropy.
//! - [`evaluate`]: accuracy per class on held-out episodes, the confusion matrix, and the
//!   detection delay after each boundary.
//!
//! The classifier exports to ONNX like a policy ([`crate::onnx::export_mlp`]): input
//! `frames` [N, window * 33] raw, output `class_probs` [N, 5] in [`TerrainClass::ALL`]
//! order; at run time `loco_policy::estimate::BlindEstimator` feeds it.

use std::sync::Arc;

use loco_policy::drive::{heading_command, CourseRun, TRACK_SPEEDS};
use loco_policy::estimate::{
    most_probable, span, BlindSelection, ClassFilter, ClassProbs, SensedWindow, DEFAULT_FILTER_BY, DEFAULT_HYSTERESIS,
    DEFAULT_MIN_CONFIDENCE, DEFAULT_SMOOTHING_S, MIN_WALKING_SPEED,
};
use loco_policy::selector::Selector;
use loco_policy::{Command, FrameLayout, Manifest, SensedFrame};
use loco_sim::spec::POLICY_DT;
use loco_sim::track::Segment;
use loco_sim::{RobotModel, TerrainClass, TerrainParams, TerrainRanges, Track};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::nn::{Adam, Mlp};
use crate::normalizer::Normalizer;

pub const CLASSES: usize = TerrainClass::COUNT;
/// Width of the random courses, m (the shipped track's).
const COURSE_WIDTH: f32 = 4.0;
/// Selector dwell, s (the selector node's default).
const DWELL_S: f64 = loco_policy::selector::DEFAULT_DWELL_S;

/// What the data's courses are made of: `segments` segments per course, each class's
/// parameters drawn from `ranges` (`loco-train estimator --ranges FILE`; the training
/// defaults otherwise); and who walks them: the weights of the [`Driver`]s (selector,
/// default policy, random policy per segment, blind selection; `--drivers`).
#[derive(Clone, Debug, PartialEq)]
pub struct CourseSpec {
    pub segments: usize,
    pub ranges: TerrainRanges,
    pub drivers: [u32; Driver::COUNT],
    /// The constant speeds an episode is driven at, m/s, one drawn per episode (default:
    /// the track protocol's, `loco_policy::drive::TRACK_SPEEDS`; the shipped estimator of
    /// 2026-12-22 was collected at 0.5-2.0, before 2.5 was added).
    pub speeds: Vec<f64>,
}

impl CourseSpec {
    /// Courses of `segments` segments from the training ranges, walked by the default
    /// drivers (half the episodes the selector, a quarter each the others).
    pub fn new(segments: usize) -> Self {
        Self { segments, ranges: TerrainRanges::default(), drivers: Driver::DEFAULT_WEIGHTS, speeds: TRACK_SPEEDS.to_vec() }
    }

    /// An error naming the class whose ranges give ground the simulator refuses (an
    /// interval upside down, a wavelength under the heightfield's limit, ...), before
    /// minutes of collection: 64 draws of every class, both ends of each interval included.
    pub fn validate(&self) -> Result<(), String> {
        if self.segments < 2 {
            return Err(format!("a course needs at least 2 segments, got {}", self.segments));
        }
        if self.drivers.iter().map(|w| *w as u64).sum::<u64>() == 0 {
            return Err(format!("the driver weights (selector, default, random, blind) need a positive sum, got {:?}", self.drivers));
        }
        if self.speeds.is_empty() || self.speeds.iter().any(|v| !(v.is_finite() && (0.1..=3.0).contains(v))) {
            return Err(format!("the speeds must be one or more in [0.1, 3] m/s, got {:?}", self.speeds));
        }
        let r = &self.ranges;
        for (name, range) in [
            ("flat_friction", r.flat_friction),
            ("oil_friction", r.oil_friction),
            ("waves_amplitude", r.waves_amplitude),
            ("waves_wavelength", r.waves_wavelength),
            ("stone_size", r.stone_size),
            ("stone_gap", r.stone_gap),
            ("box_cell_size", r.box_cell_size),
            ("box_max_height", r.box_max_height),
        ] {
            if !(range.min.is_finite() && range.max.is_finite() && range.min <= range.max) {
                return Err(format!("ranges.{name}: [{}, {}] is not an interval (min <= max, both finite)", range.min, range.max));
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for class in TerrainClass::ALL {
            for _ in 0..64 {
                let params = r.sample_params(class, &mut rng);
                params.validate().map_err(|e| format!("ranges of {}: {e}", class.name()))?;
            }
        }
        Ok(())
    }
}

/// A course of random segments of 3-6 m, no two neighbours of the same class;
/// parameters drawn from the spec's ranges as training draws them at full difficulty.
pub fn random_course(seed: u64, spec: &CourseSpec) -> Track {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (segments, ranges) = (spec.segments, &spec.ranges);
    let mut out = Vec::with_capacity(segments);
    let (mut x, mut last) = (0.0f32, None);
    for _ in 0..segments {
        let class = loop {
            let c = TerrainClass::ALL[rng.random_range(0..CLASSES)];
            if Some(c) != last {
                break c;
            }
        };
        let len = rng.random_range(3.0..6.0f32);
        out.push(Segment { start: x, end: x + len, terrain: ranges.sample_params_at(class, 1.0, &mut rng) });
        x += len;
        last = Some(class);
    }
    Track { name: format!("random_{seed}"), width: COURSE_WIDTH, seed, segments: out }
}

/// Labelled rows: raw windows of frames [rows, dim], the class under the feet, the episode.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    /// Values per row (window * the layout's values per step).
    pub dim: usize,
    pub x: Vec<f32>,
    pub y: Vec<u8>,
    pub episode: Vec<u32>,
    /// The size of the ground's defining feature under the base (`severity`): for the
    /// report's figures by severity, not an input.
    pub severity: Vec<f32>,
    /// Whether the robot walked through the row's window (`BlindEstimator::walking`): the
    /// run time takes a class from such rows only, and publishes `unknown` for the others.
    pub walking: Vec<bool>,
}

/// The parameter that sets how far a class's ground is from level, grippy ground, the one
/// the report bins by: the friction on flat and oil, the wave amplitude (m), the stone gap
/// (m), the box grid's height range (m).
pub fn severity(p: &TerrainParams) -> f32 {
    match *p {
        TerrainParams::Flat { friction } | TerrainParams::FlatOil { friction } => friction,
        TerrainParams::Waves { amplitude, .. } => amplitude,
        TerrainParams::SteppingStones { gap, .. } => gap,
        TerrainParams::Boxes { max_height, .. } => max_height,
    }
}

impl Dataset {
    pub fn rows(&self) -> usize {
        self.y.len()
    }
    pub fn row(&self, r: usize) -> &[f32] {
        &self.x[r * self.dim..(r + 1) * self.dim]
    }
    /// The rows `rows`, concatenated.
    pub fn gather(&self, rows: &[usize]) -> Vec<f32> {
        let mut x = Vec::with_capacity(rows.len() * self.dim);
        for &r in rows {
            x.extend_from_slice(self.row(r));
        }
        x
    }
    fn extend(&mut self, o: Dataset) {
        self.dim = o.dim;
        self.x.extend(o.x);
        self.y.extend(o.y);
        self.episode.extend(o.episode);
        self.severity.extend(o.severity);
        self.walking.extend(o.walking);
    }
}

/// Which policy walks an episode of the data collection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Driver {
    /// The specialist of the privileged class (the track evaluation's selector).
    Selector,
    /// The manifest's default policy (the generalist) throughout.
    Default,
    /// A uniformly random manifest policy, drawn again at every segment boundary.
    RandomPerSegment,
    /// The selector on the blind estimate of the library's installed estimator, with the
    /// run-time filter and gate (`loco_policy::estimate::BlindSelection`, the defaults of
    /// `loco-eval track --estimator proprioceptive`): the frames the estimator meets in its
    /// own closed loop, where its errors choose the policy that walks (the generalist while
    /// it is unsure, a wrong specialist when it is wrong). Rows of a new estimator from
    /// them are DAgger for the estimator: the states its predecessor visits, labelled with
    /// the truth.
    Blind,
}

impl Driver {
    pub const COUNT: usize = 4;
    /// Half the episodes with the selector, a quarter each with the default and the random
    /// policy, none blind (the draw of the estimators shipped until 2026-12-23).
    pub const DEFAULT_WEIGHTS: [u32; Driver::COUNT] = [2, 1, 1, 0];

    /// A driver by the weights (selector, default, random per segment, blind). The default
    /// weights draw the same random numbers as the fixed draw before the weights existed,
    /// so the shipped estimator's command still reproduces it.
    fn draw(weights: [u32; Driver::COUNT], rng: &mut impl Rng) -> Self {
        let u = rng.random_range(0..weights.iter().sum::<u32>());
        if u < weights[0] {
            Driver::Selector
        } else if u < weights[0] + weights[1] {
            Driver::Default
        } else if u < weights[0] + weights[1] + weights[2] {
            Driver::RandomPerSegment
        } else {
            Driver::Blind
        }
    }
}

/// One episode of the shipped library on a random course; its rows.
fn episode(model: &Arc<RobotModel>, manifest: &Manifest, seed: u64, courses: &CourseSpec, input: InputShape) -> Result<Dataset, String> {
    let course = random_course(seed, courses);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9);
    let vx = courses.speeds[rng.random_range(0..courses.speeds.len())] as f32;
    let driver = Driver::draw(courses.drivers, &mut rng);
    let default = manifest.default_policy.as_deref().and_then(|d| manifest.index_of(d)).unwrap_or(0);
    // RandomPerSegment: the policy of each segment, drawn up front.
    let per_segment: Vec<usize> = (0..course.segments.len()).map(|_| rng.random_range(0..manifest.policies.len())).collect();
    let spawn_offset = (rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
    // A share of the episodes begins standing (zero command) for 0.5-2 s, as a robot does
    // before its first /cmd_vel (otherwise standing is only the first steps of each
    // episode). Drawn last, so that the rest of an episode does not depend on it.
    let stand_steps = if input.standing_start > 0.0 && rng.random_bool(input.standing_start) {
        (rng.random_range(0.5..2.0f32) / POLICY_DT) as usize
    } else {
        0
    };
    let mut run = CourseRun::new(model.clone(), &course, manifest, spawn_offset, seed)?;
    let mut selector = Selector::new(manifest.clone(), DWELL_S)?;
    let mut blind = match driver {
        Driver::Blind => Some(
            BlindSelection::load(manifest, DEFAULT_SMOOTHING_S, DEFAULT_HYSTERESIS, DEFAULT_MIN_CONFIDENCE, DEFAULT_FILTER_BY)
                .map_err(|e| format!("the blind driver walks with the library's installed estimator: {e}"))?,
        ),
        _ => None,
    };
    let end_x = course.end_x();
    let limit = stand_steps + ((end_x - run.env.state().base_pos[0]) / vx * 2.0 / POLICY_DT) as usize;
    let mut window = SensedWindow::new(input.layout, span(input.window, input.stride)).map_err(|e| e.to_string())?;
    window.push(&SensedFrame::from_state(run.env.state())).map_err(|e| e.to_string())?;
    let mut out = Dataset { dim: input.dim(), ..Dataset::default() };
    for k in 0..limit {
        let s = run.env.state();
        let t = k as f64 * POLICY_DT as f64;
        match &mut blind {
            Some(blind) => {
                blind.step(&SensedFrame::from_state(s), &mut selector, t)?;
            }
            None => {
                selector.update(s.terrain_class, t);
            }
        }
        let active = match driver {
            Driver::Selector | Driver::Blind => selector.current().map(|c| c.policy_index).unwrap_or(default),
            Driver::Default => default,
            Driver::RandomPerSegment => course.segment_at(s.base_pos[0]).map_or(default, |(i, _)| per_segment[i]),
        };
        let command = if k < stand_steps { (0.0, 0.0) } else { (vx, heading_command(s) as f32) };
        let (cvx, cwz) = manifest.policies[active].clamp_command(command.0, command.1);
        // The label: the ground under the feet when the policy reads this input.
        // The row: the frames up to this step's state, what the estimator sees when the
        // policy reads its input.
        out.y.push(run.env.class_under_feet().id());
        out.episode.push(seed as u32);
        // Off the segments (the run-up and run-out pads): flat ground of friction 1.
        out.severity.push(course.segment_at(s.base_pos[0]).map_or(1.0, |(_, seg)| severity(&seg.terrain)));
        out.walking.push(window.min_planar_speed() >= MIN_WALKING_SPEED);
        let row = out.x.len();
        out.x.resize(row + out.dim, 0.0);
        window.write_strided(input.stride, &mut out.x[row..]);
        let s = run.step(Some(active), Command { vx: cvx, wz: cwz })?;
        let done = s.pose_fallen() || !s.is_finite() || !course.on_course(s.base_pos[1]) || s.base_pos[0] >= end_x;
        window.push(&SensedFrame::from_state(s)).map_err(|e| e.to_string())?;
        if done {
            break;
        }
    }
    Ok(out)
}

/// The estimator's input: `window` steps of `layout`, `stride` policy steps apart (as
/// `loco_policy::estimate::BlindEstimator` reads them); and the share of episodes that
/// begin standing still.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct InputShape {
    pub window: usize,
    pub stride: usize,
    pub standing_start: f64,
    pub layout: FrameLayout,
}

impl InputShape {
    pub fn dim(&self) -> usize {
        self.window * self.layout.step_dim()
    }
}

/// `episodes` episodes (seeds `seed`, `seed + 1`, ...) on all cores.
pub fn collect(
    model: &Arc<RobotModel>,
    manifest: &Manifest,
    episodes: usize,
    courses: &CourseSpec,
    input: InputShape,
    seed: u64,
) -> Result<Dataset, String> {
    // A batch of episodes at a time, appended in order: the memory of a batch's episodes,
    // once freed, serves the next batch. Collected all at once, the freed episodes stayed
    // with the allocator beside their copy, twice the rows' gigabytes (15 GB of rows with
    // the feet's layout, 1,000 episodes, killed for memory on 24 GB).
    let batch = (8 * rayon::current_num_threads()).max(32);
    let mut all = Dataset { dim: input.dim(), ..Dataset::default() };
    for first in (0..episodes).step_by(batch) {
        let parts: Vec<Dataset> = (first as u64..(first + batch).min(episodes) as u64)
            .into_par_iter()
            .map(|e| episode(model, manifest, seed + e, courses, input))
            .collect::<Result<_, _>>()?;
        for p in parts {
            all.extend(p);
        }
    }
    Ok(all)
}

/// Training settings of the classifier.
#[derive(Clone, Debug, Serialize)]
pub struct ClassifierConfig {
    pub hidden: Vec<usize>,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f32,
    pub seed: u64,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        // Small enough for the 50 Hz loop many times over (one inference of a 495-128-64-5
        // MLP, 15 frames, is ~72 k multiply-adds).
        Self { hidden: vec![128, 64], epochs: 8, batch: 512, learning_rate: 1e-3, seed: 0 }
    }
}

/// Normaliser + MLP with a softmax head.
#[derive(Clone, Debug)]
pub struct Classifier {
    pub net: Mlp<f32>,
    pub normalizer: Normalizer,
}

fn softmax_rows(z: &mut [f32]) {
    for row in z.chunks_mut(CLASSES) {
        let m = row.iter().copied().fold(f32::MIN, f32::max);
        let mut sum = 0.0;
        for v in row.iter_mut() {
            *v = (*v - m).exp();
            sum += *v;
        }
        row.iter_mut().for_each(|v| *v /= sum);
    }
}

impl Classifier {
    /// Values per row.
    pub fn input_dim(&self) -> usize {
        self.net.dims[0]
    }

    /// Class probabilities of raw rows, [rows, CLASSES].
    pub fn probabilities(&self, raw: &[f32]) -> Vec<f32> {
        let d = self.input_dim();
        // Chunk by chunk: a copy of all the rows would be gigabytes.
        raw.par_chunks(1024 * d).flat_map_iter(|c| self.probabilities_of_chunk(c.to_vec())).collect()
    }

    /// Class probabilities of the rows `rows` of `data`, [rows, CLASSES], gathered a chunk at
    /// a time.
    pub fn probabilities_of(&self, data: &Dataset, rows: &[usize]) -> Vec<f32> {
        rows.par_chunks(1024).flat_map_iter(|chunk| self.probabilities_of_chunk(data.gather(chunk))).collect()
    }

    fn probabilities_of_chunk(&self, mut x: Vec<f32>) -> Vec<f32> {
        self.normalizer.apply(&mut x);
        let mut z = self.net.predict(&x, x.len() / self.input_dim());
        softmax_rows(&mut z);
        z
    }

    /// Train on the rows `rows` of `data` by minibatch cross-entropy with Adam. Returns the
    /// classifier and the mean training loss of each epoch.
    pub fn train(data: &Dataset, rows: &[usize], cfg: &ClassifierConfig) -> (Self, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut normalizer = Normalizer::new(data.dim);
        for chunk in rows.chunks(4096) {
            normalizer.update(&data.gather(chunk), chunk.len());
        }
        let dims = [&[data.dim][..], &cfg.hidden, &[CLASSES]].concat();
        let mut net = Mlp::new(&dims, 1.0, &mut rng);
        let mut adam = Adam::new(net.params.len());
        let mut order = rows.to_vec();
        let mut losses = Vec::new();
        let (mut x, mut grad) = (Vec::new(), vec![0.0f32; net.params.len()]);
        for _ in 0..cfg.epochs {
            for i in (1..order.len()).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
            let (mut sum, mut count) = (0.0f64, 0usize);
            for batch in order.chunks(cfg.batch) {
                x.clear();
                for &r in batch {
                    x.extend_from_slice(data.row(r));
                }
                normalizer.apply(&mut x);
                let n = batch.len();
                let (mut p, cache) = net.forward(&x, n);
                softmax_rows(&mut p);
                // d(mean cross-entropy)/d logits = (p - onehot) / n
                for (i, &r) in batch.iter().enumerate() {
                    let y = data.y[r] as usize;
                    sum -= (p[i * CLASSES + y].max(1e-12) as f64).ln();
                    p[i * CLASSES + y] -= 1.0;
                }
                p.iter_mut().for_each(|g| *g /= n as f32);
                grad.iter_mut().for_each(|g| *g = 0.0);
                net.backward(&cache, &p, &mut grad);
                drop(cache);
                adam.step(&mut net.params, &grad, cfg.learning_rate);
                count += n;
            }
            losses.push(sum / count.max(1) as f64);
        }
        (Self { net, normalizer }, losses)
    }
}

/// Held-out figures of a classifier.
#[derive(Clone, Debug, Serialize)]
pub struct EstimatorReport {
    pub rows: usize,
    pub episodes: usize,
    pub accuracy: f64,
    /// Per class (TerrainClass::ALL order): the share of its rows classified as it.
    pub class_accuracy: Vec<Option<f64>>,
    /// `confusion[true][predicted]`, rows.
    pub confusion: Vec<Vec<u64>>,
    /// Steps from a change of the class under the feet until the estimate first names the
    /// new class (boundaries never detected before the next change or the episode's end
    /// are counted in `undetected`).
    pub boundaries: usize,
    pub undetected: usize,
    pub delay_p50_steps: Option<usize>,
    pub delay_p90_steps: Option<usize>,
    /// The rows the run time takes a class from (the robot walked through the window; on
    /// the others it publishes `unknown`), and the figures on them alone.
    pub walking_rows: usize,
    pub walking_accuracy: f64,
    pub walking_class_accuracy: Vec<Option<f64>>,
    /// On the walking rows, the class of the run time's filter (`ClassFilter`, its default
    /// smoothing and hysteresis, by class) fed the probabilities of the episode's walking
    /// rows in order: the estimate the selector acts on, where `accuracy` scores each row's
    /// own most probable class.
    pub filtered_accuracy: f64,
    pub filtered_class_accuracy: Vec<Option<f64>>,
    /// Of the walking rows, those at least `settle_steps` after the last change of the label
    /// in their episode (the window holds one class's ground only): what is left when the
    /// delay after a boundary, judged by `delay_*`, is taken out.
    pub settle_steps: usize,
    pub settled_rows: usize,
    pub settled_accuracy: f64,
    pub settled_class_accuracy: Vec<Option<f64>>,
    /// Settled rows by class and by the ground's `severity`, four bins of equal width over
    /// the range of each class's settled rows.
    pub by_severity: Vec<SeverityBin>,
}

/// The settled rows of one class whose ground's `severity` lies in [min, max].
#[derive(Clone, Debug, Serialize)]
pub struct SeverityBin {
    pub class: &'static str,
    pub min: f32,
    pub max: f32,
    pub rows: usize,
    pub accuracy: f64,
    /// The class this bin's wrong rows are most often given, and its share of the bin's rows.
    pub mistaken_for: Option<(&'static str, f64)>,
}

const SEVERITY_BINS: usize = 4;

/// The bins of the rows `subset` (indices into `truth`, `pred` and `severity`).
fn severity_bins(subset: &[usize], truth: &[u8], pred: &[u8], severity: &[f32]) -> Vec<SeverityBin> {
    let mut out = Vec::new();
    for class in TerrainClass::ALL {
        let k = class.id();
        let rows: Vec<usize> = subset.iter().copied().filter(|&i| truth[i] == k && severity[i].is_finite()).collect();
        if rows.is_empty() {
            continue;
        }
        let lo = rows.iter().map(|&i| severity[i]).fold(f32::INFINITY, f32::min);
        let hi = rows.iter().map(|&i| severity[i]).fold(f32::NEG_INFINITY, f32::max);
        let width = (hi - lo) / SEVERITY_BINS as f32;
        for b in 0..SEVERITY_BINS {
            let (min, max) = (lo + b as f32 * width, if b + 1 == SEVERITY_BINS { hi } else { lo + (b + 1) as f32 * width });
            let bin_of = |v: f32| if width > 0.0 { (((v - lo) / width) as usize).min(SEVERITY_BINS - 1) } else { 0 };
            let members: Vec<usize> = rows.iter().copied().filter(|&i| bin_of(severity[i]) == b).collect();
            if members.is_empty() {
                continue;
            }
            let mut given = [0usize; CLASSES];
            members.iter().for_each(|&i| given[pred[i] as usize] += 1);
            let n = members.len() as f64;
            let wrong = (0..CLASSES).filter(|&c| c != k as usize).max_by_key(|&c| given[c]).filter(|&c| given[c] > 0);
            out.push(SeverityBin {
                class: class.name(),
                min,
                max,
                rows: members.len(),
                accuracy: given[k as usize] as f64 / n,
                mistaken_for: wrong.map(|c| (TerrainClass::ALL[c].name(), given[c] as f64 / n)),
            });
        }
    }
    out
}

/// `confusion[true][predicted]` of the rows `subset` whose prediction is a class (not `u8::MAX`).
fn confusion_of(subset: &[usize], truth: &[u8], pred: &[u8]) -> Vec<Vec<u64>> {
    let mut m = vec![vec![0u64; CLASSES]; CLASSES];
    subset.iter().filter(|&&k| pred[k] != u8::MAX).for_each(|&k| m[truth[k] as usize][pred[k] as usize] += 1);
    m
}

fn correct_of(confusion: &[Vec<u64>]) -> f64 {
    (0..CLASSES).map(|k| confusion[k][k]).sum::<u64>() as f64
}

fn class_accuracy(confusion: &[Vec<u64>]) -> Vec<Option<f64>> {
    (0..CLASSES)
        .map(|k| {
            let n: u64 = confusion[k].iter().sum();
            (n > 0).then(|| confusion[k][k] as f64 / n as f64)
        })
        .collect()
}

/// The figures of `c` on the rows `rows` of `data` (whole episodes, in step order); a row
/// counts as settled `settle_steps` after the last change of its label.
pub fn evaluate(c: &Classifier, data: &Dataset, rows: &[usize], settle_steps: usize) -> EstimatorReport {
    let probs = c.probabilities_of(data, rows);
    let prob_of = |k: usize| -> &ClassProbs { probs[k * CLASSES..(k + 1) * CLASSES].try_into().expect("a row of class probabilities") };
    let pred: Vec<u8> = (0..rows.len()).map(|k| most_probable(prob_of(k)).id()).collect();
    let truth: Vec<u8> = rows.iter().map(|&r| data.y[r]).collect();
    // Rows without the flag (a dataset from before it) count as walking.
    let walks: Vec<bool> = rows.iter().map(|&r| data.walking.get(r).copied().unwrap_or(true)).collect();
    let all: Vec<usize> = (0..rows.len()).collect();
    let walking: Vec<usize> = all.iter().copied().filter(|&k| walks[k]).collect();
    // Boundaries: within one episode, where the label changes.
    let (mut delays, mut boundaries, mut undetected) = (Vec::new(), 0, 0);
    let mut settled = Vec::new();
    let mut filtered = vec![u8::MAX; rows.len()];
    let mut episodes = 0;
    let mut i = 0;
    while i < rows.len() {
        let ep = data.episode[rows[i]];
        let mut j = i;
        while j < rows.len() && data.episode[rows[j]] == ep {
            j += 1;
        }
        episodes += 1;
        // The filtered class, as the run time forms it: the filter is fed the walking rows
        // only and keeps its class through the others. Settled: the episode's first label
        // counts as a change at its first row (the window is filled with the first frame
        // then, not with the class's ground).
        let mut filter = ClassFilter::new(DEFAULT_SMOOTHING_S, DEFAULT_HYSTERESIS).expect("the default filter settings are valid");
        let mut last_change = i;
        for k in i..j {
            if k > i && truth[k] != truth[k - 1] {
                last_change = k;
            }
            if walks[k] {
                let class = filter.update(prob_of(k), (k - i) as f64 * POLICY_DT as f64);
                filtered[k] = class.map_or(u8::MAX, |c| c.id());
                if k - last_change >= settle_steps {
                    settled.push(k);
                }
            }
        }
        for k in i + 1..j {
            if truth[k] != truth[k - 1] {
                boundaries += 1;
                let next_change = (k + 1..j).find(|&m| truth[m] != truth[k]).unwrap_or(j);
                match (k..next_change).find(|&m| pred[m] == truth[k]) {
                    Some(m) => delays.push(m - k),
                    None => undetected += 1,
                }
            }
        }
        i = j;
    }
    delays.sort_unstable();
    let pct = |q: f64| (!delays.is_empty()).then(|| delays[((delays.len() - 1) as f64 * q).round() as usize]);
    let confusion = confusion_of(&all, &truth, &pred);
    let walking_confusion = confusion_of(&walking, &truth, &pred);
    let filtered_confusion = confusion_of(&walking, &truth, &filtered);
    let settled_confusion = confusion_of(&settled, &truth, &pred);
    let severity: Vec<f32> = rows.iter().map(|&r| data.severity.get(r).copied().unwrap_or(f32::NAN)).collect();
    EstimatorReport {
        rows: rows.len(),
        episodes,
        accuracy: correct_of(&confusion) / rows.len().max(1) as f64,
        class_accuracy: class_accuracy(&confusion),
        confusion,
        boundaries,
        undetected,
        delay_p50_steps: pct(0.5),
        delay_p90_steps: pct(0.9),
        walking_rows: walking.len(),
        walking_accuracy: correct_of(&walking_confusion) / walking.len().max(1) as f64,
        walking_class_accuracy: class_accuracy(&walking_confusion),
        filtered_accuracy: correct_of(&filtered_confusion) / walking.len().max(1) as f64,
        filtered_class_accuracy: class_accuracy(&filtered_confusion),
        settle_steps,
        settled_rows: settled.len(),
        settled_accuracy: correct_of(&settled_confusion) / settled.len().max(1) as f64,
        settled_class_accuracy: class_accuracy(&settled_confusion),
        by_severity: severity_bins(&settled, &truth, &pred, &severity),
    }
}

/// Split the rows by episode: every `holdout`-th episode (by position) is held out.
pub fn split_by_episode(data: &Dataset, holdout: usize) -> (Vec<usize>, Vec<usize>) {
    let (mut train, mut test) = (Vec::new(), Vec::new());
    let mut index = 0usize;
    for r in 0..data.rows() {
        if r > 0 && data.episode[r] != data.episode[r - 1] {
            index += 1;
        }
        if holdout > 0 && index % holdout == holdout - 1 {
            test.push(r);
        } else {
            train.push(r);
        }
    }
    (train, test)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driver_weights_default_to_the_old_fixed_draw_and_shift_the_mix() {
        // The default weights consume the same random number and give the same driver as
        // the fixed draw before `--drivers` (0-1 selector, 2 default, 3 random of 0..4).
        for seed in 0..200 {
            let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(seed), ChaCha8Rng::seed_from_u64(seed));
            let old = match b.random_range(0..4) {
                0 | 1 => Driver::Selector,
                2 => Driver::Default,
                _ => Driver::RandomPerSegment,
            };
            assert_eq!(Driver::draw(Driver::DEFAULT_WEIGHTS, &mut a), old, "seed {seed}");
            assert_eq!(a.random::<u64>(), b.random::<u64>(), "seed {seed}: the streams diverged");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let random = (0..400).filter(|_| Driver::draw([1, 1, 2, 0], &mut rng) == Driver::RandomPerSegment).count();
        assert!((160..=240).contains(&random), "{random} of 400 random-policy episodes at weights 1, 1, 2");
        assert!((0..50).all(|_| Driver::draw([0, 0, 1, 0], &mut rng) == Driver::RandomPerSegment));
        assert!((0..50).all(|_| Driver::draw([0, 0, 0, 1], &mut rng) == Driver::Blind));
        let blind = (0..400).filter(|_| Driver::draw([2, 1, 1, 4], &mut rng) == Driver::Blind).count();
        assert!((160..=240).contains(&blind), "{blind} of 400 blind episodes at weights 2, 1, 1, 4");
        let mut spec = CourseSpec::new(4);
        spec.drivers = [0, 0, 0, 0];
        assert!(spec.validate().unwrap_err().contains("positive sum"));
    }

    #[test]
    fn episodes_are_driven_at_the_track_speeds_and_bad_speeds_are_refused() {
        let spec = CourseSpec::new(4);
        assert_eq!(spec.speeds, loco_policy::drive::TRACK_SPEEDS, "the default: every speed of the track protocol");
        spec.validate().unwrap();
        for bad in [vec![], vec![1.0, f64::NAN], vec![0.0], vec![3.5]] {
            let spec = CourseSpec { speeds: bad.clone(), ..CourseSpec::new(4) };
            assert!(spec.validate().unwrap_err().contains("speeds"), "{bad:?}");
        }
    }

    #[test]
    fn random_courses_are_valid_tracks_with_changing_classes() {
        for seed in 0..20 {
            let c = random_course(seed, &CourseSpec::new(8));
            assert_eq!(c.segments.len(), 8);
            for w in c.segments.windows(2) {
                assert!((w[1].start - w[0].end).abs() < 1e-6);
                assert_ne!(w[0].terrain.class(), w[1].terrain.class());
            }
            for s in &c.segments {
                s.terrain.validate().unwrap();
                assert!(s.end - s.start >= 3.0 && s.end - s.start < 6.0);
            }
        }
    }

    #[test]
    fn course_ranges_are_followed_and_bad_ones_are_refused_by_name() {
        let mut spec = CourseSpec::new(12);
        spec.ranges.box_max_height = loco_sim::terrain::Range::new(0.06, 0.16);
        spec.validate().unwrap();
        for seed in 0..10 {
            for s in random_course(seed, &spec).segments {
                if let loco_sim::TerrainParams::Boxes { max_height, .. } = s.terrain {
                    assert!((0.06..=0.16).contains(&max_height), "{max_height}");
                }
            }
        }
        spec.ranges.box_max_height = loco_sim::terrain::Range::new(0.16, 0.06);
        assert!(spec.validate().unwrap_err().contains("ranges.box_max_height"));
        let mut spec = CourseSpec::new(12);
        spec.ranges.waves_wavelength = loco_sim::terrain::Range::new(0.1, 0.2);
        let e = spec.validate().unwrap_err();
        assert!(e.contains("waves") && e.contains("wavelength"), "{e}");
    }

    #[test]
    fn the_classifier_learns_a_separable_toy_problem_and_the_report_counts_boundaries() {
        // Four episodes of 200 rows; the class is written in input 0 (shifted per class):
        // after training, every row is right and each boundary is seen at once.
        let mut d = Dataset { dim: 2 * loco_policy::FRAME_DIM, ..Dataset::default() };
        for ep in 0..4u32 {
            for k in 0..200 {
                let y = ((k / 50) % CLASSES) as u8;
                let mut row = vec![0.0f32; d.dim];
                row[0] = y as f32;
                row[1] = (k % 7) as f32 * 0.1;
                d.x.extend(row);
                d.y.push(y);
                d.episode.push(ep);
                d.severity.push((k % 50) as f32);
                d.walking.push(k >= 5);
            }
        }
        let (train, test) = split_by_episode(&d, 2);
        assert_eq!((train.len(), test.len()), (400, 400));
        let cfg = ClassifierConfig { epochs: 60, batch: 64, learning_rate: 3e-3, ..ClassifierConfig::default() };
        let (c, losses) = Classifier::train(&d, &train, &cfg);
        assert!(losses.last().unwrap() < &0.05, "{losses:?}");
        let r = evaluate(&c, &d, &test, 10);
        assert_eq!(r.accuracy, 1.0, "{r:?}");
        assert_eq!((r.episodes, r.boundaries, r.undetected), (2, 6, 0));
        assert_eq!(r.delay_p90_steps, Some(0));
        assert_eq!((r.walking_rows, r.walking_accuracy), (2 * 195, 1.0));
        // The filter takes a clean change after a few steps: each of the 3 boundaries an
        // episode costs it those rows, nothing else.
        assert!(r.filtered_accuracy > 0.9 && r.filtered_accuracy < 1.0, "{}", r.filtered_accuracy);
        // Each episode: 4 segments of 50 rows, the first 10 of each unsettled.
        assert_eq!((r.settle_steps, r.settled_rows, r.settled_accuracy), (10, 2 * 4 * 40, 1.0));
        // Classes 0-3 have settled rows (severity 10-49 in each), class 4 none; four bins each.
        assert_eq!(r.by_severity.len(), 4 * 4, "{:?}", r.by_severity);
        assert!(r.by_severity.iter().all(|b| b.rows == 20 && b.accuracy == 1.0 && b.mistaken_for.is_none()), "{:?}", r.by_severity);
        assert_eq!((r.by_severity[0].min, r.by_severity[3].max), (10.0, 49.0));
        let probs = c.probabilities(d.row(0));
        assert!((probs.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
}
