//! Turns a [`Terrain`] into fixed rapier colliders.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use crate::physics::{ground_groups, wave_heightfield_groups, wave_surface_groups};
use crate::terrain::{pillar_rect, Rect, Region, Surface, Terrain};
use crate::wave_contact::WaveSurface;

/// Coarsest heightfield resolution of wave regions, m.
pub const WAVES_CELL: f32 = 0.1;
/// Largest gap allowed between the heightfield's flat triangles and the analytic waves, m.
pub const WAVES_MAX_INTERPOLATION_ERROR: f32 = 0.0015;
/// Thickness of slabs below flat surfaces, m (thick enough that nothing tunnels).
const SLAB: f32 = 0.5;

/// Tag (`user_data`) of the apron's colliders; a region's colliders carry its index + 1.
pub const APRON_TAG: u128 = 0;

/// Colliders are tagged with their region index + 1 in `user_data` ([`APRON_TAG`] for
/// the apron), so a contact can be traced back to a region ([`ground_collider_name`]).
///
/// The colliders are the analytic terrain ([`Terrain::height_at`]) everywhere, which
/// `crates/sim/tests/terrain_truth.rs` checks by ray casts: the apron (level at 0) lies
/// only outside the regions, so it never fills a pit, a low box or a wave trough.
///
/// With `analytic_wave_feet`, each waves region also gets a [`WaveSurface`] collider that
/// only the feet meet, and its heightfield is then for the other links only.
pub fn build_ground(world: &mut PhysicsWorld, terrain: &Terrain, analytic_wave_feet: bool) -> usize {
    let mut count = 0;
    let holes: Vec<Rect> = terrain.regions.iter().map(|r| r.rect).collect();
    for piece in terrain.apron.minus(&holes) {
        count += insert_box(world, slab(&piece, 0.0), terrain.apron_friction, APRON_TAG);
    }
    for (ri, r) in terrain.regions.iter().enumerate() {
        count += build_region(world, r, ri as u128 + 1, analytic_wave_feet);
    }
    count
}

/// A SLAB-thick box over `r` whose top face is at `top`.
fn slab(r: &Rect, top: f32) -> (Vector, Vector) {
    slab_between(r, top - SLAB, top)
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

fn build_region(world: &mut PhysicsWorld, r: &Region, tag: u128, analytic_wave_feet: bool) -> usize {
    let rect = r.rect;
    match &r.surface {
        Surface::Flat { z } => insert_box(world, slab(&rect, *z), r.friction, tag),
        Surface::Waves { amplitude, wavelength, phase_x, phase_y, taper, pad } => {
            // One heightfield per tile, each as coarse as its own curvature allows: the
            // tapers (x edges, around the pad) bend the surface several times more than
            // the open waves, which a single uniform grid had to resolve everywhere.
            let mut n = 0;
            for (tile, tapered) in wave_tiles(&rect, *taper, pad.as_ref()) {
                let cell = if tapered { waves_cell(*amplitude, *wavelength, *taper) } else { waves_cell(*amplitude, *wavelength, 0.0) };
                world.insert_collider(wave_heightfield(r, &tile, cell, analytic_wave_feet, tag), None);
                n += 1;
            }
            if analytic_wave_feet {
                let surface = WaveSurface {
                    rect,
                    amplitude: *amplitude,
                    wavelength: *wavelength,
                    phase_x: *phase_x,
                    phase_y: *phase_y,
                    taper: *taper,
                    pad: *pad,
                };
                let c = ColliderBuilder::new(SharedShape::new(surface))
                    .friction(r.friction)
                    .friction_combine_rule(CoefficientCombineRule::Multiply)
                    .collision_groups(wave_surface_groups())
                    .user_data(tag);
                world.insert_collider(c, None);
                n += 1;
            }
            // A slab under the waves' lowest point catches anything that slips through.
            n + insert_box(world, slab(&rect, -amplitude - 0.05), r.friction, tag)
        }
        Surface::Pillars { cell, pitch, nx, ny, tops, floor_z } => {
            let mut n = insert_box(world, slab(&rect, *floor_z), r.friction, tag);
            for j in 0..*ny {
                for i in 0..*nx {
                    let Some(top) = tops[j * nx + i] else {
                        continue;
                    };
                    let face = pillar_rect(&rect, *cell, *pitch, *nx, *ny, i, j);
                    if face.is_empty() || top <= *floor_z {
                        continue;
                    }
                    n += insert_box(world, slab_between(&face, *floor_z, top), r.friction, tag);
                }
            }
            n
        }
    }
}

/// A heightfield over `tile` (part of waves region `r`) sampling [`Region::height_at`]
/// every `cell` or closer, its vertices on the tile's edges.
fn wave_heightfield(r: &Region, tile: &Rect, cell: f32, analytic_wave_feet: bool, tag: u128) -> ColliderBuilder {
    let nx = ((tile.width() / cell).ceil() as usize).max(1) + 1;
    let ny = ((tile.depth() / cell).ceil() as usize).max(1) + 1;
    // parry heightfields are Y-up: local (x, y=height, z). Rotating +90 deg about X
    // maps local y -> world z and local z -> world -y. Rows advance along local z.
    let mut heights = Array2::zeros(ny, nx);
    for i in 0..ny {
        let local_z = -0.5 * tile.depth() + i as f32 * tile.depth() / (ny - 1) as f32;
        let y = 0.5 * (tile.y0 + tile.y1) - local_z;
        for j in 0..nx {
            let x = tile.x0 + j as f32 * tile.width() / (nx - 1) as f32;
            heights[(i, j)] = r.height_at(x, y);
        }
    }
    let pose = Pose::from_parts(
        Vector::new(0.5 * (tile.x0 + tile.x1), 0.5 * (tile.y0 + tile.y1), 0.0),
        Rotation::from_axis_angle(Vector::X, std::f32::consts::FRAC_PI_2),
    );
    ColliderBuilder::heightfield(heights, Vector::new(tile.width(), 1.0, tile.depth()))
        .position(pose)
        .friction(r.friction)
        .friction_combine_rule(CoefficientCombineRule::Multiply)
        .collision_groups(wave_heightfield_groups(!analytic_wave_feet))
        .user_data(tag)
}

/// The waves region `rect` cut into tiles, each flagged when a taper (within `taper` of
/// the x edges, or around the spawn `pad` and off it) bends the surface there: the cuts
/// run where a taper begins or ends, and tiles of one column with the same flag merge.
/// The tiles cover `rect` exactly, edge to edge.
pub fn wave_tiles(rect: &Rect, taper: f32, pad: Option<&Rect>) -> Vec<(Rect, bool)> {
    let mut xs = vec![rect.x0, rect.x1, rect.x0 + taper, rect.x1 - taper];
    let mut ys = vec![rect.y0, rect.y1];
    if let Some(p) = pad {
        xs.extend([p.x0 - taper, p.x0, p.x1, p.x1 + taper]);
        ys.extend([p.y0 - taper, p.y0, p.y1, p.y1 + taper]);
    }
    let cuts = |v: &mut Vec<f32>, lo: f32, hi: f32| {
        v.retain(|c| c.is_finite() && *c >= lo && *c <= hi);
        v.sort_by(f32::total_cmp);
        v.dedup_by(|a, b| (*a - *b).abs() < 1e-4);
    };
    cuts(&mut xs, rect.x0, rect.x1);
    cuts(&mut ys, rect.y0, rect.y1);
    let tapered = |t: &Rect| {
        let near_edge = taper > 0.0 && (t.x0 < rect.x0 + taper || t.x1 > rect.x1 - taper);
        let around_pad = pad.is_some_and(|p| {
            let inside = t.x0 >= p.x0 && t.x1 <= p.x1 && t.y0 >= p.y0 && t.y1 <= p.y1;
            let near = t.x0 < p.x1 + taper && t.x1 > p.x0 - taper && t.y0 < p.y1 + taper && t.y1 > p.y0 - taper;
            near && !inside
        });
        near_edge || around_pad
    };
    let mut tiles = Vec::new();
    for xw in xs.windows(2) {
        let mut run: Option<(Rect, bool)> = None;
        for yw in ys.windows(2) {
            let t = Rect { x0: xw[0], x1: xw[1], y0: yw[0], y1: yw[1] };
            let flag = tapered(&t);
            run = match run {
                Some((mut r, f)) if f == flag => {
                    r.y1 = t.y1;
                    Some((r, f))
                }
                Some(done) => {
                    tiles.push(done);
                    Some((t, flag))
                }
                None => Some((t, flag)),
            };
        }
        tiles.extend(run);
    }
    tiles
}

/// Heightfield cell for waves of amplitude `a`, wavelength `l` and edge taper `taper`:
/// fine enough that the flat triangles stay within [`WAVES_MAX_INTERPOLATION_ERROR`] of
/// the analytic surface. Linear interpolation over a cell of side h (its diagonal
/// included) departs from a surface of curvature at most C by C h^2 / 8; for
/// s(x) (a/2)(sin kx + sin ky), with s the smoothstep taper (|s'| <= 1.5/taper,
/// |s''| <= 6/taper^2), C <= a (k^2 + 3 k / taper + 6 / taper^2).
pub fn waves_cell(a: f32, l: f32, taper: f32) -> f32 {
    let k = std::f32::consts::TAU / l;
    let taper_terms = if taper > 0.0 { 3.0 * k / taper + 6.0 / (taper * taper) } else { 0.0 };
    let curvature = a * (k * k + taper_terms);
    if curvature <= 0.0 {
        return WAVES_CELL;
    }
    (8.0 * WAVES_MAX_INTERPOLATION_ERROR / curvature).sqrt().min(WAVES_CELL)
}

/// The box over `r` from `bottom` to `top`: (centre, half extents).
fn slab_between(r: &Rect, bottom: f32, top: f32) -> (Vector, Vector) {
    (
        Vector::new(0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1), 0.5 * (bottom + top)),
        Vector::new(0.5 * r.width(), 0.5 * r.depth(), 0.5 * (top - bottom)),
    )
}

/// What a ground collider's tag names: "apron" or "region N (class)".
pub fn ground_collider_name(terrain: &Terrain, tag: u128) -> String {
    match tag {
        APRON_TAG => "apron".into(),
        t => match terrain.regions.get(t as usize - 1) {
            Some(r) => format!("region {} ({})", t - 1, r.class),
            None => format!("unknown collider tag {t}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether a taper bends the surface at (x, y): within `taper` of an x edge, or within
    /// `taper` of the pad and off it (terrain.rs, `waves_height_and_slope`).
    fn in_taper(rect: &Rect, taper: f32, pad: &Rect, x: f32, y: f32) -> bool {
        let near_edge = x < rect.x0 + taper || x > rect.x1 - taper;
        let near_pad = x > pad.x0 - taper && x < pad.x1 + taper && y > pad.y0 - taper && y < pad.y1 + taper;
        near_edge || (near_pad && !pad.contains(x, y))
    }

    #[test]
    fn wave_tiles_cover_the_region_once_and_flag_every_tapered_point() {
        let rect = Rect { x0: -6.0, x1: 6.0, y0: -6.0, y1: 6.0 };
        let pad = Rect::centered(1.6, 1.2);
        let taper = 0.5;
        let tiles = wave_tiles(&rect, taper, Some(&pad));
        let area: f32 = tiles.iter().map(|(t, _)| t.width() * t.depth()).sum();
        assert!((area - 144.0).abs() < 1e-3, "tiles cover {area} m^2 of 144");
        // Every sample point lies in exactly one tile (off the cut lines), and a tile left
        // coarse holds no point where a taper bends the surface.
        for i in 0..240 {
            for j in 0..240 {
                let (x, y) = (-6.0 + (i as f32 + 0.5) * 0.05, -6.0 + (j as f32 + 0.5) * 0.05);
                let holding: Vec<_> = tiles.iter().filter(|(t, _)| t.contains(x, y)).collect();
                assert_eq!(holding.len(), 1, "({x}, {y}) lies in {} tiles", holding.len());
                if in_taper(&rect, taper, &pad, x, y) {
                    assert!(holding[0].1, "({x}, {y}) bends with the taper but its tile {:?} is coarse", holding[0].0);
                }
            }
        }
        // The open waves are most of the patch: what the tiling is for.
        let coarse: f32 = tiles.iter().filter(|(_, f)| !f).map(|(t, _)| t.width() * t.depth()).sum();
        assert!(coarse > 0.7 * area, "only {coarse} m^2 left coarse");
        // Without a pad only the x edges taper: three columns.
        assert_eq!(wave_tiles(&rect, taper, None).len(), 3);
    }
}
