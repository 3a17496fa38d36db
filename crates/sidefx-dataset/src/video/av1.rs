//! AV1 through rav1d (dav1d in Rust), one thread and no frame delay: every
//! coded frame sent comes back out before the next is sent, so a frame's
//! index rides along as its timestamp and seeking is a flush.

use super::color::{Layout, Matrix, Planes};
use crate::image::RgbImage;
use re_rav1d::dav1d::pixel::{MatrixCoefficients as Mc, YUVRange};
use re_rav1d::dav1d::{self, Decoder, Error, PixelLayout, PlanarImageComponent as C};

pub struct Av1Decoder {
    dec: Decoder,
}

impl Av1Decoder {
    pub fn new() -> Result<Self, String> {
        let mut s = dav1d::Settings::new();
        // One thread: datasets are read by many loader threads at once, and
        // a single-threaded decoder outputs each frame as soon as it is sent.
        s.set_n_threads(1);
        s.set_max_frame_delay(1);
        let dec = Decoder::with_settings(&s).map_err(|e| format!("AV1 decoder: {e}"))?;
        Ok(Av1Decoder { dec })
    }

    /// Forgets all state: the next frame sent must be a keyframe.
    pub fn flush(&mut self) {
        self.dec.flush();
    }

    /// Decodes one coded frame tagged `tag`; returns the frames that came
    /// out, each with its tag.
    pub fn decode(
        &mut self,
        data: Vec<u8>,
        tag: i64,
    ) -> Result<Vec<(i64, dav1d::Picture)>, String> {
        let mut out = Vec::new();
        let mut sent = self.dec.send_data(data, None, Some(tag), None);
        loop {
            match sent {
                Ok(()) => break,
                Err(Error::Again) => {
                    self.drain(&mut out)?;
                    sent = self.dec.send_pending_data();
                }
                Err(e) => return Err(format!("AV1 decoding failed: {e}")),
            }
        }
        self.drain(&mut out)?;
        Ok(out)
    }

    fn drain(&mut self, out: &mut Vec<(i64, dav1d::Picture)>) -> Result<(), String> {
        loop {
            match self.dec.get_picture() {
                Ok(p) => out.push((p.timestamp().unwrap_or(-1), p)),
                Err(Error::Again) => return Ok(()),
                Err(e) => return Err(format!("AV1 decoding failed: {e}")),
            }
        }
    }
}

/// A decoded picture in RGB.
pub fn to_rgb(p: &dav1d::Picture) -> Result<RgbImage, String> {
    if p.bit_depth() != 8 {
        return Err(format!(
            "{}-bit video; sidefx decodes 8-bit video (LeRobot's yuv420p)",
            p.bits_per_component().map_or(p.bit_depth(), |b| b.0)
        ));
    }
    let layout = match p.pixel_layout() {
        PixelLayout::I400 => Layout::I400,
        PixelLayout::I420 => Layout::I420,
        PixelLayout::I422 => Layout::I422,
        PixelLayout::I444 => Layout::I444,
    };
    let matrix = match p.matrix_coefficients() {
        Mc::Identity => Matrix::Identity,
        Mc::BT709 => Matrix::Bt709,
        Mc::BT470BG => Matrix::Bt601,
        Mc::BT470M => Matrix::Fcc,
        Mc::ST240M => Matrix::Smpte240,
        Mc::BT2020NonConstantLuminance | Mc::BT2020ConstantLuminance => Matrix::Bt2020,
        _ => Matrix::Unspecified,
    };
    let y = p.plane(C::Y);
    // A monochrome picture has no chroma planes to ask for.
    let uv = (layout != Layout::I400).then(|| (p.plane(C::U), p.plane(C::V)));
    let none: (&[u8], u32) = (&[], 0);
    let (u, v) = match &uv {
        Some((u, v)) => ((u.as_ref(), p.stride(C::U)), (v.as_ref(), p.stride(C::V))),
        None => (none, none),
    };
    Planes {
        width: p.width(),
        height: p.height(),
        layout,
        full_range: p.color_range() == YUVRange::Full,
        matrix,
        y: (y.as_ref(), p.stride(C::Y)),
        u,
        v,
    }
    .to_rgb()
}
