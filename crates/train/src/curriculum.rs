//! The grid velocity curriculum (the paper's Algorithm 1).
//!
//! A 25 x 25 grid of (vx, wz) cell centres over [-3, 3]^2. Commands are sampled
//! uniformly within the min/max of the unlocked cell centres. When a command's
//! tracking error is below epsilon (0.15 m/s in vx and 0.25 rad/s in wz, both), the
//! cell nearest to that command unlocks its 8 neighbours. Initially only the cell at
//! (0, 0) is unlocked, so the first commands are "stand still".

use rand::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridCurriculum {
    pub cells: usize,
    pub limit: f32,
    pub eps_vx: f32,
    pub eps_wz: f32,
    /// Row-major [vx index][wz index].
    pub unlocked: Vec<bool>,
}

/// Sampling bounds of the unlocked set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub vx: [f32; 2],
    pub wz: [f32; 2],
}

impl GridCurriculum {
    /// The paper's grid: 25 x 25 over [-3, 3], epsilon 0.15 / 0.25.
    pub fn paper() -> Self {
        Self::new(25, 3.0, 0.15, 0.25)
    }

    pub fn new(cells: usize, limit: f32, eps_vx: f32, eps_wz: f32) -> Self {
        assert!(cells >= 1 && cells % 2 == 1, "the grid needs an odd cell count so that (0, 0) is a cell centre");
        let mut g = Self { cells, limit, eps_vx, eps_wz, unlocked: vec![false; cells * cells] };
        let c = cells / 2;
        g.unlocked[c * cells + c] = true;
        g
    }

    pub fn spacing(&self) -> f32 {
        2.0 * self.limit / (self.cells - 1) as f32
    }

    pub fn centre(&self, i: usize) -> f32 {
        -self.limit + i as f32 * self.spacing()
    }

    /// Index of the nearest cell centre to a value (clamped to the grid).
    pub fn nearest(&self, v: f32) -> usize {
        (((v + self.limit) / self.spacing()).round().max(0.0) as usize).min(self.cells - 1)
    }

    pub fn is_unlocked(&self, i: usize, j: usize) -> bool {
        self.unlocked[i * self.cells + j]
    }

    pub fn unlocked_count(&self) -> usize {
        self.unlocked.iter().filter(|u| **u).count()
    }

    /// Share of the grid unlocked.
    pub fn coverage(&self) -> f32 {
        self.unlocked_count() as f32 / self.unlocked.len() as f32
    }

    pub fn bounds(&self) -> Bounds {
        let mut b = Bounds { vx: [f32::MAX, f32::MIN], wz: [f32::MAX, f32::MIN] };
        for i in 0..self.cells {
            for j in 0..self.cells {
                if self.is_unlocked(i, j) {
                    let (vx, wz) = (self.centre(i), self.centre(j));
                    b.vx = [b.vx[0].min(vx), b.vx[1].max(vx)];
                    b.wz = [b.wz[0].min(wz), b.wz[1].max(wz)];
                }
            }
        }
        b
    }

    pub fn sample(&self, rng: &mut impl Rng) -> (f32, f32) {
        let b = self.bounds();
        let u = |r: [f32; 2], rng: &mut dyn rand::RngCore| {
            if r[1] > r[0] {
                rng.random_range(r[0]..=r[1])
            } else {
                r[0]
            }
        };
        (u(b.vx, rng), u(b.wz, rng))
    }

    /// A command from the unlocked cells only: one of them uniformly, then a point
    /// uniform within it (+- half a cell, inside the grid's limits).
    pub fn sample_unlocked(&self, rng: &mut impl Rng) -> (f32, f32) {
        let cells: Vec<usize> = (0..self.unlocked.len()).filter(|&k| self.unlocked[k]).collect();
        let k = cells[rng.random_range(0..cells.len())];
        let half = 0.5 * self.spacing();
        let jitter = |c: f32, rng: &mut dyn rand::RngCore| {
            if half > 0.0 {
                (c + rng.random_range(-half..=half)).clamp(-self.limit, self.limit)
            } else {
                c
            }
        };
        let (vx, wz) = (self.centre(k / self.cells), self.centre(k % self.cells));
        (jitter(vx, rng), jitter(wz, rng))
    }

    /// Algorithm 1: the command (vx_cmd, wz_cmd) was tracked with mean absolute
    /// errors (e_vx, e_wz). Returns the number of newly unlocked cells.
    pub fn update(&mut self, command: (f32, f32), errors: (f32, f32)) -> usize {
        if !(errors.0 < self.eps_vx && errors.1 < self.eps_wz) {
            return 0;
        }
        let (i, j) = (self.nearest(command.0) as isize, self.nearest(command.1) as isize);
        let mut new = 0;
        for di in -1..=1 {
            for dj in -1..=1 {
                let (a, b) = (i + di, j + dj);
                if a >= 0 && b >= 0 && (a as usize) < self.cells && (b as usize) < self.cells {
                    let k = a as usize * self.cells + b as usize;
                    if !self.unlocked[k] {
                        self.unlocked[k] = true;
                        new += 1;
                    }
                }
            }
        }
        new
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_zero_and_unlocks_neighbours_only_below_both_thresholds() {
        let mut g = GridCurriculum::paper();
        assert_eq!(g.unlocked_count(), 1);
        assert_eq!(g.spacing(), 0.25);
        assert_eq!(g.bounds(), Bounds { vx: [0.0, 0.0], wz: [0.0, 0.0] });
        // vx error too large, wz error too large, exactly at threshold: nothing.
        assert_eq!(g.update((0.0, 0.0), (0.2, 0.0)), 0);
        assert_eq!(g.update((0.0, 0.0), (0.0, 0.3)), 0);
        assert_eq!(g.update((0.0, 0.0), (0.15, 0.0)), 0);
        // Tracked: the 8 neighbours unlock, bounds grow by one cell each way.
        assert_eq!(g.update((0.05, -0.1), (0.1, 0.2)), 8);
        assert_eq!(g.unlocked_count(), 9);
        assert_eq!(g.bounds(), Bounds { vx: [-0.25, 0.25], wz: [-0.25, 0.25] });
        // Command nearest the (0.25, 0.25) corner cell: grows towards it.
        assert_eq!(g.update((0.3, 0.2), (0.0, 0.0)), 5);
        assert_eq!(g.bounds(), Bounds { vx: [-0.25, 0.5], wz: [-0.25, 0.5] });
    }

    #[test]
    fn edges_clamp_and_samples_stay_in_bounds() {
        let mut g = GridCurriculum::paper();
        assert_eq!(g.nearest(10.0), 24);
        assert_eq!(g.nearest(-10.0), 0);
        // A corner cell has only 3 neighbours (plus itself).
        assert_eq!(g.update((3.0, 3.0), (0.0, 0.0)), 4);
        let b = g.bounds();
        assert_eq!(b, Bounds { vx: [0.0, 3.0], wz: [0.0, 3.0] });
        let mut rng = rand::rng();
        for _ in 0..1000 {
            let (vx, wz) = g.sample(&mut rng);
            assert!((0.0..=3.0).contains(&vx) && (0.0..=3.0).contains(&wz));
        }
    }

    #[test]
    fn unlocked_cell_sampling_never_asks_for_a_locked_cell() {
        // An L-shaped unlocked set: three cells wide along +vx (at wz in [-0.25, 0.25]) and
        // along +wz (at vx in [-0.25, 0.25]), out to 2.25: 57 of the bounding box's 121 cells.
        let mut g = GridCurriculum::paper();
        g.update((0.0, 0.0), (0.0, 0.0));
        for k in 1..=8 {
            g.update((0.25 * k as f32, 0.0), (0.0, 0.0));
            g.update((0.0, 0.25 * k as f32), (0.0, 0.0));
        }
        assert_eq!(g.unlocked_count(), 57);
        let mut rng = rand::rng();
        let (mut locked_box, mut locked_cells) = (0, 0);
        for _ in 0..4000 {
            let (vx, wz) = g.sample(&mut rng);
            locked_box += !g.is_unlocked(g.nearest(vx), g.nearest(wz)) as usize;
            let (vx, wz) = g.sample_unlocked(&mut rng);
            locked_cells += !g.is_unlocked(g.nearest(vx), g.nearest(wz)) as usize;
        }
        assert_eq!(locked_cells, 0);
        // The paper's sampling asks for the locked 64 of 121 about half the time.
        assert!((1600..2600).contains(&locked_box), "bounding-box sampling asked for {locked_box} locked commands of 4000");
        // The corner cells and (0, 0): within +- half a cell of a centre, inside the limits.
        let mut corner = GridCurriculum::paper();
        corner.update((3.0, 3.0), (0.0, 0.0));
        let mut at_corner = 0;
        for _ in 0..1000 {
            let (vx, wz) = corner.sample_unlocked(&mut rng);
            let near_origin = vx.abs() <= 0.125 && wz.abs() <= 0.125;
            let near_corner = (2.625..=3.0).contains(&vx) && (2.625..=3.0).contains(&wz);
            assert!(near_origin || near_corner, "({vx}, {wz})");
            at_corner += near_corner as usize;
        }
        assert!(at_corner > 600, "4 of the 5 unlocked cells are at the corner: {at_corner} of 1000");
    }
}
