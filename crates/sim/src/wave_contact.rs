//! One analytic contact per foot on waves.
//!
//! Waves are a heightfield for rapier: flat triangles fine enough (5-10 cm) to stay within
//! 1.5 mm of the sine surface. A 3 cm foot sphere in a trough touches several of them at
//! once, at normals that differ by more than the 5 degrees within which rapier merges
//! contacts, so the solver gets 28 contacts per step on waves against 8.5 on flat and a
//! waves step costs twice a flat one (docs/benchmarks.md, `examples/contact_stats.rs`).
//!
//! A foot is a sphere and the waves are a smooth surface z = h(x, y) whose curvature
//! radius (>= 0.25 m) is far above the foot's, so a foot touches them at exactly one
//! point: the closest point of the surface to the sphere centre. [`WaveSurface`] is that
//! surface as a parry shape (the same formula the heightfield samples,
//! [`crate::terrain::waves_height_and_slope`]), and [`WaveContactDispatcher`] gives the
//! narrow phase its one contact with a ball. The ground puts a `WaveSurface` collider over
//! each waves region for the feet only; the other links still meet the heightfield
//! (collision groups, [`crate::physics`]), whose shapes (shanks, base) this does not cover.

use rapier3d::parry::bounding_volume::{Aabb, BoundingSphere};
use rapier3d::parry::mass_properties::MassProperties;
use rapier3d::parry::query::point::PointProjection;
use rapier3d::parry::query::{
    ClosestPoints, Contact, ContactManifold, ContactManifoldsWorkspace, NonlinearRigidMotion, PersistentQueryDispatcher, PointQuery,
    QueryDispatcher, Ray, RayCast, RayIntersection, ShapeCastHit, ShapeCastOptions, Unsupported,
};
use rapier3d::parry::query::{ShapeDistance, ShapeIntersection};
use rapier3d::parry::shape::{Ball, FeatureId, PackedFeatureId, Shape, ShapeType, TypedShape};
use rapier3d::prelude::{Pose, Real, Vector};

use crate::terrain::{waves_height_and_slope, Rect};

/// Gauss-Newton iterations of the closest-point search. The surface's curvature radius is
/// at least 0.25 m and a foot centre is within a few cm of it when contacts matter, so the
/// first step already lands within microns; 4 leave margin for the steepest taper.
const CLOSEST_POINT_ITERATIONS: usize = 4;
/// Ray marching step along the ray's horizontal travel, m (well under the waves' smallest
/// feature, a quarter wavelength of at least 0.5 m, so no crossing is stepped over).
const RAY_MARCH_STEP: f32 = 0.02;

/// The wave surface of one region, in world coordinates (its collider sits at the identity
/// pose). Solid below the surface.
#[derive(Clone, Debug, PartialEq)]
pub struct WaveSurface {
    pub rect: Rect,
    pub amplitude: f32,
    pub wavelength: f32,
    pub phase_x: f32,
    pub phase_y: f32,
    pub taper: f32,
    pub pad: Option<Rect>,
}

impl WaveSurface {
    /// Height and gradient at (x, y).
    pub fn height_and_slope(&self, x: f32, y: f32) -> (f32, f32, f32) {
        waves_height_and_slope(&self.rect, self.amplitude, self.wavelength, self.phase_x, self.phase_y, self.taper, self.pad.as_ref(), x, y)
    }

    pub fn height(&self, x: f32, y: f32) -> f32 {
        self.height_and_slope(x, y).0
    }

    fn clamp_to_rect(&self, x: f32, y: f32) -> (f32, f32) {
        (x.clamp(self.rect.x0, self.rect.x1), y.clamp(self.rect.y0, self.rect.y1))
    }

    /// The closest point of the surface (within the region) to `c`, the outward (upward)
    /// unit normal there, and the signed distance of `c` along it (negative: below).
    ///
    /// Gauss-Newton on |(x, y, h(x, y)) - c|^2 from (c.x, c.y): with g = grad h and
    /// r = (x - cx, y - cy, h - cz), the step is -(I + g g^T)^-1 (r_xy + (h - cz) g).
    pub fn closest_point(&self, c: Vector) -> (Vector, Vector, f32) {
        let (mut x, mut y) = self.clamp_to_rect(c.x, c.y);
        for _ in 0..CLOSEST_POINT_ITERATIONS {
            let (h, gx, gy) = self.height_and_slope(x, y);
            let (bx, by) = ((x - c.x) + (h - c.z) * gx, (y - c.y) + (h - c.z) * gy);
            // (I + g g^T)^-1 b = b - g (g . b) / (1 + |g|^2)
            let s = (gx * bx + gy * by) / (1.0 + gx * gx + gy * gy);
            (x, y) = self.clamp_to_rect(x - (bx - gx * s), y - (by - gy * s));
        }
        let (h, gx, gy) = self.height_and_slope(x, y);
        let p = Vector::new(x, y, h);
        let n = Vector::new(-gx, -gy, 1.0).normalize();
        // Signed by the side of the surface the centre is on, measured along the normal
        // (exact at the true closest point, where c - p is parallel to n).
        let d = c - p;
        let dist = if c.z >= self.height(c.x, c.y) { d.length() } else { -d.length() };
        (p, n, dist)
    }

    fn max_abs_height(&self) -> f32 {
        self.amplitude
    }
}

impl PointQuery for WaveSurface {
    fn project_local_point(&self, pt: Vector, solid: bool) -> PointProjection {
        let (p, _, dist) = self.closest_point(pt);
        if solid && dist < 0.0 {
            return PointProjection::new(true, pt);
        }
        PointProjection::new(dist < 0.0, p)
    }

    fn project_local_point_and_get_feature(&self, pt: Vector) -> (PointProjection, FeatureId) {
        (self.project_local_point(pt, false), FeatureId::Face(0))
    }
}

impl RayCast for WaveSurface {
    /// The first crossing of the surface along the ray within the region: marched in
    /// 2 cm steps of horizontal travel (one step for a vertical ray), then bisected.
    fn cast_local_ray_and_get_normal(&self, ray: &Ray, max_time_of_impact: Real, solid: bool) -> Option<RayIntersection> {
        let above = |t: f32| {
            let p = ray.point_at(t);
            p.z - self.height(p.x, p.y)
        };
        let inside_rect = |t: f32| {
            let p = ray.point_at(t);
            p.x >= self.rect.x0 && p.x <= self.rect.x1 && p.y >= self.rect.y0 && p.y <= self.rect.y1
        };
        // Only the stretch of the ray inside the shape's box can cross the surface.
        let (enter, exit) = self.compute_local_aabb().clip_ray_parameters(ray)?;
        let end = exit.min(max_time_of_impact);
        let horizontal = (ray.dir.x * ray.dir.x + ray.dir.y * ray.dir.y).sqrt();
        let dt = if horizontal > 1e-6 { RAY_MARCH_STEP / horizontal } else { end - enter.max(0.0) };
        let start = above(0.0);
        if start <= 0.0 && inside_rect(0.0) {
            // Starting inside the solid.
            return solid.then(|| {
                let (_, gx, gy) = self.height_and_slope(ray.origin.x, ray.origin.y);
                RayIntersection::new(0.0, Vector::new(-gx, -gy, 1.0).normalize(), FeatureId::Face(0))
            });
        }
        let mut t0 = enter.max(0.0);
        while t0 < end {
            let t1 = (t0 + dt).min(end);
            let f1 = above(t1);
            if f1 <= 0.0 {
                let (mut lo, mut hi) = (t0, t1);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if above(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                if !inside_rect(hi) {
                    return None;
                }
                let p = ray.point_at(hi);
                let (_, gx, gy) = self.height_and_slope(p.x, p.y);
                return Some(RayIntersection::new(hi, Vector::new(-gx, -gy, 1.0).normalize(), FeatureId::Face(0)));
            }
            t0 = t1;
        }
        None
    }
}

impl Shape for WaveSurface {
    fn compute_local_aabb(&self) -> Aabb {
        let a = self.max_abs_height();
        Aabb::new(Vector::new(self.rect.x0, self.rect.y0, -a), Vector::new(self.rect.x1, self.rect.y1, a))
    }

    fn compute_local_bounding_sphere(&self) -> BoundingSphere {
        self.compute_local_aabb().bounding_sphere()
    }

    fn clone_dyn(&self) -> Box<dyn Shape> {
        Box::new(self.clone())
    }

    fn scale_dyn(&self, _scale: Vector, _num_subdivisions: u32) -> Option<Box<dyn Shape>> {
        None
    }

    /// Ground: fixed, never given mass.
    fn mass_properties(&self, _density: Real) -> MassProperties {
        MassProperties::default()
    }

    fn shape_type(&self) -> ShapeType {
        ShapeType::Custom
    }

    fn as_typed_shape(&self) -> TypedShape<'_> {
        TypedShape::Custom(self)
    }

    fn ccd_thickness(&self) -> Real {
        0.0
    }

    fn ccd_angular_thickness(&self) -> Real {
        0.0
    }
}

/// The narrow phase's handler for ball vs [`WaveSurface`]: one contact at the closest
/// point. Every other query is `Unsupported`, so that chained before rapier's
/// `DefaultQueryDispatcher` it handles this pair and leaves all others as they were.
#[derive(Clone, Copy, Debug, Default)]
pub struct WaveContactDispatcher;

/// Ball centre in the surface's frame -> (manifold normal and points, one contact).
fn ball_wave_manifold<ManifoldData, ContactData: Default + Copy>(
    pos12: &Pose,
    ball: &Ball,
    waves: &WaveSurface,
    ball_first: bool,
    prediction: Real,
    manifold: &mut ContactManifold<ManifoldData, ContactData>,
) {
    use rapier3d::parry::query::TrackedContact;
    // pos12 is shape 2's pose in shape 1's frame.
    let waves_from_ball = if ball_first { pos12.inverse() } else { *pos12 };
    let centre = waves_from_ball.translation;
    let (p, n, signed) = waves.closest_point(centre);
    let dist = signed - ball.radius;
    if dist >= prediction {
        manifold.points.clear();
        return;
    }
    // The normal seen from the ball, in the ball's frame: towards the surface.
    let n_ball = waves_from_ball.rotation.inverse() * -n;
    let p_ball = n_ball * ball.radius;
    let fid = PackedFeatureId::face(0);
    let (local_n1, local_n2, contact) = if ball_first {
        (n_ball, n, TrackedContact::new(p_ball, p, fid, fid, dist))
    } else {
        (n, n_ball, TrackedContact::new(p, p_ball, fid, fid, dist))
    };
    if manifold.points.is_empty() {
        manifold.points.push(contact);
    } else {
        manifold.points.truncate(1);
        manifold.points[0].copy_geometry_from(contact);
    }
    manifold.local_n1 = local_n1;
    manifold.local_n2 = local_n2;
    manifold.subshape1 = 0;
    manifold.subshape2 = 0;
}

fn ball_and_waves<'a>(g1: &'a dyn Shape, g2: &'a dyn Shape) -> Option<(&'a Ball, &'a WaveSurface, bool)> {
    let waves =
        |g: &'a dyn Shape| (g.shape_type() == ShapeType::Custom).then(|| (g as &dyn std::any::Any).downcast_ref::<WaveSurface>()).flatten();
    if let (Some(b), Some(w)) = (g1.as_ball(), waves(g2)) {
        return Some((b, w, true));
    }
    if let (Some(w), Some(b)) = (waves(g1), g2.as_ball()) {
        return Some((b, w, false));
    }
    None
}

impl QueryDispatcher for WaveContactDispatcher {
    fn intersection_test(&self, _: &Pose, _: &dyn Shape, _: &dyn Shape) -> Result<ShapeIntersection, Unsupported> {
        Err(Unsupported)
    }
    fn distance(&self, _: &Pose, _: &dyn Shape, _: &dyn Shape) -> Result<ShapeDistance, Unsupported> {
        Err(Unsupported)
    }
    fn contact(&self, _: &Pose, _: &dyn Shape, _: &dyn Shape, _: Real) -> Result<Option<Contact>, Unsupported> {
        Err(Unsupported)
    }
    fn closest_points(&self, _: &Pose, _: &dyn Shape, _: &dyn Shape, _: Real) -> Result<ClosestPoints, Unsupported> {
        Err(Unsupported)
    }
    fn cast_shapes(
        &self,
        _: &Pose,
        _: Vector,
        _: &dyn Shape,
        _: &dyn Shape,
        _: ShapeCastOptions,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        Err(Unsupported)
    }
    fn cast_shapes_nonlinear(
        &self,
        _: &NonlinearRigidMotion,
        _: &dyn Shape,
        _: &NonlinearRigidMotion,
        _: &dyn Shape,
        _: Real,
        _: Real,
        _: bool,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        Err(Unsupported)
    }
}

impl<ManifoldData: Default, ContactData: Default + Copy> PersistentQueryDispatcher<ManifoldData, ContactData> for WaveContactDispatcher {
    fn contact_manifolds(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
        manifolds: &mut Vec<ContactManifold<ManifoldData, ContactData>>,
        _workspace: &mut Option<ContactManifoldsWorkspace>,
    ) -> Result<(), Unsupported> {
        let (ball, waves, ball_first) = ball_and_waves(g1, g2).ok_or(Unsupported)?;
        if manifolds.is_empty() {
            manifolds.push(ContactManifold::new());
        }
        manifolds.truncate(1);
        ball_wave_manifold(pos12, ball, waves, ball_first, prediction, &mut manifolds[0]);
        Ok(())
    }

    fn contact_manifold_convex_convex(
        &self,
        _: &Pose,
        _: &dyn Shape,
        _: &dyn Shape,
        _: Option<&dyn rapier3d::parry::query::details::NormalConstraints>,
        _: Option<&dyn rapier3d::parry::query::details::NormalConstraints>,
        _: Real,
        _: &mut ContactManifold<ManifoldData, ContactData>,
    ) -> Result<(), Unsupported> {
        Err(Unsupported)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn waves() -> WaveSurface {
        WaveSurface {
            rect: Rect { x0: -5.0, x1: 5.0, y0: -5.0, y1: 5.0 },
            amplitude: 0.15,
            wavelength: 2.5,
            phase_x: 0.3,
            phase_y: 1.1,
            taper: 0.5,
            pad: Some(Rect { x0: -0.5, x1: 0.5, y0: -0.5, y1: 0.5 }),
        }
    }

    #[test]
    fn the_slope_is_the_derivative_of_the_height_everywhere_taper_and_pad_included() {
        let w = waves();
        let e = 1e-3f64;
        let h = |x: f64, y: f64| w.height(x as f32, y as f32) as f64;
        let mut worst = 0.0f64;
        for i in 0..200 {
            for j in 0..50 {
                // The edge taper (x in [-5, -4.5]), the pad's ring and the open waves.
                let (x, y) = (-4.99 + i as f64 * 0.0499, -1.2 + j as f64 * 0.049);
                let (_, gx, gy) = w.height_and_slope(x as f32, y as f32);
                let (fx, fy) = ((h(x + e, y) - h(x - e, y)) / (2.0 * e), (h(x, y + e) - h(x, y - e)) / (2.0 * e));
                worst = worst.max((gx as f64 - fx).abs()).max((gy as f64 - fy).abs());
            }
        }
        // f32 heights differenced over 2 mm: ~1e-4 of round-off.
        assert!(worst < 2e-3, "largest slope error {worst}");
    }

    #[test]
    fn the_closest_point_is_the_foot_of_the_perpendicular() {
        let w = waves();
        for (k, c) in [Vector::new(1.3, 2.1, 0.2), Vector::new(-4.7, 0.4, 0.05), Vector::new(0.7, -0.6, 0.03), Vector::new(2.0, 2.0, -0.02)]
            .into_iter()
            .enumerate()
        {
            let (p, n, dist) = w.closest_point(c);
            assert!((p.z - w.height(p.x, p.y)).abs() < 1e-6, "{k}: on the surface");
            // c - p along the normal, and the distance is its length.
            let d = c - p;
            assert!(d.cross(n).length() < 1e-4, "{k}: c - p not along the normal: {d:?} vs {n:?}");
            assert!((d.length() - dist.abs()).abs() < 1e-6, "{k}");
            // No sampled surface point is closer.
            let mut best = f32::MAX;
            for i in -100..=100 {
                for j in -100..=100 {
                    let (x, y) = (c.x + i as f32 * 0.002, c.y + j as f32 * 0.002);
                    best = best.min((Vector::new(x, y, w.height(x, y)) - c).length());
                }
            }
            assert!(dist.abs() <= best + 1e-5, "{k}: {dist} vs sampled {best}");
            assert_eq!(dist < 0.0, c.z < w.height(c.x, c.y), "{k}: sign");
        }
    }

    #[test]
    fn a_ray_hits_the_analytic_height() {
        let w = waves();
        for (x, y) in [(1.3f32, 2.1f32), (-4.8, 0.2), (3.3, -3.9)] {
            let down = Ray::new(Vector::new(x, y, 1.0), Vector::new(0.0, 0.0, -1.0));
            let hit = w.cast_local_ray_and_get_normal(&down, 10.0, true).unwrap();
            assert!((1.0 - hit.time_of_impact - w.height(x, y)).abs() < 1e-5);
            // A slanted ray lands on the surface too.
            let slant = Ray::new(Vector::new(x - 0.5, y, 0.6), Vector::new(0.5, 0.0, -0.6).normalize());
            let t = w.cast_local_ray(&slant, 10.0, true).unwrap();
            let p = slant.point_at(t);
            assert!((p.z - w.height(p.x, p.y)).abs() < 1e-4, "{p:?}");
        }
        // Outside the region, or level above the crests with no bound on its length: no hit.
        let outside = Ray::new(Vector::new(6.0, 0.0, 1.0), Vector::new(0.0, 0.0, -1.0));
        assert!(w.cast_local_ray(&outside, 10.0, true).is_none());
        let level = Ray::new(Vector::new(-6.0, 0.3, 0.2), Vector::new(1.0, 0.0, 0.0));
        assert!(w.cast_local_ray(&level, Real::MAX, true).is_none());
        // Level through the waves from outside the region: the first crest it meets.
        let through = Ray::new(Vector::new(-6.0, 0.3, 0.02), Vector::new(1.0, 0.0, 0.0));
        let p = through.point_at(w.cast_local_ray(&through, Real::MAX, true).unwrap());
        assert!((p.z - w.height(p.x, p.y)).abs() < 1e-4 && p.x > -5.0, "{p:?}");
    }

    #[test]
    fn the_dispatcher_gives_one_contact_either_way_round_and_nothing_else() {
        let w = waves();
        let ball = Ball::new(0.03);
        let centre = Vector::new(1.3, 2.1, w.height(1.3, 2.1) + 0.025);
        let d = WaveContactDispatcher;
        let mut ws = None;
        // Waves first (collider at the identity), ball second.
        let mut m: Vec<ContactManifold<(), ()>> = vec![];
        d.contact_manifolds(&Pose::from_translation(centre), &w, &ball, 0.002, &mut m, &mut ws).unwrap();
        assert_eq!((m.len(), m[0].points.len()), (1, 1));
        let c = m[0].points[0];
        assert!(c.dist < 0.0 && c.dist > -0.006, "{}", c.dist);
        assert!(m[0].local_n1.z > 0.9 && (m[0].local_n1 + m[0].local_n2).length() < 1e-6);
        // Ball first: the mirror of it.
        let mut m2: Vec<ContactManifold<(), ()>> = vec![];
        d.contact_manifolds(&Pose::from_translation(-centre), &ball, &w, 0.002, &mut m2, &mut ws).unwrap();
        let c2 = m2[0].points[0];
        assert!((c2.dist - c.dist).abs() < 1e-6 && (m2[0].local_n2 - m[0].local_n1).length() < 1e-6);
        assert!((c2.local_p2 - c.local_p1).length() < 1e-6);
        // Lifted clear: no contact point.
        let high = Pose::from_translation(centre + Vector::new(0.0, 0.0, 0.05));
        d.contact_manifolds(&high, &w, &ball, 0.002, &mut m, &mut ws).unwrap();
        assert!(m[0].points.is_empty());
        // Any other pair is left to the default dispatcher.
        let cube = rapier3d::parry::shape::Cuboid::new(Vector::splat(0.1));
        assert!(d.contact_manifolds(&Pose::IDENTITY, &w, &cube, 0.002, &mut m, &mut ws).is_err());
        assert!(d.contact_manifolds(&Pose::IDENTITY, &ball, &ball, 0.002, &mut m, &mut ws).is_err());
    }
}
