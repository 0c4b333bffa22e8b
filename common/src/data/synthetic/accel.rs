//! A one-dimensional grid along the road (Z) that finds the first primitive a ray hits.

use super::shapes::{Aabb, Ray, Shape};

/// The Z-cell index of a set of shapes.
///
/// Street scenes are long and narrow: almost everything is localised in Z. Each primitive is
/// listed in the Z cells its bounding box overlaps; a ray visits the cells its Z range crosses,
/// nearest first, and stops once its best hit lies before the current cell's far boundary.
/// Rays climbing above the tallest primitive stop there. Within a cell, a primitive is only
/// tested if its bounding box overlaps the X and Y range the ray sweeps inside that cell.
#[derive(Clone, Debug)]
pub struct ZGrid {
    z0: f64,
    cell: f64,
    cells: Vec<Vec<u32>>,
    bounds: Vec<Aabb>,
    /// The highest point (most negative Y) of any primitive.
    y_top: f64,
}

impl ZGrid {
    /// Indexes `bounds` over `[z0, z1)` with cells of `cell` metres (boxes outside are clipped
    /// to the range).
    pub fn build(bounds: &[Aabb], z0: f64, z1: f64, cell: f64) -> Self {
        let n = (((z1 - z0) / cell).ceil().max(1.0)) as usize;
        let mut cells = vec![Vec::new(); n];
        let mut y_top = 0.0f64;
        for (i, b) in bounds.iter().enumerate() {
            let lo = ((b.min.z - z0) / cell).floor();
            let hi = ((b.max.z - z0) / cell).floor();
            if hi < 0.0 || lo >= n as f64 {
                continue;
            }
            let lo = lo.max(0.0) as usize;
            let hi = (hi as usize).min(n - 1);
            for c in &mut cells[lo..=hi] {
                c.push(i as u32);
            }
            y_top = y_top.min(b.min.y);
        }
        Self {
            z0,
            cell,
            cells,
            bounds: bounds.to_vec(),
            y_top,
        }
    }

    /// The primitives listed in the cell containing `z` (empty outside the grid).
    pub fn cell_at(&self, z: f64) -> &[u32] {
        let c = ((z - self.z0) / self.cell).floor();
        if c < 0.0 || c >= self.cells.len() as f64 {
            return &[];
        }
        &self.cells[c as usize]
    }

    /// The nearest hit in `(t_min, t_max)` among `shapes`: (t, outward normal, shape index).
    pub fn trace(
        &self,
        shapes: &[Shape],
        ray: &Ray,
        t_min: f64,
        t_max: f64,
    ) -> Option<(f64, super::shapes::V3, usize)> {
        let mut t_max = t_max;
        if ray.d.y < 0.0 {
            // Climbing: nothing is above y_top.
            if ray.o.y <= self.y_top {
                return None;
            }
            t_max = t_max.min((self.y_top - ray.o.y) / ray.d.y);
        } else if ray.o.y < self.y_top && ray.d.y <= 0.0 {
            return None;
        }
        if t_max.is_nan() || t_max <= t_min {
            return None;
        }
        let n = self.cells.len() as i64;
        let cell_of = |z: f64| ((z - self.z0) / self.cell).floor() as i64;
        let z_start = ray.o.z + t_min * ray.d.z;
        let z_end = ray.o.z + t_max * ray.d.z;
        let (c_start, c_end) = (cell_of(z_start), cell_of(z_end));
        let step: i64 = if ray.d.z >= 0.0 { 1 } else { -1 };
        // Clip the visited range to the grid.
        let (first, last) = if step > 0 {
            (c_start.max(0), c_end.min(n - 1))
        } else {
            (c_start.min(n - 1), c_end.max(0))
        };
        if (last - first) * step < 0 {
            return None;
        }
        let mut best: Option<(f64, super::shapes::V3, usize)> = None;
        let mut best_t = t_max;
        let mut t_enter = t_min;
        let mut c = first;
        loop {
            // Where the ray leaves this cell (along Z).
            let boundary = self.z0 + (c + if step > 0 { 1 } else { 0 }) as f64 * self.cell;
            let t_exit = if ray.d.z.abs() > 1e-12 {
                (boundary - ray.o.z) / ray.d.z
            } else {
                f64::INFINITY
            };
            let t_end = t_exit.min(best_t);
            let (xa, xb) = (ray.o.x + t_enter * ray.d.x, ray.o.x + t_end * ray.d.x);
            let (ya, yb) = (ray.o.y + t_enter * ray.d.y, ray.o.y + t_end * ray.d.y);
            let (x_lo, x_hi) = (xa.min(xb), xa.max(xb));
            let (y_lo, y_hi) = (ya.min(yb), ya.max(yb));
            for &i in &self.cells[c as usize] {
                let b = &self.bounds[i as usize];
                if b.max.x < x_lo || b.min.x > x_hi || b.max.y < y_lo || b.min.y > y_hi {
                    continue;
                }
                if let Some((t, normal)) = shapes[i as usize].hit(ray, t_min, best_t) {
                    best_t = t;
                    best = Some((t, normal, i as usize));
                }
            }
            if c == last || (best.is_some() && best_t <= t_exit) {
                break;
            }
            t_enter = t_exit.max(t_min);
            c += step;
        }
        best
    }
}
