//! Tile geometry of panorama mode: where tiles of a side start along an image side, and the
//! grid of tiles covering an image. Shared by tiled detection (citrus-infer) and by cutting a
//! dataset of large photos into tiles (citrus-data), so both cut the same tiles.

use serde::Serialize;

/// Start offsets of tiles of side `tile` along a side of `len` px: step
/// `tile * (1 - overlap)` (rounded, at least 1 px), the last tile flush with the far border.
/// A side no longer than a tile gets one tile at 0.
pub fn tile_starts(len: u32, tile: u32, overlap: f32) -> Vec<u32> {
    if len <= tile {
        return vec![0];
    }
    let step = ((tile as f32 * (1.0 - overlap)).round() as u32).clamp(1, tile);
    let last = len - tile;
    let mut starts: Vec<u32> = (0..).map(|k| k * step).take_while(|&s| s < last).collect();
    starts.push(last);
    starts
}

/// A tile: its top-left corner and size in whole-image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Tile {
    /// Left edge in the image, px.
    pub x: u32,
    /// Top edge in the image, px.
    pub y: u32,
    /// Width, px (the tile side, less at a small image's border).
    pub width: u32,
    /// Height, px.
    pub height: u32,
}

/// The tiles covering a `width` x `height` image, row by row. Tiles are `tile` x `tile`
/// except on an image side shorter than a tile.
pub fn tiles(width: u32, height: u32, tile: u32, overlap: f32) -> Vec<Tile> {
    let xs = tile_starts(width, tile, overlap);
    let ys = tile_starts(height, tile, overlap);
    ys.iter()
        .flat_map(|&y| {
            xs.iter().map(move |&x| Tile {
                x,
                y,
                width: tile.min(width),
                height: tile.min(height),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_cover_the_side_with_the_last_tile_flush() {
        assert_eq!(tile_starts(640, 640, 0.2), vec![0]);
        assert_eq!(tile_starts(300, 640, 0.2), vec![0]);
        // step 512: 0, 512, 1024, ..., then 4032 - 640 = 3392 flush with the border.
        let s = tile_starts(4032, 640, 0.2);
        assert_eq!(s, vec![0, 512, 1024, 1536, 2048, 2560, 3072, 3392]);
        assert_eq!(
            tile_starts(3024, 640, 0.2),
            vec![0, 512, 1024, 1536, 2048, 2384]
        );
        // A start that lands exactly on the last position is not repeated.
        assert_eq!(tile_starts(1152, 640, 0.2), vec![0, 512]);
        assert_eq!(tile_starts(1280, 640, 0.0), vec![0, 640]);
        for len in [641, 1000, 1919, 4032] {
            for ov in [0.0, 0.1, 0.25, 0.5, 0.9] {
                let s = tile_starts(len, 640, ov);
                assert_eq!(*s.last().unwrap() + 640, len);
                assert!(s.windows(2).all(|w| w[0] < w[1] && w[1] - w[0] <= 640));
            }
        }
    }
}
