//! Camera images: raw RGB pixels, PNG bytes as stored, and per-channel
//! histograms for statistics.

use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// The mean of each channel (R, G, B), in 0..=255.
    pub fn channel_means(&self) -> [f64; 3] {
        let n = (self.width as f64 * self.height as f64).max(1.0);
        let mut sum = [0.0f64; 3];
        for px in self.pixels.chunks_exact(3) {
            for (s, &v) in sum.iter_mut().zip(px) {
                *s += v as f64;
            }
        }
        sum.map(|s| s / n)
    }

    /// FNV-1a (64 bit) of the pixel bytes: a fingerprint scripts can
    /// recompute without this crate.
    pub fn fnv1a64(&self) -> u64 {
        self.pixels.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
        })
    }

    /// A black image.
    pub fn new(width: u32, height: u32) -> Self {
        RgbImage {
            width,
            height,
            pixels: vec![0; width as usize * height as usize * 3],
        }
    }

    pub fn from_pixels(width: u32, height: u32, pixels: Vec<u8>) -> Result<Self, String> {
        let want = width as usize * height as usize * 3;
        if pixels.len() != want {
            return Err(format!(
                "{width}x{height} RGB needs {want} bytes, got {}",
                pixels.len()
            ));
        }
        Ok(RgbImage {
            width,
            height,
            pixels,
        })
    }

    /// The pixel at (x, y).
    pub fn get(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    pub fn put(&mut self, x: u32, y: u32, rgb: [u8; 3]) {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.pixels[i..i + 3].copy_from_slice(&rgb);
    }

    /// PNG bytes, with fast compression (LeRobot stores level 1 for speed too).
    pub fn encode_png(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.pixels.len() / 2 + 64);
        PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
            .write_image(
                &self.pixels,
                self.width,
                self.height,
                image::ExtendedColorType::Rgb8,
            )
            .expect("encoding RGB8 into memory cannot fail");
        out
    }
}

/// PNG bytes as they sit in the `bytes` field of an image struct column.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedImage {
    pub bytes: Vec<u8>,
    /// The `path` field (a file basename), if the writer recorded one.
    pub path: Option<String>,
}

impl EncodedImage {
    /// Decodes to RGB (grey and RGBA images are converted).
    pub fn decode(&self) -> Result<RgbImage, String> {
        if let Some(rgb) = self.decode_rgb8_png() {
            return Ok(rgb);
        }
        let img = image::load_from_memory(&self.bytes)
            .map_err(|e| format!("image does not decode: {e}"))?;
        let rgb = img.into_rgb8();
        let (width, height) = rgb.dimensions();
        Ok(RgbImage {
            width,
            height,
            pixels: rgb.into_raw(),
        })
    }

    /// The fast path for what LeRobot and sidefx store: 8-bit RGB PNG, decoded
    /// straight into the pixel buffer. `None` sends anything else (or an
    /// error, to be reported) through the general decoder.
    fn decode_rgb8_png(&self) -> Option<RgbImage> {
        let mut reader = png::Decoder::new(std::io::Cursor::new(&self.bytes))
            .read_info()
            .ok()?;
        if reader.output_color_type() != (png::ColorType::Rgb, png::BitDepth::Eight) {
            return None;
        }
        let mut pixels = vec![0; reader.output_buffer_size()?];
        let info = reader.next_frame(&mut pixels).ok()?;
        pixels.truncate(info.buffer_size());
        RgbImage::from_pixels(info.width, info.height, pixels).ok()
    }

    /// (width, height) from the header alone.
    pub fn dimensions(&self) -> Result<(u32, u32), String> {
        image::ImageReader::new(std::io::Cursor::new(&self.bytes))
            .with_guessed_format()
            .map_err(|e| e.to_string())?
            .into_dimensions()
            .map_err(|e| format!("image header does not decode: {e}"))
    }
}

/// An image given to the writer, or read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImageValue {
    Raw(RgbImage),
    Encoded(EncodedImage),
}

impl ImageValue {
    /// Pixels, decoding when needed.
    pub fn to_rgb(&self) -> Result<RgbImage, String> {
        match self {
            ImageValue::Raw(r) => Ok(r.clone()),
            ImageValue::Encoded(e) => e.decode(),
        }
    }
}

/// Counts of each 8-bit value per RGB channel: exact image statistics in
/// constant memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelHistogram {
    pub counts: Box<[[u64; 256]; 3]>,
    pub images: u64,
}

impl Default for ChannelHistogram {
    fn default() -> Self {
        ChannelHistogram {
            counts: Box::new([[0; 256]; 3]),
            images: 0,
        }
    }
}

impl ChannelHistogram {
    pub fn add(&mut self, img: &RgbImage) {
        // Count into u32 locals first: four times fewer cache misses than u64.
        let mut local = [[0u32; 256]; 3];
        for px in img.pixels.chunks_exact(3) {
            local[0][px[0] as usize] += 1;
            local[1][px[1] as usize] += 1;
            local[2][px[2] as usize] += 1;
        }
        for (c, counts) in local.iter().enumerate() {
            for (v, &n) in counts.iter().enumerate() {
                self.counts[c][v] += n as u64;
            }
        }
        self.images += 1;
    }

    pub fn merge(&mut self, other: &ChannelHistogram) {
        for c in 0..3 {
            for v in 0..256 {
                self.counts[c][v] += other.counts[c][v];
            }
        }
        self.images += other.images;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let mut img = RgbImage::new(13, 7);
        img.put(3, 2, [200, 10, 5]);
        img.put(12, 6, [1, 2, 3]);
        let enc = EncodedImage {
            bytes: img.encode_png(),
            path: None,
        };
        assert_eq!(&enc.bytes[1..4], b"PNG");
        assert_eq!(enc.dimensions().unwrap(), (13, 7));
        assert_eq!(enc.decode().unwrap(), img);
    }

    #[test]
    fn grey_and_rgba_pngs_decode_to_rgb() {
        let mut grey = Vec::new();
        PngEncoder::new(&mut grey)
            .write_image(&[0, 128, 255, 7], 2, 2, image::ExtendedColorType::L8)
            .unwrap();
        let rgb = EncodedImage {
            bytes: grey,
            path: None,
        }
        .decode()
        .unwrap();
        assert_eq!(rgb.get(1, 0), [128, 128, 128]);
        let mut rgba = Vec::new();
        PngEncoder::new(&mut rgba)
            .write_image(&[9, 8, 7, 255], 1, 1, image::ExtendedColorType::Rgba8)
            .unwrap();
        assert_eq!(
            EncodedImage {
                bytes: rgba,
                path: None
            }
            .decode()
            .unwrap()
            .get(0, 0),
            [9, 8, 7]
        );
    }

    #[test]
    fn garbage_does_not_decode() {
        let enc = EncodedImage {
            bytes: b"not a png".to_vec(),
            path: None,
        };
        assert!(enc.decode().is_err());
        assert!(enc.dimensions().is_err());
    }

    #[test]
    fn histogram_counts_pixels() {
        let mut img = RgbImage::new(2, 1);
        img.put(0, 0, [255, 0, 7]);
        let mut h = ChannelHistogram::default();
        h.add(&img);
        assert_eq!(h.counts[0][255], 1);
        assert_eq!(h.counts[0][0], 1);
        assert_eq!(h.counts[2][7], 1);
        assert_eq!(h.images, 1);
        assert!(RgbImage::from_pixels(2, 2, vec![0; 5]).is_err());
    }
}
