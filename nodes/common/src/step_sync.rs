//! Step synchronisation: the simulator publishes `/joint_states`, `/imu` and `/odom` per
//! step with the same stamp; the controller answers each step once, with the newest
//! state that is complete (or whose `/imu`/`/odom` did not come within the timeout).
//!
//! Robust to what a running graph does: a re-published state is not answered twice; a
//! simulator restarted (steps back to 0) or one message with a far-future stamp does not
//! stall the controller for good (a step more than [`RESTART_WINDOW`] behind the last
//! answered one is a restart, reported so the caller can reset its policy memory);
//! entries that never complete are dropped after [`STALE_AFTER`], and at most
//! [`MAX_PENDING`] steps are kept.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// A step this far behind the last answered one means the simulator restarted.
pub const RESTART_WINDOW: u64 = 50;
/// Pending entries older than this are dropped (their step will never complete).
pub const STALE_AFTER: Duration = Duration::from_secs(2);
/// At most this many steps wait for their messages.
pub const MAX_PENDING: usize = 256;

#[derive(Debug)]
struct Pending<J, I, O> {
    joints: Option<J>,
    imu: Option<I>,
    odom: Option<O>,
    since: Instant,
}

/// A step to answer: its joint state, and its /imu and /odom where they came in time.
#[derive(Debug, PartialEq)]
pub struct ReadyStep<J, I, O> {
    pub step: u64,
    pub joints: J,
    pub imu: Option<I>,
    pub odom: Option<O>,
    /// The step went back by more than RESTART_WINDOW from the last answered one: the
    /// simulator restarted (or the last answered stamp was bogus). Reset the policy's
    /// history before answering.
    pub restarted_from: Option<u64>,
}

#[derive(Debug)]
pub struct StepSync<J, I, O> {
    pending: BTreeMap<u64, Pending<J, I, O>>,
    answered: Option<u64>,
    /// How long a joint state waits for its /imu and /odom.
    timeout: Duration,
}

impl<J, I, O> StepSync<J, I, O> {
    pub fn new(timeout: Duration) -> Self {
        Self { pending: BTreeMap::new(), answered: None, timeout }
    }

    fn entry(&mut self, step: u64, now: Instant) -> &mut Pending<J, I, O> {
        self.pending.entry(step).or_insert_with(|| Pending { joints: None, imu: None, odom: None, since: now })
    }

    pub fn joints(&mut self, step: u64, msg: J, now: Instant) {
        self.entry(step, now).joints = Some(msg);
        self.bound(now);
    }
    pub fn imu(&mut self, step: u64, msg: I, now: Instant) {
        self.entry(step, now).imu = Some(msg);
        self.bound(now);
    }
    pub fn odom(&mut self, step: u64, msg: O, now: Instant) {
        self.entry(step, now).odom = Some(msg);
        self.bound(now);
    }

    /// Drop stale entries, then the oldest ones beyond MAX_PENDING.
    fn bound(&mut self, now: Instant) {
        self.pending.retain(|_, v| now.duration_since(v.since) <= STALE_AFTER);
        while self.pending.len() > MAX_PENDING {
            self.pending.pop_first();
        }
    }

    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    /// The newest step that is ready (complete, or its joint state waited past the
    /// timeout), if any; older pending steps are superseded and dropped. A step already
    /// answered (a re-publication) is dropped and `None` returned.
    pub fn next(&mut self, now: Instant) -> Option<ReadyStep<J, I, O>> {
        let timeout = self.timeout;
        let step = *self
            .pending
            .iter()
            .rev()
            .find(|(_, v)| v.joints.is_some() && ((v.imu.is_some() && v.odom.is_some()) || now.duration_since(v.since) > timeout))?
            .0;
        let v = self.pending.remove(&step).unwrap();
        self.pending.retain(|k, _| *k > step);
        let restarted_from = match self.answered {
            Some(a) if step + RESTART_WINDOW < a => Some(a),
            Some(a) if step <= a => return None, // already answered: a re-published state
            _ => None,
        };
        if restarted_from.is_some() {
            // Steps kept from before the restart are newer by number but older in time.
            self.pending.clear();
        }
        Some(ReadyStep { step, joints: v.joints.unwrap(), imu: v.imu, odom: v.odom, restarted_from })
    }

    /// Record that `step` was answered (targets published).
    pub fn answered(&mut self, step: u64) {
        self.answered = Some(step);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Sync = StepSync<u64, u64, u64>;

    fn full(s: &mut Sync, step: u64, now: Instant) {
        s.joints(step, step, now);
        s.imu(step, step, now);
        s.odom(step, step, now);
    }

    /// Answer every ready step; the steps answered.
    fn run(s: &mut Sync, now: Instant) -> Vec<u64> {
        let mut out = Vec::new();
        while let Some(r) = s.next(now) {
            s.answered(r.step);
            out.push(r.step);
        }
        out
    }

    #[test]
    fn answers_the_newest_complete_step_once() {
        let t = Instant::now();
        let mut s = Sync::new(Duration::from_millis(100));
        full(&mut s, 1, t);
        full(&mut s, 2, t);
        s.joints(3, 3, t); // incomplete, not timed out
        assert_eq!(run(&mut s, t), vec![2]);
        full(&mut s, 2, t); // re-published
        assert_eq!(run(&mut s, t), Vec::<u64>::new());
        s.imu(3, 3, t);
        s.odom(3, 3, t);
        assert_eq!(run(&mut s, t), vec![3]);
    }

    #[test]
    fn a_joint_state_without_imu_is_answered_after_the_timeout() {
        let t = Instant::now();
        let mut s = Sync::new(Duration::from_millis(100));
        s.joints(7, 7, t);
        assert!(s.next(t + Duration::from_millis(50)).is_none());
        let r = s.next(t + Duration::from_millis(150)).unwrap();
        assert_eq!((r.step, r.imu, r.odom), (7, None, None));
    }

    #[test]
    fn a_restarted_simulator_is_answered_and_reported() {
        let t = Instant::now();
        let mut s = Sync::new(Duration::from_millis(100));
        for k in 1..=500 {
            full(&mut s, k, t);
            run(&mut s, t);
        }
        full(&mut s, 0, t);
        let r = s.next(t).expect("step 0 after a restart is answered");
        assert_eq!((r.step, r.restarted_from), (0, Some(500)));
        s.answered(0);
        full(&mut s, 1, t);
        assert_eq!(run(&mut s, t), vec![1]);
    }

    #[test]
    fn one_far_future_stamp_does_not_stall_the_controller() {
        let t = Instant::now();
        let mut s = Sync::new(Duration::from_millis(100));
        full(&mut s, 10, t);
        run(&mut s, t);
        full(&mut s, 1_000_000_000, t);
        assert_eq!(run(&mut s, t), vec![1_000_000_000]);
        full(&mut s, 11, t);
        let r = s.next(t).expect("the normal stream resumes");
        assert_eq!((r.step, r.restarted_from), (11, Some(1_000_000_000)));
        s.answered(11);
        full(&mut s, 12, t);
        assert_eq!(run(&mut s, t), vec![12]);
    }

    #[test]
    fn steps_that_never_complete_do_not_accumulate() {
        let t = Instant::now();
        let mut s = Sync::new(Duration::from_millis(100));
        // /imu for stamps whose joint state never comes, at 50 Hz for 10 s.
        for k in 0..500u64 {
            s.imu(k, k, t + Duration::from_millis(20 * k));
        }
        assert!(s.pending_len() <= 101, "{} pending", s.pending_len());
        for k in 0..1000u64 {
            s.imu(10_000 + k, k, t + Duration::from_millis(10_000));
        }
        assert_eq!(s.pending_len(), MAX_PENDING);
    }
}
