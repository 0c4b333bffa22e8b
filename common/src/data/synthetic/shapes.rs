//! Vector maths and ray intersections with the primitives synthetic scenes are made of:
//! axis-aligned boxes, vertical capped cylinders and spheres.

use std::ops::{Add, Mul, Neg, Sub};

/// World frame of the synthetic scenes: X right across the road, Y down, Z forward along the
/// road; the road surface is Y = 0, so a height `h` above it is `Y = −h`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct V3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl V3 {
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }

    pub fn dot(self, o: V3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    pub fn norm(self) -> f64 {
        self.dot(self).sqrt()
    }

    pub fn normalized(self) -> V3 {
        let n = self.norm();
        if n > 0.0 {
            self * (1.0 / n)
        } else {
            self
        }
    }
}

impl Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Sub for V3 {
    type Output = V3;
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl Mul<f64> for V3 {
    type Output = V3;
    fn mul(self, s: f64) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}

impl Neg for V3 {
    type Output = V3;
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// A ray `o + t·d`; `d` need not be unit length (camera rays use z = 1 so that `t` is the
/// z-depth), and `inv` caches `1/d` per axis for the slab test.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: V3,
    pub d: V3,
    pub inv: V3,
}

impl Ray {
    pub fn new(o: V3, d: V3) -> Self {
        Self {
            o,
            d,
            inv: V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z),
        }
    }

    pub fn at(&self, t: f64) -> V3 {
        self.o + self.d * t
    }
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub fn new(min: V3, max: V3) -> Self {
        Self { min, max }
    }

    /// The entry `t` within `(t_min, t_max)` and the outward normal of the face hit.
    pub fn hit(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        // Slab test per axis; a zero direction component gives ±∞ bounds (or NaN when the
        // origin is exactly on a slab plane, which the comparisons below treat as no entry).
        let slab = |o: f64, inv: f64, lo: f64, hi: f64| {
            let a = (lo - o) * inv;
            let b = (hi - o) * inv;
            if a <= b {
                (a, b, -1.0)
            } else {
                (b, a, 1.0)
            }
        };
        let (x0, x1, sx) = slab(ray.o.x, ray.inv.x, self.min.x, self.max.x);
        let (y0, y1, sy) = slab(ray.o.y, ray.inv.y, self.min.y, self.max.y);
        let (z0, z1, sz) = slab(ray.o.z, ray.inv.z, self.min.z, self.max.z);
        let t_exit = x1.min(y1).min(z1).min(t_max);
        let t_enter = x0.max(y0).max(z0);
        if t_enter.is_nan() || t_enter > t_exit || t_enter <= t_min || t_enter >= t_max {
            return None;
        }
        let normal = if t_enter == x0 {
            V3::new(sx, 0.0, 0.0)
        } else if t_enter == y0 {
            V3::new(0.0, sy, 0.0)
        } else {
            V3::new(0.0, 0.0, sz)
        };
        Some((t_enter, normal))
    }
}

/// A vertical cylinder around the axis through (cx, ·, cz), from `y_top` (higher, more
/// negative) to `y_bottom`, with a cap at the top.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VCylinder {
    pub cx: f64,
    pub cz: f64,
    pub r: f64,
    pub y_top: f64,
    pub y_bottom: f64,
}

impl VCylinder {
    pub fn bounds(&self) -> Aabb {
        Aabb::new(
            V3::new(self.cx - self.r, self.y_top, self.cz - self.r),
            V3::new(self.cx + self.r, self.y_bottom, self.cz + self.r),
        )
    }

    pub fn hit(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        let mut best: Option<(f64, V3)> = None;
        let ox = ray.o.x - self.cx;
        let oz = ray.o.z - self.cz;
        let a = ray.d.x * ray.d.x + ray.d.z * ray.d.z;
        if a > 1e-18 {
            let b = ox * ray.d.x + oz * ray.d.z;
            let c = ox * ox + oz * oz - self.r * self.r;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / a;
                if t > t_min && t < t_max {
                    let y = ray.o.y + t * ray.d.y;
                    if y >= self.y_top && y <= self.y_bottom {
                        let n = V3::new(ox + t * ray.d.x, 0.0, oz + t * ray.d.z) * (1.0 / self.r);
                        best = Some((t, n));
                    }
                }
            }
        }
        // The top cap, seen from above.
        if ray.d.y > 0.0 && ray.o.y < self.y_top {
            let t = (self.y_top - ray.o.y) / ray.d.y;
            let limit = best.map_or(t_max, |b| b.0);
            if t > t_min && t < limit {
                let px = ox + t * ray.d.x;
                let pz = oz + t * ray.d.z;
                if px * px + pz * pz <= self.r * self.r {
                    best = Some((t, V3::new(0.0, -1.0, 0.0)));
                }
            }
        }
        best
    }
}

/// A sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    pub c: V3,
    pub r: f64,
}

impl Sphere {
    pub fn bounds(&self) -> Aabb {
        let e = V3::new(self.r, self.r, self.r);
        Aabb::new(self.c - e, self.c + e)
    }

    pub fn hit(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        let oc = ray.o - self.c;
        let a = ray.d.dot(ray.d);
        let b = oc.dot(ray.d);
        let c = oc.dot(oc) - self.r * self.r;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        if t > t_min && t < t_max {
            Some((t, (ray.at(t) - self.c) * (1.0 / self.r)))
        } else {
            None
        }
    }
}

/// One of the primitive shapes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Box(Aabb),
    Cylinder(VCylinder),
    Sphere(Sphere),
}

impl Shape {
    pub fn bounds(&self) -> Aabb {
        match self {
            Shape::Box(b) => *b,
            Shape::Cylinder(c) => c.bounds(),
            Shape::Sphere(s) => s.bounds(),
        }
    }

    pub fn hit(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        match self {
            Shape::Box(b) => b.hit(ray, t_min, t_max),
            Shape::Cylinder(c) => c.hit(ray, t_min, t_max),
            Shape::Sphere(s) => s.hit(ray, t_min, t_max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_from_front() {
        let b = Aabb::new(V3::new(-1.0, -1.0, 5.0), V3::new(1.0, 1.0, 7.0));
        let r = Ray::new(V3::default(), V3::new(0.0, 0.0, 1.0));
        let (t, n) = b.hit(&r, 0.0, 100.0).expect("hit");
        assert!((t - 5.0).abs() < 1e-12);
        assert_eq!(n, V3::new(0.0, 0.0, -1.0));
        let miss = Ray::new(V3::new(2.0, 0.0, 0.0), V3::new(0.0, 0.0, 1.0));
        assert!(b.hit(&miss, 0.0, 100.0).is_none());
    }

    #[test]
    fn cylinder_side_and_cap() {
        let c = VCylinder {
            cx: 0.0,
            cz: 10.0,
            r: 0.5,
            y_top: -2.0,
            y_bottom: 0.0,
        };
        let side = Ray::new(V3::new(0.0, -1.0, 0.0), V3::new(0.0, 0.0, 1.0));
        let (t, n) = c.hit(&side, 0.0, 100.0).expect("side");
        assert!((t - 9.5).abs() < 1e-9);
        assert!((n.z + 1.0).abs() < 1e-9);
        let down = Ray::new(V3::new(0.1, -5.0, 10.0), V3::new(0.0, 1.0, 0.0));
        let (t, n) = c.hit(&down, 0.0, 100.0).expect("cap");
        assert!((t - 3.0).abs() < 1e-9);
        assert_eq!(n, V3::new(0.0, -1.0, 0.0));
    }

    #[test]
    fn sphere_hit() {
        let s = Sphere {
            c: V3::new(0.0, 0.0, 10.0),
            r: 2.0,
        };
        let r = Ray::new(V3::default(), V3::new(0.0, 0.0, 2.0));
        let (t, _) = s.hit(&r, 0.0, 100.0).expect("hit");
        assert!((t - 4.0).abs() < 1e-9);
    }
}
