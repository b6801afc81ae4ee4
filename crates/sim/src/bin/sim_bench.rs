//! Physics throughput: N robots (one rapier world each) stepped on all cores with
//! standing targets or a trot-like target pattern. Prints one JSON line.
//!
//!   sim-bench --robots 64 --seconds 10 --terrain flat --pattern trot --threads 2

use std::sync::Arc;
use std::time::Instant;

use clap::Parser;
use loco_sim::patterns::trot_targets;
use loco_sim::spec::{DECIMATION, DEFAULT_JOINT_POS, NUM_JOINTS, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, Scenario, SolverSettings, TerrainClass, TerrainParams, VecEnv};

#[derive(Parser, Debug)]
#[command(about = "Measure rapier robot-steps/s for N ANYmal-D robots on one terrain class")]
struct Args {
    #[arg(long, default_value_t = 64)]
    robots: usize,
    /// Simulated seconds per robot.
    #[arg(long, default_value_t = 10.0)]
    seconds: f32,
    #[arg(long, default_value = "flat")]
    terrain: String,
    /// Terrain friction (default: the class's nominal value).
    #[arg(long)]
    friction: Option<f32>,
    /// stand: hold the default pose; trot: diagonal pairs swing at 2 Hz.
    #[arg(long, default_value = "stand", value_parser = ["stand", "trot"])]
    pattern: String,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// fast | rapier_default
    #[arg(long, default_value = "fast")]
    solver: String,
    /// Solver iterations (overrides the preset).
    #[arg(long)]
    iterations: Option<usize>,
    /// Internal PGS iterations (overrides the preset).
    #[arg(long)]
    pgs: Option<usize>,
    /// Use rapier's simplified friction model instead of per-point Coulomb cones.
    #[arg(long)]
    simplified_friction: bool,
    /// Terrain patch size, m.
    #[arg(long, default_value_t = 12.0)]
    patch: f32,
    /// Turn rapier's continuous collision detection on (off in the fast settings).
    #[arg(long)]
    ccd: bool,
    /// Treat the multibody's Coriolis and gyroscopic forces semi-implicitly, as upstream
    /// rapier does (explicit in the fast settings, as in MuJoCo)
    #[arg(long)]
    implicit_coriolis: bool,
    /// Feet meet waves on the heightfield's triangles, as every link does, instead of at
    /// one analytic contact (the fast settings' `analytic_wave_feet`)
    #[arg(long)]
    heightfield_feet: bool,
    /// Robot URDF (default: assets/anymal_d/anymal_d.urdf).
    #[arg(long)]
    urdf: Option<std::path::PathBuf>,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("sim-bench: error: {e}");
        std::process::exit(2);
    }
}

fn run(args: Args) -> Result<(), Box<dyn std::error::Error>> {
    let threads = args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let class: TerrainClass = args.terrain.parse()?;
    let mut params = TerrainParams::nominal(class);
    if let Some(mu) = args.friction {
        params = params.with_friction(mu);
    }
    let mut solver =
        SolverSettings::by_name(&args.solver).ok_or_else(|| format!("unknown solver '{}': use fast or rapier_default", args.solver))?;
    if let Some(i) = args.iterations {
        solver.solver_iterations = i;
    }
    if let Some(p) = args.pgs {
        solver.internal_pgs_iterations = p;
    }
    if args.implicit_coriolis {
        solver.implicit_coriolis = true;
    }
    if args.heightfield_feet {
        solver.analytic_wave_feet = false;
    }
    if args.ccd {
        solver.ccd = true;
    }
    if args.simplified_friction {
        solver.coulomb_friction = false;
    }
    let config = EnvConfig { solver, ..EnvConfig::default() };
    let model = Arc::new(match &args.urdf {
        Some(path) => RobotModel::from_file(path)?,
        None => RobotModel::anymal_d()?,
    });
    let scenario = Scenario::patch(params, args.patch, 0)?;
    let seeds: Vec<u64> = (0..args.robots as u64).collect();
    let (mut envs, build_s) = pool.install(|| {
        let t = Instant::now();
        VecEnv::new(model, scenario, config.clone(), &seeds).map(|e| (e, t.elapsed().as_secs_f64()))
    })?;
    let steps = (args.seconds / POLICY_DT).round() as usize;
    let mut targets = vec![0.0f32; args.robots * NUM_JOINTS];
    let t0 = Instant::now();
    pool.install(|| -> Result<(), loco_sim::SimError> {
        for k in 0..steps {
            let q = if args.pattern == "trot" { trot_targets(k as f32 * POLICY_DT) } else { DEFAULT_JOINT_POS };
            for chunk in targets.chunks_mut(NUM_JOINTS) {
                chunk.copy_from_slice(&q);
            }
            envs.step(&targets)?;
        }
        Ok(())
    })?;
    let elapsed = t0.elapsed().as_secs_f64();
    let physics_steps = (args.robots * steps * DECIMATION) as f64;
    let fallen = envs.states().filter(|s| s.fallen()).count();
    let rate = physics_steps / elapsed;
    let json = serde_json::json!({
        "engine": "rapier",
        "terrain": class.name(),
        "terrain_params": params,
        "pattern": args.pattern,
        "robots": args.robots,
        "threads": threads,
        "physics_steps_per_robot": steps * DECIMATION,
        "robot_steps_per_s": rate,
        "per_core": rate / threads as f64,
        "policy_steps_per_s": rate / DECIMATION as f64,
        "realtime_factor_per_robot": rate * loco_sim::spec::PHYSICS_DT as f64 / args.robots as f64,
        "wall_s": elapsed,
        "build_s": build_s,
        "fallen": fallen,
        "settings": config.solver,
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    });
    println!("{json}");
    Ok(())
}
