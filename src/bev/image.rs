//! An 8-bit BEV image (row-major, one byte per 0.4 m cell) and its PNG form.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

/// Errors reading or writing a BEV image.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file could not be opened or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
    /// The PNG is malformed.
    #[error("{path}: not a readable PNG: {source}")]
    Decode {
        /// The file.
        path: String,
        /// What the decoder said.
        source: png::DecodingError,
    },
    /// The PNG is valid but not an image we accept.
    #[error("{path}: {reason}")]
    Unsupported {
        /// The file.
        path: String,
        /// Why it is refused.
        reason: String,
    },
    /// The PNG could not be encoded.
    #[error("{path}: cannot encode PNG: {source}")]
    Encode {
        /// The file.
        path: String,
        /// What the encoder said.
        source: png::EncodingError,
    },
}

/// A BEV density image: `height` rows of `width` cells, 0..255 each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BevImage {
    height: usize,
    width: usize,
    pixels: Vec<u8>,
}

impl BevImage {
    /// An all-zero image.
    pub fn zeros(height: usize, width: usize) -> Self {
        BevImage { height, width, pixels: vec![0; height * width] }
    }

    /// Become a copy of `other`, reusing this image's buffer (no allocation when it is large enough).
    pub(crate) fn copy_from(&mut self, other: &BevImage) {
        self.height = other.height;
        self.width = other.width;
        self.pixels.clear();
        self.pixels.extend_from_slice(&other.pixels);
    }

    /// An image from row-major pixels; `None` when the length does not match.
    pub fn from_pixels(height: usize, width: usize, pixels: Vec<u8>) -> Option<Self> {
        (pixels.len() == height * width).then_some(BevImage { height, width, pixels })
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Row-major pixels.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// Row-major pixels, writable (the size stays fixed).
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        &mut self.pixels
    }

    /// Read an 8-bit grayscale PNG (gray+alpha, RGB and RGBA are converted to gray with the
    /// ITU-R 601 weights PIL's `convert('L')` uses; 16-bit and palette images are refused).
    pub fn read_png(path: &Path) -> Result<Self, ImageError> {
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| ImageError::Io { path: name.clone(), source })?;
        let mut decoder = png::Decoder::new(BufReader::new(file));
        decoder.set_transformations(png::Transformations::IDENTITY);
        let mut reader = decoder.read_info().map_err(|source| ImageError::Decode { path: name.clone(), source })?;
        let info = reader.info();
        let (width, height) = (info.width as usize, info.height as usize);
        if info.bit_depth != png::BitDepth::Eight {
            return Err(ImageError::Unsupported {
                path: name,
                reason: format!("bit depth {:?}, expected 8", info.bit_depth),
            });
        }
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(ImageError::Unsupported { path: name, reason: "palette PNG, expected gray".into() })
            }
        };
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| ImageError::Unsupported { path: name.clone(), reason: "image too large".into() })?;
        let mut buf = vec![0u8; size];
        let frame = reader.next_frame(&mut buf).map_err(|source| ImageError::Decode { path: name.clone(), source })?;
        let stride = frame.line_size;
        let mut pixels = Vec::with_capacity(width * height);
        for row in buf.chunks(stride).take(height) {
            for px in row[..width * channels].chunks(channels) {
                pixels.push(match channels {
                    1 | 2 => px[0],
                    _ => to_gray(px[0], px[1], px[2]),
                });
            }
        }
        Ok(BevImage { height, width, pixels })
    }

    /// Write as an 8-bit grayscale PNG.
    pub(crate) fn write_png(&self, path: &Path) -> Result<(), ImageError> {
        let name = path.display().to_string();
        let file = File::create(path).map_err(|source| ImageError::Io { path: name.clone(), source })?;
        let mut encoder = png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|source| ImageError::Encode { path: name.clone(), source })?;
        writer.write_image_data(&self.pixels).map_err(|source| ImageError::Encode { path: name, source })
    }
}

/// PIL's `L` conversion: (R * 299 + G * 587 + B * 114) / 1000, rounded.
fn to_gray(r: u8, g: u8, b: u8) -> u8 {
    ((r as u32 * 19595 + g as u32 * 38470 + b as u32 * 7471 + 0x8000) >> 16) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let dir = std::env::temp_dir().join(format!("bev-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.png");
        let pixels: Vec<u8> = (0..12 * 7).map(|i| (i * 3) as u8).collect();
        let img = BevImage::from_pixels(7, 12, pixels).unwrap();
        img.write_png(&path).unwrap();
        assert_eq!(BevImage::read_png(&path).unwrap(), img);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn rejects_wrong_length_and_garbage() {
        assert!(BevImage::from_pixels(3, 3, vec![0; 8]).is_none());
        let dir = std::env::temp_dir().join(format!("bev-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.png");
        std::fs::write(&path, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        assert!(matches!(BevImage::read_png(&path), Err(ImageError::Decode { .. })));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
