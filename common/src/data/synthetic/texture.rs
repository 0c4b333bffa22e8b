//! Procedural textures: value noise, box-filtered stripes, and the albedo of every material.

use super::shapes::V3;

pub type Rgb = [f32; 3];

/// Which patterns a building facade has.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacadeStyle {
    pub brick: bool,
    pub base: Rgb,
    pub floor_height: f64,
    pub window_w: f64,
    pub window_h: f64,
    pub window_spacing: f64,
    pub window_offset: f64,
    pub sill: f64,
    pub glass: Rgb,
    pub frame: Rgb,
    pub seed: u64,
}

/// Surface materials of the synthetic scenes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    Road,
    Sidewalk,
    Curb,
    Grass,
    Facade(FacadeStyle),
    Roof,
    /// Car body; `forward` is +1 if the car faces +Z, else −1.
    CarBody {
        paint: Rgb,
        forward: f64,
    },
    CarCabin {
        paint: Rgb,
        forward: f64,
    },
    Metal,
    /// A traffic sign plate (kind 0: red ring, 1: blue with white arrow).
    SignFace {
        kind: u8,
    },
    Bark,
    Foliage {
        tone: Rgb,
    },
    Person {
        shirt: Rgb,
        pants: Rgb,
    },
    Skin,
}

/// Where a ray hit a surface, as textures need it.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// World position.
    pub p: V3,
    /// Position relative to the object's origin (its ground point, for cars and people; the
    /// sign centre for sign plates).
    pub local: V3,
    /// Unit outward normal.
    pub n: V3,
    /// Pixel footprint in metres.
    pub fp: f64,
}

fn hash_u64(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

/// A uniform value in [0, 1) for an integer lattice point.
pub fn hash3(ix: i64, iy: i64, iz: i64, seed: u64) -> f64 {
    let h = hash_u64(
        (ix as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (iy as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (iz as u64).wrapping_mul(0x1656_67b1_9e37_79f9)
            ^ seed,
    );
    (h >> 11) as f64 / (1u64 << 53) as f64
}

#[inline]
fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// 2D value noise in [0, 1].
pub fn noise2(x: f64, y: f64, seed: u64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (smooth(x - fx), smooth(y - fy));
    let a = hash3(ix, iy, 0, seed);
    let b = hash3(ix + 1, iy, 0, seed);
    let c = hash3(ix, iy + 1, 0, seed);
    let d = hash3(ix + 1, iy + 1, 0, seed);
    lerp(lerp(a, b, tx), lerp(c, d, tx), ty)
}

/// 3D value noise in [0, 1].
pub fn noise3(p: V3, seed: u64) -> f64 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (tx, ty, tz) = (smooth(p.x - fx), smooth(p.y - fy), smooth(p.z - fz));
    let corner = |dx, dy, dz| hash3(ix + dx, iy + dy, iz + dz, seed);
    let x00 = lerp(corner(0, 0, 0), corner(1, 0, 0), tx);
    let x10 = lerp(corner(0, 1, 0), corner(1, 1, 0), tx);
    let x01 = lerp(corner(0, 0, 1), corner(1, 0, 1), tx);
    let x11 = lerp(corner(0, 1, 1), corner(1, 1, 1), tx);
    lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz)
}

/// How much of an octave of frequency `freq` (cycles per metre) survives a footprint `fp`.
#[inline]
fn octave_weight(freq: f64, fp: f64) -> f64 {
    (2.0 - 2.0 * fp * freq).clamp(0.0, 1.0)
}

/// Footprint-filtered fractal 2D noise around 0.5 (each octave of double frequency, half
/// amplitude; octaves finer than the footprint fade to 0.5).
pub fn fbm2(x: f64, y: f64, freq: f64, octaves: u32, fp: f64, seed: u64) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut f = freq;
    let mut amp = 1.0;
    for o in 0..octaves {
        let w = octave_weight(f, fp);
        let v = if w > 0.0 {
            noise2(x * f, y * f, seed.wrapping_add(o as u64 * 7919))
        } else {
            0.5
        };
        sum += amp * lerp(0.5, v, w);
        norm += amp;
        f *= 2.0;
        amp *= 0.5;
    }
    sum / norm
}

/// Footprint-filtered fractal 3D noise around 0.5.
pub fn fbm3(p: V3, freq: f64, octaves: u32, fp: f64, seed: u64) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut f = freq;
    let mut amp = 1.0;
    for o in 0..octaves {
        let w = octave_weight(f, fp);
        let v = if w > 0.0 {
            noise3(p * f, seed.wrapping_add(o as u64 * 7919))
        } else {
            0.5
        };
        sum += amp * lerp(0.5, v, w);
        norm += amp;
        f *= 2.0;
        amp *= 0.5;
    }
    sum / norm
}

/// The integral from −∞ offset of the indicator of stripes `[k·period, k·period + width)`.
#[inline]
fn stripe_integral(x: f64, period: f64, width: f64) -> f64 {
    let k = (x / period).floor();
    k * width + (x - k * period).min(width)
}

/// Fraction of `[x − fp/2, x + fp/2]` covered by stripes `[k·period, k·period + width)`.
pub fn stripe(x: f64, period: f64, width: f64, fp: f64) -> f64 {
    if fp < 1e-9 {
        return if (x - (x / period).floor() * period) < width {
            1.0
        } else {
            0.0
        };
    }
    let a = stripe_integral(x - 0.5 * fp, period, width);
    let b = stripe_integral(x + 0.5 * fp, period, width);
    ((b - a) / fp).clamp(0.0, 1.0)
}

/// Fraction of `[x − fp/2, x + fp/2]` inside `[a, b]`.
pub fn band(x: f64, a: f64, b: f64, fp: f64) -> f64 {
    if fp < 1e-9 {
        return if x >= a && x < b { 1.0 } else { 0.0 };
    }
    let lo = (x - 0.5 * fp).max(a);
    let hi = (x + 0.5 * fp).min(b);
    ((hi - lo) / fp).clamp(0.0, 1.0)
}

/// Antialiased disk coverage for a point at distance `dist` from a centre, radius `r`.
fn disk(dist: f64, r: f64, fp: f64) -> f64 {
    ((r - dist) / fp.max(1e-6) + 0.5).clamp(0.0, 1.0)
}

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    let t = t as f32;
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(c: Rgb, s: f64) -> Rgb {
    let s = s as f32;
    [c[0] * s, c[1] * s, c[2] * s]
}

fn grey(v: f64) -> Rgb {
    [v as f32; 3]
}

/// The albedo (display-referred base colour in [0, 1]) of `material` at `sp`.
///
/// Textures are pure functions of the surface point (world coordinates for static things,
/// object-local coordinates for moving ones), so a point looks the same from every camera and
/// every frame, which is what photometric losses need. Aliasing is controlled by the pixel
/// footprint `fp` (metres covered by one pixel at the hit): stripe patterns are box-filtered
/// exactly over the footprint, and noise octaves finer than the footprint fade to their mean.
pub fn albedo(material: &Material, sp: &SurfacePoint, seed: u64) -> Rgb {
    match material {
        Material::Road => road(sp, seed),
        Material::Sidewalk => {
            let (x, z, fp) = (sp.p.x, sp.p.z, sp.fp);
            let joints =
                1.0 - (1.0 - stripe(x, 0.6, 0.025, fp)) * (1.0 - stripe(z, 0.6, 0.025, fp));
            let tile = fbm2(x, z, 1.7, 5, fp, seed ^ 0x51de);
            let base = 0.50 + 0.22 * (tile - 0.5);
            mix(
                [base as f32, (base * 0.98) as f32, (base * 0.95) as f32],
                grey(0.28),
                joints,
            )
        }
        Material::Curb => {
            let v = 0.62 + 0.2 * (fbm3(sp.p, 3.0, 4, sp.fp, seed ^ 0xc0b) - 0.5);
            grey(v)
        }
        Material::Grass => {
            let v = fbm2(sp.p.x, sp.p.z, 2.0, 5, sp.fp, seed ^ 0x6a55);
            scale([0.25, 0.42, 0.16], 0.65 + 0.7 * v)
        }
        Material::Facade(style) => facade(style, sp),
        Material::Roof => grey(0.3 + 0.15 * fbm2(sp.p.x, sp.p.z, 1.0, 3, sp.fp, seed)),
        Material::CarBody { paint, forward } => car_body(*paint, *forward, sp, seed),
        Material::CarCabin { paint, forward } => car_cabin(*paint, *forward, sp),
        Material::Metal => {
            let v = 0.42
                + 0.25
                    * (fbm3(
                        V3::new(sp.p.x * 8.0, sp.p.y * 0.5, sp.p.z * 8.0),
                        1.0,
                        3,
                        sp.fp,
                        seed ^ 0x3e7,
                    ) - 0.5);
            [v as f32, v as f32, (v * 1.05) as f32]
        }
        Material::SignFace { kind } => sign_face(*kind, sp),
        Material::Bark => {
            let q = V3::new(sp.p.x * 6.0, sp.p.y * 0.8, sp.p.z * 6.0);
            let v = fbm3(q, 2.0, 4, sp.fp * 6.0, seed ^ 0xba4c);
            scale([0.36, 0.26, 0.18], 0.55 + 0.9 * v)
        }
        Material::Foliage { tone } => {
            let leaves = fbm3(sp.p, 3.0, 5, sp.fp, seed ^ 0xf011);
            let clumps = fbm3(sp.p, 0.6, 2, sp.fp, seed ^ 0xc1a);
            scale(*tone, 0.35 + 1.1 * leaves * (0.6 + 0.8 * clumps))
        }
        Material::Person { shirt, pants } => {
            let h = -sp.local.y;
            let c = mix(*pants, *shirt, band(h, 0.85, 10.0, sp.fp));
            scale(c, 0.85 + 0.3 * fbm3(sp.p, 6.0, 3, sp.fp, seed ^ 0x9e))
        }
        Material::Skin => [0.78, 0.6, 0.5],
    }
}

fn road(sp: &SurfacePoint, seed: u64) -> Rgb {
    let (x, z, fp) = (sp.p.x, sp.p.z, sp.fp);
    let patches = fbm2(x, z, 0.12, 3, fp, seed ^ 0x7a7c);
    let grain = fbm2(x, z, 2.5, 6, fp, seed ^ 0x9a1);
    let v = 0.30 + 0.12 * (patches - 0.5) + 0.16 * (grain - 0.5);
    let asphalt: Rgb = [(v * 0.97) as f32, (v * 0.98) as f32, v as f32];
    // Centre line: dashes 3 m on, 6 m off; parking-lane lines solid; crosswalks every 70 m.
    let centre = band(x, -0.07, 0.07, fp) * stripe(z, 9.0, 3.0, fp);
    let lanes = band(x.abs(), 2.94, 3.06, fp);
    let crossing = band(z - 70.0 * (z / 70.0).floor(), 40.0, 43.0, fp)
        * stripe(x + 0.25, 1.0, 0.5, fp)
        * band(x.abs(), 0.0, 4.6, fp);
    let paint = (centre + lanes + crossing).min(1.0);
    let wear = 0.75 + 0.25 * fbm2(x, z, 1.5, 3, fp, seed ^ 0x3ea);
    mix(asphalt, grey(0.82), paint * wear)
}

/// Horizontal (along the face) and vertical (height) coordinates on a vertical face.
fn face_coords(sp: &SurfacePoint) -> (f64, f64) {
    let along = if sp.n.x.abs() > sp.n.z.abs() {
        sp.p.z
    } else {
        sp.p.x
    };
    (along, -sp.p.y)
}

fn facade(style: &FacadeStyle, sp: &SurfacePoint) -> Rgb {
    if sp.n.y < -0.5 {
        return grey(0.32);
    }
    let (s, h) = face_coords(sp);
    let fp = sp.fp;
    let mut wall = if style.brick {
        let row_h = 0.08;
        let row = (h / row_h).floor();
        let s2 = s + if (row as i64) % 2 == 0 { 0.0 } else { 0.12 };
        let mortar =
            1.0 - (1.0 - stripe(h, row_h, 0.012, fp)) * (1.0 - stripe(s2, 0.24, 0.012, fp));
        let variation = (1.0 - fp / 0.24).clamp(0.0, 1.0)
            * (hash3(row as i64, (s2 / 0.24).floor() as i64, 7, style.seed) - 0.5);
        let brick = scale(style.base, 1.0 + 0.3 * variation);
        mix(brick, grey(0.72), mortar * 0.9)
    } else {
        let n = fbm2(s, h, 0.8, 6, fp, style.seed);
        scale(style.base, 0.8 + 0.4 * n)
    };
    // Windows with frames, on every floor above the ground-floor sill.
    if h > style.sill {
        let hh = h - style.sill;
        let fr = 0.09;
        let outer = stripe(hh + fr, style.floor_height, style.window_h + 2.0 * fr, fp)
            * stripe(
                s - style.window_offset + fr,
                style.window_spacing,
                style.window_w + 2.0 * fr,
                fp,
            );
        let inner = stripe(hh, style.floor_height, style.window_h, fp)
            * stripe(
                s - style.window_offset,
                style.window_spacing,
                style.window_w,
                fp,
            );
        let reflect = 0.7 + 0.6 * fbm2(s * 0.3, h * 0.3, 0.5, 2, fp, style.seed ^ 0x91a5);
        wall = mix(wall, style.frame, outer);
        wall = mix(wall, scale(style.glass, reflect), inner);
    }
    wall
}

fn car_body(paint: Rgb, forward: f64, sp: &SurfacePoint, seed: u64) -> Rgb {
    let l = sp.local;
    let (h, fp) = (-l.y, sp.fp);
    let fz = l.z * forward;
    let mut c = scale(paint, 0.9 + 0.2 * fbm3(sp.p, 2.0, 2, fp, seed ^ 0xca7));
    if sp.n.x.abs() > 0.5 {
        // Sides: door seams and wheels.
        let seams = band(fz, -0.25, -0.22, fp) + band(fz, 0.85, 0.88, fp);
        c = mix(
            c,
            scale(paint, 0.4),
            seams.min(1.0) * band(h, 0.3, 0.95, fp),
        );
        for wz in [-1.35, 1.35] {
            let d = ((fz - wz).powi(2) + (h - 0.33).powi(2)).sqrt();
            c = mix(c, grey(0.05), disk(d, 0.33, fp));
            c = mix(c, grey(0.55), disk(d, 0.16, fp));
        }
    } else if sp.n.z.abs() > 0.5 {
        let front = sp.n.z * forward > 0.0;
        let light: Rgb = if front {
            [0.95, 0.93, 0.8]
        } else {
            [0.8, 0.08, 0.06]
        };
        let lamps = band(l.x.abs(), 0.55, 0.85, fp) * band(h, 0.62, 0.8, fp);
        let plate = band(l.x, -0.26, 0.26, fp) * band(h, 0.33, 0.45, fp);
        let bumper = band(h, 0.12, 0.3, fp);
        c = mix(c, grey(0.12), bumper);
        c = mix(c, light, lamps);
        c = mix(c, grey(0.9), plate);
    }
    c
}

fn car_cabin(paint: Rgb, forward: f64, sp: &SurfacePoint) -> Rgb {
    let l = sp.local;
    let (h, fp) = (-l.y, sp.fp);
    if sp.n.y < -0.5 {
        return paint;
    }
    let glass: Rgb = [0.1, 0.12, 0.15];
    let fz = l.z * forward;
    let pane = if sp.n.x.abs() > 0.5 {
        // Side windows between pillars (cabin spans fz ∈ [−1.2, 0.7]).
        band(h, 1.05, 1.4, fp) * (band(fz, -1.1, -0.3, fp) + band(fz, -0.22, 0.6, fp)).min(1.0)
    } else {
        band(h, 1.05, 1.4, fp) * band(l.x.abs(), 0.0, 0.68, fp)
    };
    mix(paint, glass, pane)
}

fn sign_face(kind: u8, sp: &SurfacePoint) -> Rgb {
    if sp.n.z.abs() < 0.5 {
        return grey(0.5);
    }
    let (x, h, fp) = (sp.local.x, -sp.local.y, sp.fp);
    let r = (x * x + h * h).sqrt();
    match kind {
        0 => {
            let mut c: Rgb = [0.92, 0.92, 0.9];
            c = mix(c, [0.8, 0.06, 0.05], disk(r, 0.29, fp) - disk(r, 0.21, fp));
            c = mix(
                c,
                grey(0.1),
                band(x, -0.15, 0.15, fp) * band(h, -0.04, 0.04, fp),
            );
            c
        }
        _ => {
            let mut c: Rgb = [0.08, 0.25, 0.65];
            let shaft = band(x, -0.04, 0.04, fp) * band(h, -0.2, 0.1, fp);
            let head = band(h, 0.1, 0.22, fp) * band(x.abs(), 0.0, 0.22 - (h - 0.1), fp);
            c = mix(c, grey(0.95), (shaft + head).min(1.0));
            c
        }
    }
}

/// Sky colour for a unit view direction (world frame, Y down): a horizon-to-zenith gradient
/// with soft clouds.
pub fn sky(d: V3, seed: u64) -> Rgb {
    let up = (-d.y).clamp(-1.0, 1.0);
    let horizon: Rgb = [0.78, 0.84, 0.92];
    let zenith: Rgb = [0.36, 0.55, 0.86];
    let t = (up / 0.45).clamp(0.0, 1.0);
    let mut c = mix(horizon, zenith, t.sqrt());
    if up > 0.02 {
        let (u, v) = (d.x / up, d.z / up);
        let cloud = fbm2(u * 0.8, v * 0.8, 1.0, 4, 0.0, seed ^ 0xc10d);
        let cover = ((cloud - 0.55) / 0.2).clamp(0.0, 1.0) * (up / 0.1).clamp(0.0, 1.0);
        c = mix(c, [0.95, 0.95, 0.96], cover * 0.8);
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stripe_coverage_is_exact_box_filter() {
        // Stripes of width 1 every 4: a footprint of 2 centred at 1 covers [0, 2]: half.
        assert!((stripe(1.0, 4.0, 1.0, 2.0) - 0.5).abs() < 1e-12);
        // A footprint much larger than the period gives the duty cycle.
        assert!((stripe(0.3, 4.0, 1.0, 400.0) - 0.25).abs() < 1e-3);
        assert_eq!(stripe(0.5, 4.0, 1.0, 0.0), 1.0);
        assert_eq!(stripe(2.5, 4.0, 1.0, 0.0), 0.0);
    }

    #[test]
    fn band_coverage() {
        assert!((band(1.0, 0.0, 1.0, 1.0) - 0.5).abs() < 1e-12);
        assert_eq!(band(0.5, 0.0, 1.0, 0.1), 1.0);
    }

    #[test]
    fn noise_is_in_unit_range_and_deterministic() {
        for i in 0..200 {
            let p = V3::new(i as f64 * 0.37, i as f64 * -0.11, i as f64 * 0.73);
            let a = noise3(p, 5);
            assert!((0.0..=1.0).contains(&a));
            assert_eq!(a, noise3(p, 5));
            let f = fbm2(p.x, p.z, 1.0, 5, 0.01, 3);
            assert!((0.0..=1.0).contains(&f));
        }
        // A footprint far larger than every octave gives the mean.
        assert_eq!(fbm2(0.3, 0.7, 1.0, 4, 100.0, 1), 0.5);
    }
}
