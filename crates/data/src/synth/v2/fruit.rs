//! Citrus fruit of the v2 orchard: placed in the outer shell of each crown (more in the
//! lower half, some in clusters), oblate spheroids from green to deep orange with per-fruit
//! and across-the-peel colour variation, oil-gland texture, sun shading through the canopy,
//! a specular highlight, and the calyx on top.

use super::SceneV2Config;
use super::canopy::{facing_dir, shell_point, unit};
use super::noise::noise as value_noise;
use super::render::{Frame, linear_hsv, sunlit};
use super::scene::{Camera, Sun, Tree, add, count, dot, norm, range};
use crate::rng::rng_for;
use citrus_core::geometry::union_box;
use rand::Rng;

/// A fruit placed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct FruitPlaced {
    /// Index of its tree.
    pub(super) tree: usize,
    /// Centre, world metres.
    pub(super) center: [f32; 3],
    /// Equatorial radius, metres.
    pub(super) radius: f32,
    /// Polar over equatorial radius (oblate: under 1).
    pub(super) aspect: f32,
    /// 0 green .. 1 deep orange.
    pub(super) ripeness: f32,
    /// sRGB-space hue (degrees), saturation and value of its peel.
    pub(super) hsv: [f32; 3],
    /// Specular strength and exponent.
    pub(super) gloss: [f32; 2],
    /// Seed of its peel texture.
    pub(super) tex_seed: u64,
    /// Lying on the ground (a windfall): drawn, never labelled.
    pub(super) on_ground: bool,
}

/// Places tree `t`'s fruit (those on the side facing the camera) after `out`'s.
pub(super) fn place_fruit(
    out: &mut Vec<FruitPlaced>,
    t: &Tree,
    tree: usize,
    cam: &Camera,
    cfg: &SceneV2Config,
) {
    let mut rng = rng_for(t.seed, &[0xF0]);
    let n = count(&mut rng, cfg.fruit_per_tree);
    let green_tree = rng.random::<f64>() < cfg.green_tree_probability;
    let ripe_mean = if green_tree {
        range(&mut rng, (0.1, 0.55))
    } else {
        range(&mut rng, (0.8, 1.0))
    };
    let d_mean = range(&mut rng, cfg.fruit_diameter_mm) / 1000.0;
    let first = out.len();
    for _ in 0..n {
        for _try in 0..6 {
            let r = d_mean / 2.0 * range(&mut rng, (0.88, 1.12));
            let center = if out.len() > first && rng.random::<f32>() < 0.3 {
                // Clustered: beside one already on this tree.
                let o = out[rng.random_range(first..out.len())];
                add(o.center, unit(&mut rng), o.radius + r + 0.004)
            } else {
                let mut w = facing_dir(&mut rng, t, cam);
                // Fruit hang more in the lower half of the crown.
                if w[1] > 0.2 && rng.random::<f32>() < 0.45 {
                    w[1] = -w[1];
                }
                // Most fruit sit in the outer leaves, a few deeper in the shell.
                let depth = cfg.shell_depth_m as f32 * 0.5 * rng.random::<f32>().powf(1.8);
                shell_point(t, norm(w), depth - r * 0.6)
            };
            let clash = out[first..].iter().any(|o| {
                let d = [
                    o.center[0] - center[0],
                    o.center[1] - center[1],
                    o.center[2] - center[2],
                ];
                dot(d, d).sqrt() < o.radius + r + 0.002
            });
            if clash || center[1] < r {
                continue;
            }
            let ripeness = (ripe_mean + range(&mut rng, (-0.18, 0.18))).clamp(0.0, 1.0);
            let hue = 70.0 - 50.0 * ripeness + range(&mut rng, (-3.0, 3.0));
            let sat = range(&mut rng, (0.7, 0.92));
            let val = range(&mut rng, (0.85, 1.0)) * (0.85 + 0.15 * ripeness);
            out.push(FruitPlaced {
                tree,
                center,
                radius: r,
                aspect: range(&mut rng, (0.86, 1.0)),
                ripeness,
                hsv: [hue, sat, val],
                gloss: [range(&mut rng, (0.08, 0.35)), range(&mut rng, (8.0, 30.0))],
                tex_seed: rng.random(),
                on_ground: false,
            });
            break;
        }
    }
}

/// Places the windfalls under and around tree `t` after `out`'s: ripe to overripe fruit on
/// the ground, which the people who box orchard photos leave out (only fruit on the tree
/// are picked), so a detector must learn to pass them by. Drawn from a stream of their own:
/// the tree's hanging fruit are the same with or without them.
pub(super) fn place_fallen(out: &mut Vec<FruitPlaced>, t: &Tree, tree: usize, cfg: &SceneV2Config) {
    if cfg.fallen_fruit.1 == 0 {
        return;
    }
    let mut rng = rng_for(t.seed, &[0xF2]);
    let n = count(&mut rng, cfg.fallen_fruit);
    let d_mean = range(&mut rng, cfg.fruit_diameter_mm) / 1000.0;
    for _ in 0..n {
        let r = d_mean / 2.0 * range(&mut rng, (0.85, 1.12));
        let aspect = range(&mut rng, (0.82, 1.0));
        // Most fall under the crown's skirt, some roll further out.
        let a = range(&mut rng, (0.0, std::f64::consts::TAU));
        let s = 1.5 * rng.random::<f32>().sqrt();
        let center = [
            t.center[0] + t.radii[0] * s * a.cos(),
            r * aspect,
            t.center[2] + t.radii[2] * s * a.sin(),
        ];
        let ripeness = range(&mut rng, (0.6, 1.0));
        // Bruised and drying on the soil: browner, duller, less glossy than on the tree.
        let hue = 70.0 - 50.0 * ripeness - range(&mut rng, (0.0, 8.0));
        let sat = range(&mut rng, (0.5, 0.9));
        let val = range(&mut rng, (0.45, 0.95));
        out.push(FruitPlaced {
            tree,
            center,
            radius: r,
            aspect,
            ripeness,
            hsv: [hue, sat, val],
            gloss: [range(&mut rng, (0.02, 0.15)), range(&mut rng, (5.0, 20.0))],
            tex_seed: rng.random(),
            on_ground: true,
        });
    }
}

/// What a fruit would cover unoccluded.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Footprint {
    /// Pixels on the whole sensor.
    pub(super) total: usize,
    /// Those of them inside the window.
    pub(super) inside: usize,
    /// Box of the inside ones `[x1, y1, x2, y2]` (pixel edges), `None` if none.
    pub(super) bbox: Option<[f32; 4]>,
}

/// Draws a fruit with id `id`; returns what it covers unoccluded.
pub(super) fn draw_fruit(
    fr: &mut Frame,
    cam: &Camera,
    p: &FruitPlaced,
    t: &Tree,
    sun: &Sun,
    light_seed: u64,
    id: i32,
) -> Footprint {
    let c = cam.to_cam(p.center);
    if c[2] < p.radius + 0.05 {
        return Footprint::default();
    }
    let Some(uv) = cam.project_cam(c) else {
        return Footprint::default();
    };
    let rp = cam.f * p.radius / (c[2] * c[2] - p.radius * p.radius).sqrt();
    // The polar axis (world up) on screen; seen from above the fruit looks round.
    let up = cam.dir_to_cam([0.0, 1.0, 0.0]);
    let s = (up[0] * up[0] + up[1] * up[1]).sqrt().max(1e-6);
    let b_dir = [up[0] / s, up[1] / s];
    let a_dir = [-b_dir[1], b_dir[0]];
    let rb = rp * (p.aspect * p.aspect * s * s + up[2] * up[2]).sqrt();
    let ra = rp;
    let r_box = ra.max(rb) + 1.0;
    let (x0, x1) = (
        (uv[0] - r_box).floor() as i64,
        (uv[0] + r_box).ceil() as i64,
    );
    let (y0, y1) = (
        (uv[1] - r_box).floor() as i64,
        (uv[1] + r_box).ceil() as i64,
    );
    // Wholly outside the window: not in this image's truth, nothing to count.
    if x1 < 0 || y1 < 0 || x0 >= fr.w as i64 || y0 >= fr.h as i64 {
        return Footprint::default();
    }
    let sun_c = cam.dir_to_cam(sun.dir);
    let half = norm([sun_c[0], sun_c[1], sun_c[2] - 1.0]);
    let [hue, sat, val] = p.hsv;
    // Colour break: half-ripe fruit are patchy between green and orange.
    let patch = 18.0 * (1.0 - (2.0 * p.ripeness - 1.0).abs());
    let alb_lo = linear_hsv(hue - patch, sat, val);
    let alb_hi = linear_hsv(hue + patch, sat, val * 0.95);
    let calyx = linear_hsv(60.0, 0.6, 0.25);
    let ao = (-t.depth_inside(p.center) / 0.3).exp() * 0.7 + 0.3;
    let (ia, ib) = (1.0 / ra, 1.0 / rb);
    let (mut total, mut inside) = (0usize, 0usize);
    let mut bbox = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dx = x as f32 + 0.5 - uv[0];
            let dy = y as f32 + 0.5 - uv[1];
            let pa = (dx * a_dir[0] + dy * a_dir[1]) * ia;
            let pb = (dx * b_dir[0] + dy * b_dir[1]) * ib;
            let rr = pa * pa + pb * pb;
            if rr >= 1.0 {
                continue;
            }
            total += 1;
            if x < 0 || y < 0 || x >= fr.w as i64 || y >= fr.h as i64 {
                continue;
            }
            inside += 1;
            let (xf, yf) = (x as f32, y as f32);
            bbox = union_box(&bbox, &[xf, yf, xf + 1.0, yf + 1.0]);
            let nz = -(1.0 - rr).sqrt();
            // Normal in the camera frame: across, along the projected axis, towards us.
            let n = [
                pa * a_dir[0] + pb * b_dir[0],
                pa * a_dir[1] + pb * b_dir[1],
                nz,
            ];
            let z = c[2] + p.radius * nz;
            let nw = cam.dir_to_world(n);
            let surf = add(p.center, nw, p.radius);
            let lit = sunlit(t, surf, sun, light_seed ^ p.tree as u64);
            let diffuse = dot(n, sun_c).max(0.0);
            let spec = dot(n, half).max(0.0).powf(p.gloss[1]) * p.gloss[0];
            let tex = value_noise(p.tex_seed, pa * 22.0 + 40.0, pb * 22.0 + 40.0);
            let blotch = value_noise(p.tex_seed ^ 5, pa * 2.5 + 9.0, pb * 2.5 + 9.0);
            let alb = if dot(n, up) > 0.985 {
                calyx
            } else {
                let k = blotch;
                [
                    alb_lo[0] + (alb_hi[0] - alb_lo[0]) * k,
                    alb_lo[1] + (alb_hi[1] - alb_lo[1]) * k,
                    alb_lo[2] + (alb_hi[2] - alb_lo[2]) * k,
                ]
            };
            let sky = 0.55 + 0.45 * (dot(n, up) * 0.5 + 0.5);
            let amb = sun.ambient * ao * sky;
            let e = sun.intensity * lit;
            let peel = 0.92 + 0.12 * tex;
            let hi = e * spec;
            let col = [
                alb[0] * (amb + e * diffuse * sun.tint[0]) * peel + hi,
                alb[1] * (amb + e * diffuse * sun.tint[1]) * peel + hi * 0.95,
                alb[2] * (amb + e * diffuse * sun.tint[2]) * peel + hi * 0.85,
            ];
            fr.put(x as usize, y as usize, z, col, id);
        }
    }
    Footprint {
        total,
        inside,
        bbox: (inside > 0).then_some(bbox),
    }
}
