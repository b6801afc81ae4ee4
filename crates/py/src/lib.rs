//! `loco_sim._native`: loco-train's training task ([`LocomotionTask`]) for Python.
//!
//! The task is the one `loco-train train` steps: N robots on randomised terrain of one
//! class (or all, the generalist's), the paper's reward table, terminations (a fall, the
//! 20 s time-out), the grid velocity curriculum and its command sampling, the 509-value
//! observation and the 12 actions in policy units (target = default pose + 0.5 * action,
//! clamped to the joint limits). The Python package (`python/loco_sim`) wraps it as a
//! `gymnasium.vector.VectorEnv`.
//!
//! Arrays: observations and rewards are handed to numpy without a copy (the Vec becomes
//! the array's buffer); the step runs with the GIL released, on all cores (rayon, as in
//! training).

use std::sync::Arc;

use loco_policy::obs::{ACTION_DIM, OBS_DIM};
use loco_sim::{RobotModel, TerrainClass};
use loco_train::curriculum::GridCurriculum;
use loco_train::rewards::RewardTable;
use loco_train::task::{CommandSampling, LocomotionTask, TaskConfig};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Most robots one task holds (memory: ~1 MB each).
const MAX_ENVS: usize = 8192;

fn vector(py: Python<'_>, v: Vec<f32>, cols: usize) -> PyResult<Bound<'_, PyArray2<f32>>> {
    let rows = v.len() / cols;
    PyArray1::from_vec(py, v).reshape([rows, cols])
}

/// The training task of one terrain class, N robots.
#[pyclass(module = "loco_sim._native")]
struct VecTask {
    model: Arc<RobotModel>,
    cfg: TaskConfig,
    task: LocomotionTask,
}

fn parse_terrain(terrain: &str) -> PyResult<Option<TerrainClass>> {
    match terrain {
        "all" | "generalist" => Ok(None),
        t => TerrainClass::from_name(t).map(Some).ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown terrain '{t}': one of {} or 'all' (the generalist's mix)",
                TerrainClass::ALL.map(|c| c.name()).join(", ")
            ))
        }),
    }
}

#[pymethods]
impl VecTask {
    /// `terrain`: a class name or "all"; `command_sampling`: "bounding_box" (the paper's)
    /// or "unlocked_cells".
    #[new]
    #[pyo3(signature = (terrain, num_envs, seed = 0, command_sampling = "bounding_box"))]
    fn new(terrain: &str, num_envs: usize, seed: u64, command_sampling: &str) -> PyResult<Self> {
        if !(1..=MAX_ENVS).contains(&num_envs) {
            return Err(PyValueError::new_err(format!("num_envs must be 1-{MAX_ENVS}, got {num_envs}")));
        }
        let mut cfg = TaskConfig::new(num_envs, parse_terrain(terrain)?, RewardTable::paper());
        cfg.command_sampling = match command_sampling {
            "bounding_box" => CommandSampling::BoundingBox,
            "unlocked_cells" => CommandSampling::UnlockedCells,
            other => return Err(PyValueError::new_err(format!("unknown command_sampling '{other}': bounding_box or unlocked_cells"))),
        };
        let model = Arc::new(RobotModel::anymal_d().map_err(|e| PyRuntimeError::new_err(e.to_string()))?);
        let task = LocomotionTask::new(model.clone(), cfg.clone(), GridCurriculum::paper(), None, seed)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(Self { model, cfg, task })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.task.len()
    }

    /// Start every robot over with `seed` (the task rebuilt: terrain, spawns, commands and
    /// episode clocks drawn from it); the velocity curriculum keeps what it unlocked.
    /// Returns the observations [N, 509].
    #[pyo3(signature = (seed = 0))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (model, cfg, curriculum) = (self.model.clone(), self.cfg.clone(), self.task.curriculum.clone());
        self.task =
            py.detach(|| LocomotionTask::new(model, cfg, curriculum, None, seed)).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.observations(py)
    }

    /// The policy inputs [N, 509] (raw: the normalisation is the policy's).
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut obs = Vec::new();
        self.task.observations(&mut obs);
        vector(py, obs, OBS_DIM)
    }

    /// One policy step with `actions` [N, 12] (policy units). Returns (observations,
    /// rewards, terminated, truncated, info): an env whose episode ended is reset in the
    /// same step, its observation the new episode's first; `info["final_obs"]` [N, 509]
    /// and `info["final_mask"]` hold the last observation of the episodes that ended, and
    /// `info["episode_return"]`, `info["episode_length"]` theirs (0 elsewhere).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f32>>, Vec<bool>, Vec<bool>, Bound<'py, PyDict>)> {
        let n = self.task.len();
        if actions.shape() != [n, ACTION_DIM] {
            return Err(PyValueError::new_err(format!("actions must have shape ({n}, {ACTION_DIM}), got {:?}", actions.shape())));
        }
        let a: Vec<f32> = match actions.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => actions.as_array().iter().copied().collect(),
        };
        let task = &mut self.task;
        let r = py.detach(|| task.step(&a)).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let terminated: Vec<bool> = r.dones.iter().zip(&r.timeouts).map(|(d, t)| *d && !*t).collect();
        let info = PyDict::new(py);
        let mut final_obs = vec![0.0f32; n * OBS_DIM];
        let (mut mask, mut ret, mut len) = (vec![false; n], vec![0.0f32; n], vec![0u32; n]);
        for ((i, o), e) in r.final_obs.iter().zip(&r.ended) {
            final_obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(o);
            mask[*i] = true;
            ret[*i] = e.ret as f32;
            len[*i] = e.length;
        }
        info.set_item("final_obs", vector(py, final_obs, OBS_DIM)?)?;
        info.set_item("final_mask", mask)?;
        info.set_item("episode_return", PyArray1::from_vec(py, ret))?;
        info.set_item("episode_length", PyArray1::from_vec(py, len))?;
        Ok((self.observations(py)?, PyArray1::from_vec(py, r.rewards), terminated, r.timeouts, info))
    }

    /// The velocity command of every robot, [N, 2] (vx m/s, wz rad/s).
    fn commands<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let c: Vec<f32> = (0..self.task.len()).flat_map(|i| [self.task.command(i).vx, self.task.command(i).wz]).collect();
        vector(py, c, 2)
    }

    /// The terrain class of every robot's current patch.
    fn terrain_classes(&self) -> Vec<&'static str> {
        self.task.patch_classes().iter().map(|c| c.name()).collect()
    }

    /// Cells of the velocity grid unlocked so far (of 25 x 25 in the paper's grid).
    fn unlocked_cells(&self) -> usize {
        self.task.curriculum.unlocked_count()
    }

    /// The velocity curriculum's unlocked command box: (vx_min, vx_max, wz_min, wz_max), the
    /// centres of the outermost unlocked cells (what `loco-train export` writes as a policy's
    /// `vx_range` / `wz_range` for a run without a difficulty curriculum).
    fn curriculum_bounds(&self) -> (f32, f32, f32, f32) {
        let b = self.task.curriculum.bounds();
        (b.vx[0], b.vx[1], b.wz[0], b.wz[1])
    }
}

/// The tracking errors of policy inputs `obs` [N, 509]: [N, 2] of `|vx_cmd - vx|` (m/s) and
/// `|wz_cmd - wz|` (rad/s), the command against the newest frame's base velocities
/// (`loco_policy::obs::tracking_errors`: the `vx_error` / `wz_error` of loco-train's log).
#[pyfunction]
fn tracking_errors<'py>(py: Python<'py>, obs: PyReadonlyArray2<'py, f32>) -> PyResult<Bound<'py, PyArray2<f32>>> {
    if obs.shape()[1] != OBS_DIM {
        return Err(PyValueError::new_err(format!("obs must have shape (N, {OBS_DIM}), got {:?}", obs.shape())));
    }
    let rows: Vec<f32> = obs.as_array().rows().into_iter().flat_map(|r| loco_policy::obs::tracking_errors(&r.to_vec())).collect();
    vector(py, rows, 2)
}

#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecTask>()?;
    m.add_function(wrap_pyfunction!(tracking_errors, m)?)?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("OBS_LAYOUT", loco_policy::OBS_LAYOUT)?;
    m.add("TERRAINS", TerrainClass::ALL.map(|c| c.name()).to_vec())?;
    Ok(())
}
