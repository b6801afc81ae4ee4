//! Terrain classes, their parameter ranges (theta_c), class sampling Cat(alpha), and
//! the generated ground: rectangular regions, each with a surface, a friction and a
//! class. The region list is the class map (the privileged observation z) and the
//! source of the ground colliders.
//!
//! Geometry choices (measured, see docs/benchmarks.md): flat ground is one cuboid;
//! waves are a heightfield (smooth, 0.1 m cells); boxes and stepping stones are
//! cuboid pillars, which rapier collides far faster than a fine heightfield with
//! vertical steps.

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{SimError, SimResult};

/// The terrain classes of the paper, with fixed ids (DESIGN.md).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum TerrainClass {
    #[default]
    Flat = 0,
    FlatOil = 1,
    Waves = 2,
    SteppingStones = 3,
    Boxes = 4,
}

impl TerrainClass {
    pub const ALL: [TerrainClass; 5] =
        [TerrainClass::Flat, TerrainClass::FlatOil, TerrainClass::Waves, TerrainClass::SteppingStones, TerrainClass::Boxes];
    pub const COUNT: usize = 5;

    pub fn id(self) -> u8 {
        self as u8
    }
    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.get(id as usize).copied()
    }
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.name() == name)
    }
    /// Whether a patch of this class gets harder with the training difficulty
    /// ([`TerrainRanges::sample_params_at`]): every class but flat.
    pub fn scales_with_difficulty(self) -> bool {
        self != TerrainClass::Flat
    }
    pub fn name(self) -> &'static str {
        match self {
            TerrainClass::Flat => "flat",
            TerrainClass::FlatOil => "flat_oil",
            TerrainClass::Waves => "waves",
            TerrainClass::SteppingStones => "stepping_stones",
            TerrainClass::Boxes => "boxes",
        }
    }
}

impl fmt::Display for TerrainClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TerrainClass {
    type Err = SimError;
    fn from_str(s: &str) -> SimResult<Self> {
        Self::ALL.iter().copied().find(|c| c.name() == s).ok_or_else(|| SimError::UnknownTerrain(s.to_string()))
    }
}

/// Parameters theta_c of one terrain patch. Lengths in m.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "class", rename_all = "snake_case", deny_unknown_fields)]
pub enum TerrainParams {
    Flat {
        friction: f32,
    },
    /// Planar, low friction.
    FlatOil {
        friction: f32,
    },
    /// Continuous elevation: h = A/2 (sin(2 pi x / L) + sin(2 pi y / L)), so |h| <= A.
    Waves {
        friction: f32,
        amplitude: f32,
        wavelength: f32,
    },
    /// Square stones (tops at 0 +- height_noise) separated by gaps over a pit.
    SteppingStones {
        friction: f32,
        stone_size: f32,
        gap: f32,
        height_noise: f32,
        pit_depth: f32,
    },
    /// A grid of square boxes whose tops are uniform in [-max_height/2, max_height/2].
    Boxes {
        friction: f32,
        cell_size: f32,
        max_height: f32,
    },
}

impl TerrainParams {
    pub fn class(&self) -> TerrainClass {
        match self {
            TerrainParams::Flat { .. } => TerrainClass::Flat,
            TerrainParams::FlatOil { .. } => TerrainClass::FlatOil,
            TerrainParams::Waves { .. } => TerrainClass::Waves,
            TerrainParams::SteppingStones { .. } => TerrainClass::SteppingStones,
            TerrainParams::Boxes { .. } => TerrainClass::Boxes,
        }
    }
    pub fn friction(&self) -> f32 {
        match *self {
            TerrainParams::Flat { friction }
            | TerrainParams::FlatOil { friction }
            | TerrainParams::Waves { friction, .. }
            | TerrainParams::SteppingStones { friction, .. }
            | TerrainParams::Boxes { friction, .. } => friction,
        }
    }
    pub fn with_friction(mut self, mu: f32) -> Self {
        match &mut self {
            TerrainParams::Flat { friction }
            | TerrainParams::FlatOil { friction }
            | TerrainParams::Waves { friction, .. }
            | TerrainParams::SteppingStones { friction, .. }
            | TerrainParams::Boxes { friction, .. } => *friction = mu,
        }
        self
    }

    /// The nominal parameters of a class (the middle of its training range).
    pub fn nominal(class: TerrainClass) -> Self {
        TerrainRanges::default().nominal(class)
    }

    pub fn validate(&self) -> SimResult<()> {
        let bad = |m: String| Err(SimError::TerrainParams(format!("{}: {m}", self.class())));
        let mu = self.friction();
        if !(mu.is_finite() && mu > 0.0 && mu <= 10.0) {
            return bad(format!("friction must be in (0, 10], got {mu}"));
        }
        match *self {
            TerrainParams::Waves { amplitude, wavelength, .. } => {
                if !(amplitude.is_finite() && (0.0..=1.0).contains(&amplitude)) {
                    return bad(format!("amplitude must be in [0, 1] m, got {amplitude}"));
                }
                if !(wavelength.is_finite() && wavelength >= 0.4) {
                    return bad(format!("wavelength must be >= 0.4 m (heightfield cells are 0.1 m), got {wavelength}"));
                }
            }
            TerrainParams::SteppingStones { stone_size, gap, height_noise, pit_depth, .. } => {
                if !(stone_size.is_finite() && stone_size >= 0.1) {
                    return bad(format!("stone_size must be >= 0.1 m, got {stone_size}"));
                }
                if !(gap.is_finite() && (0.0..=1.0).contains(&gap)) {
                    return bad(format!("gap must be in [0, 1] m, got {gap}"));
                }
                if !(height_noise.is_finite() && (0.0..=0.2).contains(&height_noise)) {
                    return bad(format!("height_noise must be in [0, 0.2] m, got {height_noise}"));
                }
                if !(pit_depth.is_finite() && (0.05..=5.0).contains(&pit_depth)) {
                    return bad(format!("pit_depth must be in [0.05, 5] m, got {pit_depth}"));
                }
            }
            TerrainParams::Boxes { cell_size, max_height, .. } => {
                if !(cell_size.is_finite() && cell_size >= 0.1) {
                    return bad(format!("cell_size must be >= 0.1 m, got {cell_size}"));
                }
                if !(max_height.is_finite() && (0.0..=1.0).contains(&max_height)) {
                    return bad(format!("max_height must be in [0, 1] m, got {max_height}"));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A closed interval `[min, max]` sampled uniformly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub min: f32,
    pub max: f32,
}

impl Range {
    pub const fn new(min: f32, max: f32) -> Self {
        Self { min, max }
    }
    pub fn mid(&self) -> f32 {
        0.5 * (self.min + self.max)
    }
    pub fn sample(&self, rng: &mut impl Rng) -> f32 {
        if self.max > self.min {
            rng.random_range(self.min..=self.max)
        } else {
            self.min
        }
    }
}

/// The parameter ranges theta_c^min..theta_c^max of every class, and the class
/// weights alpha of Cat(alpha) for the generalist.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainRanges {
    /// Class weights in class-id order (normalised when sampling).
    pub alpha: [f32; TerrainClass::COUNT],
    pub flat_friction: Range,
    /// Oil: low enough that the fixed default pose splays, high enough that a gait
    /// exists (docs/sim.md, "Oil friction").
    pub oil_friction: Range,
    pub waves_amplitude: Range,
    pub waves_wavelength: Range,
    pub stone_size: Range,
    pub stone_gap: Range,
    pub stone_height_noise: f32,
    pub stone_pit_depth: f32,
    pub box_cell_size: Range,
    pub box_max_height: Range,
}

impl Default for TerrainRanges {
    fn default() -> Self {
        Self {
            alpha: [0.2; TerrainClass::COUNT],
            flat_friction: Range::new(0.6, 1.2),
            oil_friction: Range::new(0.25, 0.45),
            waves_amplitude: Range::new(0.02, 0.15),
            waves_wavelength: Range::new(1.5, 3.0),
            stone_size: Range::new(0.4, 0.7),
            // At most about the foot's 6.3 cm: a blind policy cannot avoid a gap its foot
            // fits into (0 of 16 crossings at 6 cm, docs/evaluation.md "Stone fields"), so
            // wider gaps trained falls, not walking. 0.05-0.20 m until 2026-12-16.
            stone_gap: Range::new(0.02, 0.06),
            stone_height_noise: 0.02,
            stone_pit_depth: 0.5,
            box_cell_size: Range::new(0.4, 0.8),
            box_max_height: Range::new(0.02, 0.15),
        }
    }
}

impl TerrainRanges {
    pub fn nominal(&self, class: TerrainClass) -> TerrainParams {
        let friction = self.flat_friction.mid();
        match class {
            TerrainClass::Flat => TerrainParams::Flat { friction: 1.0 },
            TerrainClass::FlatOil => TerrainParams::FlatOil { friction: self.oil_friction.mid() },
            TerrainClass::Waves => {
                TerrainParams::Waves { friction, amplitude: self.waves_amplitude.mid(), wavelength: self.waves_wavelength.mid() }
            }
            TerrainClass::SteppingStones => TerrainParams::SteppingStones {
                friction,
                stone_size: self.stone_size.mid(),
                gap: self.stone_gap.mid(),
                height_noise: self.stone_height_noise,
                pit_depth: self.stone_pit_depth,
            },
            TerrainClass::Boxes => {
                TerrainParams::Boxes { friction, cell_size: self.box_cell_size.mid(), max_height: self.box_max_height.mid() }
            }
        }
    }

    /// theta_c ~ U(theta_min, theta_max) for a given class.
    pub fn sample_params(&self, class: TerrainClass, rng: &mut impl Rng) -> TerrainParams {
        self.sample_params_at(class, 1.0, rng)
    }

    /// theta_c at difficulty `d` in [0, 1] (the training difficulty curriculum): theta_c
    /// is drawn as [`sample_params`](Self::sample_params) draws it (the same random
    /// numbers), then each parameter that makes the class hard moves from its easy end
    /// toward the drawn value by `d`. Easy ends: wave amplitude 0, stone gap and height
    /// noise 0 with the largest stone size, box height 0, oil friction at the flat
    /// range's minimum. `d = 1` is exactly theta_c ~ U(min, max); `d = 0` is level ground
    /// of the class (still the class: its friction, its geometry generator).
    pub fn sample_params_at(&self, class: TerrainClass, d: f32, rng: &mut impl Rng) -> TerrainParams {
        let d = if d.is_finite() { d.clamp(0.0, 1.0) } else { 1.0 };
        let toward = |easy: f32, hard: f32| if d >= 1.0 { hard } else { easy + d * (hard - easy) };
        let friction = self.flat_friction.sample(rng);
        match class {
            TerrainClass::Flat => TerrainParams::Flat { friction },
            TerrainClass::FlatOil => TerrainParams::FlatOil {
                friction: toward(self.flat_friction.min.max(self.oil_friction.max), self.oil_friction.sample(rng)),
            },
            TerrainClass::Waves => TerrainParams::Waves {
                friction,
                amplitude: toward(0.0, self.waves_amplitude.sample(rng)),
                wavelength: self.waves_wavelength.sample(rng),
            },
            TerrainClass::SteppingStones => TerrainParams::SteppingStones {
                friction,
                stone_size: toward(self.stone_size.max, self.stone_size.sample(rng)),
                gap: toward(0.0, self.stone_gap.sample(rng)),
                height_noise: toward(0.0, self.stone_height_noise),
                pit_depth: self.stone_pit_depth,
            },
            TerrainClass::Boxes => TerrainParams::Boxes {
                friction,
                cell_size: self.box_cell_size.sample(rng),
                max_height: toward(0.0, self.box_max_height.sample(rng)),
            },
        }
    }

    /// c ~ Cat(alpha).
    pub fn sample_class(&self, rng: &mut impl Rng) -> TerrainClass {
        let total: f32 = self.alpha.iter().sum();
        let mut u = rng.random_range(0.0..total.max(f32::MIN_POSITIVE));
        for (i, w) in self.alpha.iter().enumerate() {
            if u < *w {
                return TerrainClass::ALL[i];
            }
            u -= *w;
        }
        TerrainClass::ALL[TerrainClass::COUNT - 1]
    }
}

/// Training episodes that start on another class and walk onto the patch's own (issue 13
/// item 3, "spawns that cross class boundaries"). On the track a specialist takes over
/// with its hind feet still on the previous segment's ground, at a boundary it never saw
/// in training: the privileged selector's falls cluster within 0.3 m past the waves ->
/// high boxes boundary (docs/training.md "Crossings"). With probability `share` an episode's
/// patch is a [`Terrain::patch_with_stripe`]: a stripe of a `from` class across the patch
/// (full width in y) that holds the spawn, its edges `stripe_edge` from the spawn along x,
/// and the patch's class on both sides, so that walking along any heading but +-y leaves
/// the stripe within a few metres. `share = 0` (the default) draws no random numbers, so
/// runs without crossings are bit for bit what they were.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crossings {
    /// Share of episodes that start on a stripe, in [0, 1].
    pub share: f32,
    /// Weights of the stripe's class, in class-id order (flat, flat_oil, waves,
    /// stepping_stones, boxes); the patch's own class is never drawn. Its parameters come
    /// from the run's `ranges`, at the run's difficulty of that class.
    pub from: [f32; TerrainClass::COUNT],
    /// Distance from the spawn to each edge of the stripe along x, m (each drawn on its
    /// own; at least 0.8 m, so the spawn pad lies inside).
    pub stripe_edge: Range,
}

impl Default for Crossings {
    fn default() -> Self {
        Self { share: 0.0, from: [1.0; TerrainClass::COUNT], stripe_edge: Range::new(0.8, 2.0) }
    }
}

impl Crossings {
    /// Errors naming the field at fault.
    pub fn validate(&self) -> SimResult<()> {
        let err = |m: String| Err(SimError::TerrainParams(format!("crossings: {m}")));
        if !(0.0..=1.0).contains(&self.share) {
            return err(format!("share must be in [0, 1], got {}", self.share));
        }
        if self.from.iter().any(|w| !(w.is_finite() && *w >= 0.0)) || self.from.iter().sum::<f32>() <= 0.0 {
            return err(format!("from needs finite weights >= 0 with a positive sum, got {:?}", self.from));
        }
        let e = self.stripe_edge;
        if !(e.min.is_finite() && e.max.is_finite() && e.min >= 0.8 && e.max >= e.min && e.max <= 6.0) {
            return err(format!(
                "stripe_edge must satisfy 0.8 <= min <= max <= 6 m (the spawn pad is 0.8 m deep), got [{}, {}]",
                e.min, e.max
            ));
        }
        Ok(())
    }

    /// Whether this episode crosses, and from which class (None: a plain patch). Draws
    /// nothing when `share` is 0, or when no class but `own` has weight.
    pub fn draw(&self, own: TerrainClass, rng: &mut impl Rng) -> Option<TerrainClass> {
        let total: f32 = TerrainClass::ALL.iter().filter(|c| **c != own).map(|c| self.from[c.id() as usize]).sum();
        if self.share <= 0.0 || total <= 0.0 || rng.random::<f32>() >= self.share {
            return None;
        }
        let mut u = rng.random_range(0.0..total);
        for c in TerrainClass::ALL.into_iter().filter(|c| *c != own) {
            let w = self.from[c.id() as usize];
            if u < w {
                return Some(c);
            }
            u -= w;
        }
        TerrainClass::ALL.into_iter().rev().find(|c| *c != own && self.from[c.id() as usize] > 0.0)
    }
}

/// An axis-aligned rectangle in the ground plane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    pub x0: f32,
    pub x1: f32,
    pub y0: f32,
    pub y1: f32,
}

impl Rect {
    pub fn centered(size_x: f32, size_y: f32) -> Self {
        Self { x0: -0.5 * size_x, x1: 0.5 * size_x, y0: -0.5 * size_y, y1: 0.5 * size_y }
    }
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }
    pub fn width(&self) -> f32 {
        self.x1 - self.x0
    }
    pub fn depth(&self) -> f32 {
        self.y1 - self.y0
    }
    pub fn is_empty(&self) -> bool {
        !(self.x1 > self.x0 && self.y1 > self.y0)
    }
    /// The overlap of two rectangles (empty where they do not overlap).
    pub fn intersect(&self, o: &Rect) -> Rect {
        Rect { x0: self.x0.max(o.x0), x1: self.x1.min(o.x1), y0: self.y0.max(o.y0), y1: self.y1.min(o.y1) }
    }

    /// `self` minus the union of `holes`, as disjoint rectangles: what the apron covers
    /// (ground outside every region). Cut along every hole edge into a grid of cells,
    /// keep the cells no hole covers, merge runs along y within a column and then equal
    /// runs across neighbouring columns.
    pub fn minus(&self, holes: &[Rect]) -> Vec<Rect> {
        let cuts = |lo: f32, hi: f32, edges: &mut dyn Iterator<Item = f32>| {
            let mut v: Vec<f32> = std::iter::once(lo).chain(std::iter::once(hi)).chain(edges.filter(|e| *e > lo && *e < hi)).collect();
            v.sort_by(f32::total_cmp);
            v.dedup();
            v
        };
        let xs = cuts(self.x0, self.x1, &mut holes.iter().flat_map(|h| [h.x0, h.x1]));
        let ys = cuts(self.y0, self.y1, &mut holes.iter().flat_map(|h| [h.y0, h.y1]));
        let mut done: Vec<Rect> = Vec::new();
        let mut open: Vec<Rect> = Vec::new();
        for cx in xs.windows(2) {
            let xm = 0.5 * (cx[0] + cx[1]);
            // Uncovered runs of cells along y in this column.
            let mut runs: Vec<(f32, f32)> = Vec::new();
            for cy in ys.windows(2) {
                let ym = 0.5 * (cy[0] + cy[1]);
                if holes.iter().any(|h| h.contains(xm, ym)) {
                    continue;
                }
                match runs.last_mut() {
                    Some(run) if run.1 == cy[0] => run.1 = cy[1],
                    _ => runs.push((cy[0], cy[1])),
                }
            }
            let mut next = Vec::with_capacity(runs.len());
            for (y0, y1) in runs {
                match open.iter().position(|r| r.y0 == y0 && r.y1 == y1) {
                    Some(k) => {
                        let mut r = open.swap_remove(k);
                        r.x1 = cx[1];
                        next.push(r);
                    }
                    None => next.push(Rect { x0: cx[0], x1: cx[1], y0, y1 }),
                }
            }
            done.append(&mut open);
            open = next;
        }
        done.append(&mut open);
        done
    }
}

/// The generated shape of one region.
#[derive(Clone, Debug, PartialEq)]
pub enum Surface {
    /// Plane at height `z`.
    Flat { z: f32 },
    /// Waves, tapered to 0 within `taper` of the region's x edges so that
    /// neighbouring segments meet without a step, and within `taper` around the level
    /// spawn `pad` (if any), so that a robot spawned there stands on level ground.
    Waves { amplitude: f32, wavelength: f32, phase_x: f32, phase_y: f32, taper: f32, pad: Option<Rect> },
    /// Grid of pillars with the given top heights (row-major, `nx` along x); `None`
    /// is a gap down to `floor_z`.
    Pillars { cell: f32, pitch: f32, nx: usize, ny: usize, tops: Vec<Option<f32>>, floor_z: f32 },
}

/// One region of the ground: where, what class, which friction, which surface.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    pub rect: Rect,
    pub class: TerrainClass,
    pub friction: f32,
    pub surface: Surface,
}

impl Region {
    /// Generate a region of the given parameters. `keep_flat` is an area (the spawn
    /// pad) that stays solid and level at height 0.
    pub fn generate(rect: Rect, params: &TerrainParams, keep_flat: Option<Rect>, rng: &mut impl Rng) -> Self {
        let surface = match *params {
            TerrainParams::Flat { .. } | TerrainParams::FlatOil { .. } => Surface::Flat { z: 0.0 },
            TerrainParams::Waves { amplitude, wavelength, .. } => Surface::Waves {
                amplitude,
                wavelength,
                phase_x: rng.random_range(0.0..std::f32::consts::TAU),
                phase_y: rng.random_range(0.0..std::f32::consts::TAU),
                taper: 0.5,
                pad: keep_flat,
            },
            TerrainParams::SteppingStones { stone_size, gap, height_noise, pit_depth, .. } => {
                // The grid covers the whole region, centred, and the stones at its edges are
                // cut by it (each keeps at least half its width), so no pit along a border is
                // wider than half a gap. With whole cells only (floor), the rest of the region
                // was a border pit up to half a pitch plus half a gap wide (0.22 m on a 10 m
                // field of 0.6 m stones and 4 cm gaps), a trench a blind robot walked into at
                // the entry of every stone segment of the track and at every patch edge.
                let pitch = stone_size + gap;
                let (nx, ny) = grid_covering(&rect, pitch);
                let tops = (0..nx * ny)
                    .map(|_| Some(if height_noise > 0.0 { rng.random_range(-height_noise..=height_noise) } else { 0.0 }))
                    .collect();
                Surface::Pillars { cell: stone_size, pitch, nx, ny, tops, floor_z: -pit_depth }
            }
            TerrainParams::Boxes { cell_size, max_height, .. } => {
                // The grid covers the whole region (cells at its edges are cut by it), so
                // no strip of floor is left between a box field and its neighbours.
                let (nx, ny) = grid_covering(&rect, cell_size);
                let tops = (0..nx * ny)
                    .map(|_| Some(if max_height > 0.0 { rng.random_range(-0.5 * max_height..=0.5 * max_height) } else { 0.0 }))
                    .collect();
                Surface::Pillars { cell: cell_size, pitch: cell_size, nx, ny, tops, floor_z: -0.5 * max_height - 0.1 }
            }
        };
        let mut region = Region { rect, class: params.class(), friction: params.friction(), surface };
        if let Some(pad) = keep_flat {
            region.flatten(pad);
        }
        region
    }

    /// Make the pillars under `pad` solid and level at 0 (spawn pads; waves level
    /// themselves around their `pad`).
    fn flatten(&mut self, pad: Rect) {
        let rect = self.rect;
        if let Surface::Pillars { pitch, nx, ny, tops, .. } = &mut self.surface {
            let (ox, oy) = pillar_origin(&rect, *pitch, *nx, *ny);
            for j in 0..*ny {
                for i in 0..*nx {
                    let cx0 = ox + i as f32 * *pitch;
                    let cy0 = oy + j as f32 * *pitch;
                    let overlaps = cx0 < pad.x1 && cx0 + *pitch > pad.x0 && cy0 < pad.y1 && cy0 + *pitch > pad.y0;
                    if overlaps {
                        tops[j * *nx + i] = Some(0.0);
                    }
                }
            }
        }
    }

    /// Ground height at (x, y), which must lie in the region.
    pub fn height_at(&self, x: f32, y: f32) -> f32 {
        match &self.surface {
            Surface::Flat { z } => *z,
            Surface::Waves { amplitude, wavelength, phase_x, phase_y, taper, pad } => {
                waves_height(&self.rect, *amplitude, *wavelength, *phase_x, *phase_y, *taper, pad.as_ref(), x, y)
            }
            Surface::Pillars { cell, pitch, nx, ny, tops, floor_z } => {
                let (ox, oy) = pillar_origin(&self.rect, *pitch, *nx, *ny);
                let (fx, fy) = ((x - ox) / pitch, (y - oy) / pitch);
                if fx < 0.0 || fy < 0.0 || fx >= *nx as f32 || fy >= *ny as f32 {
                    return *floor_z;
                }
                // Within its pitch cell, a stone is the centred `cell` square (pillar_rect,
                // which the colliders use); box cells (cell == pitch) have no gap at all.
                let (i, j) = (fx as usize, fy as usize);
                let margin = 0.5 * (pitch - cell);
                let (lx, ly) = (x - ox - i as f32 * pitch, y - oy - j as f32 * pitch);
                let on_stone = margin <= 0.0 || (lx >= margin && lx <= pitch - margin && ly >= margin && ly <= pitch - margin);
                match tops[j * nx + i] {
                    Some(top) if on_stone => top,
                    _ => *floor_z,
                }
            }
        }
    }
}

/// Lower-left corner of the pillar grid: the grid is centred in the region (a grid
/// larger than the region, as box fields are, starts outside it).
/// Cells of `pitch` along x and y that cover `rect` when centred on it (the edge cells cut
/// by it). The 1e-4 keeps a region of exactly n cells from growing an (n+1)th sliver.
fn grid_covering(rect: &Rect, pitch: f32) -> (usize, usize) {
    let cells = |len: f32| ((len / pitch - 1e-4).ceil().max(1.0)) as usize;
    (cells(rect.width()), cells(rect.depth()))
}

pub(crate) fn pillar_origin(rect: &Rect, pitch: f32, nx: usize, ny: usize) -> (f32, f32) {
    let ox = rect.x0 + 0.5 * (rect.width() - nx as f32 * pitch);
    let oy = rect.y0 + 0.5 * (rect.depth() - ny as f32 * pitch);
    (ox, oy)
}

/// The top face of pillar (i, j): a `cell`-wide square centred in its `pitch` cell, cut
/// by the region (the colliders' footprint of what `Region::height_at` describes).
pub fn pillar_rect(rect: &Rect, cell: f32, pitch: f32, nx: usize, ny: usize, i: usize, j: usize) -> Rect {
    let (ox, oy) = pillar_origin(rect, pitch, nx, ny);
    let margin = 0.5 * (pitch - cell);
    let (x0, y0) = (ox + i as f32 * pitch + margin, oy + j as f32 * pitch + margin);
    Rect { x0, x1: x0 + cell, y0, y1: y0 + cell }.intersect(rect)
}

/// The waves surface: (a/2)(sin(kx + px) + sin(ky + py)), faded to 0 by a smoothstep
/// within `taper` of the region's x edges and of the spawn pad (0 on the pad).
#[allow(clippy::too_many_arguments)]
pub(crate) fn waves_height(rect: &Rect, a: f32, l: f32, px: f32, py: f32, taper: f32, pad: Option<&Rect>, x: f32, y: f32) -> f32 {
    waves_height_and_slope(rect, a, l, px, py, taper, pad, x, y).0
}

/// The waves' height and its gradient (dh/dx, dh/dy) at (x, y): the one formula of the
/// wave surface, which the heightfield samples and the feet's analytic contact
/// ([`crate::wave_contact`]) follows. The height is computed by the same operations in
/// the same order whether or not the slope is wanted, so both agree bit for bit.
#[allow(clippy::too_many_arguments)]
pub(crate) fn waves_height_and_slope(
    rect: &Rect,
    a: f32,
    l: f32,
    px: f32,
    py: f32,
    taper: f32,
    pad: Option<&Rect>,
    x: f32,
    y: f32,
) -> (f32, f32, f32) {
    let k = std::f32::consts::TAU / l;
    let (sx, cx) = (k * x + px).sin_cos();
    let (sy, cy) = (k * y + py).sin_cos();
    let raw = 0.5 * a * (sx + sy);
    let (raw_x, raw_y) = (0.5 * a * k * cx, 0.5 * a * k * cy);
    // smoothstep keeps the slope continuous where the fade begins and ends; (value, d/dd)
    let fade = |d: f32| -> (f32, f32) {
        if taper <= 0.0 {
            return (if d > 0.0 { 1.0 } else { 0.0 }, 0.0);
        }
        let w = (d / taper).clamp(0.0, 1.0);
        let slope = if d > 0.0 && d < taper { 6.0 * w * (1.0 - w) / taper } else { 0.0 };
        (w * w * (3.0 - 2.0 * w), slope)
    };
    // Distance to the nearer x edge, and its derivative along x.
    let (to_edge, to_edge_x) = if x - rect.x0 <= rect.x1 - x { (x - rect.x0, 1.0) } else { (rect.x1 - x, -1.0) };
    let (edge, edge_d) = fade(to_edge);
    let edge_x = edge_d * to_edge_x;
    // Around the pad: 0 on it, 1 once `taper` away along x or y (a product of two
    // smoothsteps of the distance outside the pad along each axis: smooth everywhere).
    let (around_pad, pad_x, pad_y) = pad.map_or((1.0, 0.0, 0.0), |p| {
        let (dx, dx_x) = if p.x0 - x >= x - p.x1 { (p.x0 - x, -1.0) } else { (x - p.x1, 1.0) };
        let (dy, dy_y) = if p.y0 - y >= y - p.y1 { (p.y0 - y, -1.0) } else { (y - p.y1, 1.0) };
        let ((fx, fx_d), (fy, fy_d)) = (fade(dx.max(0.0)), fade(dy.max(0.0)));
        let (gx, gy) = (if dx > 0.0 { fx_d * dx_x } else { 0.0 }, if dy > 0.0 { fy_d * dy_y } else { 0.0 });
        (1.0 - (1.0 - fx) * (1.0 - fy), gx * (1.0 - fy), gy * (1.0 - fx))
    });
    let h = raw * edge * around_pad;
    let h_x = raw_x * edge * around_pad + raw * edge_x * around_pad + raw * edge * pad_x;
    let h_y = raw_y * edge * around_pad + raw * edge * pad_y;
    (h, h_x, h_y)
}

/// The whole ground: regions (later ones win where they overlap, so a track can lay
/// patches over a base) plus an outer flat apron that catches robots walking off.
#[derive(Clone, Debug, PartialEq)]
pub struct Terrain {
    pub regions: Vec<Region>,
    /// Flat ground around everything (class flat, friction `apron_friction`).
    pub apron: Rect,
    pub apron_friction: f32,
}

impl Terrain {
    /// Size (x, y) of the level spawn pad every training patch has at the origin, m: under
    /// the standing robot's footprint (1.0 m x 0.62 m), solid and at height 0, with the
    /// patch's class and friction.
    pub const SPAWN_PAD: [f32; 2] = [1.6, 1.2];

    /// Whether (x, y) lies over the spawn pad of a training patch.
    pub fn on_spawn_pad(x: f32, y: f32) -> bool {
        x.abs() <= 0.5 * Self::SPAWN_PAD[0] && y.abs() <= 0.5 * Self::SPAWN_PAD[1]
    }

    /// A square training patch of one class with a level spawn pad at the origin.
    pub fn patch(params: &TerrainParams, size: f32, rng: &mut impl Rng) -> SimResult<Self> {
        Self::patch_around(params, size, [0.0, 0.0], rng)
    }

    /// A square patch centred at `center`, with the level spawn pad still at the
    /// origin: the velocity sweep centres the patch on the path a command will walk,
    /// so a 60 m patch holds every 18 s trial.
    pub fn patch_around(params: &TerrainParams, size: f32, center: [f32; 2], rng: &mut impl Rng) -> SimResult<Self> {
        params.validate()?;
        if !(size.is_finite() && size >= 2.0) {
            return Err(SimError::TerrainParams(format!("patch size must be >= 2 m, got {size}")));
        }
        if !(center[0].abs() < 0.5 * size - 0.8 && center[1].abs() < 0.5 * size - 0.6) {
            return Err(SimError::TerrainParams(format!("patch centre {center:?} leaves the spawn pad off a {size} m patch")));
        }
        let mut rect = Rect::centered(size, size);
        rect.x0 += center[0];
        rect.x1 += center[0];
        rect.y0 += center[1];
        rect.y1 += center[1];
        // Level spawn pad under the standing robot's footprint, part of the same class
        // (same friction) so the class map stays uniform.
        let pad = Rect::centered(Self::SPAWN_PAD[0], Self::SPAWN_PAD[1]);
        let mut regions = vec![Region::generate(rect, params, Some(pad), rng)];
        if matches!(regions[0].surface, Surface::Pillars { .. }) {
            regions.push(Region { rect: pad, class: params.class(), friction: params.friction(), surface: Surface::Flat { z: 0.0 } });
        }
        let mut apron = Rect::centered(size + 20.0, size + 20.0);
        apron.x0 += center[0];
        apron.x1 += center[0];
        apron.y0 += center[1];
        apron.y1 += center[1];
        Ok(Terrain { regions, apron, apron_friction: params.friction() })
    }

    /// A square training patch of class `params` crossed by a stripe of class `stripe`:
    /// the stripe spans x in [-edges[0], edges[1]) and the patch's whole width in y, holds
    /// the level spawn pad at the origin, and the patch's class lies on both sides of it
    /// (each side its own random draw of `params`; waves taper to 0 at the stripe as they
    /// do at a track's segment boundary). The regions do not overlap, so the colliders and
    /// the class map agree everywhere ([`Crossings`]).
    pub fn patch_with_stripe(
        params: &TerrainParams,
        stripe: &TerrainParams,
        size: f32,
        edges: [f32; 2],
        rng: &mut impl Rng,
    ) -> SimResult<Self> {
        params.validate()?;
        stripe.validate()?;
        let half = 0.5 * size;
        if !(size.is_finite() && edges.iter().all(|e| e.is_finite() && *e >= 0.8 && *e < half - 0.5)) {
            return Err(SimError::TerrainParams(format!(
                "a stripe with edges {edges:?} m from the spawn does not fit a {size} m patch with the spawn pad inside"
            )));
        }
        let rect = |x0: f32, x1: f32| Rect { x0, x1, y0: -half, y1: half };
        let pad = Rect::centered(1.6, 1.2);
        let mut regions = vec![
            Region::generate(rect(-half, -edges[0]), params, None, rng),
            Region::generate(rect(-edges[0], edges[1]), stripe, Some(pad), rng),
            Region::generate(rect(edges[1], half), params, None, rng),
        ];
        if matches!(regions[1].surface, Surface::Pillars { .. }) {
            regions.push(Region { rect: pad, class: stripe.class(), friction: stripe.friction(), surface: Surface::Flat { z: 0.0 } });
        }
        Ok(Terrain { regions, apron: Rect::centered(size + 20.0, size + 20.0), apron_friction: params.friction() })
    }

    /// The region that owns (x, y): the last one listed that contains it.
    pub fn region_at(&self, x: f32, y: f32) -> Option<&Region> {
        self.regions.iter().rev().find(|r| r.rect.contains(x, y))
    }

    /// The class map: which terrain class is at (x, y) (flat outside every region).
    pub fn class_at(&self, x: f32, y: f32) -> TerrainClass {
        self.region_at(x, y).map_or(TerrainClass::Flat, |r| r.class)
    }

    pub fn friction_at(&self, x: f32, y: f32) -> f32 {
        self.region_at(x, y).map_or(self.apron_friction, |r| r.friction)
    }

    pub fn height_at(&self, x: f32, y: f32) -> f32 {
        self.region_at(x, y).map_or(0.0, |r| r.height_at(x, y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn class_names_round_trip_and_unknown_is_an_error() {
        for c in TerrainClass::ALL {
            assert_eq!(c.name().parse::<TerrainClass>().unwrap(), c);
            assert_eq!(TerrainClass::from_id(c.id()), Some(c));
        }
        let err = "lava".parse::<TerrainClass>().unwrap_err().to_string();
        assert!(err.contains("unknown terrain class 'lava'") && err.contains("stepping_stones"), "{err}");
    }

    #[test]
    fn cat_alpha_respects_weights() {
        let ranges = TerrainRanges { alpha: [0.0, 0.0, 1.0, 0.0, 3.0], ..Default::default() };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 5];
        for _ in 0..4000 {
            counts[ranges.sample_class(&mut rng) as usize] += 1;
        }
        assert_eq!(counts[0] + counts[1] + counts[3], 0);
        let share = counts[4] as f32 / 4000.0;
        assert!((share - 0.75).abs() < 0.03, "{share}");
    }

    #[test]
    fn sampled_params_stay_in_range() {
        let ranges = TerrainRanges::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..200 {
            for c in TerrainClass::ALL {
                let p = ranges.sample_params(c, &mut rng);
                p.validate().unwrap();
                assert_eq!(p.class(), c);
                if let TerrainParams::FlatOil { friction } = p {
                    assert!(friction >= ranges.oil_friction.min && friction <= ranges.oil_friction.max);
                }
            }
        }
    }

    #[test]
    fn difficulty_one_is_the_full_range_and_lower_difficulty_is_easier() {
        let ranges = TerrainRanges::default();
        for c in TerrainClass::ALL {
            for seed in 0..20 {
                let draw = |d: f32| ranges.sample_params_at(c, d, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
                let full = ranges.sample_params(c, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
                assert_eq!(draw(1.0), full, "{c}: difficulty 1 draws exactly theta_c ~ U(min, max)");
                assert_eq!(draw(f32::NAN), full, "{c}: a non-finite difficulty means full difficulty");
                let (easy, half) = (draw(0.0), draw(0.5));
                easy.validate().unwrap();
                half.validate().unwrap();
                match (easy, half, full) {
                    (
                        TerrainParams::SteppingStones { gap: g0, stone_size: s0, height_noise: n0, .. },
                        TerrainParams::SteppingStones { gap: g5, .. },
                        TerrainParams::SteppingStones { gap: g1, stone_size: s1, .. },
                    ) => {
                        assert_eq!((g0, n0, s0), (0.0, 0.0, ranges.stone_size.max));
                        assert!((g5 - 0.5 * g1).abs() < 1e-6 && s1 <= s0);
                    }
                    (
                        TerrainParams::Waves { amplitude: a0, .. },
                        TerrainParams::Waves { amplitude: a5, .. },
                        TerrainParams::Waves { amplitude: a1, .. },
                    ) => {
                        assert_eq!(a0, 0.0);
                        assert!((a5 - 0.5 * a1).abs() < 1e-6);
                    }
                    (TerrainParams::Boxes { max_height: h0, .. }, _, TerrainParams::Boxes { max_height: h1, .. }) => {
                        assert!(h0 == 0.0 && h1 > 0.0);
                    }
                    (TerrainParams::FlatOil { friction: f0 }, _, TerrainParams::FlatOil { friction: f1 }) => {
                        assert!(f0 == ranges.flat_friction.min && f1 <= ranges.oil_friction.max);
                    }
                    (TerrainParams::Flat { .. }, _, _) => assert_eq!(easy, full, "flat has nothing to make easier"),
                    other => panic!("{c}: classes differ: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn invalid_params_are_reported() {
        let e = TerrainParams::Waves { friction: 1.0, amplitude: f32::NAN, wavelength: 2.0 }.validate().unwrap_err();
        assert!(e.to_string().contains("amplitude"), "{e}");
        let e = TerrainParams::Flat { friction: -1.0 }.validate().unwrap_err();
        assert!(e.to_string().contains("friction"), "{e}");
    }

    #[test]
    fn waves_taper_to_zero_at_region_edges() {
        let rect = Rect { x0: 5.0, x1: 10.0, y0: -2.0, y1: 2.0 };
        for y in [-1.0, 0.3, 1.7] {
            assert!(waves_height(&rect, 0.2, 2.0, 0.3, 1.1, 0.5, None, 5.0, y).abs() < 1e-6);
            assert!(waves_height(&rect, 0.2, 2.0, 0.3, 1.1, 0.5, None, 10.0, y).abs() < 1e-6);
        }
    }

    #[test]
    fn waves_are_level_on_the_spawn_pad_and_full_height_away_from_it() {
        let p = TerrainParams::nominal(TerrainClass::Waves);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let t = Terrain::patch(&p, 8.0, &mut rng).unwrap();
        for (x, y) in [(0.0, 0.0), (0.79, 0.59), (-0.79, -0.59), (0.5, -0.4)] {
            assert_eq!(t.height_at(x, y), 0.0, "({x}, {y}) is on the 1.6 x 1.2 m pad");
        }
        let far = (0..200).map(|i| t.height_at(2.0 + 0.01 * i as f32, 2.0).abs()).fold(0.0, f32::max);
        assert!(far > 0.5 * 0.085, "waves away from the pad keep their amplitude (max |h| {far})");
    }

    #[test]
    fn rect_minus_covers_exactly_what_no_hole_covers() {
        let outer = Rect::centered(10.0, 6.0);
        let holes = [
            Rect { x0: -3.0, x1: 0.0, y0: -1.0, y1: 1.0 },
            Rect { x0: 0.0, x1: 2.0, y0: -1.0, y1: 1.0 },
            Rect { x0: 1.0, x1: 6.0, y0: 2.0, y1: 4.0 },
        ];
        let pieces = outer.minus(&holes);
        let area: f32 = pieces.iter().map(|r| r.width() * r.depth()).sum();
        assert!((area - (60.0 - 6.0 - 4.0 - 4.0 * 1.0)).abs() < 1e-4, "area {area}");
        // Neighbouring columns with the same free runs merge: the two side-by-side holes
        // leave one strip above and one below them.
        assert!(pieces.len() <= 7, "{} pieces: {pieces:?}", pieces.len());
        for i in 0..100 {
            for j in 0..60 {
                let (x, y) = (-4.95 + 0.1 * i as f32, -2.95 + 0.1 * j as f32);
                let in_hole = holes.iter().any(|h| h.contains(x, y));
                let n = pieces.iter().filter(|r| r.contains(x, y)).count();
                assert_eq!(n, usize::from(!in_hole), "({x}, {y}): in {n} pieces, in a hole: {in_hole}");
            }
        }
    }

    #[test]
    fn stepping_stones_have_gaps_and_a_solid_spawn_pad() {
        let p = TerrainParams::nominal(TerrainClass::SteppingStones);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let t = Terrain::patch(&p, 8.0, &mut rng).unwrap();
        assert_eq!(t.height_at(0.0, 0.0), 0.0);
        let mut gaps = 0;
        for i in 0..200 {
            let x = 2.0 + i as f32 * 0.01;
            if t.height_at(x, 2.3) < -0.3 {
                gaps += 1;
            }
        }
        assert!(gaps > 0, "a 2 m line across stones must cross a gap");
    }
}
