//! citrus-data: datasets, augmentation, anchors and the synthetic orchard.
//! Independent of the model crate (no burn): batches are plain `Vec<f32>`.

pub mod camera;
