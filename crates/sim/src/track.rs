//! Evaluation tracks from TOML: consecutive segments along +x, each a terrain
//! class with its own parameters (and so its own friction).
//!
//! ```toml
//! name = "multi_terrain"
//! width = 4.0            # m, the track spans y in [-width/2, width/2]
//! [[segment]]
//! start = 0.0
//! end = 5.0
//! terrain = { class = "flat", friction = 1.0 }
//! ```
//! Segments must tile the track: each starts where the previous one ends (a gap or
//! an overlap is an error naming both segments).

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use serde::Deserialize;

use crate::error::{SimError, SimResult};
use crate::terrain::{Rect, Region, Terrain, TerrainClass, TerrainParams};

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub start: f32,
    pub end: f32,
    pub terrain: TerrainParams,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Track {
    pub name: String,
    pub width: f32,
    /// Seed of the random parts (box heights, stone noise, wave phases).
    #[serde(default)]
    pub seed: u64,
    #[serde(rename = "segment")]
    pub segments: Vec<Segment>,
}

impl Track {
    pub fn from_file(path: impl AsRef<Path>) -> SimResult<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| SimError::TrackIo { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// The shipped 65 m multi-terrain course.
    pub fn multi_terrain() -> SimResult<Self> {
        Self::from_file(default_track_path())
    }

    pub fn from_toml_str(text: &str, path: &Path) -> SimResult<Self> {
        const MAX_WIDTH_M: f32 = 50.0;
        const MAX_LENGTH_M: f32 = 2000.0;
        const MAX_CELLS: usize = 250_000;
        let err = |msg: String| SimError::Track { path: path.to_path_buf(), msg };
        let track: Track = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        if track.segments.is_empty() {
            return Err(err("no [[segment]] entries".into()));
        }
        // Bounds on size keep a mistyped number from building a ground that does not fit in
        // memory (the fuzzer's first find: a 1e30 m segment asked for a 515 GB heightfield).
        if !(track.width.is_finite() && (1.0..=MAX_WIDTH_M).contains(&track.width)) {
            return Err(err(format!("width must be in [1, {MAX_WIDTH_M}] m, got {}", track.width)));
        }
        for (i, s) in track.segments.iter().enumerate() {
            if !(s.start.is_finite() && s.end.is_finite() && s.end > s.start) {
                return Err(err(format!("segment {} ({}) must have start < end, got {} .. {}", i + 1, s.terrain.class(), s.start, s.end)));
            }
            if !(s.start.abs() <= MAX_LENGTH_M && s.end.abs() <= MAX_LENGTH_M) {
                return Err(err(format!(
                    "segment {} ({}): start and end must be within +-{MAX_LENGTH_M} m, got {} .. {}",
                    i + 1,
                    s.terrain.class(),
                    s.start,
                    s.end
                )));
            }
            s.terrain.validate().map_err(|e| err(format!("segment {}: {e}", i + 1)))?;
            let pitch = match s.terrain {
                TerrainParams::SteppingStones { stone_size, gap, .. } => Some(stone_size + gap),
                TerrainParams::Boxes { cell_size, .. } => Some(cell_size),
                _ => None,
            };
            if let Some(p) = pitch {
                let cells = ((s.end - s.start) / p).ceil() as f64 * (track.width / p).ceil() as f64;
                if cells > MAX_CELLS as f64 {
                    return Err(err(format!(
                        "segment {} ({}): {cells:.0} stones or boxes, more than {MAX_CELLS} (a longer or wider pitch, or a shorter segment)",
                        i + 1,
                        s.terrain.class()
                    )));
                }
            }
        }
        for (i, w) in track.segments.windows(2).enumerate() {
            let (a, b) = (&w[0], &w[1]);
            let d = b.start - a.end;
            if d.abs() > 1e-4 {
                let kind = if d > 0.0 { "gap" } else { "overlap" };
                return Err(err(format!(
                    "{kind} of {:.3} m between segment {} ({}, ends at {}) and segment {} ({}, starts at {})",
                    d.abs(),
                    i + 1,
                    a.terrain.class(),
                    a.end,
                    i + 2,
                    b.terrain.class(),
                    b.start
                )));
            }
        }
        Ok(track)
    }

    pub fn start_x(&self) -> f32 {
        self.segments[0].start
    }
    pub fn end_x(&self) -> f32 {
        self.segments.last().unwrap().end
    }
    pub fn length(&self) -> f32 {
        self.end_x() - self.start_x()
    }

    /// Whether a base at lateral offset `y` is still on the course: its centre within the
    /// track's width. A robot that drifts past the edge walks on the flat apron beside the
    /// terrain, so the evaluation ends its trial there as a failure (docs/evaluation.md,
    /// "Leaving the course").
    pub fn on_course(&self, y: f32) -> bool {
        y.abs() <= 0.5 * self.width
    }

    /// The segment containing x (None before the start or after the end).
    pub fn segment_at(&self, x: f32) -> Option<(usize, &Segment)> {
        self.segments.iter().enumerate().find(|(_, s)| x >= s.start && x < s.end)
    }

    /// Build the ground: one region per segment, plus flat run-up and run-out pads
    /// (class flat, friction 1) so the robot spawns and stops on level ground.
    pub fn terrain(&self) -> Terrain {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let half = 0.5 * self.width;
        let mut regions = Vec::with_capacity(self.segments.len() + 2);
        let flat = TerrainParams::Flat { friction: 1.0 };
        let run_up = Rect { x0: self.start_x() - 3.0, x1: self.start_x(), y0: -half, y1: half };
        regions.push(Region::generate(run_up, &flat, None, &mut rng));
        for s in &self.segments {
            let rect = Rect { x0: s.start, x1: s.end, y0: -half, y1: half };
            regions.push(Region::generate(rect, &s.terrain, None, &mut rng));
        }
        let run_out = Rect { x0: self.end_x(), x1: self.end_x() + 3.0, y0: -half, y1: half };
        regions.push(Region::generate(run_out, &flat, None, &mut rng));
        let margin = 10.0;
        Terrain {
            regions,
            apron: Rect { x0: self.start_x() - 3.0 - margin, x1: self.end_x() + 3.0 + margin, y0: -half - margin, y1: half + margin },
            apron_friction: 1.0,
        }
    }

    /// Which classes appear, in track order, merged where consecutive.
    pub fn class_sequence(&self) -> Vec<TerrainClass> {
        let mut v: Vec<TerrainClass> = Vec::new();
        for s in &self.segments {
            if v.last() != Some(&s.terrain.class()) {
                v.push(s.terrain.class());
            }
        }
        v
    }
}

pub fn default_track_path() -> PathBuf {
    crate::repo_root().join("assets/tracks/multi_terrain.toml")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> SimResult<Track> {
        Track::from_toml_str(s, Path::new("test.toml"))
    }

    const TWO: &str = r#"
name = "t"
width = 4.0
[[segment]]
start = 0.0
end = 5.0
terrain = { class = "flat", friction = 1.0 }
[[segment]]
start = 5.0
end = 10.0
terrain = { class = "flat_oil", friction = 0.2 }
"#;

    #[test]
    fn contiguous_track_parses() {
        let t = parse(TWO).unwrap();
        assert_eq!(t.length(), 10.0);
        assert_eq!(t.segment_at(7.0).unwrap().0, 1);
    }

    #[test]
    fn gap_is_reported_with_both_segments() {
        let e = parse(&TWO.replace("start = 5.0", "start = 5.5")).unwrap_err().to_string();
        assert!(e.contains("gap of 0.500 m between segment 1 (flat, ends at 5) and segment 2 (flat_oil, starts at 5.5)"), "{e}");
    }

    #[test]
    fn overlap_is_reported() {
        let e = parse(&TWO.replace("start = 5.0", "start = 4.0")).unwrap_err().to_string();
        assert!(e.contains("overlap of 1.000 m"), "{e}");
    }

    #[test]
    fn unknown_class_and_bad_values_are_reported() {
        let e = parse(&TWO.replace("flat_oil", "lava")).unwrap_err().to_string();
        assert!(e.contains("lava"), "{e}");
        let e = parse(&TWO.replace("friction = 0.2", "friction = -0.2")).unwrap_err().to_string();
        assert!(e.contains("segment 2") && e.contains("friction"), "{e}");
        let e = parse("name = 'x'\nwidth = 4.0\nsegment = []\n").unwrap_err().to_string();
        assert!(e.contains("no [[segment]]"), "{e}");
    }

    #[test]
    fn sizes_that_would_not_fit_in_memory_are_refused() {
        // Found by crates/fuzz: a segment ending at 1e30 m asked for a 515 GB heightfield.
        let e = parse(&TWO.replace("end = 10.0", "end = 1e30")).unwrap_err().to_string();
        assert!(e.contains("segment 2") && e.contains("within +-2000 m"), "{e}");
        let e = parse(&TWO.replace("width = 4.0", "width = 1e9")).unwrap_err().to_string();
        assert!(e.contains("width must be in [1, 50] m"), "{e}");
        let stones = TWO.replace(
            "terrain = { class = \"flat_oil\", friction = 0.2 }",
            "terrain = { class = \"stepping_stones\", friction = 1.0, stone_size = 0.1, gap = 0.0, height_noise = 0.0, pit_depth = 0.5 }",
        );
        parse(&stones).unwrap();
        let e = parse(&stones.replace("width = 4.0", "width = 50.0").replace("end = 10.0", "end = 1500.0")).unwrap_err().to_string();
        assert!(e.contains("stones or boxes, more than 250000"), "{e}");
    }

    #[test]
    fn missing_file_is_reported() {
        let e = Track::from_file("/nonexistent/track.toml").unwrap_err().to_string();
        assert!(e.contains("/nonexistent/track.toml"), "{e}");
    }
}
