//! The policy step, once: what one robot's policy remembers between steps (the
//! observation history and the previous action) and how an action becomes PD targets.
//!
//! ```text
//! observe(frame) -> write_input(command) -> [inference, done by the caller: batched
//! or not, ONNX or the training network] -> act(action) -> PD targets
//! ```
//! Training (`loco-train`'s task), `play`, both evaluations (`loco-eval` sweep and track)
//! and the `controller` node all run this type, so an observation or an action mapping
//! cannot differ between them.

use loco_sim::spec::NUM_JOINTS;

use crate::action::ActionMapping;
use crate::error::PolicyResult;
use crate::obs::{Command, ObservationHistory, ProprioFrame};

/// One robot's policy memory: the 15-frame history and the last action taken.
#[derive(Clone, Debug, Default)]
pub struct PolicyStep {
    history: ObservationHistory,
    prev_action: [f32; NUM_JOINTS],
}

impl PolicyStep {
    /// A new episode whose first state is `first`: the history is filled with it and
    /// the previous action is zero.
    pub fn new(first: &ProprioFrame) -> Self {
        let mut s = Self::default();
        s.observe(first);
        s
    }

    /// Start over (a reset episode, a restarted simulator): forget the history and the
    /// previous action; the next `observe` fills the whole history.
    pub fn reset(&mut self) {
        self.history.reset();
        self.prev_action = [0.0; NUM_JOINTS];
    }

    /// Whether any state has been observed since the last reset.
    pub fn is_empty(&self) -> bool {
        self.history.is_empty()
    }

    /// The state after a step (or the first one of an episode).
    pub fn observe(&mut self, frame: &ProprioFrame) {
        self.history.push(frame);
    }

    /// Write the 509-value policy input for `command` into `out` (one row of a batch).
    pub fn write_input(&self, command: Command, out: &mut [f32]) {
        self.history.write_input(command, &self.prev_action, out);
    }

    /// The 509-value policy input for `command`.
    pub fn input(&self, command: Command) -> Vec<f32> {
        self.history.input(command, &self.prev_action)
    }

    /// Take the policy's `action`: the PD targets, with the action remembered as the
    /// previous one. A wrongly sized or non-finite action is an error and changes nothing
    /// (the caller holds the pose).
    pub fn act(&mut self, action: &[f32], mapping: &ActionMapping) -> PolicyResult<[f32; NUM_JOINTS]> {
        let targets = mapping.targets(action)?;
        self.prev_action.copy_from_slice(action);
        Ok(targets)
    }

    /// [`Self::act`] for an action known to be finite and of the right size (the
    /// training hot loop, whose actions come from its own network).
    pub fn act_unchecked(&mut self, action: [f32; NUM_JOINTS], mapping: &ActionMapping) -> [f32; NUM_JOINTS] {
        self.prev_action = action;
        mapping.targets_unchecked(&action)
    }

    pub fn prev_action(&self) -> &[f32; NUM_JOINTS] {
        &self.prev_action
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obs::tests::frame;
    use crate::obs::OBS_DIM;
    use loco_sim::spec::DEFAULT_JOINT_POS;

    fn mapping() -> ActionMapping {
        ActionMapping { scale: 0.5, default_pose: DEFAULT_JOINT_POS, lower: [-10.0; NUM_JOINTS], upper: [10.0; NUM_JOINTS] }
    }

    #[test]
    fn an_action_becomes_targets_and_the_next_input_s_previous_action() {
        let mut p = PolicyStep::new(&frame(0.0));
        let a = [0.2f32; NUM_JOINTS];
        let t = p.act(&a, &mapping()).unwrap();
        assert_eq!(t[0], DEFAULT_JOINT_POS[0] + 0.1);
        let obs = p.input(Command { vx: 1.0, wz: -0.5 });
        assert_eq!(obs.len(), OBS_DIM);
        assert_eq!(&obs[OBS_DIM - NUM_JOINTS..], &a);
        assert_eq!(obs[OBS_DIM - NUM_JOINTS - 2..OBS_DIM - NUM_JOINTS], [1.0, -0.5]);
    }

    #[test]
    fn a_bad_action_is_an_error_and_changes_nothing() {
        let mut p = PolicyStep::new(&frame(0.0));
        p.act(&[0.1; NUM_JOINTS], &mapping()).unwrap();
        let mut bad = [0.3; NUM_JOINTS];
        bad[4] = f32::NAN;
        assert!(p.act(&bad, &mapping()).is_err());
        assert!(p.act(&[0.3; 5], &mapping()).is_err());
        assert_eq!(p.prev_action(), &[0.1; NUM_JOINTS]);
    }

    #[test]
    fn reset_forgets_history_and_previous_action() {
        let mut p = PolicyStep::new(&frame(0.0));
        p.observe(&frame(0.7));
        p.act(&[0.1; NUM_JOINTS], &mapping()).unwrap();
        p.reset();
        assert!(p.is_empty());
        p.observe(&frame(0.3));
        assert_eq!(p.input(Command::default()), PolicyStep::new(&frame(0.3)).input(Command::default()));
    }
}
