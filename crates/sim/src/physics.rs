//! Solver settings and collision groups: the knobs that decide speed and contact fidelity.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::spec::PHYSICS_DT;

// Collision groups. Robots collide with the ground only (one robot per world, no
// self-collision: as in Isaac Lab's default). The ground is solid for every link, except
// over waves with the analytic foot contact on (`SolverSettings::analytic_wave_feet`):
// there the feet meet the analytic surface and the other links the heightfield.
const GROUND: Group = Group::GROUP_1;
const LINK: Group = Group::GROUP_2;
const FOOT: Group = Group::GROUP_3;
const WAVE_HEIGHTFIELD: Group = Group::GROUP_4;
const WAVE_SURFACE: Group = Group::GROUP_5;

/// Ground colliders that every robot link meets.
pub fn ground_groups() -> InteractionGroups {
    InteractionGroups::new(GROUND, LINK.union(FOOT), InteractionTestMode::And)
}
/// A waves heightfield: every link, or every link but the feet when they have the
/// analytic surface instead.
pub fn wave_heightfield_groups(feet_too: bool) -> InteractionGroups {
    InteractionGroups::new(WAVE_HEIGHTFIELD, if feet_too { LINK.union(FOOT) } else { LINK }, InteractionTestMode::And)
}
/// The analytic wave surface (`crate::wave_contact`): the feet only.
pub fn wave_surface_groups() -> InteractionGroups {
    InteractionGroups::new(WAVE_SURFACE, FOOT, InteractionTestMode::And)
}
/// A robot link other than a foot.
pub fn robot_groups() -> InteractionGroups {
    InteractionGroups::new(LINK, GROUND.union(WAVE_HEIGHTFIELD), InteractionTestMode::And)
}
/// A foot sphere.
pub fn foot_groups() -> InteractionGroups {
    InteractionGroups::new(FOOT, GROUND.union(WAVE_HEIGHTFIELD).union(WAVE_SURFACE), InteractionTestMode::And)
}

/// Contact solver configuration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverSettings {
    pub solver_iterations: usize,
    pub internal_pgs_iterations: usize,
    pub stabilization_iterations: usize,
    /// One Coulomb cone per contact point (true) or rapier's default "simplified"
    /// model: one friction constraint per manifold plus a twist constraint.
    pub coulomb_friction: bool,
    pub contact_clustering: bool,
    /// Distance at which predictive contacts are created, m.
    pub prediction_distance: f32,
    /// rapier's continuous collision detection: since 0.36 every body that moves more than
    /// half its thinnest extent in a step is swept against the ground (a swinging shank
    /// qualifies). Off in `fast`, as in MuJoCo and Isaac Lab's PhysX defaults: at dt 5 ms
    /// a foot moves < 2.5 cm per step and the ground is never thinner than that.
    #[serde(default = "ccd_default")]
    pub ccd: bool,
    /// Broad-phase change-detection margin, m: candidate pairs are tracked from up to twice
    /// this distance, each costing a narrow-phase query per step. rapier's 4 cm kept the
    /// swinging shanks in GJK against the ground for most of a trot (~8% of a step);
    /// 1 cm finds the same contacts (docs/sim.md, "Solver settings").
    #[serde(default = "broad_phase_margin_default")]
    pub broad_phase_margin: f32,
    /// The multibody's Coriolis and gyroscopic forces semi-implicit (rapier's default: a
    /// second, non-symmetric mass matrix built and factorised every step, plus an energy
    /// guard) or explicit (false), as MuJoCo's `Euler` and `implicitfast` integrators do.
    /// Explicit in `fast` since 2026-12-16: 1.2x more robot-steps per second (with the
    /// composite-inertia mass matrix it allows, docs/benchmarks.md), and the shipped
    /// policies, trained semi-implicit, track as well with it on flat and within 0.01-0.06
    /// m/s on the other classes (`loco-train play`, docs/sim.md "Solver settings"); the
    /// library trains on explicit from then on.
    /// (Serde default true: what configurations saved before the setting existed ran.)
    #[serde(default = "implicit_coriolis_default")]
    pub implicit_coriolis: bool,
    /// Feet meet waves at one analytic contact, the closest point of the sine surface
    /// (`crate::wave_contact`), instead of the heightfield's triangles, of which a foot in a
    /// trough touches 2-3 (28 solver contacts per step on waves against 8.5 on flat). The
    /// other links still meet the heightfield. On in `fast` since 2026-12-16 (docs/sim.md,
    /// "Analytic wave contact").
    /// (Serde default false: what configurations saved before the setting existed ran.)
    #[serde(default)]
    pub analytic_wave_feet: bool,
}

fn implicit_coriolis_default() -> bool {
    true
}

fn broad_phase_margin_default() -> f32 {
    RAPIER_BROAD_PHASE_MARGIN
}

/// rapier's change-detection margin: `0.04 * length_unit`, with `length_unit` 1 m.
const RAPIER_BROAD_PHASE_MARGIN: f32 = 0.04;

fn ccd_default() -> bool {
    true
}

impl SolverSettings {
    /// What the project ships (docs/sim.md, "Solver settings"): measured fastest among the
    /// settings that pass every contact-fidelity check.
    pub fn fast() -> Self {
        Self {
            solver_iterations: 1,
            internal_pgs_iterations: 1,
            stabilization_iterations: 1,
            // Per-point Coulomb cones under-enforce friction on multi-point contacts at
            // 1 iteration (a sliding box decelerates at 0.90 mu g); the simplified model
            // is exact there, exact on single-point feet, and faster (docs/sim.md).
            coulomb_friction: false,
            contact_clustering: true,
            prediction_distance: 0.002,
            ccd: false,
            broad_phase_margin: 0.01,
            implicit_coriolis: false,
            analytic_wave_feet: true,
        }
    }

    /// rapier 0.36's `IntegrationParameters::default()` solver settings (for comparison).
    pub fn rapier_default() -> Self {
        let d = IntegrationParameters::default();
        Self {
            solver_iterations: d.num_solver_iterations,
            internal_pgs_iterations: d.num_internal_pgs_iterations,
            stabilization_iterations: d.num_internal_stabilization_iterations,
            coulomb_friction: matches!(d.friction_model, FrictionModel::Coulomb),
            contact_clustering: d.contact_clustering,
            prediction_distance: d.normalized_prediction_distance,
            ccd: d.max_ccd_substeps > 0,
            broad_phase_margin: RAPIER_BROAD_PHASE_MARGIN,
            implicit_coriolis: Multibody::new().implicit_coriolis(),
            analytic_wave_feet: false,
        }
    }

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "fast" => Some(Self::fast()),
            "rapier_default" | "default" => Some(Self::rapier_default()),
            _ => None,
        }
    }

    /// Applies these settings to a new world, before any collider is in it: its
    /// integration parameters, broad phase and narrow phase (which knows the analytic wave
    /// contact; `build_ground` decides whether the feet get it). The narrow phase is
    /// replaced, so on a world in use its contact state would be lost.
    pub fn apply_to(&self, world: &mut PhysicsWorld) {
        world.integration_parameters = self.integration_parameters();
        world.broad_phase.change_detection_margin = Some(self.broad_phase_margin);
        use rapier3d::parry::query::{DefaultQueryDispatcher, QueryDispatcher};
        world.narrow_phase = NarrowPhase::with_query_dispatcher(crate::wave_contact::WaveContactDispatcher.chain(DefaultQueryDispatcher));
    }

    fn integration_parameters(&self) -> IntegrationParameters {
        let mut p = IntegrationParameters::default();
        p.dt = PHYSICS_DT;
        p.num_solver_iterations = self.solver_iterations.max(1);
        p.num_internal_pgs_iterations = self.internal_pgs_iterations.max(1);
        p.num_internal_stabilization_iterations = self.stabilization_iterations;
        p.friction_model = if self.coulomb_friction { FrictionModel::Coulomb } else { FrictionModel::Simplified };
        p.contact_clustering = self.contact_clustering;
        p.normalized_prediction_distance = self.prediction_distance;
        // 0 substeps is rapier's global CCD switch.
        p.max_ccd_substeps = if self.ccd { p.max_ccd_substeps.max(1) } else { 0 };
        p
    }
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self::fast()
    }
}
