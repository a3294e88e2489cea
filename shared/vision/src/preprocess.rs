//! Crop a box from an RGB frame, resize it to the network input and normalize it into the
//! planar (NCHW) float layout ONNX image models take.

use fast_image_resize as fr;
use posepipe_cloud::rgbd::RgbImage;
use thiserror::Error;

use crate::config::{BackboneConfig, ResizeFilter};

/// A box in pixels: top-left corner and size, 0-based (BOP's `[x, y, w, h]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    pub x: i64,
    pub y: i64,
    pub w: i64,
    pub h: i64,
}

impl PixelBox {
    pub fn new(x: i64, y: i64, w: i64, h: i64) -> PixelBox {
        PixelBox { x, y, w, h }
    }

    /// The whole image.
    pub fn whole(image: &RgbImage) -> PixelBox {
        PixelBox::new(0, 0, image.width as i64, image.height as i64)
    }

    /// Ok when the box has area and lies inside a `width` x `height` image.
    pub fn check(&self, width: u32, height: u32) -> Result<(), BoxError> {
        if self.w <= 0 || self.h <= 0 {
            return Err(BoxError::Empty(*self));
        }
        if self.x < 0
            || self.y < 0
            || self.x + self.w > width as i64
            || self.y + self.h > height as i64
        {
            return Err(BoxError::OutsideImage {
                b: *self,
                width,
                height,
            });
        }
        Ok(())
    }
}

impl std::fmt::Display for PixelBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "[x {}, y {}, w {}, h {}]",
            self.x, self.y, self.w, self.h
        )
    }
}

/// Why one box could not be turned into a network input.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum BoxError {
    /// Width or height is zero or negative.
    #[error("box {0} has no area")]
    Empty(PixelBox),
    /// Part of the box lies outside the image.
    #[error("box {b} is not inside the {width}x{height} image")]
    OutsideImage {
        b: PixelBox,
        width: u32,
        height: u32,
    },
}

/// Reusable crop-resize-normalize state (the resizer keeps its buffers between calls).
pub struct Preprocessor {
    resizer: fr::Resizer,
    resized: fr::images::TypedImage<'static, fr::pixels::U8x3>,
    size: u32,
    options_alg: fr::ResizeAlg,
    scale: [f32; 3],
    offset: [f32; 3],
}

impl Preprocessor {
    pub fn new(config: &BackboneConfig) -> Preprocessor {
        let size = config.input_size;
        let filter = match config.resize {
            ResizeFilter::Nearest => None,
            ResizeFilter::Bilinear => Some(fr::FilterType::Bilinear),
            ResizeFilter::CatmullRom => Some(fr::FilterType::CatmullRom),
        };
        let options_alg = match filter {
            None => fr::ResizeAlg::Nearest,
            Some(f) => fr::ResizeAlg::Convolution(f),
        };
        // (pixel - mean) / std as pixel * scale + offset.
        let scale = config.std_rgb.map(|s| 1.0 / s);
        let offset = [0, 1, 2].map(|c| -config.mean_rgb[c] / config.std_rgb[c]);
        Preprocessor {
            resizer: fr::Resizer::new(),
            resized: fr::images::TypedImage::new(size, size),
            size,
            options_alg,
            scale,
            offset,
        }
    }

    /// Floats per preprocessed box: 3 x size x size.
    pub fn tensor_len(&self) -> usize {
        3 * (self.size as usize) * (self.size as usize)
    }

    /// Writes the box's network input into `out` (length [`Self::tensor_len`]), planar RGB.
    pub fn crop_into(
        &mut self,
        image: &RgbImage,
        b: PixelBox,
        out: &mut [f32],
    ) -> Result<(), BoxError> {
        b.check(image.width, image.height)?;
        assert_eq!(out.len(), self.tensor_len(), "output slice length");
        let src = fr::images::TypedImageRef::<fr::pixels::U8x3>::from_buffer(
            image.width,
            image.height,
            image.data.as_flattened(),
        )
        .expect("RgbImage holds width*height pixels");
        let options = fr::ResizeOptions::new()
            .resize_alg(self.options_alg)
            .crop(b.x as f64, b.y as f64, b.w as f64, b.h as f64);
        // Typed: the untyped `resize` instantiates all 13 pixel types (a minute of build).
        self.resizer
            .resize_typed(&src, &mut self.resized, &options)
            .expect("box checked against the image");
        let plane = (self.size * self.size) as usize;
        let (r, rest) = out.split_at_mut(plane);
        let (g, bl) = rest.split_at_mut(plane);
        for (i, px) in self.resized.pixels().iter().enumerate() {
            let px = px.0;
            r[i] = px[0] as f32 * self.scale[0] + self.offset[0];
            g[i] = px[1] as f32 * self.scale[1] + self.offset[1];
            bl[i] = px[2] as f32 * self.scale[2] + self.offset[2];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(size: u32) -> BackboneConfig {
        BackboneConfig {
            name: "t".into(),
            model: "t.onnx".into(),
            input: "input".into(),
            output: "logits".into(),
            input_size: size,
            mean_rgb: [127.0; 3],
            std_rgb: [128.0; 3],
            resize: ResizeFilter::Bilinear,
        }
    }

    #[test]
    fn box_checks() {
        assert!(PixelBox::new(0, 0, 10, 10).check(10, 10).is_ok());
        assert_eq!(
            PixelBox::new(0, 0, 0, 5).check(10, 10),
            Err(BoxError::Empty(PixelBox::new(0, 0, 0, 5)))
        );
        assert!(matches!(
            PixelBox::new(5, 5, 6, 2).check(10, 10),
            Err(BoxError::OutsideImage { .. })
        ));
        assert!(PixelBox::new(-1, 0, 2, 2).check(10, 10).is_err());
    }

    #[test]
    fn crop_of_a_uniform_patch_normalizes_exactly() {
        // Left half red 255, right half blue 255: a crop inside the left half is pure red.
        let (w, h) = (40u32, 20u32);
        let data = (0..w * h)
            .map(|i| if i % w < 20 { [255, 0, 0] } else { [0, 0, 255] })
            .collect();
        let image = RgbImage {
            width: w,
            height: h,
            data,
        };
        let mut pre = Preprocessor::new(&config(8));
        let mut out = vec![0.0; pre.tensor_len()];
        pre.crop_into(&image, PixelBox::new(2, 2, 10, 10), &mut out)
            .unwrap();
        let plane = 64;
        assert!(out[..plane]
            .iter()
            .all(|v| (v - 1.0 / 128.0 * 128.0).abs() < 1e-6));
        assert!(out[plane..]
            .iter()
            .all(|v| (v + 127.0 / 128.0).abs() < 1e-6));
        assert!(pre
            .crop_into(&image, PixelBox::new(35, 0, 10, 10), &mut out)
            .is_err());
    }
}
