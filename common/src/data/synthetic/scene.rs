//! Procedural street scenes: the layout of one drive and its state at each frame.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::data::seed::{rng_for, tags};

use super::accel::ZGrid;
use super::rig::Trajectory;
use super::shapes::{Aabb, Ray, Shape, Sphere, VCylinder, V3};
use super::texture::{FacadeStyle, Material, Rgb};

/// Road half width (metres): curbs at |X| = 5.
pub const ROAD_HALF_WIDTH: f64 = 5.0;
/// Outer edge of the sidewalks.
pub const SIDEWALK_OUTER: f64 = 8.0;
/// Curb height.
pub const CURB_HEIGHT: f64 = 0.15;
/// Visible world cut-off: hits further than this along the ray are treated as sky (fog makes
/// the transition seamless), so every depth fits a KITTI uint16 PNG.
pub const MAX_DISTANCE: f64 = 250.0;

/// One primitive with its surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prim {
    pub shape: Shape,
    pub material: Material,
    /// Mask value: 0 for background, else the object's instance id.
    pub instance: u8,
    /// Origin of the object's local texture coordinates.
    pub origin: V3,
    /// Darkens the road beneath it (car bodies).
    pub casts_contact_shadow: bool,
}

impl Prim {
    fn translated(&self, dz: f64) -> Prim {
        let mut p = *self;
        let shift = V3::new(0.0, 0.0, dz);
        p.origin = p.origin + shift;
        p.shape = match p.shape {
            Shape::Box(b) => Shape::Box(Aabb::new(b.min + shift, b.max + shift)),
            Shape::Cylinder(mut c) => {
                c.cz += dz;
                Shape::Cylinder(c)
            }
            Shape::Sphere(mut s) => {
                s.c = s.c + shift;
                Shape::Sphere(s)
            }
        };
        p
    }
}

/// Something that moves along Z at a constant speed (metres per frame).
#[derive(Clone, Debug)]
struct Mover {
    parts: Vec<Prim>,
    speed: f64,
}

/// The layout of one drive.
///
/// A straight road along +Z (lanes `|X| < 5 m`, dashed centre line, parking-lane lines,
/// crosswalks), raised sidewalks (`5 ≤ |X| ≤ 8`, 0.15 m curb), building blocks behind them with
/// gaps, parked cars in the parking lanes, oncoming cars and cars ahead in the ego lane that
/// move between frames, poles (plain, with a sign, or lamp posts with an arm over the road),
/// trees, and pedestrians walking along the sidewalks. Everything is drawn from a ChaCha8
/// stream seeded by (dataset seed, drive), so a drive is the same whenever it is generated.
///
/// Instance ids (mask values) are given to cars, poles (with their sign or arm) and people;
/// ids run 1..=255 through the drive and wrap, so two objects far apart along a long drive may
/// share an id.
#[derive(Clone, Debug)]
pub struct DriveScene {
    /// Seed of the procedural textures.
    pub texture_seed: u64,
    pub trajectory: Trajectory,
    /// Unit vector towards the sun (world frame, Y down).
    pub sun: V3,
    exposure_base: f64,
    exposure_phase: [f64; 2],
    statics: Vec<Prim>,
    movers: Vec<Mover>,
    sidewalks: [Prim; 2],
}

/// What a ray hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
    pub material: Material,
    pub instance: u8,
    pub origin: V3,
}

/// The scene at one frame, indexed for ray casting.
pub struct FrameScene<'a> {
    pub drive: &'a DriveScene,
    prims: Vec<Prim>,
    shapes: Vec<Shape>,
    grid: ZGrid,
}

const CAR_PALETTE: [Rgb; 9] = [
    [0.72, 0.1, 0.1],
    [0.12, 0.22, 0.62],
    [0.82, 0.82, 0.84],
    [0.08, 0.08, 0.09],
    [0.48, 0.5, 0.54],
    [0.92, 0.91, 0.86],
    [0.18, 0.4, 0.24],
    [0.85, 0.62, 0.1],
    [0.35, 0.2, 0.12],
];

const CLOTH_PALETTE: [Rgb; 7] = [
    [0.1, 0.1, 0.35],
    [0.6, 0.1, 0.1],
    [0.85, 0.85, 0.8],
    [0.15, 0.15, 0.15],
    [0.2, 0.45, 0.3],
    [0.75, 0.55, 0.2],
    [0.4, 0.3, 0.55],
];

const WALL_PALETTE: [Rgb; 7] = [
    [0.62, 0.3, 0.22],
    [0.72, 0.66, 0.55],
    [0.55, 0.56, 0.6],
    [0.8, 0.76, 0.62],
    [0.5, 0.22, 0.18],
    [0.7, 0.7, 0.68],
    [0.66, 0.5, 0.36],
];

fn pick<T: Copy>(rng: &mut ChaCha8Rng, items: &[T]) -> T {
    items[rng.gen_range(0..items.len())]
}

/// Hands out instance ids 1..=255, wrapping.
struct Ids(u8);

impl Ids {
    fn next(&mut self) -> u8 {
        self.0 = if self.0 == 255 { 1 } else { self.0 + 1 };
        self.0
    }
}

fn bx(min: V3, max: V3, material: Material, instance: u8, origin: V3) -> Prim {
    Prim {
        shape: Shape::Box(Aabb::new(min, max)),
        material,
        instance,
        origin,
        casts_contact_shadow: false,
    }
}

/// A car centred at (x, ground, z), facing +Z if `forward > 0`.
fn car(x: f64, z: f64, forward: f64, paint: Rgb, id: u8) -> Vec<Prim> {
    let origin = V3::new(x, 0.0, z);
    let mut body = bx(
        V3::new(x - 0.9, -1.0, z - 2.1),
        V3::new(x + 0.9, -0.12, z + 2.1),
        Material::CarBody { paint, forward },
        id,
        origin,
    );
    body.casts_contact_shadow = true;
    // The cabin sits towards the back: fz ∈ [−1.2, 0.7] in the car's forward coordinate.
    let (z_lo, z_hi) = if forward > 0.0 {
        (z - 1.2, z + 0.7)
    } else {
        (z - 0.7, z + 1.2)
    };
    let cabin = bx(
        V3::new(x - 0.8, -1.45, z_lo),
        V3::new(x + 0.8, -1.0, z_hi),
        Material::CarCabin { paint, forward },
        id,
        origin,
    );
    vec![body, cabin]
}

fn person(x: f64, z: f64, scale: f64, shirt: Rgb, pants: Rgb, id: u8) -> Vec<Prim> {
    let origin = V3::new(x, 0.0, z);
    let top = -1.48 * scale;
    let body = Prim {
        shape: Shape::Cylinder(VCylinder {
            cx: x,
            cz: z,
            r: 0.2,
            y_top: top,
            y_bottom: -CURB_HEIGHT,
        }),
        material: Material::Person { shirt, pants },
        instance: id,
        origin,
        casts_contact_shadow: false,
    };
    let head = Prim {
        shape: Shape::Sphere(Sphere {
            c: V3::new(x, top - 0.11, z),
            r: 0.12,
        }),
        material: Material::Skin,
        instance: id,
        origin,
        casts_contact_shadow: false,
    };
    vec![body, head]
}

impl DriveScene {
    /// Lays out drive `drive` of a dataset with seed `seed`, long enough for `frames` frames.
    pub fn generate(seed: u64, drive: usize, frames: usize) -> Self {
        let mut rng = rng_for(&[tags::SCENE, seed, drive as u64]);
        let texture_seed: u64 = rng.gen();
        let trajectory = Trajectory {
            speed: rng.gen_range(0.85..1.15),
            lane_x: 1.6,
            sway_amp: rng.gen_range(0.1..0.3),
            sway_period: rng.gen_range(40.0..80.0),
            sway_phase: rng.gen_range(0.0..std::f64::consts::TAU),
        };
        let length = trajectory.speed * frames as f64;
        let z_begin = -140.0;
        let z_end = length + MAX_DISTANCE + 20.0;
        let sun_el: f64 = rng.gen_range(25.0f64..60.0).to_radians();
        let sun_az: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
        let sun = V3::new(
            sun_el.cos() * sun_az.sin(),
            -sun_el.sin(),
            sun_el.cos() * sun_az.cos(),
        );
        let exposure_base = rng.gen_range(0.85..1.1);
        let exposure_phase = [
            rng.gen_range(0.0..std::f64::consts::TAU),
            rng.gen_range(0.0..std::f64::consts::TAU),
        ];

        let mut ids = Ids(0);
        let mut statics = Vec::new();
        let mut movers = Vec::new();

        for side in [-1.0f64, 1.0] {
            // Buildings.
            let mut z = z_begin;
            while z < z_end {
                let len = rng.gen_range(8.0..26.0);
                let setback = rng.gen_range(0.0..2.5);
                let depth = rng.gen_range(8.0..14.0);
                let height = rng.gen_range(5.0..19.0);
                let inner = SIDEWALK_OUTER + setback;
                let (x0, x1) = if side > 0.0 {
                    (inner, inner + depth)
                } else {
                    (-inner - depth, -inner)
                };
                let style = FacadeStyle {
                    brick: rng.gen_bool(0.45),
                    base: pick(&mut rng, &WALL_PALETTE),
                    floor_height: rng.gen_range(2.9..3.6),
                    window_w: rng.gen_range(0.9..1.5),
                    window_h: rng.gen_range(1.2..1.7),
                    window_spacing: rng.gen_range(2.2..3.6),
                    window_offset: rng.gen_range(0.0..2.0),
                    sill: rng.gen_range(0.7..1.2),
                    glass: pick(
                        &mut rng,
                        &[[0.12, 0.16, 0.22], [0.2, 0.24, 0.28], [0.08, 0.1, 0.12]],
                    ),
                    frame: pick(
                        &mut rng,
                        &[[0.85, 0.85, 0.82], [0.3, 0.25, 0.2], [0.15, 0.15, 0.15]],
                    ),
                    seed: rng.gen(),
                };
                statics.push(bx(
                    V3::new(x0, -height, z),
                    V3::new(x1, 0.0, z + len),
                    Material::Facade(style),
                    0,
                    V3::default(),
                ));
                z += len;
                if rng.gen_bool(0.25) {
                    z += rng.gen_range(2.0..9.0);
                }
            }

            // Parked cars.
            let mut z = z_begin + rng.gen_range(0.0..6.0);
            while z < z_end - 150.0 {
                if rng.gen_bool(0.3) {
                    z += rng.gen_range(5.0..16.0);
                    continue;
                }
                let forward = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                let paint = pick(&mut rng, &CAR_PALETTE);
                statics.extend(car(side * 4.0, z + 2.1, forward, paint, ids.next()));
                z += 4.2 + rng.gen_range(0.8..3.5);
            }

            // Poles: plain, with a sign facing oncoming view, or lamp posts with an arm.
            let mut z = z_begin + rng.gen_range(0.0..10.0);
            while z < z_end - 100.0 {
                let id = ids.next();
                let x = side * 5.35;
                let kind = rng.gen_range(0..10);
                let height = if kind >= 7 {
                    7.0
                } else {
                    rng.gen_range(3.0..5.0)
                };
                let radius = rng.gen_range(0.05..0.09);
                let pole_origin = V3::new(x, 0.0, z);
                statics.push(Prim {
                    shape: Shape::Cylinder(VCylinder {
                        cx: x,
                        cz: z,
                        r: radius,
                        y_top: -height,
                        y_bottom: -CURB_HEIGHT,
                    }),
                    material: Material::Metal,
                    instance: id,
                    origin: pole_origin,
                    casts_contact_shadow: false,
                });
                if kind < 5 {
                    let h = rng.gen_range(2.1..(height - 0.35).max(2.2));
                    let zc = z - radius - 0.03;
                    let centre = V3::new(x - side * 0.05, -h, zc);
                    statics.push(bx(
                        V3::new(centre.x - 0.3, -h - 0.3, zc - 0.03),
                        V3::new(centre.x + 0.3, -h + 0.3, zc),
                        Material::SignFace {
                            kind: rng.gen_range(0..2),
                        },
                        id,
                        centre,
                    ));
                } else if kind >= 7 {
                    let reach = rng.gen_range(1.5..2.3);
                    let (xa, xb) = if side > 0.0 {
                        (x - reach, x)
                    } else {
                        (x, x + reach)
                    };
                    statics.push(bx(
                        V3::new(xa, -6.9, z - 0.05),
                        V3::new(xb, -6.8, z + 0.05),
                        Material::Metal,
                        id,
                        pole_origin,
                    ));
                    let xl = if side > 0.0 { xa } else { xb - 0.5 };
                    statics.push(bx(
                        V3::new(xl, -6.95, z - 0.14),
                        V3::new(xl + 0.5, -6.78, z + 0.14),
                        Material::Metal,
                        id,
                        pole_origin,
                    ));
                }
                z += rng.gen_range(14.0..30.0);
            }

            // Trees.
            let mut z = z_begin + rng.gen_range(0.0..10.0);
            while z < z_end - 60.0 {
                if rng.gen_bool(0.7) {
                    let x = side * (6.8 + rng.gen_range(-0.1..0.1));
                    let r_trunk = rng.gen_range(0.12..0.2);
                    let h_trunk = rng.gen_range(2.2..3.2);
                    let r_crown = rng.gen_range(1.3..2.3);
                    statics.push(Prim {
                        shape: Shape::Cylinder(VCylinder {
                            cx: x,
                            cz: z,
                            r: r_trunk,
                            y_top: -h_trunk - 0.5,
                            y_bottom: -CURB_HEIGHT,
                        }),
                        material: Material::Bark,
                        instance: 0,
                        origin: V3::new(x, 0.0, z),
                        casts_contact_shadow: false,
                    });
                    let tone = pick(
                        &mut rng,
                        &[[0.2, 0.38, 0.14], [0.26, 0.42, 0.12], [0.16, 0.32, 0.16]],
                    );
                    statics.push(Prim {
                        shape: Shape::Sphere(Sphere {
                            c: V3::new(x, -h_trunk - 0.7 * r_crown, z),
                            r: r_crown,
                        }),
                        material: Material::Foliage { tone },
                        instance: 0,
                        origin: V3::new(x, 0.0, z),
                        casts_contact_shadow: false,
                    });
                }
                z += rng.gen_range(9.0..22.0);
            }

            // Pedestrians in two walking lines per sidewalk (clear of poles and trunks).
            let mut z = z_begin + 100.0 + rng.gen_range(0.0..15.0);
            while z < length + 140.0 {
                let lane = if rng.gen_bool(0.5) {
                    rng.gen_range(5.9..6.3)
                } else {
                    rng.gen_range(7.3..7.6)
                };
                let speed =
                    side * rng.gen_range(0.08..0.15) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                let shirt = pick(&mut rng, &CLOTH_PALETTE);
                let pants = pick(&mut rng, &CLOTH_PALETTE);
                let scale = rng.gen_range(0.9..1.1);
                movers.push(Mover {
                    parts: person(side * lane, z, scale, shirt, pants, ids.next()),
                    speed,
                });
                z += rng.gen_range(10.0..35.0);
            }
        }

        // Oncoming traffic in the left lane, all at one speed so they never overlap.
        let oncoming_speed = rng.gen_range(0.6..1.3);
        let mut z = rng.gen_range(10.0..40.0);
        while z < z_end + oncoming_speed * frames as f64 {
            let paint = pick(&mut rng, &CAR_PALETTE);
            movers.push(Mover {
                parts: car(-1.7, z, -1.0, paint, ids.next()),
                speed: -oncoming_speed,
            });
            z += rng.gen_range(15.0..60.0);
        }
        // Cars ahead in the ego lane, a little faster than the rig so they never come closer.
        let ahead_speed = trajectory.speed + rng.gen_range(0.05..0.4);
        let mut z = rng.gen_range(12.0..30.0);
        for _ in 0..rng.gen_range(0..3) {
            let paint = pick(&mut rng, &CAR_PALETTE);
            movers.push(Mover {
                parts: car(1.6, z, 1.0, paint, ids.next()),
                speed: ahead_speed,
            });
            z += rng.gen_range(12.0..30.0);
        }

        let sidewalk = |x0: f64, x1: f64| {
            bx(
                V3::new(x0, -CURB_HEIGHT, -1e7),
                V3::new(x1, 0.0, 1e7),
                Material::Sidewalk,
                0,
                V3::default(),
            )
        };
        Self {
            texture_seed,
            trajectory,
            sun,
            exposure_base,
            exposure_phase,
            statics,
            movers,
            sidewalks: [
                sidewalk(-SIDEWALK_OUTER, -ROAD_HALF_WIDTH),
                sidewalk(ROAD_HALF_WIDTH, SIDEWALK_OUTER),
            ],
        }
    }

    /// Camera exposure at a frame: the drive's level with a slow wobble of a few per cent.
    pub fn exposure(&self, frame: usize) -> f64 {
        let t = frame as f64;
        self.exposure_base
            * (1.0
                + 0.03 * (0.21 * t + self.exposure_phase[0]).sin()
                + 0.015 * (0.53 * t + self.exposure_phase[1]).sin())
    }

    /// The scene at `frame`, with everything within reach of the rig indexed.
    pub fn at_frame(&self, frame: usize) -> FrameScene<'_> {
        let z_cam = self.trajectory.pose(frame).position.z;
        let (z0, z1) = (z_cam - 130.0, z_cam + MAX_DISTANCE + 10.0);
        let overlaps = |p: &Prim| {
            let b = p.shape.bounds();
            b.max.z >= z0 && b.min.z < z1
        };
        let mut prims: Vec<Prim> = self
            .statics
            .iter()
            .filter(|p| overlaps(p))
            .copied()
            .collect();
        for m in &self.movers {
            let dz = m.speed * frame as f64;
            prims.extend(
                m.parts
                    .iter()
                    .map(|p| p.translated(dz))
                    .filter(|p| overlaps(p)),
            );
        }
        let shapes: Vec<Shape> = prims.iter().map(|p| p.shape).collect();
        let bounds: Vec<Aabb> = shapes.iter().map(|s| s.bounds()).collect();
        let grid = ZGrid::build(&bounds, z0, z1, 4.0);
        FrameScene {
            drive: self,
            prims,
            shapes,
            grid,
        }
    }
}

impl FrameScene<'_> {
    /// The nearest surface along `ray` within `(t_min, t_max)`: the ground plane, the
    /// sidewalks, or an indexed primitive.
    pub fn trace(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut best_t = t_max;
        if ray.d.y > 0.0 && ray.o.y < 0.0 {
            let t = -ray.o.y / ray.d.y;
            if t > t_min && t < best_t {
                let x = ray.o.x + t * ray.d.x;
                let material = if x.abs() < ROAD_HALF_WIDTH {
                    Material::Road
                } else {
                    Material::Grass
                };
                best_t = t;
                best = Some(Hit {
                    t,
                    normal: V3::new(0.0, -1.0, 0.0),
                    material,
                    instance: 0,
                    origin: V3::default(),
                });
            }
        }
        for s in &self.drive.sidewalks {
            if let Some((t, normal)) = s.shape.hit(ray, t_min, best_t) {
                best_t = t;
                let material = if normal.y < -0.5 {
                    Material::Sidewalk
                } else {
                    Material::Curb
                };
                best = Some(Hit {
                    t,
                    normal,
                    material,
                    instance: 0,
                    origin: V3::default(),
                });
            }
        }
        if let Some((t, normal, i)) = self.grid.trace(&self.shapes, ray, t_min, best_t) {
            let p = &self.prims[i];
            best = Some(Hit {
                t,
                normal,
                material: p.material,
                instance: p.instance,
                origin: p.origin,
            });
        }
        best
    }

    /// How much light reaches a ground point under and around the cars near it: 1 in the
    /// open, about 0.45 right under a car, with a soft 0.35 m edge.
    pub fn ground_light(&self, p: V3) -> f64 {
        let mut light = 1.0;
        for &i in self.grid.cell_at(p.z) {
            let prim = &self.prims[i as usize];
            if !prim.casts_contact_shadow {
                continue;
            }
            let b = prim.shape.bounds();
            let dx = (b.min.x - p.x).max(p.x - b.max.x).max(0.0);
            let dz = (b.min.z - p.z).max(p.z - b.max.z).max(0.0);
            let outside = (dx * dx + dz * dz).sqrt();
            let s = (1.0 - outside / 0.35).clamp(0.0, 1.0);
            light *= 1.0 - 0.55 * s;
        }
        light
    }
}
