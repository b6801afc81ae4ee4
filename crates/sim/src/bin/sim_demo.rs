//! Drop the robot on the multi-terrain track (or a patch of one class), hold the
//! standing pose for a while, print a short state report.
//!
//!   sim-demo                                   # the 65 m track, 10 s
//!   sim-demo --terrain flat_oil --friction 0.1 # a patch of one class
//!   sim-demo --json                            # machine-readable report

use std::sync::Arc;

use clap::Parser;
use loco_sim::spec::{DEFAULT_JOINT_POS, JOINT_NAMES, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, Scenario, SimEnv, SolverSettings, TerrainClass, TerrainParams, Track};

#[derive(Parser, Debug)]
#[command(about = "Stand ANYmal-D on the multi-terrain track (or one terrain class) and report its state")]
struct Args {
    /// Track TOML (default: assets/tracks/multi_terrain.toml). Ignored with --terrain.
    #[arg(long)]
    track: Option<std::path::PathBuf>,
    /// Stand on a patch of this class at its nominal parameters instead of the track.
    #[arg(long)]
    terrain: Option<String>,
    /// Override the patch friction.
    #[arg(long)]
    friction: Option<f32>,
    /// Where along the track to drop the robot (x, m).
    #[arg(long, default_value_t = 0.5)]
    x: f32,
    #[arg(long, default_value_t = 10.0)]
    seconds: f32,
    /// URDF (default: assets/anymal_d/anymal_d.urdf).
    #[arg(long)]
    urdf: Option<std::path::PathBuf>,
    /// Solver settings: fast | rapier_default.
    #[arg(long, default_value = "fast")]
    solver: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the report as one JSON line.
    #[arg(long)]
    json: bool,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("sim-demo: error: {e}");
        std::process::exit(2);
    }
}

fn run(args: Args) -> Result<(), Box<dyn std::error::Error>> {
    let model = Arc::new(match &args.urdf {
        Some(p) => RobotModel::from_file(p)?,
        None => RobotModel::anymal_d()?,
    });
    let solver = SolverSettings::by_name(&args.solver)
        .ok_or_else(|| format!("unknown solver settings '{}': use fast or rapier_default", args.solver))?;
    let config = EnvConfig { solver, ..EnvConfig::default() };
    let (scenario, where_) = match &args.terrain {
        Some(name) => {
            let class: TerrainClass = name.parse()?;
            let mut params = TerrainParams::nominal(class);
            if let Some(mu) = args.friction {
                params = params.with_friction(mu);
            }
            (Scenario::patch(params, 10.0, args.seed)?, format!("{class} patch ({params:?})"))
        }
        None => {
            let track = match &args.track {
                Some(p) => Track::from_file(p)?,
                None => Track::multi_terrain()?,
            };
            let sc = Scenario::Fixed { terrain: Arc::new(track.terrain()), spawn: [args.x, 0.0, 0.0] };
            (sc, format!("track '{}' ({} m, {} segments) at x = {}", track.name, track.length(), track.segments.len(), args.x))
        }
    };
    let mut env = SimEnv::new(model.clone(), scenario, config, args.seed)?;
    let steps = (args.seconds / POLICY_DT).round() as usize;
    let wall = std::time::Instant::now();
    let mut min_h = f32::INFINITY;
    let mut max_tilt = 0.0f32;
    for _ in 0..steps {
        let s = env.step(&DEFAULT_JOINT_POS)?;
        min_h = min_h.min(s.base_pos[2] - s.ground_height);
        max_tilt = max_tilt.max((-s.projected_gravity[2]).clamp(-1.0, 1.0).acos());
    }
    let elapsed = wall.elapsed().as_secs_f64();
    let s = env.state();
    let height = s.base_pos[2] - s.ground_height;
    let report = serde_json::json!({
        "where": where_,
        "seconds": args.seconds,
        "solver": args.solver,
        "base_pos": s.base_pos,
        "base_height_above_ground": height,
        "min_base_height": min_h,
        "max_tilt_deg": max_tilt.to_degrees(),
        "upright": s.projected_gravity[2] < -0.95,
        "fallen": s.fallen(),
        "finite": s.is_finite(),
        "terrain_class": s.terrain_class.name(),
        "joint_names": JOINT_NAMES,
        "joint_pos": s.joint_pos,
        "joint_error_from_default": std::array::from_fn::<f32, 12, _>(|j| s.joint_pos[j] - DEFAULT_JOINT_POS[j]),
        "foot_contact": s.foot_contact,
        "foot_force_n": s.foot_force,
        "total_mass_kg": model.total_mass() + env.added_base_mass,
        "wall_s": elapsed,
        "realtime_factor": args.seconds as f64 / elapsed,
    });
    if args.json {
        println!("{report}");
    } else {
        println!("ANYmal-D standing {} s on {}", args.seconds, report["where"].as_str().unwrap());
        println!(
            "  base height above ground : {height:.3} m (min {min_h:.3} m), tilt max {:.1} deg, fallen: {}",
            max_tilt.to_degrees(),
            s.fallen()
        );
        println!(
            "  base position            : [{:.3}, {:.3}, {:.3}] on '{}'",
            s.base_pos[0], s.base_pos[1], s.base_pos[2], s.terrain_class
        );
        println!("  foot contact (LF RF LH RH): {:?}, normal force {:?} N", s.foot_contact, s.foot_force.map(|f| f.round()));
        println!("  joints (rad)             :");
        for (j, name) in JOINT_NAMES.iter().enumerate() {
            println!(
                "    {name:7} {:+.3} (default {:+.2}, sag {:+.3})",
                s.joint_pos[j],
                DEFAULT_JOINT_POS[j],
                s.joint_pos[j] - DEFAULT_JOINT_POS[j]
            );
        }
        println!("  simulated {:.1} s in {:.2} s wall ({:.0}x real time)", args.seconds, elapsed, args.seconds as f64 / elapsed);
    }
    Ok(())
}
