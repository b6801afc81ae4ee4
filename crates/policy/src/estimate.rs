//! Blind terrain estimation at run time (issue 17): the library's estimator
//! ([`crate::manifest::EstimatorEntry`]) on the robot's own proprioceptive frames, and the
//! filter that turns its per-step probabilities into a class the selector can act on.
//!
//! ```text
//! frame (the policy's 33 values, and the joint torques if its layout reads them)
//!     -> BlindEstimator (window of frames -> ONNX) -> probabilities
//!     -> ClassFilter (smoothing + hysteresis) -> class -> Selector (dwell) -> policy
//! ```
//! The in-process track (`loco-eval track --estimator proprioceptive`), the estimator's
//! data collection and the ROS nodes (`terrain_estimator` in `mode: proprioceptive`, the
//! `selector`) run these types, so the closed loop measured in-process is the deployed one.

use loco_sim::TerrainClass;

use crate::error::{PolicyError, PolicyResult};
use crate::manifest::Manifest;
use crate::obs::{level_feet, FrameLayout, FrameWindow, SensedFrame, FEET_DIM};
use crate::runtime::OnnxEstimator;
use crate::selector::Selector;
use loco_sim::spec::NUM_JOINTS;
use loco_sim::RobotModel;
use std::sync::{Arc, OnceLock};

/// Probabilities per class, [`TerrainClass::ALL`] order.
pub type ClassProbs = [f32; TerrainClass::COUNT];

/// The most probable class.
pub fn most_probable(p: &ClassProbs) -> TerrainClass {
    let i = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i);
    TerrainClass::ALL[i]
}

/// The robot walks, for the blind estimator, when the base's planar speed stayed at or
/// above this (m/s) through the whole window: then every frame the estimator reads is of
/// walking, what its data hold (`loco-train estimator` walks at 0.5-2.0 m/s). Standing
/// still, stepping in place, settling after a spawn or starting up under a zero command are
/// outside the data, and what the estimator says then is noise that the selected policy
/// confirms: in the ROS graph (tests/ros, a start standing under a zero command), the
/// selection left flat for waves or boxes within the first 1.3 s of sim time in 6 of 14
/// runs, and held the wrong class over most of the flat start in 3. The shipped policies'
/// slowest frame walking at 0.5 m/s is 0.32-0.50 m/s; standing frames reach 0.14-0.32 m/s
/// (the spawn's settling) but never for a whole window
/// (`cargo run --release -p loco-policy --example walking_speed`).
pub const MIN_WALKING_SPEED: f32 = 0.2;
/// `TerrainEstimate.class_id` (and `terrain` "unknown") of a blind estimate made while the
/// robot does not walk ([`BlindEstimator::walking`]): the selector keeps what it has.
pub const NOT_WALKING_CLASS_ID: u8 = u8::MAX;
pub const NOT_WALKING_TERRAIN: &str = "unknown";

/// The estimator's window of sensed steps in its layout: the frames and, when the layout
/// reads them, the joint torques of the same steps. [`BlindEstimator`] runs it and
/// `loco-train estimator` writes its rows with it, so the input is laid out in one place.
#[derive(Clone, Debug)]
pub struct SensedWindow {
    layout: FrameLayout,
    frames: FrameWindow,
    torques: Option<FrameWindow<NUM_JOINTS>>,
    /// The robot's kinematics and the feet they give, when the layout reads them.
    feet: Option<(Arc<RobotModel>, FrameWindow<FEET_DIM>)>,
}

/// The kinematics the feet of [`FrameLayout::ProprioTorquesFeet`] are computed with: the
/// shipped ANYmal-D description (`RobotModel::anymal_d`, `LOCO_URDF` overrides it, as it
/// does for the simulator), read once per process.
pub fn estimator_kinematics() -> PolicyResult<Arc<RobotModel>> {
    static MODEL: OnceLock<Result<Arc<RobotModel>, String>> = OnceLock::new();
    MODEL.get_or_init(|| RobotModel::anymal_d().map(Arc::new).map_err(|e| e.to_string())).clone().map_err(|e| {
        PolicyError::InvalidObservation(format!(
            "the terrain estimator's frame layout '{}' computes the feet from the robot's description, which does not load: {e}",
            FrameLayout::ProprioTorquesFeet.name()
        ))
    })
}

impl SensedWindow {
    /// A window of `len` steps (at least one). A layout that reads the feet loads the
    /// robot's kinematics ([`estimator_kinematics`]), and fails if they do not load.
    pub fn new(layout: FrameLayout, len: usize) -> PolicyResult<Self> {
        let kinematics = layout.reads_feet().then(estimator_kinematics).transpose()?;
        Ok(Self {
            layout,
            frames: FrameWindow::new(len),
            torques: layout.reads_torques().then(|| FrameWindow::new(len)),
            feet: kinematics.map(|model| (model, FrameWindow::new(len))),
        })
    }

    pub fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// Forget everything: the next `push` fills the whole window.
    pub fn reset(&mut self) {
        self.frames.reset();
        if let Some(t) = &mut self.torques {
            t.reset();
        }
        if let Some((_, f)) = &mut self.feet {
            f.reset();
        }
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Steps [`Self::write_strided`] writes with `stride`.
    pub fn strided_len(&self, stride: usize) -> usize {
        self.frames.strided_len(stride)
    }

    /// The slowest planar speed of the base over the steps held ([`FrameWindow::min_planar_speed`]).
    pub fn min_planar_speed(&self) -> f32 {
        self.frames.min_planar_speed()
    }

    /// Append one step. A layout that reads joint torques refuses a step without them (or
    /// with a non-finite one), and then holds nothing of that step.
    pub fn push(&mut self, frame: &SensedFrame) -> PolicyResult<()> {
        if let Some(window) = &mut self.torques {
            let Some(torque) = frame.joint_torque else {
                return Err(PolicyError::InvalidObservation(format!(
                    "the terrain estimator reads the measured joint torques (frame layout '{}'), and this step has none: \
                     publish /joint_states with its effort field, or install an estimator of layout '{}'",
                    self.layout.name(),
                    FrameLayout::Proprio.name()
                )));
            };
            if let Some(j) = torque.iter().position(|t| !t.is_finite()) {
                return Err(PolicyError::InvalidObservation(format!("joint torque {j} is {}", torque[j])));
            }
            window.push_values(&torque);
        }
        if let Some((model, window)) = &mut self.feet {
            window.push_values(&level_feet(model, &frame.proprio));
        }
        self.frames.push(&frame.proprio);
        Ok(())
    }

    /// The input in the layout's order: the newest frame and every `stride`-th one before it,
    /// oldest first, then (if read) the torques of the same steps, then (if read) their feet,
    /// each oldest first (`strided_len(stride) * layout.step_dim()` values).
    pub fn write_strided(&self, stride: usize, out: &mut [f32]) {
        let steps = self.frames.strided_len(stride);
        let frames = steps * crate::obs::FRAME_DIM;
        self.frames.write_strided(stride, &mut out[..frames]);
        let mut at = frames;
        if let Some(t) = &self.torques {
            t.write_strided(stride, &mut out[at..at + steps * NUM_JOINTS]);
            at += steps * NUM_JOINTS;
        }
        if let Some((_, f)) = &self.feet {
            f.write_strided(stride, &mut out[at..at + steps * FEET_DIM]);
        }
    }
}

/// The library's estimator with its own window of frames.
pub struct BlindEstimator {
    onnx: OnnxEstimator,
    /// Every step of the span the input covers.
    window: SensedWindow,
    stride: usize,
    input: Vec<f32>,
}

impl BlindEstimator {
    /// The estimator of `manifest` (its `[estimator]` entry, checked at manifest load).
    pub fn load(manifest: &Manifest, threads: usize) -> PolicyResult<Self> {
        let e = manifest.estimator()?;
        let layout = e.layout()?;
        let onnx = OnnxEstimator::load(&manifest.dir.join(&e.file), threads, e.window, layout)?;
        Ok(Self {
            onnx,
            input: vec![0.0; e.window * layout.step_dim()],
            window: SensedWindow::new(layout, span(e.window, e.stride))?,
            stride: e.stride,
        })
    }

    /// What the estimator reads of each step.
    pub fn layout(&self) -> FrameLayout {
        self.window.layout()
    }

    /// Frames per input.
    pub fn window_len(&self) -> usize {
        self.window.strided_len(self.stride)
    }

    /// Policy steps between two frames of the input.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Forget the frames (a reset episode, a restarted simulator).
    pub fn reset(&mut self) {
        self.window.reset();
    }

    /// The state of one policy step. An estimator that reads joint torques refuses a frame
    /// without them (or with a non-finite one), and then observes nothing of that step.
    pub fn observe(&mut self, frame: &SensedFrame) -> PolicyResult<()> {
        self.window.push(frame)
    }

    /// Whether the robot walked through the whole window (planar speed at least
    /// [`MIN_WALKING_SPEED`] in every frame): only then do the probabilities say something
    /// about the ground, and only then may a class be taken from them.
    pub fn walking(&self) -> bool {
        self.window.min_planar_speed() >= MIN_WALKING_SPEED
    }

    /// The probabilities on the frames observed so far (the window is filled with the
    /// first frame until it has seen enough).
    pub fn probabilities(&mut self) -> PolicyResult<ClassProbs> {
        if self.window.is_empty() {
            return Err(PolicyError::InvalidObservation("the estimator has observed no frame yet".into()));
        }
        self.window.write_strided(self.stride, &mut self.input);
        let p = self.onnx.run(&self.input)?;
        let probs: ClassProbs = p.as_slice().try_into().map_err(|_| PolicyError::Runtime(format!("{} class probabilities", p.len())))?;
        if probs.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::Runtime(format!("non-finite class probabilities {probs:?}")));
        }
        Ok(probs)
    }
}

/// Steps an input of `window` frames `stride` steps apart spans (the frames to keep).
pub fn span(window: usize, stride: usize) -> usize {
    (window.max(1) - 1) * stride.max(1) + 1
}

/// Default smoothing time constant of the class probabilities, s.
pub const DEFAULT_SMOOTHING_S: f64 = 0.1;
/// Default hysteresis: a new class must lead the current one by this much (smoothed).
pub const DEFAULT_HYSTERESIS: f32 = 0.2;

/// Default minimum confidence: the smoothed probability the class in force needs for its
/// specialist to serve; below it the selector serves the generalist (docs/estimation.md,
/// "Unsure estimates").
pub const DEFAULT_MIN_CONFIDENCE: f32 = 0.7;

/// Default: the filter decides between the policies the classes select. With the library
/// v12's estimator it makes half the switches of the filter by class at the same success on
/// the track (docs/estimation.md, "Deciding between policies").
pub const DEFAULT_FILTER_BY: FilterBy = FilterBy::Policy;

/// Smoothed probabilities with hysteresis: the class changes only when another one leads
/// the current one by `hysteresis` in probabilities smoothed over `smoothing_s`, so one
/// wrong step, or two classes near a tie, cannot flip it back and forth. The selector's
/// dwell time applies after it.
#[derive(Clone, Debug)]
pub struct ClassFilter {
    smoothing_s: f64,
    hysteresis: f32,
    smoothed: ClassProbs,
    last_t: Option<f64>,
    current: Option<TerrainClass>,
    min_confidence: f32,
    /// The group of each class (`TerrainClass::ALL` order): the filter decides between
    /// groups, by their summed probability. Each class its own group by default;
    /// [`ClassFilter::grouped_by_policy`] puts the classes that select the same policy in one.
    groups: [u8; TerrainClass::COUNT],
}

/// What the blind filter decides between (`loco-eval track --filter-by`, the selector node's
/// `filter_by`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilterBy {
    /// The policies the classes select: classes that select the same policy are one choice,
    /// their probabilities summed ([`ClassFilter::grouped_by_policy`]).
    Policy,
    /// The classes, each on its own.
    Class,
}

impl FilterBy {
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "policy" => Ok(Self::Policy),
            "class" => Ok(Self::Class),
            other => Err(format!("filter by '{other}': expected 'policy' or 'class'")),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Policy => "policy",
            Self::Class => "class",
        }
    }
}

/// Each class a group of its own ([`FilterBy::Class`], the filter's groups unless told
/// otherwise).
fn each_class_alone() -> [u8; TerrainClass::COUNT] {
    std::array::from_fn(|i| i as u8)
}

/// Which classes select the same policy under `manifest`'s `[selection]` (the default policy
/// where a class names none): a group id per class, `TerrainClass::ALL` order.
pub fn policy_groups(manifest: &Manifest) -> [u8; TerrainClass::COUNT] {
    let policy = TerrainClass::ALL.map(|c| manifest.policy_index_for(c));
    std::array::from_fn(|i| policy.iter().position(|&p| p == policy[i]).unwrap() as u8)
}

impl ClassFilter {
    pub fn new(smoothing_s: f64, hysteresis: f32) -> Result<Self, String> {
        if !(smoothing_s.is_finite() && (0.0..=60.0).contains(&smoothing_s)) {
            return Err(format!("smoothing time must be in [0, 60] s, got {smoothing_s}"));
        }
        if !(hysteresis.is_finite() && (0.0..1.0).contains(&hysteresis)) {
            return Err(format!("hysteresis must be in [0, 1), got {hysteresis}"));
        }
        Ok(Self {
            smoothing_s,
            hysteresis,
            smoothed: [0.0; TerrainClass::COUNT],
            last_t: None,
            current: None,
            min_confidence: 0.0,
            groups: each_class_alone(),
        })
    }

    /// The smoothed probability the class in force needs for the estimate to be acted on
    /// ([`confident`](Self::confident)); 0 (the default) acts on every estimate.
    pub fn with_min_confidence(mut self, min_confidence: f32) -> Result<Self, String> {
        if !(min_confidence.is_finite() && (0.0..1.0).contains(&min_confidence)) {
            return Err(format!("minimum confidence must be in [0, 1), got {min_confidence}"));
        }
        self.min_confidence = min_confidence;
        Ok(self)
    }

    /// Whether the class in force holds at least the minimum confidence (smoothed): below
    /// it the estimate is too unsure to pick a specialist by, and the selector serves its
    /// default policy (the generalist) instead.
    pub fn confident(&self) -> bool {
        self.confidence().is_some_and(|p| p >= self.min_confidence)
    }

    /// The smoothed probability of the class in force (of its group, when grouped): what
    /// [`ClassFilter::confident`] compares with the minimum confidence. None before any estimate.
    pub fn confidence(&self) -> Option<f32> {
        self.current.map(|c| self.group_mass(self.groups[c.id() as usize]))
    }

    /// Decide between the policies of `groups` ([`policy_groups`]) rather than between
    /// classes: a group's probability is the sum of its classes', the hysteresis and the
    /// minimum confidence apply to it, and the class in force is the most probable one of the
    /// group in force. Two classes that select the same policy then cannot make the estimate
    /// unsure between them (docs/estimation.md, "Deciding between policies").
    pub fn grouped_by_policy(mut self, groups: [u8; TerrainClass::COUNT]) -> Self {
        self.groups = groups;
        self
    }

    /// [`ClassFilter::grouped_by_policy`] of `manifest`'s selection for [`FilterBy::Policy`];
    /// each class on its own for [`FilterBy::Class`].
    pub fn deciding_by(self, by: FilterBy, manifest: &Manifest) -> Self {
        match by {
            FilterBy::Policy => self.grouped_by_policy(policy_groups(manifest)),
            FilterBy::Class => self.grouped_by_policy(each_class_alone()),
        }
    }

    /// Smoothed probability of group `g`.
    fn group_mass(&self, g: u8) -> f32 {
        self.smoothed.iter().zip(self.groups).filter(|(_, gc)| *gc == g).map(|(p, _)| p).sum()
    }

    /// The most probable class of group `g`.
    fn best_of_group(&self, g: u8) -> TerrainClass {
        let i = (0..TerrainClass::COUNT).filter(|&i| self.groups[i] == g).max_by(|&a, &b| self.smoothed[a].total_cmp(&self.smoothed[b]));
        TerrainClass::ALL[i.expect("a group has a class")]
    }

    /// Start over: the next probabilities decide at once.
    pub fn reset(&mut self) {
        self.last_t = None;
        self.current = None;
    }

    pub fn current(&self) -> Option<TerrainClass> {
        self.current
    }

    /// The smoothed probabilities.
    pub fn smoothed(&self) -> &ClassProbs {
        &self.smoothed
    }

    /// Feed the probabilities of time `t` (s); returns the class in force. Probabilities
    /// that are not 5 finite values in [0, 1] summing to 1 (+-1e-3) are an error and
    /// change nothing. Time going back (a restarted simulator) starts over.
    pub fn update(&mut self, probs: &[f32], t: f64) -> Result<TerrainClass, String> {
        let p: ClassProbs =
            probs.try_into().map_err(|_| format!("{} class probabilities, expected {}", probs.len(), TerrainClass::COUNT))?;
        let sum: f32 = p.iter().sum();
        if p.iter().any(|v| !v.is_finite() || !(0.0..=1.0).contains(v)) || (sum - 1.0).abs() > 1e-3 || !t.is_finite() {
            return Err(format!("class probabilities {p:?} (sum {sum}) at t {t}: not a distribution"));
        }
        let alpha = match self.last_t {
            Some(last) if t >= last && self.smoothing_s > 0.0 => 1.0 - (-(t - last) / self.smoothing_s).exp(),
            _ => 1.0,
        };
        if self.last_t.is_some_and(|last| t < last) {
            self.current = None;
        }
        self.last_t = Some(t);
        for (s, v) in self.smoothed.iter_mut().zip(p) {
            *s = if alpha >= 1.0 { v } else { *s + alpha as f32 * (v - *s) };
        }
        // The leading group; ties go to the group of the most probable class.
        let first = self.groups[most_probable(&self.smoothed).id() as usize];
        let best = self.groups.iter().copied().fold(first, |b, g| if self.group_mass(g) > self.group_mass(b) { g } else { b });
        let group = match self.current.map(|c| self.groups[c.id() as usize]) {
            Some(cur) if self.group_mass(best) < self.group_mass(cur) + self.hysteresis => cur,
            _ => best,
        };
        // Within the group the same rule: a class gives way to one that leads it by the hysteresis.
        let lead = self.best_of_group(group);
        let class = match self.current {
            Some(c)
                if self.groups[c.id() as usize] == group
                    && self.smoothed[lead.id() as usize] < self.smoothed[c.id() as usize] + self.hysteresis =>
            {
                c
            }
            _ => lead,
        };
        self.current = Some(class);
        Ok(class)
    }
}

/// The blind loop of one robot, estimator -> filter -> selector, one call per policy step:
/// what `loco-eval track --estimator proprioceptive` runs and what `loco-train estimator`'s
/// blind driver walks its courses with (the ROS graph splits the same steps between the
/// `terrain_estimator` and `selector` nodes).
pub struct BlindSelection {
    estimator: BlindEstimator,
    filter: ClassFilter,
}

impl BlindSelection {
    /// The estimator of `manifest` behind a filter with these settings.
    pub fn load(manifest: &Manifest, smoothing_s: f64, hysteresis: f32, min_confidence: f32, by: FilterBy) -> Result<Self, String> {
        let estimator = BlindEstimator::load(manifest, 1).map_err(|e| e.to_string())?;
        let filter = ClassFilter::new(smoothing_s, hysteresis)?.with_min_confidence(min_confidence)?.deciding_by(by, manifest);
        Ok(Self { estimator, filter })
    }

    /// One policy step at time `t` (s): observe the robot's `frame` and, while it walks
    /// ([`BlindEstimator::walking`]), feed the filtered class to `selector`, or hand the
    /// robot to its default policy while the estimate is unsure
    /// ([`ClassFilter::confident`]). While the robot does not walk nothing is fed: the
    /// selection in force (before any, the default policy) stays and a pending dwell goes
    /// on. Returns the class the estimate holds (None before the first) and whether it was
    /// fed this step.
    pub fn step(&mut self, frame: &SensedFrame, selector: &mut Selector, t: f64) -> Result<(Option<TerrainClass>, bool), String> {
        self.estimator.observe(frame).map_err(|e| e.to_string())?;
        if !self.estimator.walking() {
            return Ok((self.filter.current(), false));
        }
        let p = self.estimator.probabilities().map_err(|e| e.to_string())?;
        let class = self.filter.update(&p, t)?;
        if self.filter.confident() {
            selector.update(class, t);
        } else {
            selector.estimate_uncertain();
        }
        Ok((Some(class), true))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn onehot(c: TerrainClass) -> ClassProbs {
        let mut p = [0.0; TerrainClass::COUNT];
        p[c.id() as usize] = 1.0;
        p
    }

    #[test]
    fn a_sensed_window_lays_out_frames_then_torques_then_feet() {
        use crate::obs::{tests::frame, FRAME_DIM};
        let mut w = SensedWindow::new(FrameLayout::ProprioTorquesFeet, 3).unwrap();
        let step = |x: f32| SensedFrame { proprio: frame(x), joint_torque: Some([10.0 + x; NUM_JOINTS]) };
        let no_torques = SensedFrame { proprio: frame(0.0), joint_torque: None };
        let e = w.push(&no_torques).unwrap_err().to_string();
        assert!(e.contains("effort") && e.contains(FrameLayout::ProprioTorquesFeet.name()), "{e}");
        assert!(w.is_empty(), "a refused step leaves nothing");
        for k in 0..4 {
            w.push(&step(0.1 * k as f32)).unwrap();
        }
        // Every second of the three steps kept: the steps 0.1 and 0.3.
        let steps = w.strided_len(2);
        let mut out = vec![0.0; steps * FrameLayout::ProprioTorquesFeet.step_dim()];
        w.write_strided(2, &mut out);
        let (frames, rest) = out.split_at(steps * FRAME_DIM);
        let (torques, feet) = rest.split_at(steps * NUM_JOINTS);
        assert_eq!(frames[FRAME_DIM..], frame(0.3).values());
        assert_eq!(torques[..NUM_JOINTS], [10.1; NUM_JOINTS]);
        let model = estimator_kinematics().unwrap();
        assert_eq!(feet[..FEET_DIM], level_feet(&model, &frame(0.1)));
        assert_eq!(feet[FEET_DIM..], level_feet(&model, &frame(0.3)));
        // Standing in the default pose, the feet hang about half a metre under the base.
        let standing = level_feet(&model, &frame(0.0));
        assert!(standing.chunks(3).all(|f| (-0.7..-0.4).contains(&f[2])), "{standing:?}");
    }

    #[test]
    fn the_filter_ignores_blips_and_near_ties_and_follows_a_lasting_change() {
        let mut f = ClassFilter::new(0.1, 0.2).unwrap();
        let dt = 0.02;
        assert_eq!(f.update(&onehot(TerrainClass::Flat), 0.0).unwrap(), TerrainClass::Flat, "the first estimate decides at once");
        // One wrong step: no change.
        assert_eq!(f.update(&onehot(TerrainClass::Boxes), dt).unwrap(), TerrainClass::Flat);
        // A near tie that keeps flipping: no change either.
        for k in 2..40 {
            let p = if k % 2 == 0 { [0.45, 0.0, 0.0, 0.0, 0.55] } else { [0.55, 0.0, 0.0, 0.0, 0.45] };
            assert_eq!(f.update(&p, k as f64 * dt).unwrap(), TerrainClass::Flat, "step {k}");
        }
        // Settled on flat again, a lasting change is taken after tau * ln(2 / (1 - h))
        // ~ 0.09 s, i.e. 5 steps.
        for k in 40..60 {
            f.update(&onehot(TerrainClass::Flat), k as f64 * dt).unwrap();
        }
        let t0 = 60.0 * dt;
        let switched = (0..20).find(|&k| f.update(&onehot(TerrainClass::Boxes), t0 + k as f64 * dt).unwrap() == TerrainClass::Boxes);
        assert!(matches!(switched, Some(3..=6)), "{switched:?}");
        // Bad input is refused and changes nothing.
        assert!(f.update(&[0.2; 4], 2.0).is_err());
        assert!(f.update(&[f32::NAN, 0.0, 0.0, 0.0, 1.0], 2.0).is_err());
        assert!(f.update(&[0.5, 0.5, 0.5, 0.0, 0.0], 2.0).is_err());
        assert_eq!(f.current(), Some(TerrainClass::Boxes));
        // Time going back starts over: the next estimate decides at once.
        assert_eq!(f.update(&onehot(TerrainClass::Waves), 0.0).unwrap(), TerrainClass::Waves);
        // No smoothing and no hysteresis: the most probable class of each step.
        let mut raw = ClassFilter::new(0.0, 0.0).unwrap();
        for (k, c) in [TerrainClass::Flat, TerrainClass::Boxes, TerrainClass::Flat].into_iter().enumerate() {
            assert_eq!(raw.update(&onehot(c), k as f64 * dt).unwrap(), c);
        }
        assert!(ClassFilter::new(f64::NAN, 0.2).is_err() && ClassFilter::new(0.1, 1.0).is_err());
    }

    #[test]
    fn an_estimate_under_the_minimum_confidence_is_unsure_and_a_clear_one_is_not() {
        let mut f = ClassFilter::new(0.0, 0.2).unwrap().with_min_confidence(0.7).unwrap();
        assert!(!f.confident(), "no estimate yet: nothing to be sure of");
        f.update(&onehot(TerrainClass::Boxes), 0.0).unwrap();
        assert!(f.confident());
        // Boxes still leads (no other class by 0.2), but at 0.5 it is not sure.
        assert_eq!(f.update(&[0.0, 0.0, 0.0, 0.5, 0.5], 0.02).unwrap(), TerrainClass::Boxes);
        assert!(!f.confident());
        f.update(&[0.0, 0.0, 0.0, 0.25, 0.75], 0.04).unwrap();
        assert!(f.confident());
        // The default acts on every estimate; out-of-range confidences are refused.
        let mut any = ClassFilter::new(0.0, 0.2).unwrap();
        any.update(&[0.2; TerrainClass::COUNT], 0.0).unwrap();
        assert!(any.confident());
        for bad in [f32::NAN, -0.1, 1.0] {
            assert!(ClassFilter::new(0.1, 0.2).unwrap().with_min_confidence(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn grouped_by_policy_the_filter_decides_between_the_policies_the_classes_select() {
        use crate::manifest::Contract;
        use loco_sim::ActuatorConfig;
        // The library v9's table: four classes run the generalist, boxes its specialist.
        let c = Contract::current(&ActuatorConfig::default());
        let mut m = Manifest::default();
        m.upsert(c.entry("boxes", "boxes", "boxes.onnx"));
        m.upsert(c.entry("generalist", "all", "generalist.onnx"));
        m.default_policy = Some("generalist".into());
        let groups = policy_groups(&m);
        assert_eq!(groups, [0, 0, 0, 0, 4], "flat, flat_oil, waves and stones select the default policy, boxes its own");
        m.selection.insert("waves".into(), "generalist".into());
        assert_eq!(policy_groups(&m), groups, "a table line naming the default policy changes nothing");

        // Three classes of one policy near a tie: unsure by class, sure by policy.
        let split = [0.4, 0.35, 0.25, 0.0, 0.0];
        let mut by_class = ClassFilter::new(0.0, 0.2).unwrap().with_min_confidence(0.7).unwrap();
        let mut by_policy = by_class.clone().grouped_by_policy(groups);
        assert_eq!(by_class.update(&split, 0.0).unwrap(), TerrainClass::Flat);
        assert!(!by_class.confident());
        assert_eq!(by_policy.update(&split, 0.0).unwrap(), TerrainClass::Flat, "the most probable class of the group in force");
        assert!(by_policy.confident());
        // Boxes against the rest: boxes' 0.45 is the most probable class, but the generalist's
        // group holds 0.55, so the group in force stays; the class moves inside it only by the hysteresis.
        assert_eq!(by_policy.update(&[0.2, 0.0, 0.0, 0.35, 0.45], 0.02).unwrap(), TerrainClass::Flat);
        assert_eq!(by_policy.update(&[0.1, 0.0, 0.0, 0.45, 0.45], 0.04).unwrap(), TerrainClass::SteppingStones);
        assert!(!by_policy.confident(), "the group in force holds 0.55");
        // A lasting lead of the boxes group takes over; back only by the hysteresis.
        assert_eq!(by_policy.update(&[0.0, 0.0, 0.0, 0.2, 0.8], 0.06).unwrap(), TerrainClass::Boxes);
        assert!(by_policy.confident());
        assert_eq!(by_policy.update(&[0.25, 0.0, 0.0, 0.2, 0.55], 0.08).unwrap(), TerrainClass::Boxes, "0.45 against 0.55");
        assert_eq!(by_policy.update(&[0.4, 0.0, 0.0, 0.25, 0.35], 0.10).unwrap(), TerrainClass::Flat, "0.65 against 0.35");
        // Each class its own group (the default), the filter is the one by class.
        let mut plain = ClassFilter::new(0.0, 0.2).unwrap().grouped_by_policy(std::array::from_fn(|i| i as u8));
        let mut classic = ClassFilter::new(0.0, 0.2).unwrap();
        for (k, p) in [[0.5, 0.5, 0.0, 0.0, 0.0], [0.2, 0.8, 0.0, 0.0, 0.0], [0.45, 0.0, 0.1, 0.0, 0.45], [0.0, 0.0, 0.0, 0.1, 0.9]]
            .iter()
            .enumerate()
        {
            assert_eq!(plain.update(p, k as f64).unwrap(), classic.update(p, k as f64).unwrap(), "step {k}");
        }
    }
}
