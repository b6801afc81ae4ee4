//! Turns a [`Terrain`] into fixed rapier colliders.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use crate::physics::ground_groups;
use crate::terrain::{pillar_origin, waves_height, Rect, Region, Surface, Terrain};

/// Heightfield resolution of wave regions, m.
pub const WAVES_CELL: f32 = 0.1;
/// Thickness of slabs below flat surfaces, m (thick enough that nothing tunnels).
const SLAB: f32 = 0.5;

/// Colliders are tagged with their region index + 1 in `user_data` (0 = apron), so a
/// contact can be traced back to a region.
pub fn build_ground(world: &mut PhysicsWorld, terrain: &Terrain) -> usize {
    let mut count = 0;
    // The apron: flat ground under and around everything, 1 cm below the regions'
    // zero level so that region surfaces at 0 are the ones touched.
    let a = terrain.apron;
    count += insert_box(world, slab(&a, -0.01), terrain.apron_friction, 0);
    for (ri, r) in terrain.regions.iter().enumerate() {
        count += build_region(world, r, ri as u128 + 1);
    }
    count
}

fn slab(r: &Rect, top: f32) -> (Vector, Vector) {
    (
        Vector::new(0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1), top - 0.5 * SLAB),
        Vector::new(0.5 * r.width(), 0.5 * r.depth(), 0.5 * SLAB),
    )
}

fn insert_box(world: &mut PhysicsWorld, (center, half): (Vector, Vector), friction: f32, tag: u128) -> usize {
    let c = ColliderBuilder::cuboid(half.x, half.y, half.z)
        .translation(center)
        .friction(friction)
        .friction_combine_rule(CoefficientCombineRule::Multiply)
        .collision_groups(ground_groups())
        .user_data(tag);
    world.insert_collider(c, None);
    1
}

fn build_region(world: &mut PhysicsWorld, r: &Region, tag: u128) -> usize {
    let rect = r.rect;
    match &r.surface {
        Surface::Flat { z } => insert_box(world, slab(&rect, *z), r.friction, tag),
        Surface::Waves { amplitude, wavelength, phase_x, phase_y, taper } => {
            let nx = ((rect.width() / WAVES_CELL).round() as usize).max(1) + 1;
            let ny = ((rect.depth() / WAVES_CELL).round() as usize).max(1) + 1;
            // parry heightfields are Y-up: local (x, y=height, z). Rotating +90 deg about X
            // maps local y -> world z and local z -> world -y. Rows advance along local z.
            let mut heights = Array2::zeros(ny, nx);
            for i in 0..ny {
                let local_z = -0.5 * rect.depth() + i as f32 * rect.depth() / (ny - 1) as f32;
                let y = 0.5 * (rect.y0 + rect.y1) - local_z;
                for j in 0..nx {
                    let x = rect.x0 + j as f32 * rect.width() / (nx - 1) as f32;
                    heights[(i, j)] = waves_height(&rect, *amplitude, *wavelength, *phase_x, *phase_y, *taper, x, y);
                }
            }
            let pose = Pose::from_parts(
                Vector::new(0.5 * (rect.x0 + rect.x1), 0.5 * (rect.y0 + rect.y1), 0.0),
                Rotation::from_axis_angle(Vector::X, std::f32::consts::FRAC_PI_2),
            );
            let c = ColliderBuilder::heightfield(heights, Vector::new(rect.width(), 1.0, rect.depth()))
                .position(pose)
                .friction(r.friction)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(ground_groups())
                .user_data(tag);
            world.insert_collider(c, None);
            // A slab under the waves' lowest point catches anything that slips through.
            1 + insert_box(world, slab(&rect, -amplitude - 0.05), r.friction, tag)
        }
        Surface::Pillars { cell, pitch, nx, ny, tops, floor_z } => {
            let mut n = insert_box(world, slab(&rect, *floor_z), r.friction, tag);
            let (ox, oy) = pillar_origin(&rect, *pitch, *nx, *ny);
            let margin = 0.5 * (pitch - cell);
            for j in 0..*ny {
                for i in 0..*nx {
                    if let Some(top) = tops[j * nx + i] {
                        let x0 = ox + i as f32 * pitch + margin;
                        let y0 = oy + j as f32 * pitch + margin;
                        let height = top - floor_z;
                        let half = Vector::new(0.5 * cell, 0.5 * cell, 0.5 * height);
                        let center = Vector::new(x0 + 0.5 * cell, y0 + 0.5 * cell, floor_z + 0.5 * height);
                        n += insert_box(world, (center, half), r.friction, tag);
                    }
                }
            }
            n
        }
    }
}
