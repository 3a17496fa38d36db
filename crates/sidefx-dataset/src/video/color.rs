//! Decoded planes to RGB, honouring the stream's range and matrix. Streams
//! that do not say (LeRobot's, from RGB frames through FFmpeg) are BT.601
//! limited range, which is what FFmpeg, PyAV and torchcodec assume too.

use crate::image::RgbImage;
use yuv::{YuvGrayImage, YuvPlanarImage, YuvRange, YuvStandardMatrix};

/// How the planes are subsampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    I400,
    I420,
    I422,
    I444,
}

/// The matrix of the stream, as the codecs signal it (ISO/IEC 23091-4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Matrix {
    Bt601,
    Bt709,
    Bt2020,
    Smpte240,
    Fcc,
    /// GBR planes, no matrix.
    Identity,
    Unspecified,
}

/// 8-bit planes of one picture, each with its stride in bytes.
pub struct Planes<'a> {
    pub width: u32,
    pub height: u32,
    pub layout: Layout,
    pub full_range: bool,
    pub matrix: Matrix,
    pub y: (&'a [u8], u32),
    pub u: (&'a [u8], u32),
    pub v: (&'a [u8], u32),
}

impl Planes<'_> {
    pub fn to_rgb(&self) -> Result<RgbImage, String> {
        let (w, h) = (self.width, self.height);
        let mut rgb = vec![0u8; w as usize * h as usize * 3];
        let range = if self.full_range {
            YuvRange::Full
        } else {
            YuvRange::Limited
        };
        let matrix = match self.matrix {
            Matrix::Bt601 | Matrix::Unspecified => YuvStandardMatrix::Bt601,
            Matrix::Bt709 => YuvStandardMatrix::Bt709,
            Matrix::Bt2020 => YuvStandardMatrix::Bt2020,
            Matrix::Smpte240 => YuvStandardMatrix::Smpte240,
            Matrix::Fcc => YuvStandardMatrix::Fcc,
            Matrix::Identity => return self.gbr_to_rgb(),
        };
        let planar = YuvPlanarImage {
            y_plane: self.y.0,
            y_stride: self.y.1,
            u_plane: self.u.0,
            u_stride: self.u.1,
            v_plane: self.v.0,
            v_stride: self.v.1,
            width: w,
            height: h,
        };
        let r = match self.layout {
            Layout::I420 => yuv::yuv420_to_rgb(&planar, &mut rgb, w * 3, range, matrix),
            Layout::I422 => yuv::yuv422_to_rgb(&planar, &mut rgb, w * 3, range, matrix),
            Layout::I444 => yuv::yuv444_to_rgb(&planar, &mut rgb, w * 3, range, matrix),
            Layout::I400 => {
                let grey = YuvGrayImage {
                    y_plane: self.y.0,
                    y_stride: self.y.1,
                    width: w,
                    height: h,
                };
                yuv::yuv400_to_rgb(&grey, &mut rgb, w * 3, range, matrix)
            }
        };
        r.map_err(|e| format!("colour conversion failed: {e}"))?;
        RgbImage::from_pixels(w, h, rgb)
    }

    /// Identity matrix: the planes are G, B and R at full resolution.
    fn gbr_to_rgb(&self) -> Result<RgbImage, String> {
        if self.layout != Layout::I444 {
            return Err("an identity-matrix (GBR) stream must be 4:4:4".into());
        }
        let mut img = RgbImage::new(self.width, self.height);
        for yy in 0..self.height as usize {
            for xx in 0..self.width as usize {
                let at = |p: (&[u8], u32)| p.0[yy * p.1 as usize + xx];
                let (g, b, r) = (at(self.y), at(self.u), at(self.v));
                img.put(xx as u32, yy as u32, [r, g, b]);
            }
        }
        Ok(img)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(y: u8, u: u8, v: u8, full: bool, matrix: Matrix) -> [u8; 3] {
        let (yp, up, vp) = ([y; 16], [u; 4], [v; 4]);
        let p = Planes {
            width: 4,
            height: 4,
            layout: Layout::I420,
            full_range: full,
            matrix,
            y: (&yp, 4),
            u: (&up, 2),
            v: (&vp, 2),
        };
        p.to_rgb().unwrap().get(1, 1)
    }

    #[test]
    fn limited_range_black_and_white_reach_the_ends() {
        assert_eq!(flat(16, 128, 128, false, Matrix::Unspecified), [0, 0, 0]);
        assert_eq!(flat(235, 128, 128, false, Matrix::Bt709), [255, 255, 255]);
        // Full range: 16 is dark grey, not black.
        let g = flat(16, 128, 128, true, Matrix::Bt601);
        assert!(g.iter().all(|&c| (15..=17).contains(&c)), "{g:?}");
    }

    #[test]
    fn the_matrix_changes_the_colour_of_chroma() {
        // Pure red in BT.601 limited is Y 81, U 90, V 240.
        let red601 = flat(81, 90, 240, false, Matrix::Bt601);
        assert!(
            red601[0] > 245 && red601[1] < 10 && red601[2] < 10,
            "{red601:?}"
        );
        let as709 = flat(81, 90, 240, false, Matrix::Bt709);
        assert!(as709[1].abs_diff(red601[1]) > 10, "{as709:?} vs {red601:?}");
    }
}
