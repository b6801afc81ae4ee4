//! Terrain class -> policy (the manifest's `[selection]`, else the class's specialist),
//! with a dwell time so a noisy estimate cannot make the controller chatter between
//! policies.

use loco_sim::TerrainClass;

use crate::manifest::Manifest;

/// The selector's dwell time, s: a new class must be reported this long before its
/// specialist takes over. The selector node's default, and what `loco-eval track`, the
/// estimator's evaluation and training's handover episodes use, so all switch alike.
pub const DEFAULT_DWELL_S: f64 = 0.2;

#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    pub policy_index: usize,
    pub policy_name: String,
    /// The class the policy was chosen for; None when the estimate was lost
    /// ([`Selector::estimate_lost`]) or too unsure ([`Selector::estimate_uncertain`]).
    pub terrain: Option<TerrainClass>,
    /// True when the default policy serves because the class has no policy (neither named
    /// in the manifest's `[selection]` nor a specialist), the estimate was lost or it is too
    /// unsure. A generalist the `[selection]` names for the class is a choice, not a fallback.
    pub fallback: bool,
    /// True when the default policy serves because the (blind) estimate is too unsure to
    /// choose a specialist by ([`Selector::estimate_uncertain`]).
    pub uncertain: bool,
    pub switch_count: u32,
}

/// Picks the specialist for the estimated class once that class has been reported
/// continuously for `dwell_s`; before the first estimate it picks the default.
#[derive(Clone, Debug)]
pub struct Selector {
    manifest: Manifest,
    dwell_s: f64,
    current: Option<Selection>,
    candidate: Option<(TerrainClass, f64)>,
    switches: u32,
}

impl Selector {
    pub fn new(manifest: Manifest, dwell_s: f64) -> Result<Self, String> {
        if manifest.policies.is_empty() {
            return Err("the policy manifest lists no policies".into());
        }
        Ok(Self { manifest, dwell_s, current: None, candidate: None, switches: 0 })
    }

    pub fn current(&self) -> Option<&Selection> {
        self.current.as_ref()
    }

    /// The policy for `class` (the manifest's `[selection]`, else the class's specialist) and
    /// whether the default serves instead because there is none.
    fn choose(&self, class: TerrainClass) -> (usize, bool) {
        match self.manifest.named_policy_index(class) {
            Some(index) => (index, false),
            None => (self.default_policy(), true),
        }
    }

    /// The manifest's default policy, else its generalist, else its first: what serves
    /// before the first selection and after a lost estimate.
    pub fn default_policy(&self) -> usize {
        self.manifest.default_policy_index()
    }

    /// Feed one estimate at time `t` (s). Returns the new selection when it changed.
    pub fn update(&mut self, class: TerrainClass, t: f64) -> Option<&Selection> {
        // Before the first estimate, and after a lost one, the first estimate decides at
        // once. After an unsure one the dwell applies: a class the estimator has just become
        // sure of is the kind of noisy estimate the dwell is for.
        let first = self.current.as_ref().is_none_or(|c| c.terrain.is_none() && !c.uncertain);
        if !first && self.current.as_ref().unwrap().terrain == Some(class) {
            self.candidate = None;
            return None;
        }
        let since = match self.candidate {
            Some((c, since)) if c == class => since,
            _ => {
                self.candidate = Some((class, t));
                t
            }
        };
        if !first && t - since < self.dwell_s {
            return None;
        }
        self.candidate = None;
        let (index, fallback) = self.choose(class);
        self.select(index, Some(class), fallback, false);
        self.current.as_ref()
    }

    /// No estimate has arrived for too long (a dead or stalled estimator): the class under
    /// the feet is unknown, so the default policy (the generalist) serves until estimates
    /// return, when [`update`](Self::update) picks again (the first estimate switches at
    /// once: the dwell guards against a noisy estimate, not against a returning one).
    /// Returns the new selection when it changed.
    pub fn estimate_lost(&mut self) -> Option<&Selection> {
        if self.current.as_ref().is_some_and(|c| c.terrain.is_none() && !c.uncertain) {
            return None;
        }
        self.candidate = None;
        self.select(self.default_policy(), None, true, false);
        self.current.as_ref()
    }

    /// The (blind) estimate is too unsure to choose a specialist by (its smoothed
    /// probability under the filter's minimum confidence,
    /// [`ClassFilter::confident`](crate::estimate::ClassFilter::confident)): the default
    /// policy (the generalist, trained on every class) serves until the estimate is sure
    /// again, when [`update`](Self::update) picks after the dwell. A specialist on ground
    /// it was not trained for falls more often than the generalist does (docs/estimation.md,
    /// "Unsure estimates"). Returns the new selection when it changed.
    pub fn estimate_uncertain(&mut self) -> Option<&Selection> {
        if self.current.as_ref().is_some_and(|c| c.uncertain) {
            return None;
        }
        self.candidate = None;
        self.select(self.default_policy(), None, true, true);
        self.current.as_ref()
    }

    fn select(&mut self, index: usize, terrain: Option<TerrainClass>, fallback: bool, uncertain: bool) {
        let changed_policy = self.current.as_ref().map(|c| c.policy_index != index).unwrap_or(true);
        if changed_policy && self.current.is_some() {
            self.switches += 1;
        }
        self.current = Some(Selection {
            policy_index: index,
            policy_name: self.manifest.policies[index].name.clone(),
            terrain,
            fallback,
            uncertain,
            switch_count: self.switches,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::Contract;
    use loco_sim::ActuatorConfig;

    fn manifest() -> Manifest {
        let c = Contract::current(&ActuatorConfig::default());
        let mut m = Manifest::default();
        m.upsert(c.entry("flat", "flat", "flat.onnx"));
        m.upsert(c.entry("oil", "flat_oil", "oil.onnx"));
        m.upsert(c.entry("generalist", "all", "generalist.onnx"));
        m.default_policy = Some("generalist".into());
        m
    }

    #[test]
    fn dwell_suppresses_chatter_and_fallback_is_flagged() {
        let mut s = Selector::new(manifest(), 0.3).unwrap();
        assert_eq!(s.update(TerrainClass::Flat, 0.0).unwrap().policy_name, "flat");
        // A one-sample blip of oil does not switch.
        assert!(s.update(TerrainClass::FlatOil, 0.1).is_none());
        assert!(s.update(TerrainClass::Flat, 0.2).is_none());
        assert!(s.update(TerrainClass::FlatOil, 0.3).is_none());
        assert!(s.update(TerrainClass::FlatOil, 0.5).is_none());
        let sel = s.update(TerrainClass::FlatOil, 0.61).unwrap().clone();
        assert_eq!((sel.policy_name.as_str(), sel.switch_count, sel.fallback), ("oil", 1, false));
        // No waves specialist: the default (generalist) serves, flagged as fallback.
        s.update(TerrainClass::Waves, 1.0);
        let sel = s.update(TerrainClass::Waves, 1.4).unwrap();
        assert_eq!((sel.policy_name.as_str(), sel.fallback, sel.switch_count), ("generalist", true, 2));
    }

    #[test]
    fn a_lost_estimate_falls_back_to_the_default_and_the_next_estimate_picks_at_once() {
        let mut s = Selector::new(manifest(), 0.3).unwrap();
        assert_eq!(s.update(TerrainClass::FlatOil, 0.0).unwrap().policy_name, "oil");
        let sel = s.estimate_lost().unwrap().clone();
        assert_eq!((sel.policy_name.as_str(), sel.terrain, sel.fallback, sel.switch_count), ("generalist", None, true, 1));
        assert!(s.estimate_lost().is_none(), "lost once, reported once");
        // Estimates are back: no dwell, the specialist at once.
        let sel = s.update(TerrainClass::FlatOil, 5.0).unwrap();
        assert_eq!((sel.policy_name.as_str(), sel.terrain, sel.fallback, sel.switch_count), ("oil", Some(TerrainClass::FlatOil), false, 2));
    }

    #[test]
    fn an_unsure_estimate_hands_over_to_the_default_and_a_sure_one_takes_back_after_the_dwell() {
        let mut s = Selector::new(manifest(), 0.3).unwrap();
        assert_eq!(s.update(TerrainClass::FlatOil, 0.0).unwrap().policy_name, "oil");
        let sel = s.estimate_uncertain().unwrap().clone();
        assert_eq!((sel.policy_name.as_str(), sel.terrain, sel.fallback, sel.uncertain), ("generalist", None, true, true));
        assert!(s.estimate_uncertain().is_none(), "unsure once, reported once");
        // Sure again: the dwell applies, unlike after a lost estimate.
        assert!(s.update(TerrainClass::FlatOil, 1.0).is_none());
        assert!(s.update(TerrainClass::FlatOil, 1.2).is_none());
        let sel = s.update(TerrainClass::FlatOil, 1.31).unwrap();
        assert_eq!((sel.policy_name.as_str(), sel.uncertain, sel.switch_count), ("oil", false, 2));
        // Unsure before any selection: the default serves, with no switch counted.
        let mut s = Selector::new(manifest(), 0.3).unwrap();
        let sel = s.estimate_uncertain().unwrap();
        assert_eq!((sel.policy_name.as_str(), sel.switch_count), ("generalist", 0));
        // A lost estimate is not an unsure one: it is reported as lost.
        assert!(!s.estimate_lost().unwrap().uncertain);
    }

    #[test]
    fn the_manifest_s_selection_is_a_choice_not_a_fallback() {
        let mut m = manifest();
        m.selection.insert("flat".into(), "generalist".into());
        let mut s = Selector::new(m.clone(), 0.3).unwrap();
        let sel = s.update(TerrainClass::Flat, 0.0).unwrap().clone();
        assert_eq!((sel.policy_name.as_str(), sel.terrain, sel.fallback), ("generalist", Some(TerrainClass::Flat), false));
        // Oil is not named: its specialist. Waves neither named nor a specialist: a fallback.
        s.update(TerrainClass::FlatOil, 1.0);
        assert_eq!(s.update(TerrainClass::FlatOil, 1.4).unwrap().policy_name, "oil");
        s.update(TerrainClass::Waves, 2.0);
        let sel = s.update(TerrainClass::Waves, 2.4).unwrap();
        assert_eq!((sel.policy_name.as_str(), sel.fallback), ("generalist", true));
        // Without the table the flat specialist serves flat again.
        let mut s = Selector::new(m.specialists_only(), 0.3).unwrap();
        assert_eq!(s.update(TerrainClass::Flat, 0.0).unwrap().policy_name, "flat");
    }
}
