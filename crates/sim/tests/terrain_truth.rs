//! The colliders are the terrain the docs, the class map and fall detection describe.
//!
//! Every class (nominal parameters and 20 random draws each) and the shipped track are
//! built into a world of ground colliders only; a ray is cast straight down on a dense,
//! jittered grid and the first hit is compared with `Terrain::height_at`:
//! - on smooth ground (flat, waves, the apron) within 2 mm everywhere;
//! - near a vertical edge (stones, boxes, pits) within 2 mm of one of the heights met
//!   within 1 cm of the point: a ray grazing a wall may hit either side of it.
//!
//! Plus two drops: a ball falls into a stone gap and must rest on the pit floor, and one
//! falls onto a low box cell and must rest on that cell's top.
use loco_sim::ground::build_ground;
use loco_sim::terrain::{Rect, Surface};
use loco_sim::*;
use rand::{Rng, SeedableRng};
use rapier3d::math::Vector;
use rapier3d::prelude::*;

const TOLERANCE: f32 = 0.002;
/// Radius of the neighbourhood that decides "near a vertical edge", m.
const EDGE_RADIUS: f32 = 0.01;
const RAY_TOP: f32 = 5.0;

/// The ground as the simulator builds it by default: on waves, the heightfield and the
/// feet's analytic surface (`loco_sim::wave_contact`) both, so rays meet whichever is
/// higher and both must be the terrain.
fn ground_world(terrain: &Terrain) -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    SolverSettings::fast().apply_to(&mut world);
    build_ground(&mut world, terrain, SolverSettings::fast().analytic_wave_feet);
    // One collision pass builds the broad phase that ray casts query.
    world.detect_collisions(&(), &());
    world
}

fn collider_height(world: &PhysicsWorld, x: f32, y: f32) -> Option<(f32, u128)> {
    let ray = Ray::new(Vector::new(x, y, RAY_TOP), Vector::new(0.0, 0.0, -1.0));
    world
        .cast_ray(&ray, 2.0 * RAY_TOP, true, QueryFilter::default())
        .map(|(handle, toi)| (RAY_TOP - toi, world.colliders[handle].user_data))
}

fn piecewise_constant(terrain: &Terrain, x: f32, y: f32) -> bool {
    terrain.region_at(x, y).is_some_and(|r| matches!(r.surface, Surface::Pillars { .. }))
}

#[derive(Default, Debug)]
struct Report {
    rays: usize,
    edge_rays: usize,
    failures: usize,
    worst: f32,
    /// The worst failure: (x, y, collider height, height_at, collider tag).
    example: Option<(f32, f32, f32, f32, u128)>,
}

/// Ray-cast `area` on a grid of `step` (jittered by `seed`) and compare with `height_at`.
fn compare(terrain: &Terrain, area: Rect, step: f32, seed: u64) -> Report {
    let world = ground_world(terrain);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (jx, jy) = (rng.random_range(0.0..step), rng.random_range(0.0..step));
    let (nx, ny) = ((area.width() / step) as usize, (area.depth() / step) as usize);
    let mut report = Report::default();
    let d = EDGE_RADIUS;
    let ring = [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d), (d, d), (d, -d), (-d, d), (-d, -d)];
    for j in 0..ny {
        for i in 0..nx {
            let (x, y) = (area.x0 + jx + i as f32 * step, area.y0 + jy + j as f32 * step);
            let truth = terrain.height_at(x, y);
            let (hit, tag) = collider_height(&world, x, y).unwrap_or((f32::NEG_INFINITY, u128::MAX));
            report.rays += 1;
            let stepped = std::iter::once((0.0, 0.0)).chain(ring).any(|(dx, dy)| piecewise_constant(terrain, x + dx, y + dy));
            let error = if stepped {
                // Near a wall the ray may hit either side: the error is the distance to
                // the nearest height found within EDGE_RADIUS.
                let near = std::iter::once(truth).chain(ring.iter().map(|(dx, dy)| terrain.height_at(x + dx, y + dy)));
                let mut heights: Vec<f32> = near.collect();
                heights.sort_by(f32::total_cmp);
                if heights[0] != heights[8] {
                    report.edge_rays += 1;
                }
                heights.iter().map(|h| (hit - h).abs()).fold(f32::INFINITY, f32::min)
            } else {
                (hit - truth).abs()
            };
            if error > TOLERANCE {
                report.failures += 1;
            }
            if error > report.worst {
                report.worst = error;
                report.example = Some((x, y, hit, truth, tag));
            }
        }
    }
    report
}

/// The patch with a 0.6 m border of apron around it.
fn patch_area(terrain: &Terrain) -> Rect {
    let r = terrain.regions[0].rect;
    Rect { x0: r.x0 - 0.6, x1: r.x1 + 0.6, y0: r.y0 - 0.6, y1: r.y1 + 0.6 }
}

/// The failures of one terrain, or None where it is truthful.
fn check(what: &str, terrain: &Terrain, area: Rect, step: f32, seed: u64) -> Option<String> {
    let r = compare(terrain, area, step, seed);
    (r.failures > 0).then(|| {
        format!(
            "{what}: {} of {} rays off height_at by more than {TOLERANCE} m (worst {:.4} m at (x, y, collider, height_at, tag) = {:?}; {} rays near edges)",
            r.failures, r.rays, r.worst, r.example, r.edge_rays
        )
    })
}

fn assert_all_truthful(failures: Vec<String>, checked: usize) {
    assert!(failures.is_empty(), "{} of {checked} terrains disagree with height_at:\n{}", failures.len(), failures.join("\n"));
}

const PATCH_SIZE: f32 = 6.0;

#[test]
fn every_class_at_nominal_parameters_matches_height_at() {
    let mut failures = Vec::new();
    for class in TerrainClass::ALL {
        let params = TerrainParams::nominal(class);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let terrain = Terrain::patch(&params, PATCH_SIZE, &mut rng).unwrap();
        failures.extend(check(&format!("{class} nominal {params:?}"), &terrain, patch_area(&terrain), 0.02, 1));
    }
    assert_all_truthful(failures, TerrainClass::COUNT);
}

#[test]
fn every_class_at_twenty_random_draws_matches_height_at() {
    let ranges = TerrainRanges::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let mut failures = Vec::new();
    for class in TerrainClass::ALL {
        for draw in 0..20 {
            let params = ranges.sample_params(class, &mut rng);
            let terrain = Terrain::patch(&params, PATCH_SIZE, &mut rng).unwrap();
            failures.extend(check(&format!("{class} draw {draw} {params:?}"), &terrain, patch_area(&terrain), 0.035, draw));
        }
    }
    assert_all_truthful(failures, 20 * TerrainClass::COUNT);
}

#[test]
fn the_shipped_track_matches_height_at() {
    let track = Track::multi_terrain().unwrap();
    let terrain = track.terrain();
    let area = Rect { x0: track.start_x() - 4.0, x1: track.end_x() + 4.0, y0: -0.5 * track.width - 1.0, y1: 0.5 * track.width + 1.0 };
    assert_all_truthful(check("multi_terrain track", &terrain, area, 0.02, 3).into_iter().collect(), 1);
}

#[test]
fn every_crossing_stripe_matches_height_at_and_the_class_map() {
    // Training crossings (`Crossings`): a stripe of one class through a patch of another.
    // Every ordered pair of classes at random parameters: colliders == height_at, and the
    // class map is the stripe's class on the stripe and the patch's class either side.
    let ranges = TerrainRanges::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
    let (size, mut failures, mut checked) = (8.0, Vec::new(), 0);
    for own in TerrainClass::ALL {
        for from in TerrainClass::ALL.into_iter().filter(|c| *c != own) {
            let (params, stripe) = (ranges.sample_params(own, &mut rng), ranges.sample_params(from, &mut rng));
            let edges = [rng.random_range(0.8..2.0), rng.random_range(0.8..2.0)];
            let terrain = Terrain::patch_with_stripe(&params, &stripe, size, edges, &mut rng).unwrap();
            let area = Rect { x0: -0.5 * size - 0.6, x1: 0.5 * size + 0.6, y0: -0.5 * size - 0.6, y1: 0.5 * size + 0.6 };
            failures.extend(check(&format!("{from} stripe {edges:?} in {own} {params:?} / {stripe:?}"), &terrain, area, 0.03, checked));
            checked += 1;
            for (x, want) in
                [(-edges[0] - 0.05, own), (-edges[0] + 0.05, from), (0.0, from), (edges[1] - 0.05, from), (edges[1] + 0.05, own)]
            {
                for y in [-3.9, 0.0, 3.9] {
                    assert_eq!(terrain.class_at(x, y), want, "{from} stripe {edges:?} in {own}: class at ({x}, {y})");
                }
            }
            assert_eq!(terrain.height_at(0.0, 0.0), 0.0, "{from} stripe in {own}: the spawn pad is level");
        }
    }
    assert_all_truthful(failures, checked as usize);
}

#[test]
fn a_stripe_that_leaves_no_room_for_the_spawn_pad_is_refused() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let (boxes, waves) = (TerrainParams::nominal(TerrainClass::Boxes), TerrainParams::nominal(TerrainClass::Waves));
    for edges in [[0.5, 1.0], [1.0, 3.6], [f32::NAN, 1.0]] {
        let err = Terrain::patch_with_stripe(&boxes, &waves, 8.0, edges, &mut rng).unwrap_err().to_string();
        assert!(err.contains("does not fit a 8 m patch"), "{edges:?}: {err}");
    }
}

/// The widest run of pit (ground below half the pit depth) along the lines of `area`
/// that cross stones (a line along a gap row is all pit and is skipped), sampled every
/// `step` along lines in x and in y `line_spacing` apart.
fn widest_pit_between_footholds(terrain: &Terrain, area: Rect, pit_depth: f32, step: f32, line_spacing: f32) -> (f32, f32, f32) {
    let is_pit = |x: f32, y: f32| terrain.height_at(x, y) < -0.5 * pit_depth;
    let mut widest = (0.0, 0.0, 0.0);
    let mut scan = |along_x: bool, fixed: f32, from: f32, to: f32| {
        let n = ((to - from) / step) as usize;
        let point = |k: usize| {
            let t = from + k as f32 * step;
            if along_x {
                (t, fixed)
            } else {
                (fixed, t)
            }
        };
        let pits = (0..=n).filter(|&k| is_pit(point(k).0, point(k).1)).count();
        if pits * 2 > n {
            return; // a gap row
        }
        let mut run_start = None;
        for k in 0..=n {
            let (x, y) = point(k);
            match (is_pit(x, y), run_start) {
                (true, None) => run_start = Some(k),
                (false, Some(k0)) => {
                    let width = (k - k0) as f32 * step;
                    if width > widest.0 {
                        widest = (width, point(k0).0, point(k0).1);
                    }
                    run_start = None;
                }
                _ => {}
            }
        }
    };
    let ny = (area.depth() / line_spacing) as usize;
    for j in 0..=ny {
        scan(true, area.y0 + j as f32 * line_spacing, area.x0, area.x1);
    }
    let nx = (area.width() / line_spacing) as usize;
    for i in 0..=nx {
        scan(false, area.x0 + i as f32 * line_spacing, area.y0, area.y1);
    }
    widest
}

/// A stone field's pits are its gaps: none, its borders included, is wider than the
/// gap. (Before 2026-12-16 a field held whole cells only; the rest of the region was a
/// border pit up to half a pitch plus half a gap wide: every stone segment of the
/// track began with a 10-22 cm trench that felled or trapped every policy.)
#[test]
fn no_pit_of_a_stone_field_is_wider_than_its_gap() {
    const STEP: f32 = 0.002;
    let mut failures = Vec::new();
    let mut check_field = |what: String, terrain: &Terrain, area: Rect, gap: f32, pit_depth: f32| {
        let (widest, x, y) = widest_pit_between_footholds(terrain, area, pit_depth, STEP, 0.02);
        if widest > gap + 2.0 * STEP {
            failures.push(format!("{what}: a pit {widest:.3} m wide from ({x:.3}, {y:.3}), the gap is {gap:.3} m"));
        }
    };
    let ranges = TerrainRanges::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    for draw in 0..4 {
        let params = ranges.sample_params(TerrainClass::SteppingStones, &mut rng);
        let TerrainParams::SteppingStones { gap, pit_depth, .. } = params else { unreachable!() };
        // Training's patch size: its border is where a robot walks off onto the apron.
        let terrain = Terrain::patch(&params, 16.0, &mut rng).unwrap();
        let area = patch_area(&terrain);
        check_field(format!("patch draw {draw} {params:?}"), &terrain, area, gap, pit_depth);
    }
    let track = Track::multi_terrain().unwrap();
    let terrain = track.terrain();
    for (i, s) in track.segments.iter().enumerate() {
        if let TerrainParams::SteppingStones { gap, pit_depth, .. } = s.terrain {
            let area = Rect { x0: s.start - 0.5, x1: s.end + 0.5, y0: -0.5 * track.width - 0.5, y1: 0.5 * track.width + 0.5 };
            check_field(format!("track segment {}", i + 1), &terrain, area, gap, pit_depth);
        }
    }
    assert!(failures.is_empty(), "{} stone fields have pits wider than their gaps:\n{}", failures.len(), failures.join("\n"));
}

/// Drop a ball of radius `r` at (x, y) onto `terrain`; its resting height after 1.5 s.
fn drop_ball(terrain: &Terrain, x: f32, y: f32, r: f32) -> f32 {
    drop_ball_as(terrain, x, y, r, loco_sim::physics::robot_groups(), true).z
}

/// Drop a ball of radius `r` at (x, y) onto `terrain` as a link of the given collision
/// groups (a foot or another link), with or without the feet's analytic wave contact;
/// its centre after 1.5 s.
fn drop_ball_as(terrain: &Terrain, x: f32, y: f32, r: f32, groups: InteractionGroups, analytic_wave_feet: bool) -> Vector {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -loco_sim::spec::GRAVITY);
    SolverSettings::fast().apply_to(&mut world);
    build_ground(&mut world, terrain, analytic_wave_feet);
    let body = world.insert_body(RigidBodyBuilder::dynamic().translation(Vector::new(x, y, 0.3)));
    world.insert_collider(ColliderBuilder::ball(r).collision_groups(groups).friction(1.0), Some(body));
    for _ in 0..(1.5 / loco_sim::spec::PHYSICS_DT) as usize {
        world.step();
    }
    world.bodies[body].translation()
}

/// A foot on waves meets the analytic surface (one contact at its closest point), any
/// other link the heightfield, and with the analytic contact off the foot meets the
/// heightfield too: in every case the ball comes to rest (it may roll down a slope first)
/// touching the true surface, its centre one radius from it.
#[test]
fn a_ball_dropped_onto_waves_rests_one_radius_from_the_true_surface() {
    use loco_sim::physics::{foot_groups, robot_groups};
    use loco_sim::wave_contact::WaveSurface;
    let params = TerrainParams::Waves { friction: 1.0, amplitude: 0.15, wavelength: 2.5 };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let terrain = Terrain::patch(&params, PATCH_SIZE, &mut rng).unwrap();
    let region = terrain.regions.iter().find(|r| r.class == TerrainClass::Waves).unwrap();
    let Surface::Waves { amplitude, wavelength, phase_x, phase_y, taper, pad } = region.surface.clone() else { unreachable!() };
    let surface = WaveSurface { rect: region.rect, amplitude, wavelength, phase_x, phase_y, taper, pad };
    let r = 0.03;
    for (what, groups, analytic, tolerance) in [
        ("foot, analytic contact", foot_groups(), true, 0.001),
        ("other link, heightfield", robot_groups(), true, TOLERANCE),
        ("foot, analytic contact off", foot_groups(), false, TOLERANCE),
    ] {
        for (x, y) in [(2.0, 1.5), (-2.1, 1.4), (1.2, -1.9)] {
            let c = drop_ball_as(&terrain, x, y, r, groups, analytic);
            let (_, _, dist) = surface.closest_point(c);
            assert!(
                (dist - r).abs() < tolerance,
                "{what}: ball dropped at ({x}, {y}) rests at {c:?}, {dist:.4} m from the surface (radius {r})"
            );
        }
    }
}

#[test]
fn a_ball_dropped_into_a_stone_gap_rests_on_the_pit_floor() {
    // Gaps wider than the training range's, so that a ball fits into one with room.
    let params = match TerrainParams::nominal(TerrainClass::SteppingStones) {
        TerrainParams::SteppingStones { friction, stone_size, height_noise, pit_depth, .. } => {
            TerrainParams::SteppingStones { friction, stone_size, gap: 0.125, height_noise, pit_depth }
        }
        _ => unreachable!(),
    };
    let TerrainParams::SteppingStones { gap, pit_depth, .. } = params else { unreachable!() };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let terrain = Terrain::patch(&params, PATCH_SIZE, &mut rng).unwrap();
    // A point of pit with no stone within r + 1 cm of it, away from the spawn pad.
    let r = 0.3 * gap;
    let clear = r + 0.01;
    let in_pit = |x: f32, y: f32| terrain.height_at(x, y) < -0.5 * pit_depth;
    let around =
        [(clear, 0.0), (-clear, 0.0), (0.0, clear), (0.0, -clear), (clear, clear), (clear, -clear), (-clear, clear), (-clear, -clear)];
    let (x, y) = (0..400 * 400)
        .map(|k| (1.0 + (k % 400) as f32 * 0.005, 1.0 + (k / 400) as f32 * 0.005))
        .find(|&(x, y)| in_pit(x, y) && around.iter().all(|(dx, dy)| in_pit(x + dx, y + dy)))
        .expect("the stone field has gaps wider than the ball");
    let rest = drop_ball(&terrain, x, y, r);
    let floor = terrain.height_at(x, y);
    assert!(
        (rest - (floor + r)).abs() < 0.01,
        "ball of radius {r} in the gap at ({x:.3}, {y}) rests at z = {rest:.3}; the pit floor is at {floor:.3} (expected {:.3})",
        floor + r
    );
}

#[test]
fn a_ball_dropped_onto_a_low_box_rests_on_its_top() {
    let params = TerrainParams::nominal(TerrainClass::Boxes);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
    let terrain = Terrain::patch(&params, PATCH_SIZE, &mut rng).unwrap();
    // The lowest box top on a coarse scan away from the spawn pad.
    let mut lowest = (0.0, 0.0, f32::INFINITY);
    for j in 0..40 {
        for i in 0..40 {
            let (x, y) = (1.0 + i as f32 * 0.05, 1.0 + j as f32 * 0.05);
            let h = terrain.height_at(x, y);
            let flat_around =
                [(0.06, 0.0), (-0.06, 0.0), (0.0, 0.06), (0.0, -0.06)].iter().all(|(dx, dy)| terrain.height_at(x + dx, y + dy) == h);
            if flat_around && h < lowest.2 {
                lowest = (x, y, h);
            }
        }
    }
    let (x, y, top) = lowest;
    assert!(top < -0.02, "the nominal box field has cells well below 0 (lowest found {top})");
    let r = 0.04;
    let rest = drop_ball(&terrain, x, y, r);
    assert!(
        (rest - (top + r)).abs() < 0.005,
        "ball on the box at ({x:.2}, {y:.2}) rests at z = {rest:.4}; the box top is {top:.4} (expected {:.4})",
        top + r
    );
}

/// The waves cause (docs/sim.md, "Terrain truth"): a robot spawned on waves had its
/// hind feet up to 6 cm inside the heightfield (spawn height taken at the base, no level
/// pad), where the feet stayed trapped and the shanks dragged on the surface. Every
/// class now spawns on a level pad: after 1 s of standing the foot spheres rest on the
/// surface (within 5 mm) and nothing but the feet touches the ground.
#[test]
fn a_spawned_robot_stands_on_the_surface_of_every_class() {
    let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
    for class in TerrainClass::ALL {
        for seed in 0..3 {
            // Friction 1 on every class: the default pose splays on oil, by design (standing.rs).
            let scenario = Scenario::patch(TerrainParams::nominal(class).with_friction(1.0), 10.0, seed).unwrap();
            let mut env = SimEnv::new(model.clone(), scenario, EnvConfig::default(), seed).unwrap();
            for _ in 0..(1.0 / loco_sim::spec::POLICY_DT) as usize {
                let touching = env.step(&loco_sim::spec::DEFAULT_JOINT_POS).unwrap().non_foot_contacts;
                assert_eq!(touching, 0, "{class} seed {seed}: {:?}", env.ground_contacts());
            }
            for (leg, f) in env.state().foot_pos.iter().enumerate() {
                let radius = model.feet[leg].radius;
                let gap = f[2] - radius - env.terrain().height_at(f[0], f[1]);
                assert!(gap.abs() < 0.005, "{class} seed {seed}: foot {leg} is {gap:.4} m off the surface");
            }
        }
    }
}
