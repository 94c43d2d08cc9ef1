//! Background of the v2 orchard: sky with a horizon-to-zenith gradient and clouds (or an
//! overcast grey), a hazy distant tree line on the horizon, and the ground (soil with grass
//! patches) lit by the sun and shaded by the crowns' cast shadows.

use super::noise::{fbm, noise as value_noise};
use super::render::{Frame, gap, linear_hsv};
use super::scene::{Layout, Sun, dot, norm};
use crate::rng::rng_for;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Depth given to the distant tree line, metres.
const FAR_TREES_M: f32 = 80.0;

/// Fills every pixel of the frame with sky or ground.
pub(super) fn draw_background(fr: &mut Frame, cam: &super::scene::Camera, lay: &Layout) {
    let mut rng = rng_for(lay.seed, &[0x5C1]);
    let sun = &lay.sun;
    let pal = Palette::draw(&mut rng, sun);
    let shadows = shadow_discs(lay);
    let grid = ShadowGrid::new(&shadows);
    let shadow_seed = rng.random::<u64>();
    let ground = Ground {
        pal: &pal,
        lay,
        shadows: &shadows,
        grid: &grid,
        shadow_seed,
    };
    for y in 0..fr.h {
        for x in 0..fr.w {
            let d = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let i = y * fr.w + x;
            if d[1] < -1e-4 {
                let t = cam.pos[1] / -d[1];
                if t < 400.0 {
                    fr.rgb[i] = ground.colour(cam.pos, d, t);
                    fr.z[i] = t;
                    continue;
                }
            }
            sky_pixel(fr, i, d, &pal, sun);
        }
    }
}

/// The colours and noise seeds of one scene's background.
struct Palette {
    cloud_seed: u64,
    ground_seed: u64,
    /// Share of the sky under cloud (1 when overcast).
    cover: f32,
    zenith: [f32; 3],
    horizon: [f32; 3],
    cloud: [f32; 3],
    /// Height of the distant tree line (elevation, sine).
    band_h: f32,
    band_col: [f32; 3],
    soil: [f32; 3],
    soil_dark: [f32; 3],
    grass: [f32; 3],
    grass_cover: f32,
    /// Light on open ground (sky and sun).
    ground_light: f32,
}

impl Palette {
    /// Draws the palette from the scene's background stream, in a fixed order.
    fn draw(rng: &mut ChaCha8Rng, sun: &Sun) -> Self {
        let cloud_seed: u64 = rng.random();
        let ground_seed: u64 = rng.random();
        let cover = if sun.overcast {
            1.0
        } else {
            rng.random_range(0.0f32..0.6)
        };
        let zenith = [
            0.03,
            0.13 + rng.random_range(0.0..0.05),
            rng.random_range(0.5..0.75),
        ];
        let horizon = [0.45, 0.6, rng.random_range(0.85..1.0)];
        let grey = rng.random_range(0.45f32..0.75);
        let cloud = if sun.overcast {
            [grey, grey * 1.02, grey * 1.08]
        } else {
            [1.1, 1.1, 1.15]
        };
        let band_h = rng.random_range(0.01f32..0.07);
        let band_col = linear_hsv(rng.random_range(85.0..120.0), 0.35, 0.42);
        let soil_hue = rng.random_range(22.0f32..38.0);
        let soil = linear_hsv(
            soil_hue,
            rng.random_range(0.25..0.45),
            rng.random_range(0.5..0.7),
        );
        let soil_dark = linear_hsv(soil_hue, 0.45, 0.35);
        let grass = linear_hsv(
            rng.random_range(70.0..100.0),
            0.55,
            rng.random_range(0.35..0.5),
        );
        let grass_cover = rng.random_range(0.0f32..0.75);
        let ground_light = sun.ambient + sun.intensity * sun.dir[1].max(0.0);
        Self {
            cloud_seed,
            ground_seed,
            cover,
            zenith,
            horizon,
            cloud,
            band_h,
            band_col,
            soil,
            soil_dark,
            grass,
            grass_cover,
            ground_light,
        }
    }
}

/// A tree's shadow on the ground: centre (x, z), radius and the tree's index.
type ShadowDisc = ([f32; 2], f32, usize);

/// Trees whose shadow can reach the ground near the camera: their shadow centres.
fn shadow_discs(lay: &Layout) -> Vec<ShadowDisc> {
    let sun = &lay.sun;
    lay.trees
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let k = t.center[1] / sun.dir[1].max(0.15);
            let c = [t.center[0] - sun.dir[0] * k, t.center[2] - sun.dir[2] * k];
            let r = t.radii[0].max(t.radii[1]).max(t.radii[2]) / sun.dir[1].max(0.15);
            (c, r, i)
        })
        .collect()
}

/// The ground plane: soil and grass, lit by the sun through the crowns' shadows.
struct Ground<'a> {
    pal: &'a Palette,
    lay: &'a Layout,
    shadows: &'a [ShadowDisc],
    grid: &'a ShadowGrid,
    shadow_seed: u64,
}

impl Ground<'_> {
    /// Colour of the ground seen along ray `d` from `cam_pos`, `t` metres away.
    fn colour(&self, cam_pos: [f32; 3], d: [f32; 3], t: f32) -> [f32; 3] {
        let (pal, sun) = (self.pal, &self.lay.sun);
        let g = [cam_pos[0] + d[0] * t, 0.0, cam_pos[2] + d[2] * t];
        let alb = self.albedo(g);
        let mut chord = 0.0;
        self.grid.near(g[0], g[2], |k| {
            let (c, r, ti) = self.shadows[k];
            let (dx, dz) = (g[0] - c[0], g[2] - c[1]);
            if dx * dx + dz * dz < r * r {
                chord += self.lay.trees[ti].chord(g, sun.dir);
            }
        });
        let lit = if chord > 0.0 {
            gap(g, sun, self.shadow_seed, (-sun.extinction * chord).exp())
        } else {
            1.0
        };
        let e = sun.ambient + sun.intensity * lit * sun.dir[1].max(0.0);
        // Aerial haze towards the far ground.
        let haze = 1.0 - (-t / 120.0).exp();
        let mut col = [0.0; 3];
        for c in 0..3 {
            let lit_c = alb[c] * e * sun.tint[c];
            col[c] = lit_c + (pal.horizon[c] * pal.ground_light * 0.6 - lit_c) * haze;
        }
        col
    }

    /// Unlit colour of ground point `g`: soil, grass tufts, pebbles.
    fn albedo(&self, g: [f32; 3]) -> [f32; 3] {
        let pal = self.pal;
        let ground_seed = pal.ground_seed;
        let big = fbm(ground_seed, g[0], g[2], 0.7);
        let fine = value_noise(ground_seed ^ 3, g[0] * 30.0, g[2] * 30.0);
        let mut alb = [0.0f32; 3];
        for c in 0..3 {
            alb[c] = pal.soil[c] + (pal.soil_dark[c] - pal.soil[c]) * big * 0.8;
            alb[c] *= 0.85 + 0.3 * fine;
        }
        // Grass tufts: soft-edged patches with blade-scale texture.
        let tuft = fbm(ground_seed ^ 9, g[0], g[2], 0.45)
            + 0.25 * value_noise(ground_seed ^ 10, g[0] * 12.0, g[2] * 12.0);
        let m = ((pal.grass_cover - tuft) * 8.0).clamp(0.0, 1.0);
        if m > 0.0 {
            let blade = value_noise(ground_seed ^ 11, g[0] * 160.0, g[2] * 25.0);
            for c in 0..3 {
                alb[c] += (pal.grass[c] * (0.5 + 0.9 * blade) - alb[c]) * m;
            }
        }
        // Pebbles and crumbs of soil.
        let speck = value_noise(ground_seed ^ 12, g[0] * 110.0, g[2] * 110.0);
        let k = 0.8 + 0.4 * speck;
        alb.map(|v| v * k)
    }
}

/// Pixel `i`, looking along `d` above the ground: the distant tree line on the horizon, or
/// the sky (gradient or overcast grey, clouds, the glow around the sun).
fn sky_pixel(fr: &mut Frame, i: usize, d: [f32; 3], pal: &Palette, sun: &Sun) {
    let (cloud_seed, horizon) = (pal.cloud_seed, pal.horizon);
    let n = norm(d);
    let elev = n[1].max(0.0);
    // Distant tree line along the horizon.
    let az = n[0].atan2(n[2]);
    let line = pal.band_h * (0.4 + 1.2 * fbm(cloud_seed ^ 7, az * 40.0, 0.0, 1.0));
    if elev < line {
        let k = 0.35 + 0.3 * value_noise(cloud_seed ^ 8, az * 900.0, elev * 900.0);
        let e = pal.ground_light * k;
        let band_col = pal.band_col;
        fr.rgb[i] = [
            band_col[0] * e + horizon[0] * 0.15,
            band_col[1] * e + horizon[1] * 0.15,
            band_col[2] * e + horizon[2] * 0.15,
        ];
        fr.z[i] = FAR_TREES_M;
        return;
    }
    let g = elev.sqrt();
    let mut col = [0.0; 3];
    for c in 0..3 {
        col[c] = horizon[c] + (pal.zenith[c] - horizon[c]) * g;
    }
    if sun.overcast {
        col = pal.cloud;
    }
    // Clouds on a plane 1 km up.
    let h = 1.0 / elev.max(0.03);
    let cl = fbm(cloud_seed, n[0] * h * 2.0, n[2] * h * 2.0, 1.0);
    let m = ((cl - (1.0 - pal.cover)) * 4.0).clamp(0.0, 1.0);
    let shade = 0.75 + 0.25 * fbm(cloud_seed ^ 1, n[0] * h * 6.0, n[2] * h * 6.0, 1.0);
    for c in 0..3 {
        col[c] += (pal.cloud[c] * shade - col[c]) * m;
    }
    // Glow around the sun.
    let s = dot(n, sun.dir).max(0.0).powi(32) * sun.intensity * 0.8;
    fr.rgb[i] = [col[0] + s, col[1] + s, col[2] + s * 0.9];
}

/// Shadow centres on the ground bucketed in square cells at least as wide as the largest
/// shadow, so a ground point looks at the trees of its 3x3 cells only.
struct ShadowGrid {
    origin: [f32; 2],
    cell: f32,
    n: [usize; 2],
    cells: Vec<Vec<usize>>,
}

impl ShadowGrid {
    fn new(shadows: &[ShadowDisc]) -> Self {
        let cell = shadows.iter().map(|s| s.1).fold(0.5f32, f32::max);
        let lo = shadows
            .iter()
            .fold([f32::MAX; 2], |a, s| [a[0].min(s.0[0]), a[1].min(s.0[1])]);
        let hi = shadows
            .iter()
            .fold([f32::MIN; 2], |a, s| [a[0].max(s.0[0]), a[1].max(s.0[1])]);
        if shadows.is_empty() {
            return Self {
                origin: [0.0; 2],
                cell,
                n: [0, 0],
                cells: Vec::new(),
            };
        }
        let n = [
            ((hi[0] - lo[0]) / cell) as usize + 1,
            ((hi[1] - lo[1]) / cell) as usize + 1,
        ];
        let mut cells = vec![Vec::new(); n[0] * n[1]];
        for (k, s) in shadows.iter().enumerate() {
            let i = ((s.0[0] - lo[0]) / cell) as usize;
            let j = ((s.0[1] - lo[1]) / cell) as usize;
            cells[j * n[0] + i].push(k);
        }
        Self {
            origin: lo,
            cell,
            n,
            cells,
        }
    }

    /// Calls `f` with every shadow that may cover ground point (x, z).
    #[inline]
    fn near(&self, x: f32, z: f32, mut f: impl FnMut(usize)) {
        let i = ((x - self.origin[0]) / self.cell).floor() as i64;
        let j = ((z - self.origin[1]) / self.cell).floor() as i64;
        for jj in (j - 1).max(0)..=(j + 1).min(self.n[1] as i64 - 1) {
            for ii in (i - 1).max(0)..=(i + 1).min(self.n[0] as i64 - 1) {
                for &k in &self.cells[jj as usize * self.n[0] + ii as usize] {
                    f(k);
                }
            }
        }
    }
}
