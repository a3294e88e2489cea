//! RGB-D frames: 16-bit depth PNG plus 8-bit RGB to an organized coloured cloud through a pinhole
//! camera, and the projection of camera-frame points back to pixels.
//!
//! Camera frame is OpenCV's: x right, y down, z forward; pixel `(u, v)` = (column, row), 0-based,
//! with pixel centres at integer coordinates.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::cloud::PointCloud;

/// Pinhole intrinsics in pixels (0-based pixel grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// The UW RGB-D (Kinect v1) camera: 570.3 px, centre (320, 240) on the authors' 1-based grid.
    pub const UW_KINECT: Intrinsics = Intrinsics {
        fx: 570.3,
        fy: 570.3,
        cx: 319.0,
        cy: 239.0,
    };

    /// Pixel `(u, v)` of a camera-frame point, `None` behind the camera.
    #[inline]
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        (p[2] > 0.0).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ]
        })
    }

    /// Camera-frame point at pixel `(u, v)` with depth `z_m`.
    #[inline]
    pub fn unproject(&self, u: f32, v: f32, z_m: f32) -> [f32; 3] {
        [
            (u - self.cx) * z_m / self.fx,
            (v - self.cy) * z_m / self.fy,
            z_m,
        ]
    }
}

/// A 16-bit depth image; 0 means no measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
}

/// An 8-bit RGB image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<[u8; 3]>,
}

/// Why an RGB-D frame could not be loaded or converted.
#[derive(Debug, Error)]
pub enum RgbdError {
    /// The image file could not be read or decoded.
    #[error("{path}: {reason}")]
    Decode { path: PathBuf, reason: String },
    /// The image decoded, but not with the expected pixel format.
    #[error("{path}: expected {expected}, found {found}")]
    PixelFormat {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },
    /// Depth and colour images differ in size.
    #[error("depth is {depth_w}x{depth_h} but colour is {rgb_w}x{rgb_h}")]
    SizeMismatch {
        depth_w: u32,
        depth_h: u32,
        rgb_w: u32,
        rgb_h: u32,
    },
    /// The depth scale is not a positive finite number.
    #[error("depth scale {0} is not a positive number")]
    BadScale(f32),
    /// The image's header declares a size past the reader's [`ImageLimits`].
    #[error("{path}: {width}x{height} image is larger than the {max_width}x{max_height} allowed")]
    TooLarge {
        path: PathBuf,
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
    },
}

/// The largest image a reader decodes, checked against the file's header before anything is
/// decoded (a 0.5 MB PNG can declare 16000 x 16000 pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    pub max_width: u32,
    pub max_height: u32,
}

impl Default for ImageLimits {
    /// 8192 x 8192: past every RGB-D camera; 128 MiB as 16-bit depth.
    fn default() -> ImageLimits {
        ImageLimits {
            max_width: 8192,
            max_height: 8192,
        }
    }
}

fn open(path: &Path, limits: ImageLimits) -> Result<image::DynamicImage, RgbdError> {
    let decode = |reason: String| RgbdError::Decode {
        path: path.to_owned(),
        reason,
    };
    use image::ImageDecoder as _;
    // One open: the decoder has read the header, and nothing is decoded before the check.
    let decoder = image::ImageReader::open(path)
        .map_err(|e| decode(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| decode(e.to_string()))?
        .into_decoder()
        .map_err(|e| decode(e.to_string()))?;
    let (width, height) = decoder.dimensions();
    if width > limits.max_width || height > limits.max_height {
        return Err(RgbdError::TooLarge {
            path: path.to_owned(),
            width,
            height,
            max_width: limits.max_width,
            max_height: limits.max_height,
        });
    }
    image::DynamicImage::from_decoder(decoder).map_err(|e| decode(e.to_string()))
}

/// Loads a single-channel 16-bit PNG depth image, at most [`ImageLimits::default`] in size.
pub fn load_depth_png(path: impl AsRef<Path>) -> Result<DepthImage, RgbdError> {
    load_depth_png_within(path, ImageLimits::default())
}

/// Loads a single-channel 16-bit PNG depth image of at most `limits`.
pub fn load_depth_png_within(
    path: impl AsRef<Path>,
    limits: ImageLimits,
) -> Result<DepthImage, RgbdError> {
    let path = path.as_ref();
    match open(path, limits)? {
        image::DynamicImage::ImageLuma16(img) => Ok(DepthImage {
            width: img.width(),
            height: img.height(),
            data: img.into_raw(),
        }),
        other => Err(RgbdError::PixelFormat {
            path: path.to_owned(),
            expected: "16-bit single-channel depth",
            found: format!("{:?}", other.color()),
        }),
    }
}

/// Loads an 8-bit colour image (RGB, RGBA or grey; alpha dropped).
pub fn load_rgb(path: impl AsRef<Path>) -> Result<RgbImage, RgbdError> {
    let path = path.as_ref();
    let img = open(path, ImageLimits::default())?;
    use image::ColorType::*;
    match img.color() {
        Rgb8 | Rgba8 | L8 | La8 => {}
        other => {
            return Err(RgbdError::PixelFormat {
                path: path.to_owned(),
                expected: "8-bit colour",
                found: format!("{other:?}"),
            })
        }
    }
    Ok(into_rgb_image(img))
}

fn triples(rgb: &[u8]) -> Vec<[u8; 3]> {
    rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn into_rgb_image(img: image::DynamicImage) -> RgbImage {
    use image::DynamicImage::*;
    let (width, height) = (img.width(), img.height());
    // The 8-bit layouts by hand: the image crate's own conversion goes through its colour
    // space machinery (a float round per channel), which was a fifth of an evaluation's time
    // on grey masks.
    let data = match img {
        ImageRgb8(b) => triples(b.as_raw()),
        ImageRgba8(b) => b
            .as_raw()
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        ImageLuma8(b) => b.as_raw().iter().map(|&v| [v; 3]).collect(),
        ImageLumaA8(b) => b.as_raw().chunks_exact(2).map(|c| [c[0]; 3]).collect(),
        other => triples(other.into_rgb8().as_raw()),
    };
    RgbImage {
        width,
        height,
        data,
    }
}

/// Loads an 8-bit colour image for colour features: RGB or RGBA (alpha dropped). Grey and
/// 16-bit images are errors, since a colour classifier would silently see wrong input.
pub fn load_color(path: impl AsRef<Path>) -> Result<RgbImage, RgbdError> {
    load_color_within(path, ImageLimits::default())
}

/// [`load_color`] of an image of at most `limits`.
pub fn load_color_within(
    path: impl AsRef<Path>,
    limits: ImageLimits,
) -> Result<RgbImage, RgbdError> {
    let path = path.as_ref();
    let img = open(path, limits)?;
    let color = img.color();
    if !matches!(color, image::ColorType::Rgb8 | image::ColorType::Rgba8) {
        return Err(RgbdError::PixelFormat {
            path: path.to_owned(),
            expected: "8-bit RGB colour",
            found: format!("{color:?}"),
        });
    }
    Ok(into_rgb_image(img))
}

/// Organized cloud (width x height) from a depth image, coloured when `rgb` is given.
/// Pixels without depth become NaN points. `depth_scale_m` converts a depth unit to metres
/// (0.001 for millimetre images).
pub fn depth_to_cloud(
    depth: &DepthImage,
    rgb: Option<&RgbImage>,
    intrinsics: &Intrinsics,
    depth_scale_m: f32,
) -> Result<PointCloud, RgbdError> {
    if !(depth_scale_m.is_finite() && depth_scale_m > 0.0) {
        return Err(RgbdError::BadScale(depth_scale_m));
    }
    if let Some(c) = rgb {
        if (c.width, c.height) != (depth.width, depth.height) {
            return Err(RgbdError::SizeMismatch {
                depth_w: depth.width,
                depth_h: depth.height,
                rgb_w: c.width,
                rgb_h: c.height,
            });
        }
    }
    let w = depth.width as usize;
    let nan = [f32::NAN; 3];
    let points = depth
        .data
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            if d == 0 {
                nan
            } else {
                intrinsics.unproject((i % w) as f32, (i / w) as f32, d as f32 * depth_scale_m)
            }
        })
        .collect();
    Ok(PointCloud {
        points,
        colors: rgb.map(|c| c.data.clone()),
        width: depth.width,
        height: depth.height,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PNG of a signature, an IHDR chunk declaring `w` x `h` 16-bit grey and an empty
    /// IDAT chunk: no pixels.
    fn png_header(w: u32, h: u32) -> Vec<u8> {
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend(w.to_be_bytes());
        ihdr.extend(h.to_be_bytes());
        ihdr.extend([16, 0, 0, 0, 0]);
        let crc = crc32(&ihdr);
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend(13u32.to_be_bytes());
        png.extend(ihdr);
        png.extend(crc.to_be_bytes());
        png.extend(0u32.to_be_bytes());
        png.extend(b"IDAT");
        png.extend(crc32(b"IDAT").to_be_bytes());
        png
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    #[test]
    fn each_8_bit_layout_loads_as_the_rgb_the_image_crate_makes_of_it() {
        let dir = std::env::temp_dir().join(format!("pp-rgbd-layouts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (w, h) = (5u32, 3u32);
        let v = |x: u32, y: u32, k: u32| ((x * 37 + y * 91 + k * 53) % 256) as u8;
        let images = [
            image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(w, h, |x, y| {
                image::Rgb([v(x, y, 0), v(x, y, 1), v(x, y, 2)])
            })),
            image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(w, h, |x, y| {
                image::Rgba([v(x, y, 0), v(x, y, 1), v(x, y, 2), v(x, y, 3)])
            })),
            image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(w, h, |x, y| {
                image::Luma([v(x, y, 0)])
            })),
            image::DynamicImage::ImageLumaA8(image::GrayAlphaImage::from_fn(w, h, |x, y| {
                image::LumaA([v(x, y, 0), v(x, y, 1)])
            })),
        ];
        for (i, img) in images.iter().enumerate() {
            let path = dir.join(format!("{i}.png"));
            img.save(&path).unwrap();
            let got = load_rgb(&path).unwrap();
            let want = img.to_rgb8();
            assert_eq!((got.width, got.height), (w, h));
            let want: Vec<[u8; 3]> = want.pixels().map(|p| p.0).collect();
            assert_eq!(got.data, want, "{:?}", img.color());
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn an_image_larger_than_the_limits_is_refused_from_its_header() {
        let dir = std::env::temp_dir().join(format!("pp-rgbd-limits-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("huge.png");
        std::fs::write(&path, png_header(16000, 16000)).unwrap();
        let err = load_depth_png(&path).unwrap_err();
        assert!(
            matches!(err, RgbdError::TooLarge { width: 16000, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("16000x16000"), "{err}");
        let small = ImageLimits {
            max_width: 640,
            max_height: 480,
        };
        std::fs::write(&path, png_header(641, 480)).unwrap();
        let err = load_color_within(&path, small).unwrap_err();
        assert!(matches!(err, RgbdError::TooLarge { .. }), "{err}");
        // Within the limits the header passes and decoding reports the missing pixels.
        std::fs::write(&path, png_header(640, 480)).unwrap();
        let err = load_depth_png_within(&path, small).unwrap_err();
        assert!(matches!(err, RgbdError::Decode { .. }), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn project_inverts_unproject() {
        let k = Intrinsics::UW_KINECT;
        let p = k.unproject(100.0, 400.0, 1.25);
        let uv = k.project(p).unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-3 && (uv[1] - 400.0).abs() < 1e-3);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
        // The principal point maps onto the optical axis.
        assert_eq!(k.unproject(319.0, 239.0, 2.0), [0.0, 0.0, 2.0]);
    }

    #[test]
    fn zero_depth_is_nan_and_sizes_are_checked() {
        let depth = DepthImage {
            width: 2,
            height: 1,
            data: vec![0, 1000],
        };
        let c = depth_to_cloud(&depth, None, &Intrinsics::UW_KINECT, 0.001).unwrap();
        assert!(c.points[0][2].is_nan());
        assert_eq!(c.points[1][2], 1.0);
        let rgb = RgbImage {
            width: 1,
            height: 1,
            data: vec![[0; 3]],
        };
        assert!(depth_to_cloud(&depth, Some(&rgb), &Intrinsics::UW_KINECT, 0.001).is_err());
        assert!(depth_to_cloud(&depth, None, &Intrinsics::UW_KINECT, 0.0).is_err());
    }
}
