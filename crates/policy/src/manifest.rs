//! `policies/manifest.toml`: the policy library. One `[[policy]]` entry per ONNX
//! file, with everything needed to run it correctly: the observation layout, joint
//! order, action scale, default pose and PD gains it was trained with, the command
//! ranges it was trained on, and how it was produced (command, git revision).
//!
//! The optional `[selection]` table names the policy the selector runs on a class
//! (`boxes = "boxes"`, `waves = "generalist"`): a library is judged on the whole course,
//! and a specialist that walks its class no better than the generalist costs a handover at
//! each boundary and buys nothing (docs/training.md, "Library v9"). The table may name any
//! listed policy, another class's specialist included: the boxes specialist on the waves
//! before the box grid removes the handover there (docs/training.md, "Library v12"). A
//! class the table does not name runs its specialist, or without one the default policy.
//!
//! [`Contract`] is what a consumer (trainer, controller node) expects; loading a
//! policy whose entry differs fails with a message listing every difference.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use loco_sim::spec::{DEFAULT_JOINT_POS, JOINT_NAMES, NUM_JOINTS};
use loco_sim::{ActuatorConfig, TerrainClass};
use serde::{Deserialize, Serialize};

use crate::action::ACTION_SCALE;
use crate::error::{PolicyError, PolicyResult};
use crate::obs::{ACTION_DIM, OBS_DIM, OBS_LAYOUT};

/// The terrain a policy serves: one class (a specialist) or `all` (the generalist).
pub const GENERALIST_TERRAIN: &str = "all";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyEntry {
    pub name: String,
    /// Terrain class name (`flat`, `flat_oil`, ...) or `all`.
    pub terrain: String,
    /// ONNX file, relative to the manifest's directory.
    pub file: String,
    pub obs_layout: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub joint_order: Vec<String>,
    pub action_scale: f32,
    pub default_pose: Vec<f32>,
    pub kp: f32,
    pub kd: f32,
    /// Command ranges the policy was trained on (the curriculum's unlocked bounds).
    pub vx_range: [f32; 2],
    pub wz_range: [f32; 2],
    pub training_command: String,
    pub git_revision: String,
    #[serde(default)]
    pub iterations: u64,
    #[serde(default)]
    pub samples: u64,
    #[serde(default)]
    pub wall_clock_s: f64,
}

impl PolicyEntry {
    /// The terrain class served, or None for the generalist.
    pub fn terrain_class(&self) -> Option<TerrainClass> {
        TerrainClass::from_name(&self.terrain)
    }
    pub fn is_generalist(&self) -> bool {
        self.terrain == GENERALIST_TERRAIN
    }
    /// Clamp a command to the trained ranges.
    pub fn clamp_command(&self, vx: f32, wz: f32) -> (f32, f32) {
        (vx.clamp(self.vx_range[0], self.vx_range[1]), wz.clamp(self.wz_range[0], self.wz_range[1]))
    }
}

/// What a program running policies expects of them.
#[derive(Clone, Debug, PartialEq)]
pub struct Contract {
    pub obs_layout: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub joint_order: Vec<String>,
    pub action_scale: f32,
    pub default_pose: [f32; NUM_JOINTS],
    pub kp: f32,
    pub kd: f32,
}

impl Contract {
    /// This build's contract with the given actuator gains.
    pub fn current(actuator: &ActuatorConfig) -> Self {
        Self {
            obs_layout: OBS_LAYOUT.to_string(),
            obs_dim: OBS_DIM,
            action_dim: ACTION_DIM,
            joint_order: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            action_scale: ACTION_SCALE,
            default_pose: DEFAULT_JOINT_POS,
            kp: actuator.kp,
            kd: actuator.kd,
        }
    }

    /// Every way `entry` differs from this contract (empty: compatible).
    pub fn differences(&self, entry: &PolicyEntry) -> Vec<String> {
        let mut d = Vec::new();
        if entry.obs_layout != self.obs_layout {
            d.push(format!("observation layout: policy has '{}', expected '{}'", entry.obs_layout, self.obs_layout));
        }
        if entry.obs_dim != self.obs_dim {
            d.push(format!("observation size: policy has {}, expected {}", entry.obs_dim, self.obs_dim));
        }
        if entry.action_dim != self.action_dim {
            d.push(format!("action size: policy has {}, expected {}", entry.action_dim, self.action_dim));
        }
        if entry.joint_order != self.joint_order {
            let first = entry
                .joint_order
                .iter()
                .zip(&self.joint_order)
                .position(|(a, b)| a != b)
                .unwrap_or(entry.joint_order.len().min(self.joint_order.len()));
            d.push(format!(
                "joint order differs from position {first}: policy has [{}], expected [{}]",
                entry.joint_order.join(" "),
                self.joint_order.join(" ")
            ));
        }
        if (entry.action_scale - self.action_scale).abs() > 1e-6 {
            d.push(format!("action scale: policy has {}, expected {}", entry.action_scale, self.action_scale));
        }
        if entry.default_pose.len() != NUM_JOINTS || entry.default_pose.iter().zip(&self.default_pose).any(|(a, b)| (a - b).abs() > 1e-6) {
            d.push(format!("default pose: policy has {:?}, expected {:?}", entry.default_pose, self.default_pose));
        }
        if (entry.kp - self.kp).abs() > 1e-6 || (entry.kd - self.kd).abs() > 1e-6 {
            d.push(format!(
                "PD gains: policy trained with kp {} kd {}, this simulator runs kp {} kd {}",
                entry.kp, entry.kd, self.kp, self.kd
            ));
        }
        d
    }

    pub fn check(&self, entry: &PolicyEntry) -> PolicyResult<()> {
        let differences = self.differences(entry);
        if differences.is_empty() {
            Ok(())
        } else {
            Err(PolicyError::ContractMismatch { name: entry.name.clone(), differences })
        }
    }

    /// A manifest entry carrying this contract (the rest filled by the caller).
    pub fn entry(&self, name: &str, terrain: &str, file: &str) -> PolicyEntry {
        PolicyEntry {
            name: name.into(),
            terrain: terrain.into(),
            file: file.into(),
            obs_layout: self.obs_layout.clone(),
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            joint_order: self.joint_order.clone(),
            action_scale: self.action_scale,
            default_pose: self.default_pose.to_vec(),
            kp: self.kp,
            kd: self.kd,
            vx_range: [0.0, 0.0],
            wz_range: [0.0, 0.0],
            training_command: String::new(),
            git_revision: String::new(),
            iterations: 0,
            samples: 0,
            wall_clock_s: 0.0,
        }
    }
}

/// The blind terrain estimator of a library (`loco-train estimator --install`): an ONNX
/// classifier of the class under the feet from the last `window` proprioceptive frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorEntry {
    /// ONNX file, relative to the manifest's directory.
    pub file: String,
    /// What the estimator reads of each step ([`crate::obs::FrameLayout`]: the policy's
    /// frame, [`crate::obs::FRAME_LAYOUT`], or that and the joint torques).
    pub frame_layout: String,
    /// Frames per input, oldest first.
    pub window: usize,
    /// Policy steps (50 Hz) between two frames of the input: it spans
    /// `(window - 1) * stride + 1` steps.
    #[serde(default = "one")]
    pub stride: usize,
    /// Output order: class names, [`TerrainClass::ALL`] order.
    pub classes: Vec<String>,
    pub training_command: String,
    pub git_revision: String,
    /// Held-out accuracy over all rows when it was trained.
    #[serde(default)]
    pub held_out_accuracy: f64,
}

impl EstimatorEntry {
    /// The entry's frame layout (an unknown one is refused when the manifest loads).
    pub fn layout(&self) -> PolicyResult<crate::obs::FrameLayout> {
        crate::obs::FrameLayout::from_name(&self.frame_layout)
            .ok_or_else(|| PolicyError::ContractMismatch { name: self.file.clone(), differences: self.differences() })
    }
}

/// Longest estimator window accepted, frames (10 s at 50 Hz), and the largest stride.
pub const MAX_ESTIMATOR_WINDOW: usize = 500;
pub const MAX_ESTIMATOR_STRIDE: usize = 50;

fn one() -> usize {
    1
}

impl EstimatorEntry {
    /// Every way the entry differs from what this build reads (empty: compatible).
    pub fn differences(&self) -> Vec<String> {
        let mut d = Vec::new();
        if crate::obs::FrameLayout::from_name(&self.frame_layout).is_none() {
            let known: Vec<&str> = crate::obs::FrameLayout::ALL.iter().map(|l| l.name()).collect();
            d.push(format!("frame layout: estimator has '{}', this build reads '{}'", self.frame_layout, known.join("' or '")));
        }
        if !(1..=MAX_ESTIMATOR_WINDOW).contains(&self.window) {
            d.push(format!("window must be 1-{MAX_ESTIMATOR_WINDOW} frames, got {}", self.window));
        }
        if !(1..=MAX_ESTIMATOR_STRIDE).contains(&self.stride) {
            d.push(format!("stride must be 1-{MAX_ESTIMATOR_STRIDE} steps, got {}", self.stride));
        }
        let want: Vec<&str> = TerrainClass::ALL.iter().map(|c| c.name()).collect();
        if self.classes != want {
            d.push(format!("classes: estimator has [{}], expected [{}]", self.classes.join(", "), want.join(", ")));
        }
        d
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Policy used for a class with no specialist (the generalist when shipped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub default_policy: Option<String>,
    /// Class name -> the policy the selector runs there (a specialist of that class or a
    /// generalist); a class not named runs its specialist ([`Manifest::policy_for`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub selection: BTreeMap<String, String>,
    #[serde(default, rename = "policy")]
    pub policies: Vec<PolicyEntry>,
    /// The blind terrain estimator, if the library has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimator: Option<EstimatorEntry>,
    /// Directory the manifest lives in (policy files are relative to it).
    #[serde(skip)]
    pub dir: PathBuf,
}

impl Manifest {
    pub fn load(path: &Path) -> PolicyResult<Self> {
        let err = |msg: String| PolicyError::Manifest { path: path.display().to_string(), msg };
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        let mut m: Manifest = toml::from_str(&text).map_err(|e| err(format!("not a valid manifest: {e}")))?;
        m.dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        m.validate().map_err(err)?;
        Ok(m)
    }

    /// Load, or an empty manifest in `path`'s directory if the file does not exist.
    pub fn load_or_empty(path: &Path) -> PolicyResult<Self> {
        if path.exists() {
            Self::load(path)
        } else {
            Ok(Manifest { dir: path.parent().map(Path::to_path_buf).unwrap_or_default(), ..Default::default() })
        }
    }

    fn validate(&self) -> Result<(), String> {
        for (i, p) in self.policies.iter().enumerate() {
            if self.policies[..i].iter().any(|q| q.name == p.name) {
                return Err(format!("policy name '{}' appears twice", p.name));
            }
            // clamp() panics on min > max or NaN bounds: a bad range is a manifest error.
            for (what, r) in [("vx_range", p.vx_range), ("wz_range", p.wz_range)] {
                if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]) {
                    return Err(format!("policy '{}': {what} must be [min, max] with finite min <= max, got {r:?}", p.name));
                }
            }
            if let Some(q) = self.policies[..i].iter().find(|q| q.terrain == p.terrain && q.terrain_class().is_some()) {
                return Err(format!(
                    "policies '{}' and '{}' both claim terrain '{}': the selector would never run '{}'; give each class one \
                     specialist (`loco-train export --terrain CLASS` sets the class an exported policy serves)",
                    q.name, p.name, p.terrain, p.name
                ));
            }
            if p.terrain != GENERALIST_TERRAIN && TerrainClass::from_name(&p.terrain).is_none() {
                return Err(format!(
                    "policy '{}': unknown terrain '{}' (expected one of {} or '{GENERALIST_TERRAIN}')",
                    p.name,
                    p.terrain,
                    TerrainClass::ALL.map(|c| c.name()).join(", ")
                ));
            }
        }
        if let Some(d) = &self.default_policy {
            if self.get(d).is_none() {
                return Err(format!("default_policy '{d}' is not a listed policy"));
            }
        }
        for (class, name) in &self.selection {
            if TerrainClass::from_name(class).is_none() {
                return Err(format!(
                    "[selection]: unknown terrain class '{class}' (expected one of {})",
                    TerrainClass::ALL.map(|c| c.name()).join(", ")
                ));
            }
            if self.get(name).is_none() {
                return Err(format!("[selection] {class} = '{name}': not a listed policy ({})", self.names().join(", ")));
            }
        }
        if let Some(e) = &self.estimator {
            let d = e.differences();
            if !d.is_empty() {
                return Err(format!("[estimator] does not match this build: {}", d.join("; ")));
            }
        }
        Ok(())
    }

    pub fn get(&self, name: &str) -> Option<&PolicyEntry> {
        self.policies.iter().find(|p| p.name == name)
    }
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.policies.iter().position(|p| p.name == name)
    }
    /// The default policy, else the first generalist, else the first policy: what the
    /// selector serves before the first selection, after a lost or an unsure estimate, and
    /// on a class with no policy.
    pub fn default_policy_index(&self) -> usize {
        let default = self.default_policy.as_deref().and_then(|d| self.index_of(d));
        let generalist = self.policies.iter().position(|p| p.is_generalist());
        default.or(generalist).unwrap_or(0)
    }

    /// The index of the policy the library names for `class`: the table's, else the class's
    /// specialist; `None` when it names none (the default policy then serves).
    pub fn named_policy_index(&self, class: TerrainClass) -> Option<usize> {
        self.policy_for(class).and_then(|p| self.index_of(&p.name))
    }

    /// The index of the policy the selector runs on `class`: the one the library names for
    /// it, else the default policy.
    pub fn policy_index_for(&self, class: TerrainClass) -> usize {
        self.named_policy_index(class).unwrap_or_else(|| self.default_policy_index())
    }

    pub fn file_path(&self, entry: &PolicyEntry) -> PathBuf {
        self.dir.join(&entry.file)
    }

    /// The estimator entry, or an error that says how to get one.
    pub fn estimator(&self) -> PolicyResult<&EstimatorEntry> {
        self.estimator.as_ref().ok_or_else(|| PolicyError::Manifest {
            path: self.dir.join("manifest.toml").display().to_string(),
            msg: "has no [estimator]: train one with `loco-train estimator --install` (docs/estimation.md)".into(),
        })
    }

    fn names(&self) -> Vec<&str> {
        self.policies.iter().map(|p| p.name.as_str()).collect()
    }

    /// The policy the selector runs on a class: the `[selection]` table's choice, else the
    /// class's specialist; None when neither exists (the default policy serves, flagged as a
    /// fallback).
    pub fn policy_for(&self, class: TerrainClass) -> Option<&PolicyEntry> {
        match self.selection.get(class.name()) {
            Some(name) => self.get(name),
            None => self.specialist_for(class),
        }
    }

    /// What the selector runs on each class, as logs and reports print it:
    /// `flat -> generalist, ..., boxes -> boxes` (`default` where the default policy serves).
    pub fn selection_summary(&self) -> String {
        let rows: Vec<String> = TerrainClass::ALL
            .iter()
            .map(|&c| format!("{} -> {}", c.name(), self.policy_for(c).map_or("default", |p| p.name.as_str())))
            .collect();
        rows.join(", ")
    }

    /// This library with its `[selection]` table dropped: every class runs its specialist,
    /// the paper's selection (`loco-eval track --controller selector_specialists`, the
    /// selector node's `selection: specialists`).
    pub fn specialists_only(&self) -> Self {
        Self { selection: BTreeMap::new(), ..self.clone() }
    }

    /// The specialist for a class, if the library has one.
    pub fn specialist_for(&self, class: TerrainClass) -> Option<&PolicyEntry> {
        self.policies.iter().find(|p| p.terrain_class() == Some(class))
    }

    /// Insert or replace an entry by name.
    pub fn upsert(&mut self, entry: PolicyEntry) {
        match self.policies.iter_mut().find(|p| p.name == entry.name) {
            Some(p) => *p = entry,
            None => self.policies.push(entry),
        }
    }

    /// Write atomically (temp file + rename): a crash never leaves half a manifest.
    pub fn save(&self, path: &Path) -> PolicyResult<()> {
        let err = |msg: String| PolicyError::Manifest { path: path.display().to_string(), msg };
        self.validate().map_err(err)?;
        let text = toml::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        let header = "# Policy library: one [[policy]] per ONNX file. Written by `loco-train export`;\n\
                      # the controller checks each entry's contract (layout, joints, scale, pose, gains) at load.\n\
                      # [selection]: the policy the selector runs on each class it names (any listed policy);\n\
                      # a class it does not name runs its specialist (docs/training.md).\n\n";
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, format!("{header}{text}")).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contract_lists_every_difference() {
        let c = Contract::current(&ActuatorConfig::default());
        let mut e = c.entry("flat", "flat", "flat.onnx");
        assert!(c.differences(&e).is_empty());
        e.joint_order.swap(0, 1);
        e.kp = 40.0;
        e.obs_dim = 48;
        let d = c.differences(&e);
        assert_eq!(d.len(), 3, "{d:?}");
        let msg = c.check(&e).unwrap_err().to_string();
        assert!(msg.contains("joint order differs from position 0"), "{msg}");
        assert!(msg.contains("kp 40"), "{msg}");
        assert!(msg.contains("observation size: policy has 48"), "{msg}");
    }

    #[test]
    fn manifest_roundtrip_and_validation() {
        let dir = std::env::temp_dir().join(format!("manifest-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("manifest.toml");
        let c = Contract::current(&ActuatorConfig::default());
        let mut m = Manifest::load_or_empty(&path).unwrap();
        m.upsert(c.entry("flat", "flat", "flat.onnx"));
        m.upsert(c.entry("generalist", "all", "generalist.onnx"));
        m.default_policy = Some("generalist".into());
        m.save(&path).unwrap();
        let back = Manifest::load(&path).unwrap();
        assert_eq!(back.policies, m.policies);
        assert_eq!(back.specialist_for(TerrainClass::Flat).unwrap().name, "flat");
        std::fs::write(&path, "[[policy]]\nname = 'x'\n").unwrap();
        let e = Manifest::load(&path).unwrap_err().to_string();
        assert!(e.contains("not a valid manifest"), "{e}");
        let mut bad = m.clone();
        bad.policies[0].terrain = "lava".into();
        assert!(bad.save(&path).unwrap_err().to_string().contains("unknown terrain 'lava'"));
        // A range whose min > max or NaN would panic in clamp_command: refused at load
        // (written past save(), which refuses it too).
        for (vx, wz) in [([1.5, -1.5], [0.0, 0.0]), ([0.0, 0.0], [f32::NAN, 1.0])] {
            let mut bad = m.clone();
            bad.policies[0].vx_range = vx;
            bad.policies[0].wz_range = wz;
            assert!(bad.save(&path).is_err());
            std::fs::write(&path, toml::to_string(&bad).unwrap()).unwrap();
            let e = Manifest::load(&path).unwrap_err().to_string();
            assert!(e.contains("finite min <= max") && e.contains("policy 'flat'"), "{e}");
        }
        // Two specialists for one class: the selector would run only the first.
        let mut twice = m.clone();
        twice.upsert(c.entry("flat_copy", "flat", "flat_copy.onnx"));
        assert!(twice.save(&path).is_err());
        std::fs::write(&path, toml::to_string(&twice).unwrap()).unwrap();
        let e = Manifest::load(&path).unwrap_err().to_string();
        assert!(e.contains("'flat' and 'flat_copy' both claim terrain 'flat'") && e.contains("--terrain"), "{e}");
        // Generalists are not specialists: two of them are allowed.
        let mut two_generalists = m.clone();
        two_generalists.upsert(c.entry("generalist_b", "all", "generalist_b.onnx"));
        two_generalists.save(&path).unwrap();
        // The estimator entry round-trips, and one this build cannot read is refused.
        let mut with = m.clone();
        with.estimator = Some(EstimatorEntry {
            file: "estimator/terrain_estimator.onnx".into(),
            frame_layout: crate::obs::FRAME_LAYOUT.into(),
            window: 15,
            stride: 1,
            classes: TerrainClass::ALL.iter().map(|c| c.name().to_string()).collect(),
            training_command: "loco-train estimator".into(),
            git_revision: String::new(),
            held_out_accuracy: 0.9,
        });
        with.save(&path).unwrap();
        assert_eq!(Manifest::load(&path).unwrap().estimator, with.estimator);
        // Both frame layouts are read; another is refused, naming the two.
        with.estimator.as_mut().unwrap().frame_layout = crate::obs::FRAME_LAYOUT_WITH_TORQUES.into();
        with.save(&path).unwrap();
        let back = Manifest::load(&path).unwrap();
        assert_eq!(back.estimator().unwrap().layout().unwrap(), crate::obs::FrameLayout::ProprioAndTorques);
        with.estimator.as_mut().unwrap().frame_layout = "anymal_d.proprio40.v9".into();
        std::fs::write(&path, toml::to_string(&with).unwrap()).unwrap();
        let e = Manifest::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("'anymal_d.proprio40.v9'")
                && e.contains(crate::obs::FRAME_LAYOUT)
                && e.contains(crate::obs::FRAME_LAYOUT_WITH_TORQUES),
            "{e}"
        );
        with.estimator.as_mut().unwrap().frame_layout = crate::obs::FRAME_LAYOUT.into();
        with.estimator.as_mut().unwrap().classes.swap(0, 1);
        with.estimator.as_mut().unwrap().window = 0;
        std::fs::write(&path, toml::to_string(&with).unwrap()).unwrap();
        let e = Manifest::load(&path).unwrap_err().to_string();
        assert!(e.contains("[estimator]") && e.contains("window must be") && e.contains("classes: estimator has [flat_oil, flat"), "{e}");
        assert!(m.estimator().unwrap_err().to_string().contains("loco-train estimator --install"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_selection_table_overrides_the_specialist_and_is_checked() {
        let dir = std::env::temp_dir().join(format!("manifest-selection-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("manifest.toml");
        let c = Contract::current(&ActuatorConfig::default());
        let mut m = Manifest::default();
        for (name, terrain) in [("flat", "flat"), ("boxes", "boxes"), ("generalist", "all")] {
            m.upsert(c.entry(name, terrain, &format!("{name}.onnx")));
        }
        m.default_policy = Some("generalist".into());
        m.selection.insert("flat".into(), "generalist".into());
        m.selection.insert("boxes".into(), "boxes".into());
        m.save(&path).unwrap();
        let back = Manifest::load(&path).unwrap();
        assert_eq!(back.selection, m.selection);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("[selection]\nboxes = \"boxes\"\nflat = \"generalist\""), "{text}");
        let name = |m: &Manifest, c| m.policy_for(c).map(|p| p.name.clone());
        assert_eq!(name(&back, TerrainClass::Flat).as_deref(), Some("generalist"), "the table's choice");
        assert_eq!(name(&back, TerrainClass::Boxes).as_deref(), Some("boxes"));
        assert_eq!(name(&back, TerrainClass::Waves), None, "neither named nor a specialist");
        let plain = back.specialists_only();
        assert!(plain.selection.is_empty() && plain.policies == back.policies);
        assert_eq!(name(&plain, TerrainClass::Flat).as_deref(), Some("flat"), "without the table, the specialist");
        // Another class's specialist is a choice the table may make.
        std::fs::write(&path, text.replace("[selection]\n", "[selection]\nwaves = \"boxes\"\n")).unwrap();
        let other = Manifest::load(&path).unwrap();
        assert_eq!(name(&other, TerrainClass::Waves).as_deref(), Some("boxes"));
        assert_eq!(other.policy_index_for(TerrainClass::Waves), other.policy_index_for(TerrainClass::Boxes));
        assert_eq!(other.policy_index_for(TerrainClass::SteppingStones), other.default_policy_index(), "no policy: the default");
        // Every bad line is refused at load, naming the line and what to do.
        for (line, want) in [
            ("lava = \"generalist\"", "unknown terrain class 'lava'"),
            ("waves = \"gone\"", "[selection] waves = 'gone': not a listed policy (flat, boxes, generalist)"),
        ] {
            let bad = text.replace("[selection]\n", &format!("[selection]\n{line}\n"));
            std::fs::write(&path, bad).unwrap();
            let e = Manifest::load(&path).unwrap_err().to_string();
            assert!(e.contains(want), "{line}: {e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
