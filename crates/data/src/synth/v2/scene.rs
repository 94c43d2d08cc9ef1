//! Scene layout of the v2 orchard: the camera (pose, focal length, the sensor window being
//! rendered), the sun, and rows of trees with ellipsoidal canopy envelopes, seen from the
//! ground at 1-5 m from a row or from a drone above the rows.
//!
//! World frame: X along the rows, Y up (ground at Y = 0), Z across the rows, metres. The
//! camera frame is [`crate::camera`]'s: x right, y down, z forward.

use super::SceneV2Config;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// 3-vector helpers (f32, no dependency).
pub(super) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn norm(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt().max(1e-12);
    [a[0] / n, a[1] / n, a[2] / n]
}

pub(super) fn add(a: [f32; 3], b: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s]
}

/// Uniform draw in `r` (or `r.0` when the range is empty).
pub(super) fn range(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f32 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1) as f32
    } else {
        r.0 as f32
    }
}

/// Uniform count in `r` inclusive.
pub(super) fn count(rng: &mut ChaCha8Rng, r: (usize, usize)) -> usize {
    if r.1 > r.0 {
        rng.random_range(r.0..=r.1)
    } else {
        r.0
    }
}

/// A pinhole camera with a pose, and the window of its sensor that is rendered (the whole
/// sensor for a panorama, a 640x640 part of it for a crop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length, pixels (square pixels).
    pub f: f32,
    /// Principal point of the whole sensor, pixels.
    pub cx: f32,
    /// Principal point of the whole sensor, pixels.
    pub cy: f32,
    /// Whole sensor size, pixels.
    pub sensor: [u32; 2],
    /// Rendered window: left, top, width, height (pixels of the sensor).
    pub window: [u32; 4],
    /// Position in the world, metres.
    pub pos: [f32; 3],
    right: [f32; 3],
    up: [f32; 3],
    fwd: [f32; 3],
}

impl Camera {
    /// A camera at `pos` turned by `yaw` about the vertical (0 looks along +Z) and pitched
    /// down by `pitch` (radians), `f` pixels of focal length on a `sensor` sized chip.
    pub fn new(pos: [f32; 3], yaw: f32, pitch: f32, f: f32, sensor: [u32; 2]) -> Self {
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        Self {
            f,
            cx: sensor[0] as f32 / 2.0,
            cy: sensor[1] as f32 / 2.0,
            sensor,
            window: [0, 0, sensor[0], sensor[1]],
            pos,
            right: [cy, 0.0, -sy],
            up: [sy * sp, cp, cy * sp],
            fwd: [sy * cp, -sp, cy * cp],
        }
    }

    /// The same camera rendering only `window` (left, top, width, height) of its sensor.
    pub fn with_window(mut self, window: [u32; 4]) -> Self {
        self.window = window;
        self
    }

    /// A world direction in the camera frame.
    pub fn dir_to_cam(&self, d: [f32; 3]) -> [f32; 3] {
        [dot(d, self.right), -dot(d, self.up), dot(d, self.fwd)]
    }

    /// A camera-frame direction in the world.
    pub fn dir_to_world(&self, c: [f32; 3]) -> [f32; 3] {
        let (r, u, f) = (self.right, self.up, self.fwd);
        [
            r[0] * c[0] - u[0] * c[1] + f[0] * c[2],
            r[1] * c[0] - u[1] * c[1] + f[1] * c[2],
            r[2] * c[0] - u[2] * c[1] + f[2] * c[2],
        ]
    }

    /// A world point in the camera frame (metres).
    pub fn to_cam(&self, p: [f32; 3]) -> [f32; 3] {
        self.dir_to_cam([p[0] - self.pos[0], p[1] - self.pos[1], p[2] - self.pos[2]])
    }

    /// A camera-frame point to window pixel coordinates; `None` behind the near plane.
    pub fn project_cam(&self, c: [f32; 3]) -> Option<[f32; 2]> {
        if c[2] < 0.05 {
            return None;
        }
        Some([
            self.f * c[0] / c[2] + self.cx - self.window[0] as f32,
            self.f * c[1] / c[2] + self.cy - self.window[1] as f32,
        ])
    }

    /// World direction of the ray through window pixel centre (x, y); its forward component
    /// is 1, so the ray parameter at a hit is the camera-frame depth.
    pub fn ray(&self, x: f32, y: f32) -> [f32; 3] {
        let a = (x + self.window[0] as f32 - self.cx) / self.f;
        let b = (y + self.window[1] as f32 - self.cy) / self.f;
        [
            self.right[0] * a - self.up[0] * b + self.fwd[0],
            self.right[1] * a - self.up[1] * b + self.fwd[1],
            self.right[2] * a - self.up[2] * b + self.fwd[2],
        ]
    }

    /// Window size in pixels.
    pub fn size(&self) -> (usize, usize) {
        (self.window[2] as usize, self.window[3] as usize)
    }

    /// True when a screen circle (window pixels) touches the window.
    pub fn circle_in_window(&self, c: [f32; 2], r: f32) -> bool {
        c[0] + r >= 0.0
            && c[1] + r >= 0.0
            && c[0] - r <= self.window[2] as f32
            && c[1] - r <= self.window[3] as f32
    }
}

/// One tree: trunk and an ellipsoidal canopy envelope with a lumpy surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tree {
    /// Canopy centre, world metres.
    pub center: [f32; 3],
    /// Canopy semi-axes (X, Y, Z), metres.
    pub radii: [f32; 3],
    /// Trunk radius, metres.
    pub trunk_r: f32,
    /// Seed of its leaves, branches and fruit.
    pub seed: u64,
    /// Relative depth of the surface lumps (0 = a smooth ellipsoid).
    pub lumpiness: f32,
}

impl Tree {
    /// Length of the sun ray from `p` inside (or through) the canopy envelope, metres.
    pub fn chord(&self, p: [f32; 3], sun: [f32; 3]) -> f32 {
        let q = [
            (p[0] - self.center[0]) / self.radii[0],
            (p[1] - self.center[1]) / self.radii[1],
            (p[2] - self.center[2]) / self.radii[2],
        ];
        let d = [
            sun[0] / self.radii[0],
            sun[1] / self.radii[1],
            sun[2] / self.radii[2],
        ];
        let a = dot(d, d);
        let b = 2.0 * dot(q, d);
        let c = dot(q, q) - 1.0;
        let disc = b * b - 4.0 * a * c;
        if disc <= 0.0 {
            return 0.0;
        }
        let s = disc.sqrt();
        let (t1, t2) = ((-b - s) / (2.0 * a), (-b + s) / (2.0 * a));
        (t2 - t1.max(0.0)).max(0.0)
    }

    /// Depth of `p` under the envelope surface along the outward direction (0 at or outside
    /// the surface), metres, approximated on the unit-sphere scale.
    pub fn depth_inside(&self, p: [f32; 3]) -> f32 {
        let q = [
            (p[0] - self.center[0]) / self.radii[0],
            (p[1] - self.center[1]) / self.radii[1],
            (p[2] - self.center[2]) / self.radii[2],
        ];
        let r = dot(q, q).sqrt();
        let mean_r = (self.radii[0] + self.radii[1] + self.radii[2]) / 3.0;
        ((1.0 - r) * mean_r).max(0.0)
    }
}

/// Where the scene is seen from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewKind {
    /// Standing in front of a row.
    Ground,
    /// Standing in the alley, looking along the row.
    Alley,
    /// From a drone above the rows.
    Drone,
}

/// Light of one scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sun {
    /// World direction towards the sun (unit).
    pub dir: [f32; 3],
    /// Direct light, linear units (1 = nominal clear-sky sun).
    pub intensity: f32,
    /// Sky (ambient) light, linear units.
    pub ambient: f32,
    /// Canopy extinction, per metre of foliage the sun ray crosses.
    pub extinction: f32,
    /// Colour of the direct light (linear RGB gains).
    pub tint: [f32; 3],
    /// True for an overcast sky (soft light, grey clouds).
    pub overcast: bool,
}

/// A whole scene: camera, sun and trees.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The camera, rendering its whole sensor.
    pub camera: Camera,
    /// How it is seen.
    pub view: ViewKind,
    /// The light.
    pub sun: Sun,
    /// Every tree (most may be out of view).
    pub trees: Vec<Tree>,
    /// Seed of the sky, ground and camera effects.
    pub seed: u64,
}

/// Draws a layout for a `sensor` sized camera.
pub fn layout(cfg: &SceneV2Config, sensor: [u32; 2], rng: &mut ChaCha8Rng) -> Layout {
    let fov = range(rng, cfg.fov_deg).to_radians();
    // The field of view is of the 4:3 frame; a wider panorama keeps the focal length.
    let f = sensor[1] as f32 * 4.0 / 3.0 / 2.0 / (fov / 2.0).tan();
    let u: f64 = rng.random();
    let view = if u < cfg.drone_probability {
        ViewKind::Drone
    } else if u < cfg.drone_probability + cfg.alley_probability {
        ViewKind::Alley
    } else {
        ViewKind::Ground
    };
    let rx = range(rng, (1.1, 1.9));
    let ry = range(rng, (1.1, 1.8));
    let rz = range(rng, (0.9, 1.5));
    // Citrus rows are nearly hedges: crowns touch or overlap.
    let spacing = 2.0 * rx * range(rng, (0.6, 0.95));
    let row_gap = 2.0 * rz + range(rng, (2.5, 4.5));
    // Skirts hang low: little trunk shows.
    let trunk_h = range(rng, (0.05, 0.45));
    // Close views are the common case (a person photographing a tree).
    let u = rng.random::<f32>();
    let dist = cfg.distance_m.0 as f32 + (cfg.distance_m.1 - cfg.distance_m.0) as f32 * u * u;
    let (pos, yaw, pitch, rows): ([f32; 3], f32, f32, Vec<f32>) = match view {
        ViewKind::Ground => {
            let h = range(rng, (1.1, 1.8));
            let yaw = range(rng, (-0.45, 0.45));
            let pitch = range(rng, (-0.25, 0.3));
            // The first row's canopy front is `dist` ahead of the camera.
            let z0 = dist / yaw.cos().max(0.5) + rz;
            let n = count(rng, (1, 2));
            (
                [0.0, h, 0.0],
                yaw,
                pitch,
                (0..n).map(|i| z0 + i as f32 * row_gap).collect(),
            )
        }
        ViewKind::Alley => {
            let h = range(rng, (1.1, 1.8));
            // Rows on both sides of the camera, which looks along them.
            let yaw = std::f32::consts::FRAC_PI_2 - range(rng, (0.25, 0.7));
            let pitch = range(rng, (-0.15, 0.2));
            let z0 = (dist + rz).min(row_gap - rz - 0.3).max(rz + 0.5);
            let rows = vec![z0, z0 - row_gap, z0 + row_gap];
            ([0.0, h, 0.0], yaw, pitch, rows)
        }
        ViewKind::Drone => {
            let h = 2.0 * ry + trunk_h + range(rng, (1.0, 5.0));
            let yaw = range(rng, (-0.6, 0.6));
            let pitch = range(rng, (0.5, 1.1));
            let first = dist * 0.5 + rz;
            let rows = (0..5).map(|i| first + i as f32 * row_gap).collect();
            ([0.0, h, 0.0], yaw, pitch, rows)
        }
    };
    let camera = Camera::new(pos, yaw, pitch, f, sensor);
    let mut trees = Vec::new();
    for z in rows {
        let phase = range(rng, (0.0, 1.0)) * spacing;
        let mut x = -40.0 + phase;
        while x < 40.0 {
            let k = |rng: &mut ChaCha8Rng| range(rng, (0.85, 1.15));
            let r = [rx * k(rng), ry * k(rng), rz * k(rng)];
            let jitter = range(rng, (-0.15, 0.15)) * spacing;
            trees.push(Tree {
                center: [x + jitter, trunk_h + r[1], z + range(rng, (-0.2, 0.2))],
                radii: r,
                trunk_r: range(rng, (0.05, 0.11)),
                seed: rng.random(),
                lumpiness: range(rng, (0.05, 0.22)),
            });
            x += spacing * range(rng, (0.9, 1.1));
        }
    }
    let overcast = rng.random::<f64>() < cfg.overcast_probability;
    let elev = range(rng, cfg.sun_elevation_deg).to_radians();
    let az = range(rng, (0.0, std::f64::consts::TAU));
    let warm = range(rng, (-0.08, 0.1));
    // Backlit views: the sun low ahead, at the top of the frame or just above it. From a
    // copy of the stream set to another stream, so layouts without them are v2's own.
    let mut b = rng.clone();
    b.set_stream(0xB1);
    let (elev, az) = if cfg.backlight_probability > 0.0
        && view != ViewKind::Drone
        && !overcast
        && b.random::<f64>() < cfg.backlight_probability
    {
        let half_h = (sensor[0] as f32 / 2.0 / f).atan();
        let half_v = (sensor[1] as f32 / 2.0 / f).atan();
        let az = yaw + range(&mut b, (-1.0, 1.0)) * (half_h + 0.25);
        let elev = (-pitch + half_v * range(&mut b, (0.2, 1.6))).max(0.14);
        (elev, az)
    } else {
        (elev, az)
    };
    let sun = Sun {
        dir: [elev.cos() * az.sin(), elev.sin(), elev.cos() * az.cos()],
        intensity: if overcast {
            range(rng, (0.15, 0.35))
        } else {
            range(rng, (1.0, 1.5))
        },
        ambient: if overcast {
            range(rng, (0.45, 0.7))
        } else {
            range(rng, (0.1, 0.22))
        },
        extinction: range(rng, (3.0, 7.0)),
        tint: [1.0 + warm, 1.0, 1.0 - warm],
        overcast,
    };
    Layout {
        camera,
        view,
        sun,
        trees,
        seed: rng.random(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_projects_its_rays_back_to_their_pixels() {
        let cam = Camera::new([0.3, 1.5, -0.2], 0.4, 0.3, 800.0, [640, 480])
            .with_window([100, 50, 200, 200]);
        for (x, y) in [(0.5, 0.5), (120.0, 33.0), (199.5, 180.0)] {
            let d = cam.ray(x, y);
            let p = add(cam.pos, d, 3.0);
            let c = cam.to_cam(p);
            assert!((c[2] - 3.0).abs() < 1e-4, "{c:?}");
            let uv = cam.project_cam(c).unwrap();
            assert!(
                (uv[0] - x).abs() < 1e-3 && (uv[1] - y).abs() < 1e-3,
                "{uv:?}"
            );
        }
        // World up is image up.
        let c = cam.dir_to_cam([0.0, 1.0, 0.0]);
        assert!(c[1] < 0.0);
    }

    #[test]
    fn chord_through_a_sphere() {
        let t = Tree {
            center: [0.0, 2.0, 0.0],
            radii: [1.0, 1.0, 1.0],
            trunk_r: 0.1,
            seed: 0,
            lumpiness: 0.0,
        };
        // From the centre straight up: one radius; from below through it: the diameter.
        assert!((t.chord([0.0, 2.0, 0.0], [0.0, 1.0, 0.0]) - 1.0).abs() < 1e-5);
        assert!((t.chord([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]) - 2.0).abs() < 1e-5);
        assert_eq!(t.chord([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), 0.0);
        assert!((t.depth_inside([0.0, 2.5, 0.0]) - 0.5).abs() < 1e-5);
    }
}
