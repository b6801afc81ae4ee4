//! ONNX inference through ONNX Runtime (`ort` with `load-dynamic`).
//!
//! The runtime library is not downloaded at build time (the build machines have no
//! internet); it comes from the PyPI `onnxruntime` wheel that
//! `launch_scripts/setup_venv.sh` installs into `.venv`. [`runtime_library`] finds
//! it: `ORT_DYLIB_PATH` if set, else the wheel inside the repository's `.venv`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::Tensor;

use crate::error::{PolicyError, PolicyResult};
use crate::obs::{ACTION_DIM, OBS_DIM};

pub const INPUT_NAME: &str = "obs";
pub const OUTPUT_NAME: &str = "actions";

/// Path of `libonnxruntime.so`: `ORT_DYLIB_PATH`, or the wheel in `<repo>/.venv`.
pub fn runtime_library() -> PolicyResult<PathBuf> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        return Err(PolicyError::Runtime(format!("ORT_DYLIB_PATH={} does not exist", p.display())));
    }
    let venv_lib = loco_sim::repo_root().join(".venv/lib");
    if let Ok(pythons) = std::fs::read_dir(&venv_lib) {
        for py in pythons.flatten() {
            let capi = py.path().join("site-packages/onnxruntime/capi");
            if let Ok(files) = std::fs::read_dir(&capi) {
                for f in files.flatten() {
                    let name = f.file_name().to_string_lossy().to_string();
                    if name.starts_with("libonnxruntime.so") {
                        return Ok(f.path());
                    }
                }
            }
        }
    }
    Err(PolicyError::Runtime(format!(
        "libonnxruntime.so not found: run launch_scripts/setup_venv.sh (installs the onnxruntime wheel into {}) \
         or set ORT_DYLIB_PATH",
        loco_sim::repo_root().join(".venv").display()
    )))
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

fn environment() -> PolicyResult<&'static ort::environment::Environment> {
    ENVIRONMENT
        .get_or_init(|| {
            let lib = runtime_library().map_err(|e| e.to_string())?;
            ort::init_from(&lib)
                .map_err(|e| format!("cannot load {}: {e}", lib.display()))?
                .with_name("loco")
                .build()
                .map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(|e| PolicyError::Runtime(e.clone()))
}

/// An ONNX graph with one named input [N, input_width] and one named output [N, width],
/// its interface checked at load (names, widths): the policies and the terrain estimator.
struct OnnxMlp {
    session: Session,
    path: PathBuf,
    input: &'static str,
    input_width: usize,
    output: &'static str,
}

/// A graph's interface: input name and width, output name and width.
struct Interface {
    input: &'static str,
    input_width: usize,
    output: &'static str,
    width: usize,
    /// What the outputs are, for the error messages.
    what: &'static str,
}

impl OnnxMlp {
    fn load(path: &Path, threads: usize, io: Interface) -> PolicyResult<Self> {
        let Interface { input, input_width, output, width, what } = io;
        let file_err = |msg: String| PolicyError::PolicyFile { path: path.display().to_string(), msg };
        if !path.is_file() {
            return Err(file_err("no such file".into()));
        }
        let env = environment()?;
        let session = Session::builder(env)
            .and_then(|b| b.with_intra_threads(threads.max(1)).map_err(Into::into))
            .and_then(|mut b| b.commit_from_file(path))
            .map_err(|e| file_err(format!("not a loadable ONNX model: {e}")))?;
        let inputs: Vec<String> = session.inputs().iter().map(|i| i.name().to_string()).collect();
        let outputs: Vec<String> = session.outputs().iter().map(|o| o.name().to_string()).collect();
        if inputs != [input] || outputs != [output] {
            return Err(file_err(format!(
                "expected input '{input}' and output '{output}', the graph has inputs {inputs:?} and outputs {outputs:?}"
            )));
        }
        let mut m = OnnxMlp { session, path: path.to_path_buf(), input, input_width, output };
        // Probe the widths with one zero row: a graph built for another layout fails
        // here, at load, not at the first control step.
        let out = m.run(&vec![0.0; input_width]).map_err(|e| file_err(format!("does not take [1, {input_width}] inputs: {e}")))?;
        if out.len() != width {
            return Err(file_err(format!("outputs {} {what} per observation, expected {width}", out.len())));
        }
        Ok(m)
    }

    fn run(&mut self, x: &[f32]) -> PolicyResult<Vec<f32>> {
        let w = self.input_width;
        if x.is_empty() || !x.len().is_multiple_of(w) {
            return Err(PolicyError::InvalidObservation(format!("expected a multiple of {w} input values, got {}", x.len())));
        }
        let n = x.len() / w;
        let input = Tensor::from_array(([n, w], x.to_vec())).map_err(|e| PolicyError::Runtime(e.to_string()))?;
        let outputs = self.session.run(ort::inputs![self.input => input]).map_err(|e| PolicyError::Runtime(e.to_string()))?;
        let (_, data) = outputs[self.output].try_extract_tensor::<f32>().map_err(|e| PolicyError::Runtime(e.to_string()))?;
        Ok(data.to_vec())
    }
}

/// One ONNX policy: input `obs` [N, 509] -> output `actions` [N, 12].
pub struct OnnxPolicy(OnnxMlp);

impl OnnxPolicy {
    /// Load and check the graph's interface (names, widths); `threads` intra-op threads.
    pub fn load(path: &Path, threads: usize) -> PolicyResult<Self> {
        let io = Interface { input: INPUT_NAME, input_width: OBS_DIM, output: OUTPUT_NAME, width: ACTION_DIM, what: "actions" };
        OnnxMlp::load(path, threads, io).map(Self)
    }

    pub fn path(&self) -> &Path {
        &self.0.path
    }

    /// Actions for a batch of observations (row-major [N, 509]) -> [N, 12].
    pub fn run(&mut self, obs: &[f32]) -> PolicyResult<Vec<f32>> {
        self.0.run(obs)
    }
}

/// Input and output of the terrain estimator's graph.
pub const ESTIMATOR_INPUT_NAME: &str = "frames";
pub const ESTIMATOR_OUTPUT_NAME: &str = "class_probs";

/// The blind terrain estimator's graph: input `frames` [N, window * step values] (the last
/// `window` steps as its [`crate::obs::FrameLayout`] lays them out, oldest first) -> output
/// `class_probs` [N, 5], the probability of each class in `TerrainClass::ALL` order.
pub struct OnnxEstimator(OnnxMlp);

impl OnnxEstimator {
    /// Load a graph that reads `window` steps of `layout`; any other width is refused at load.
    pub fn load(path: &Path, threads: usize, window: usize, layout: crate::obs::FrameLayout) -> PolicyResult<Self> {
        let io = Interface {
            input: ESTIMATOR_INPUT_NAME,
            input_width: window * layout.step_dim(),
            output: ESTIMATOR_OUTPUT_NAME,
            width: loco_sim::TerrainClass::COUNT,
            what: "class probabilities",
        };
        OnnxMlp::load(path, threads, io).map(Self)
    }

    pub fn path(&self) -> &Path {
        &self.0.path
    }

    /// Class probabilities for a batch of inputs (row-major [N, window * step values]) -> [N, 5].
    pub fn run(&mut self, frames: &[f32]) -> PolicyResult<Vec<f32>> {
        self.0.run(frames)
    }
}
