//! What a viewer draws of the ground: the same analytic terrain the colliders are,
//! as boxes (flat ground, pit floors, every stone and box) and triangle meshes (waves).
//!
//! `sim_node` publishes it as `visualization_msgs/MarkerArray` on `/terrain/markers`
//! (latched, recorded in bags), so RViz, Foxglove and the replay viewer show the ground
//! the robot walks on. Boxes are exact (the colliders' cuboids); a wave mesh samples
//! `Region::height_at` on a grid (vertices on the surface, the flat triangles within
//! a few mm of it at the default cell).
use crate::terrain::{pillar_rect, Rect, Region, Surface, Terrain};
use crate::TerrainClass;

/// Thickness of the slab drawn for flat ground and pit floors, m.
pub const SLAB_THICKNESS: f32 = 0.02;
/// Largest cell of a wave mesh, m (finer where the waves are short or steep).
pub const WAVES_VISUAL_CELL: f32 = 0.1;

/// An axis-aligned box of ground.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundBox {
    pub center: [f32; 3],
    pub size: [f32; 3],
    pub class: TerrainClass,
    /// A pit floor under stones or boxes (drawn darker), not a foothold.
    pub floor: bool,
}

/// A triangle mesh of ground (waves): vertices counter-clockwise seen from above.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundMesh {
    pub class: TerrainClass,
    pub triangles: Vec<[[f32; 3]; 3]>,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TerrainVisual {
    pub boxes: Vec<GroundBox>,
    pub meshes: Vec<GroundMesh>,
}

/// RGBA of a terrain class (light grey flat, blue oil, green waves, sand stones, brown
/// boxes); pit floors are the class colour at 40%.
pub fn class_colour(class: TerrainClass, floor: bool) -> [f32; 4] {
    let [r, g, b] = match class {
        TerrainClass::Flat => [0.78, 0.78, 0.75],
        TerrainClass::FlatOil => [0.30, 0.42, 0.70],
        TerrainClass::Waves => [0.40, 0.65, 0.40],
        TerrainClass::SteppingStones => [0.85, 0.70, 0.45],
        TerrainClass::Boxes => [0.70, 0.47, 0.30],
    };
    let k = if floor { 0.4 } else { 1.0 };
    [r * k, g * k, b * k, 1.0]
}

fn slab(rect: &Rect, bottom: f32, top: f32, class: TerrainClass, floor: bool) -> GroundBox {
    GroundBox {
        center: [0.5 * (rect.x0 + rect.x1), 0.5 * (rect.y0 + rect.y1), 0.5 * (bottom + top)],
        size: [rect.width(), rect.depth(), top - bottom],
        class,
        floor,
    }
}

fn region_visual(r: &Region, out: &mut TerrainVisual) {
    let rect = r.rect;
    match &r.surface {
        Surface::Flat { z } => out.boxes.push(slab(&rect, z - SLAB_THICKNESS, *z, r.class, false)),
        Surface::Waves { wavelength, .. } => {
            // 16 cells a wavelength: within 3 mm of the steepest waves in range (C h^2 / 8).
            let cell = WAVES_VISUAL_CELL.min(wavelength / 16.0);
            let nx = ((rect.width() / cell).ceil() as usize).max(1);
            let ny = ((rect.depth() / cell).ceil() as usize).max(1);
            let vertex = |i: usize, j: usize| {
                let x = (rect.x0 + i as f32 * rect.width() / nx as f32).min(rect.x1);
                let y = (rect.y0 + j as f32 * rect.depth() / ny as f32).min(rect.y1);
                [x, y, r.height_at(x.min(rect.x1 - 1e-5), y.min(rect.y1 - 1e-5))]
            };
            let mut triangles = Vec::with_capacity(2 * nx * ny);
            for j in 0..ny {
                for i in 0..nx {
                    let (a, b, c, d) = (vertex(i, j), vertex(i + 1, j), vertex(i + 1, j + 1), vertex(i, j + 1));
                    triangles.push([a, b, c]);
                    triangles.push([a, c, d]);
                }
            }
            out.meshes.push(GroundMesh { class: r.class, triangles });
        }
        Surface::Pillars { cell, pitch, nx, ny, tops, floor_z } => {
            out.boxes.push(slab(&rect, floor_z - SLAB_THICKNESS, *floor_z, r.class, true));
            for j in 0..*ny {
                for i in 0..*nx {
                    let Some(top) = tops[j * nx + i] else { continue };
                    let face = pillar_rect(&rect, *cell, *pitch, *nx, *ny, i, j);
                    if face.is_empty() || top <= *floor_z {
                        continue;
                    }
                    out.boxes.push(slab(&face, *floor_z, top, r.class, false));
                }
            }
        }
    }
}

/// The ground of `terrain` as a viewer draws it: the apron (outside every region),
/// then each region in order.
pub fn terrain_visual(terrain: &Terrain) -> TerrainVisual {
    let mut out = TerrainVisual::default();
    let holes: Vec<Rect> = terrain.regions.iter().map(|r| r.rect).collect();
    for piece in terrain.apron.minus(&holes) {
        out.boxes.push(slab(&piece, -SLAB_THICKNESS, 0.0, TerrainClass::Flat, false));
    }
    for r in &terrain.regions {
        region_visual(r, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Track;

    /// The visual is the terrain: every box top and every mesh vertex lies on
    /// `height_at` (box tops at their centre, inside the box's own region).
    #[test]
    fn the_tracks_visual_lies_on_the_terrain() {
        let track = Track::multi_terrain().unwrap();
        let terrain = track.terrain();
        let v = terrain_visual(&terrain);
        let mut stones = 0;
        for b in v.boxes.iter().filter(|b| !b.floor) {
            let [x, y, _] = b.center;
            let top = b.center[2] + 0.5 * b.size[2];
            assert!((terrain.height_at(x, y) - top).abs() < 1e-4, "box {b:?}: top {top}, height_at {}", terrain.height_at(x, y));
            assert_eq!(terrain.class_at(x, y), b.class, "box {b:?}");
            stones += (b.class == TerrainClass::SteppingStones) as usize;
        }
        assert!(stones > 50, "the track's two stone segments have {stones} stones");
        let waves = v.meshes.iter().filter(|m| m.class == TerrainClass::Waves).count();
        assert_eq!(waves, 3, "three wave segments");
        // (Vertices on a segment's edges are the waves' own, where the next ground begins.)
        let half = 0.5 * track.width - 1e-4;
        let on_an_edge = |x: f32| track.segments.iter().any(|s| (x - s.start).abs() < 1e-4 || (x - s.end).abs() < 1e-4);
        for m in &v.meshes {
            for p in m.triangles.iter().flatten().filter(|p| !on_an_edge(p[0])) {
                let h = terrain.height_at(p[0], p[1].clamp(-half, half));
                assert!((h - p[2]).abs() < 1e-3, "vertex {p:?}: height_at {h}");
            }
        }
    }
}
