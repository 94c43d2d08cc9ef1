//! The canopy of one tree: a dark interior under a layered shell of leaf clusters (sprays of
//! pointed, glossy leaves on twigs), branches from the trunk and the trunk itself, all drawn
//! through the frame's z-buffer. Leaves are lit by the sun through the canopy's own foliage
//! ([`super::render::sunlit`]), so the sun side and the outer shell are bright and the inside
//! is dark.

use super::SceneV2Config;
use super::noise::{fbm, noise as value_noise};
use super::render::{Frame, linear_hsv, sunlit};
use super::scene::{Camera, Sun, Tree, add, count, dot, norm, range};
use crate::rng::rng_for;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random unit vector.
pub(super) fn unit(rng: &mut ChaCha8Rng) -> [f32; 3] {
    loop {
        let v = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        let n = dot(v, v);
        if n > 1e-4 && n <= 1.0 {
            return norm(v);
        }
    }
}

/// Envelope radius factor in direction `w`: lumps of the crown.
fn lump(t: &Tree, w: [f32; 3]) -> f32 {
    let n = value_noise(
        t.seed ^ 0x1u64,
        w[0] * 2.2 + w[2] * 1.3 + 8.0,
        w[1] * 2.2 - w[2] * 0.9 + 8.0,
    );
    1.0 + t.lumpiness * (n - 0.5) * 2.0
}

/// A point `depth` metres under the envelope in direction `w`.
pub(super) fn shell_point(t: &Tree, w: [f32; 3], depth: f32) -> [f32; 3] {
    let mean_r = (t.radii[0] + t.radii[1] + t.radii[2]) / 3.0;
    let s = (lump(t, w) - depth / mean_r).max(0.05);
    [
        t.center[0] + t.radii[0] * w[0] * s,
        t.center[1] + t.radii[1] * w[1] * s,
        t.center[2] + t.radii[2] * w[2] * s,
    ]
}

/// A direction from the tree centre whose surface faces the camera (or nearly).
pub(super) fn facing_dir(rng: &mut ChaCha8Rng, t: &Tree, cam: &Camera) -> [f32; 3] {
    let mut w = unit(rng);
    for _ in 0..8 {
        let s = shell_point(t, w, 0.0);
        let to_cam = norm([cam.pos[0] - s[0], cam.pos[1] - s[1], cam.pos[2] - s[2]]);
        if dot(to_cam, w) > -0.2 {
            break;
        }
        w = unit(rng);
    }
    w
}

/// Screen radius bound and centre of a tree, for culling; `None` when it is out of view.
pub(super) fn tree_on_screen(t: &Tree, cam: &Camera) -> Option<([f32; 2], f32, f32)> {
    let c = cam.to_cam(t.center);
    let r = t.radii[0].max(t.radii[1]).max(t.radii[2]) * 1.3;
    if c[2] + r < 0.1 {
        return None;
    }
    // Near trees (crossing the near plane) are always drawn.
    if c[2] - r < 0.3 {
        let uv = [cam.window[2] as f32 / 2.0, cam.window[3] as f32 / 2.0];
        return Some((uv, f32::MAX, c[2].max(0.3)));
    }
    let uv = cam.project_cam(c)?;
    let rpx = cam.f * r / (c[2] - r);
    cam.circle_in_window(uv, rpx).then_some((uv, rpx, c[2]))
}

/// A tapered capsule between two camera-frame points of radii `ra`, `rb` (metres).
pub(super) fn draw_capsule(
    fr: &mut Frame,
    cam: &Camera,
    a: [f32; 3],
    b: [f32; 3],
    ra: f32,
    rb: f32,
    colour: [f32; 3],
) {
    let (Some(p), Some(q)) = (cam.project_cam(a), cam.project_cam(b)) else {
        return;
    };
    let (rp, rq) = (cam.f * ra / a[2], cam.f * rb / b[2]);
    if rp.max(rq) < 0.35 {
        return;
    }
    let r = rp.max(rq) + 1.0;
    let (w, h) = (fr.w as f32, fr.h as f32);
    let x0 = (p[0].min(q[0]) - r).floor().max(0.0);
    let x1 = (p[0].max(q[0]) + r).ceil().min(w - 1.0);
    let y0 = (p[1].min(q[1]) - r).floor().max(0.0);
    let y1 = (p[1].max(q[1]) + r).ceil().min(h - 1.0);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let d = [q[0] - p[0], q[1] - p[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-6);
    for y in y0 as usize..=y1 as usize {
        for x in x0 as usize..=x1 as usize {
            let pt = [x as f32 + 0.5 - p[0], y as f32 + 0.5 - p[1]];
            let t = ((pt[0] * d[0] + pt[1] * d[1]) / len2).clamp(0.0, 1.0);
            let off = [pt[0] - t * d[0], pt[1] - t * d[1]];
            let dist2 = off[0] * off[0] + off[1] * off[1];
            let rad = rp + (rq - rp) * t;
            if dist2 < rad * rad {
                let across = off[0] * d[1] - off[1] * d[0];
                // Lit from one side of the cylinder, dark on the other.
                let s = (across / (rad * len2.sqrt())).clamp(-1.0, 1.0);
                let shade = 0.55 + 0.45 * s;
                let c = [colour[0] * shade, colour[1] * shade, colour[2] * shade];
                let z = a[2] + (b[2] - a[2]) * t - (ra + (rb - ra) * t) * 0.5;
                fr.put(x, y, z, c, -1);
            }
        }
    }
}

/// One leaf on screen: centre, half length and width (px), angle, depth (m), colour, gloss.
struct LeafPx {
    u: f32,
    v: f32,
    z: f32,
    half_len: f32,
    half_width: f32,
    angle: f32,
    colour: [f32; 3],
    /// Added white-green sheen of a waxy leaf in the sun (linear units), and where across
    /// the leaf it peaks (-1..1).
    gloss: f32,
    gloss_at: f32,
    side_shade: f32,
}

fn draw_leaf(fr: &mut Frame, l: &LeafPx) {
    let (s, c) = l.angle.sin_cos();
    // Extents of the rotated leaf's rectangle (its square bound is mostly empty).
    let rx = c.abs() * l.half_len + s.abs() * l.half_width + 1.0;
    let ry = s.abs() * l.half_len + c.abs() * l.half_width + 1.0;
    if l.u + rx < 0.0 || l.v + ry < 0.0 || l.u - rx > fr.w as f32 || l.v - ry > fr.h as f32 {
        return;
    }
    let x0 = (l.u - rx).max(0.0) as usize;
    let x1 = ((l.u + rx).min(fr.w as f32 - 1.0)).max(0.0) as usize;
    let y0 = (l.v - ry).max(0.0) as usize;
    let y1 = ((l.v + ry).min(fr.h as f32 - 1.0)).max(0.0) as usize;
    let (il, iw) = (1.0 / l.half_len, 1.0 / l.half_width);
    for y in y0..=y1 {
        let dy = y as f32 + 0.5 - l.v;
        for x in x0..=x1 {
            let dx = x as f32 + 0.5 - l.u;
            let a = (dx * c + dy * s) * il;
            if a.abs() >= 1.0 {
                continue;
            }
            // Lanceolate: widest a little towards the base (a = -1), pointed tip.
            let edge = (1.0 - a * a) * (1.0 - 0.3 * a);
            let b = (-dx * s + dy * c) * iw;
            if b.abs() >= edge {
                continue;
            }
            let i = y * fr.w + x;
            if l.z >= fr.z[i] {
                continue; // hidden: skip the shading
            }
            let across = b / edge;
            let mut shade = 1.0 + l.side_shade * across;
            if across.abs() < 0.06 && l.half_width > 3.0 {
                shade *= 1.18; // midrib
            }
            shade *= 0.8 + 0.2 * edge.min(1.0);
            // Sheen band across the leaf (a cheap bell instead of exp per pixel).
            let q = ((across - l.gloss_at) * 0.8).powi(2).min(1.0);
            let g = l.gloss * (1.0 - q) * (1.0 - q) * (1.0 - a * a);
            let col = [
                l.colour[0] * shade + g * 0.85,
                l.colour[1] * shade + g,
                l.colour[2] * shade + g * 0.8,
            ];
            fr.z[i] = l.z;
            fr.rgb[i] = col;
            fr.id[i] = -1;
        }
    }
}

/// Draws tree `t` (interior, trunk, branches, leaf clusters) into the frame.
pub(super) fn draw_tree(
    fr: &mut Frame,
    cam: &Camera,
    t: &Tree,
    tree_index: usize,
    sun: &Sun,
    cfg: &SceneV2Config,
    light_seed: u64,
) {
    let Some((_, _, zc)) = tree_on_screen(t, cam) else {
        return;
    };
    let mut rng = rng_for(t.seed, &[0xCA40]);
    let sun_c = cam.dir_to_cam(sun.dir);
    let base_hue = range(&mut rng, (72.0, 100.0));
    // Interior: the shrunk envelope, dark foliage seen through gaps in the shell.
    let inner = Tree {
        radii: [t.radii[0] * 0.8, t.radii[1] * 0.8, t.radii[2] * 0.8],
        ..*t
    };
    draw_interior(fr, cam, &inner, sun, base_hue);
    let bark_lit = draw_wood(fr, cam, t, sun, &mut rng);
    // Leaf clusters over the shell facing the camera.
    let leaf_len = range(&mut rng, (0.07, 0.11));
    let leaf_px = cam.f * leaf_len / zc.max(0.3);
    // Far trees: fewer, bigger leaves (the same cover at a fraction of the work).
    let lod = (4.0 / leaf_px).max(1.0);
    let n_leaves = leaf_count(t, cfg, leaf_len, lod, &mut rng);
    let crown = Crown {
        cam,
        t,
        sun,
        cfg,
        sun_c,
        view_up: cam.dir_to_cam([0.0, 1.0, 0.0]),
        light_seed: light_seed ^ tree_index as u64,
        base_hue,
        bark_lit,
        leaf_len,
        lod,
    };
    let mut drawn = 0;
    while drawn < n_leaves {
        // Each cluster draws from its own stream, so culling a cluster outside the window
        // leaves the others unchanged: a crop is exactly a window of its panorama.
        let cluster_seed: u64 = rng.random();
        drawn += crown.draw_cluster(fr, cluster_seed);
    }
}

/// Trunk and scaffold branches; returns the lit bark colour (twigs share it).
fn draw_wood(fr: &mut Frame, cam: &Camera, t: &Tree, sun: &Sun, rng: &mut ChaCha8Rng) -> [f32; 3] {
    let bark = linear_hsv(range(rng, (20.0, 35.0)), 0.3, range(rng, (0.25, 0.4)));
    let amb = sun.ambient + sun.intensity * 0.25;
    let bark_lit = [bark[0] * amb, bark[1] * amb, bark[2] * amb];
    let foot = [t.center[0], 0.0, t.center[2]];
    let crotch = [t.center[0], t.center[1] - t.radii[1] * 0.55, t.center[2]];
    draw_capsule(
        fr,
        cam,
        cam.to_cam(foot),
        cam.to_cam(crotch),
        t.trunk_r,
        t.trunk_r * 0.8,
        bark_lit,
    );
    for _ in 0..count(rng, (4, 8)) {
        let mut w = unit(rng);
        w[1] = w[1].abs() * 0.8 + 0.2;
        let end = shell_point(t, norm(w), t.radii[1] * 0.35);
        draw_capsule(
            fr,
            cam,
            cam.to_cam(crotch),
            cam.to_cam(end),
            t.trunk_r * 0.6,
            t.trunk_r * 0.15,
            bark_lit,
        );
    }
    bark_lit
}

/// How many leaves cover the crown's camera-facing half `layers` deep (drawn from `rng`),
/// leaves `leaf_len` long scaled by `lod`, at most the configured cap.
fn leaf_count(
    t: &Tree,
    cfg: &SceneV2Config,
    leaf_len: f32,
    lod: f32,
    rng: &mut ChaCha8Rng,
) -> usize {
    let [rx, ry, rz] = t.radii;
    let half_area = std::f32::consts::PI * (rx * ry + rx * rz + ry * rz) / 1.5;
    let leaf_area = 0.55 * leaf_len * leaf_len * 0.42 * lod * lod;
    let layers = range(rng, cfg.leaf_layers);
    (half_area * layers / leaf_area).min(cfg.max_leaves_per_tree as f32) as usize
}

/// What every leaf cluster of one tree shares.
struct Crown<'a> {
    cam: &'a Camera,
    t: &'a Tree,
    sun: &'a Sun,
    cfg: &'a SceneV2Config,
    /// The sun's direction, camera frame.
    sun_c: [f32; 3],
    /// World up, camera frame.
    view_up: [f32; 3],
    /// Seed of the tree's sunflecks.
    light_seed: u64,
    base_hue: f32,
    bark_lit: [f32; 3],
    /// Leaf length, metres, and the level-of-detail factor of far trees.
    leaf_len: f32,
    lod: f32,
}

/// One cluster's spray: where its leaves start and point, and its ambient occlusion.
struct Spray {
    /// Outward direction of the cluster from the tree centre.
    w: [f32; 3],
    base: [f32; 3],
    spray: [f32; 3],
    ao: f32,
}

impl Crown<'_> {
    /// Draws the cluster of `cluster_seed` (a twig and its leaves) unless it is culled;
    /// returns the leaves it counts for either way.
    fn draw_cluster(&self, fr: &mut Frame, cluster_seed: u64) -> usize {
        let (cam, t, cfg) = (self.cam, self.t, self.cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(cluster_seed);
        // A pale cluster colours its leaves from a stream of its own (none drawn when off).
        let mut pale = None;
        if cfg.pale_leaf_fraction > 0.0 {
            let mut p = rng_for(cluster_seed, &[0x9A1E]);
            if p.random::<f64>() < cfg.pale_leaf_fraction {
                pale = Some(p);
            }
        }
        let w = facing_dir(&mut rng, t, cam);
        let depth = cfg.shell_depth_m as f32 * rng.random::<f32>().powf(1.6);
        let base = shell_point(t, w, depth);
        let per = count(&mut rng, (4, 10));
        let base_c = cam.to_cam(base);
        if base_c[2] < 0.15 {
            return per;
        }
        let Some(bp) = cam.project_cam(base_c) else {
            return per;
        };
        // Leaves reach 1.7 leaf lengths from the base, and may be nearer than it.
        let span = self.leaf_len * self.lod * 1.7;
        let reach = cam.f * span / (base_c[2] - span).max(0.1) + 2.0;
        if !cam.circle_in_window(bp, reach) {
            return per;
        }
        // Twig from the cluster towards the tree centre.
        let inward = norm([
            t.center[0] - base[0],
            t.center[1] - base[1],
            t.center[2] - base[2],
        ]);
        let twig_end = add(base, inward, range(&mut rng, (0.06, 0.15)));
        if rng.random::<f32>() < 0.3 {
            let bark = self.bark_lit;
            draw_capsule(fr, cam, base_c, cam.to_cam(twig_end), 0.003, 0.005, bark);
        }
        let spray = Spray {
            w,
            base,
            ao: (-depth / 0.25).exp() * 0.7 + 0.3,
            spray: norm(add(w, unit(&mut rng), 0.7)),
        };
        for _ in 0..per {
            self.draw_spray_leaf(fr, &spray, &mut rng, pale.as_mut());
        }
        per
    }

    /// Places, shades and draws one leaf of a spray (unless it is behind the camera or
    /// too thin to see).
    fn draw_spray_leaf(
        &self,
        fr: &mut Frame,
        sp: &Spray,
        rng: &mut ChaCha8Rng,
        pale: Option<&mut ChaCha8Rng>,
    ) {
        let (cam, sun) = (self.cam, self.sun);
        let dir = norm(add(add(sp.spray, unit(rng), 0.8), [0.0, -1.0, 0.0], 0.25));
        let len = self.leaf_len * self.lod * range(rng, (0.75, 1.2));
        let centre = add(add(sp.base, dir, len * 0.6), unit(rng), len * 0.25);
        let tip = add(centre, dir, len * 0.5);
        let (cc, tc) = (cam.to_cam(centre), cam.to_cam(tip));
        if cc[2] < 0.12 || tc[2] < 0.12 {
            return;
        }
        let (Some(cp), Some(tp)) = (cam.project_cam(cc), cam.project_cam(tc)) else {
            return;
        };
        let full = cam.f * len * 0.5 / cc[2];
        let (ddx, ddy) = (tp[0] - cp[0], tp[1] - cp[1]);
        let half_len = (ddx * ddx + ddy * ddy).sqrt().max(full * 0.35);
        let half_width = full * range(rng, (0.3, 0.45)) * range(rng, (0.5, 1.0));
        if half_width < 0.4 {
            return;
        }
        // Leaf normal: mostly outward and up, each leaf its own tilt.
        let n = norm(add(add(sp.w, [0.0, 1.0, 0.0], 0.6), unit(rng), 0.9));
        let nc = cam.dir_to_cam(n);
        let lit = sunlit(self.t, centre, sun, self.light_seed);
        let nl = dot(nc, self.sun_c);
        // Backlit leaves glow through (translucent, yellower).
        let (direct, glow) = if nl >= 0.0 {
            (nl, 0.0)
        } else {
            (0.0, -nl * 0.35)
        };
        let underside = rng.random::<f32>() < 0.22;
        let alb = self.leaf_albedo(rng, pale, underside);
        let up = (dot(nc, self.view_up) * 0.5 + 0.5).clamp(0.0, 1.0);
        let amb = sun.ambient * sp.ao * (0.6 + 0.4 * up);
        let e = sun.intensity * lit;
        let colour = [
            alb[0] * (amb + e * (direct + glow * 0.8) * sun.tint[0]),
            alb[1] * (amb + e * (direct + glow) * sun.tint[1]),
            alb[2] * (amb + e * (direct + glow * 0.5) * sun.tint[2]),
        ];
        // Waxy sheen: Blinn-Phong on the leaf normal, towards the camera.
        let view = norm([-cc[0], -cc[1], -cc[2]]);
        let h = norm(add(self.sun_c, view, 1.0));
        let spec = dot(nc, h).max(0.0).powi(12);
        let gloss = if underside {
            0.0
        } else {
            e * spec * range(rng, (0.1, 0.45))
        };
        draw_leaf(
            fr,
            &LeafPx {
                u: cp[0],
                v: cp[1],
                z: cc[2],
                half_len,
                half_width,
                angle: ddy.atan2(ddx),
                colour,
                gloss,
                gloss_at: range(rng, (-0.5, 0.5)),
                side_shade: range(rng, (-0.3, 0.3)),
            },
        );
    }

    /// A leaf's linear albedo: an underside, a leaf of the tree's hue, or (drawn after the
    /// plain colour, from the cluster's `pale` stream) a pale one.
    fn leaf_albedo(
        &self,
        rng: &mut ChaCha8Rng,
        pale: Option<&mut ChaCha8Rng>,
        underside: bool,
    ) -> [f32; 3] {
        let (hue, sat, val) = if underside {
            (
                range(rng, (62.0, 82.0)),
                range(rng, (0.4, 0.6)),
                range(rng, (0.5, 0.68)),
            )
        } else {
            (
                self.base_hue + range(rng, (-10.0, 10.0)),
                range(rng, (0.45, 0.75)),
                range(rng, (0.34, 0.54)),
            )
        };
        // Drawn after the plain colour, so the cluster's own stream (and all it places) is
        // the same with pale leaves on.
        let (hue, sat, val) = match pale {
            Some(p) if !underside => (
                range(p, (50.0, 72.0)),
                range(p, (0.45, 0.8)),
                range(p, (0.55, 0.8)),
            ),
            _ => (hue, sat, val),
        };
        linear_hsv(hue, sat, val)
    }
}

/// The interior of the crown: ray-traced shrunk envelope, dark foliage with faint lit flecks.
fn draw_interior(fr: &mut Frame, cam: &Camera, t: &Tree, sun: &Sun, hue: f32) {
    let c = cam.to_cam(t.center);
    let r = t.radii[0].max(t.radii[1]).max(t.radii[2]);
    let (x0, x1, y0, y1) = if c[2] - r < 0.3 {
        (0, fr.w - 1, 0, fr.h - 1)
    } else {
        let Some(uv) = cam.project_cam(c) else {
            return;
        };
        let rpx = cam.f * r / (c[2] - r) + 2.0;
        let x0 = (uv[0] - rpx).floor().max(0.0) as usize;
        let y0 = (uv[1] - rpx).floor().max(0.0) as usize;
        let x1 = ((uv[0] + rpx).ceil() as isize).min(fr.w as isize - 1);
        let y1 = ((uv[1] + rpx).ceil() as isize).min(fr.h as isize - 1);
        if x1 < x0 as isize || y1 < y0 as isize {
            return;
        }
        (x0, x1 as usize, y0, y1 as usize)
    };
    let dark = linear_hsv(hue, 0.7, 0.3);
    let amb = sun.ambient * 0.4 + sun.intensity * 0.05;
    let o = [
        (cam.pos[0] - t.center[0]) / t.radii[0],
        (cam.pos[1] - t.center[1]) / t.radii[1],
        (cam.pos[2] - t.center[2]) / t.radii[2],
    ];
    let cc = dot(o, o) - 1.0;
    let scale = cam.f * 0.05 / c[2].max(0.5);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let q = [d[0] / t.radii[0], d[1] / t.radii[1], d[2] / t.radii[2]];
            let a = dot(q, q);
            let b = dot(o, q);
            let disc = b * b - a * cc;
            if disc <= 0.0 {
                continue;
            }
            let s = disc.sqrt();
            let mut tt = (-b - s) / a;
            if tt < 0.05 {
                tt = (-b + s) / a;
                if tt < 0.05 {
                    continue;
                }
            }
            if tt >= fr.z[y * fr.w + x] {
                continue;
            }
            // Sensor coordinates: the same texture in a crop as in its panorama.
            let (sx, sy) = (
                (x as u32 + cam.window[0]) as f32,
                (y as u32 + cam.window[1]) as f32,
            );
            let n = fbm(t.seed ^ 0x1D, sx, sy, scale);
            let k = amb * (0.3 + 1.0 * n * n);
            fr.put(x, y, tt, [dark[0] * k, dark[1] * k, dark[2] * k], -1);
        }
    }
}
