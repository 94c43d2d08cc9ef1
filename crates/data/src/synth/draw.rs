//! Drawing primitives of the orchard renderer: noise, colour, the z-buffered frame, and the
//! leaf, branch and fruit shapes drawn into it. Split from `render` (which places the scene)
//! so each file holds one concern; the code is unchanged, so scenes are byte for byte the same.

use crate::rng::splitmix64;
use citrus_core::camera::Intrinsics;
use citrus_core::geometry::union_box;

/// Hash of (seed, x, y) to [0, 1).
pub(super) fn hash01(seed: u64, x: i64, y: i64) -> f32 {
    let h = splitmix64(
        seed ^ splitmix64(
            (x as u64).wrapping_mul(0x9E37_79B9) ^ (y as u64).wrapping_mul(0x85EB_CA6B) << 1,
        ),
    );
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [0, 1) with lattice spacing 1.
pub(super) fn value_noise(seed: u64, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (x0 as i64, y0 as i64);
    let a = hash01(seed, xi, yi);
    let b = hash01(seed, xi + 1, yi);
    let c = hash01(seed, xi, yi + 1);
    let d = hash01(seed, xi + 1, yi + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Two-octave fractal noise in [0, 1) at feature size `scale` pixels.
pub(super) fn fbm(seed: u64, x: f32, y: f32, scale: f32) -> f32 {
    let n1 = value_noise(seed, x / scale, y / scale);
    let n2 = value_noise(seed ^ 0xABCD, x * 2.0 / scale, y * 2.0 / scale);
    (n1 * 0.67 + n2 * 0.33).clamp(0.0, 0.9999)
}

/// HSV (h degrees, s and v in 0..1) to linear-ish RGB in 0..1.
pub(super) fn hsv(h: f64, s: f64, v: f64) -> [f32; 3] {
    let h6 = (h.rem_euclid(360.0)) / 60.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [(r + m) as f32, (g + m) as f32, (b + m) as f32]
}

/// Colour, depth and object id of every pixel; the z-buffer every surface goes through.
pub(super) struct Frame {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) rgb: Vec<[f32; 3]>,
    /// Depth along the optical axis, mm; `f32::INFINITY` where nothing is (sky).
    pub(super) z: Vec<f32>,
    /// Fruit index, or -1 for anything else.
    pub(super) id: Vec<i32>,
}

impl Frame {
    /// Writes a surface sample if it is nearer than what the pixel holds.
    #[inline]
    pub(super) fn put(&mut self, x: usize, y: usize, z: f32, c: [f32; 3], id: i32) {
        let i = y * self.w + x;
        if z < self.z[i] {
            self.z[i] = z;
            self.rgb[i] = c;
            self.id[i] = id;
        }
    }
}

/// A leaf: a pointed lens shape in a plane at depth `z` (mm) with a small depth slope,
/// given in pixels on screen.
pub(super) struct Leaf {
    pub(super) u: f32,
    pub(super) v: f32,
    pub(super) z: f32,
    pub(super) half_len: f32,
    pub(super) half_width: f32,
    pub(super) angle: f32,
    /// Depth change per pixel along the screen axes, mm.
    pub(super) slope: [f32; 2],
    pub(super) colour: [f32; 3],
    /// Brightness difference between the two halves (light from one side).
    pub(super) side_shade: f32,
}

pub(super) fn draw_leaf(f: &mut Frame, l: &Leaf) {
    let r = l.half_len.max(l.half_width).ceil() + 1.0;
    let (x0, x1) = (
        ((l.u - r).floor().max(0.0)) as usize,
        ((l.u + r).ceil().min(f.w as f32 - 1.0)).max(0.0) as usize,
    );
    let (y0, y1) = (
        ((l.v - r).floor().max(0.0)) as usize,
        ((l.v + r).ceil().min(f.h as f32 - 1.0)).max(0.0) as usize,
    );
    if l.u + r < 0.0 || l.v + r < 0.0 || l.u - r > f.w as f32 || l.v - r > f.h as f32 {
        return;
    }
    let (s, c) = l.angle.sin_cos();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (dx, dy) = (x as f32 + 0.5 - l.u, y as f32 + 0.5 - l.v);
            let a = (dx * c + dy * s) / l.half_len;
            let b = (-dx * s + dy * c) / l.half_width;
            if a.abs() >= 1.0 {
                continue;
            }
            let edge = 1.0 - a * a;
            if b.abs() >= edge {
                continue;
            }
            let across = b / edge; // -1..1 from one edge to the other
            let mut shade = 1.0 + l.side_shade * across.signum() * across.abs().sqrt() * 0.5;
            if across.abs() < 0.07 {
                shade *= 1.25; // midrib
            }
            shade *= 0.85 + 0.15 * edge; // darker towards the tips
            let col = [
                l.colour[0] * shade,
                l.colour[1] * shade,
                l.colour[2] * shade,
            ];
            f.put(x, y, l.z + l.slope[0] * dx + l.slope[1] * dy, col, -1);
        }
    }
}

/// A branch: a tapered capsule between two screen points with depths (mm), radius in px.
pub(super) struct Branch {
    pub(super) p: [f32; 2],
    pub(super) q: [f32; 2],
    pub(super) zp: f32,
    pub(super) zq: f32,
    pub(super) rp: f32,
    pub(super) rq: f32,
    pub(super) colour: [f32; 3],
}

pub(super) fn draw_branch(f: &mut Frame, b: &Branch) {
    let r = b.rp.max(b.rq) + 1.0;
    let x0 = (b.p[0].min(b.q[0]) - r).floor().max(0.0) as usize;
    let x1 = ((b.p[0].max(b.q[0]) + r).ceil().min(f.w as f32 - 1.0)).max(0.0) as usize;
    let y0 = (b.p[1].min(b.q[1]) - r).floor().max(0.0) as usize;
    let y1 = ((b.p[1].max(b.q[1]) + r).ceil().min(f.h as f32 - 1.0)).max(0.0) as usize;
    let d = [b.q[0] - b.p[0], b.q[1] - b.p[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-6);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let pt = [x as f32 + 0.5 - b.p[0], y as f32 + 0.5 - b.p[1]];
            let t = ((pt[0] * d[0] + pt[1] * d[1]) / len2).clamp(0.0, 1.0);
            let off = [pt[0] - t * d[0], pt[1] - t * d[1]];
            let dist = (off[0] * off[0] + off[1] * off[1]).sqrt();
            let rad = b.rp + (b.rq - b.rp) * t;
            if dist < rad {
                // Cylinder shading: lit across its width.
                let across = dist / rad;
                let shade = 1.0 - 0.5 * across * across;
                let c = [
                    b.colour[0] * shade,
                    b.colour[1] * shade,
                    b.colour[2] * shade,
                ];
                f.put(x, y, b.zp + (b.zq - b.zp) * t - rad * 0.5, c, -1);
            }
        }
    }
}

/// Shading of one scene: light direction (towards the light), intensity, ambient, tint.
pub(super) struct Light {
    pub(super) dir: [f64; 3],
    pub(super) intensity: f64,
    pub(super) ambient: f64,
    pub(super) tint: [f32; 3],
}

/// Colour of one fruit (hue, saturation, value) and its peel texture seed.
pub(super) struct FruitLook {
    pub(super) hue: f64,
    pub(super) sat: f64,
    pub(super) val: f64,
    pub(super) tex_seed: u64,
}

/// Draws a sphere; returns the number of pixels it covers unoccluded, counting the part
/// outside the image (so the image border counts as occlusion).
pub(super) fn draw_fruit(
    f: &mut Frame,
    k: &Intrinsics,
    center_mm: [f64; 3],
    radius_mm: f64,
    look: &FruitLook,
    light: &Light,
    id: i32,
) -> usize {
    let [cx, cy, cz] = center_mm;
    let r = radius_mm;
    if cz <= r + 1.0 {
        return 0;
    }
    // Screen bounds from the projected silhouette (conservative: radius grown by the depth).
    let c = k.project(center_mm).unwrap_or([0.0, 0.0]);
    let rad_px = k.fx.max(k.fy) * r / (cz * cz - r * r).max(1.0).sqrt() * 1.05 + 2.0;
    let (x0, x1) = (
        (c[0] - rad_px).floor() as i64,
        (c[0] + rad_px).ceil() as i64,
    );
    let (y0, y1) = (
        (c[1] - rad_px).floor() as i64,
        (c[1] + rad_px).ceil() as i64,
    );
    let cc = cx * cx + cy * cy + cz * cz - r * r;
    let half = {
        let l = light.dir;
        let hv = [l[0], l[1], l[2] - 1.0];
        let n = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2])
            .sqrt()
            .max(1e-9);
        [hv[0] / n, hv[1] / n, hv[2] / n]
    };
    let base = hsv(look.hue, look.sat, look.val);
    let mut total = 0;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dx = (x as f64 + 0.5 - k.cx) / k.fx;
            let dy = (y as f64 + 0.5 - k.cy) / k.fy;
            let a = dx * dx + dy * dy + 1.0;
            let b = dx * cx + dy * cy + cz;
            let disc = b * b - a * cc;
            if disc < 0.0 {
                continue;
            }
            total += 1;
            if x < 0 || y < 0 || x >= f.w as i64 || y >= f.h as i64 {
                continue;
            }
            let t = (b - disc.sqrt()) / a;
            let p = [t * dx, t * dy, t];
            let n = [(p[0] - cx) / r, (p[1] - cy) / r, (p[2] - cz) / r];
            let l = light.dir;
            let diffuse = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
            let spec = (n[0] * half[0] + n[1] * half[1] + n[2] * half[2])
                .max(0.0)
                .powi(24)
                * 0.25;
            // Peel: fine dimples (oil glands) as value noise over the surface.
            let tex = value_noise(
                look.tex_seed,
                (n[0] * 28.0 + n[2] * 11.0) as f32,
                (n[1] * 28.0 - n[2] * 7.0) as f32,
            );
            let shade = ((light.ambient + light.intensity * diffuse * 0.85)
                * (0.94 + 0.08 * tex as f64)) as f32;
            let s = (spec * light.intensity) as f32;
            let col = [
                (base[0] * shade + s) * light.tint[0],
                (base[1] * shade + s) * light.tint[1],
                (base[2] * shade + s * 0.9) * light.tint[2],
            ];
            f.put(x as usize, y as usize, t as f32, col, id);
        }
    }
    total
}

/// From an id buffer (`w` pixels a row, `-1` where no fruit is seen, else its index below `n`):
/// each fruit's visible pixel count and the box `[x1, y1, x2, y2]` around those pixels (left
/// at `[MAX, MAX, MIN, MIN]` for a fruit with none). The truth of both synthetic orchards.
pub(crate) fn visible_pixels(id: &[i32], w: usize, n: usize) -> (Vec<usize>, Vec<[f32; 4]>) {
    let mut vis = vec![0usize; n];
    let mut boxes = vec![[f32::MAX, f32::MAX, f32::MIN, f32::MIN]; n];
    for (k, &i) in id.iter().enumerate() {
        if i >= 0 {
            let (x, y) = ((k % w) as f32, (k / w) as f32);
            let i = i as usize;
            vis[i] += 1;
            boxes[i] = union_box(&boxes[i], &[x, y, x + 1.0, y + 1.0]);
        }
    }
    (vis, boxes)
}
