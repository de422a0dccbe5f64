//! An 8-bit grey image (the colour stream's luminance), with PNG / PGM reading for offline
//! checks of recorded camera images.

use super::ArucoError;

/// Row-major 8-bit grey image.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl GrayImage {
    pub fn new(width: usize, height: usize, fill: u8) -> GrayImage {
        GrayImage {
            width,
            height,
            data: vec![fill; width * height],
        }
    }

    /// From packed RGB (ITU-R BT.601 luma).
    pub fn from_rgb(width: usize, height: usize, rgb: &[[u8; 3]]) -> Result<GrayImage, ArucoError> {
        if rgb.len() != width * height {
            return Err(ArucoError::BadImage("rgb length is not width * height"));
        }
        let data = rgb
            .iter()
            .map(|p| ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32) / 1000) as u8)
            .collect();
        Ok(GrayImage {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample at pixel coordinates (pixel centres on integers); outside = `None`.
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let p = |xx: usize, yy: usize| self.at(xx, yy) as f64;
        let top = p(x0, y0) * (1.0 - fx) + p(x0 + 1, y0) * fx;
        let bot = p(x0, y0 + 1) * (1.0 - fx) + p(x0 + 1, y0 + 1) * fx;
        Some(top * (1.0 - fy) + bot * fy)
    }

    /// Reads a PNG (grey, grey + alpha, RGB or RGBA, 8 bit) or a binary PGM (`P5`, maxval 255).
    pub fn read(path: &std::path::Path) -> Result<GrayImage, ArucoError> {
        let bytes = std::fs::read(path).map_err(|e| ArucoError::Io(e.to_string()))?;
        if bytes.starts_with(b"P5") {
            return GrayImage::from_pgm(&bytes);
        }
        GrayImage::from_png(&bytes)
    }

    pub fn from_png(bytes: &[u8]) -> Result<GrayImage, ArucoError> {
        let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
        dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = dec
            .read_info()
            .map_err(|_| ArucoError::BadImage("not a readable PNG"))?;
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|_| ArucoError::BadImage("PNG frame unreadable"))?;
        let (w, h) = (info.width as usize, info.height as usize);
        let ch = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => return Err(ArucoError::BadImage("indexed PNG")),
        };
        let line = info.line_size;
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let row = &buf[y * line..y * line + w * ch];
            for px in row.chunks_exact(ch) {
                data.push(if ch >= 3 {
                    ((299 * px[0] as u32 + 587 * px[1] as u32 + 114 * px[2] as u32) / 1000) as u8
                } else {
                    px[0]
                });
            }
        }
        Ok(GrayImage {
            width: w,
            height: h,
            data,
        })
    }

    pub fn from_pgm(bytes: &[u8]) -> Result<GrayImage, ArucoError> {
        // header: P5 <ws> width <ws> height <ws> maxval <one ws> data
        let mut fields = Vec::new();
        let mut i = 2;
        while fields.len() < 3 {
            while i < bytes.len() && (bytes[i].is_ascii_whitespace() || bytes[i] == b'#') {
                if bytes[i] == b'#' {
                    while i < bytes.len() && bytes[i] != b'\n' {
                        i += 1;
                    }
                }
                i += 1;
            }
            // a comment running to the end of the file leaves `i` one past it
            i = i.min(bytes.len());
            let s = i;
            while i < bytes.len() && bytes[i].is_ascii_digit() {
                i += 1;
            }
            let v: usize = std::str::from_utf8(&bytes[s..i])
                .ok()
                .and_then(|t| t.parse().ok())
                .ok_or(ArucoError::BadImage("PGM header"))?;
            fields.push(v);
        }
        let (w, h, max) = (fields[0], fields[1], fields[2]);
        if max != 255 {
            return Err(ArucoError::BadImage("PGM maxval must be 255"));
        }
        let start = i + 1;
        let n = w
            .checked_mul(h)
            .filter(|n| start.checked_add(*n).is_some_and(|end| end <= bytes.len()))
            .ok_or(ArucoError::BadImage("PGM data shorter than width * height"))?;
        Ok(GrayImage {
            width: w,
            height: h,
            data: bytes[start..start + n].to_vec(),
        })
    }

    /// Binary PGM (`P5`).
    pub fn to_pgm(&self) -> Vec<u8> {
        let mut v = format!("P5\n{} {}\n255\n", self.width, self.height).into_bytes();
        v.extend_from_slice(&self.data);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_round_trips_and_malformed_images_are_errors_not_panics() {
        let mut img = GrayImage::new(5, 3, 7);
        img.data[4] = 200;
        assert_eq!(GrayImage::from_pgm(&img.to_pgm()).unwrap(), img);
        for bad in [
            &b"P5"[..],
            b"P5\n5 3\n255\n\x01\x02",
            b"P5\n99999999999 99999999999\n255\n\x00",
            b"P5\n5 3\n65535\n",
            b"P5\n# comment only",
        ] {
            assert!(GrayImage::from_pgm(bad).is_err(), "{bad:?}");
        }
        assert!(GrayImage::from_png(b"\x89PNG\r\n\x1a\n garbage").is_err());
        assert!(GrayImage::from_png(b"").is_err());
        assert!(GrayImage::from_rgb(2, 2, &[[0, 0, 0]]).is_err());
        assert_eq!(img.sample(-1.0, 0.0), None);
        assert_eq!(img.sample(f64::NAN, 0.0), None);
        assert_eq!(img.sample(4.5, 1.0), None);
    }
}
