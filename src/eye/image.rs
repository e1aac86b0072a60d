//! Grey images in `f32` and the filters the tracker needs.

use std::path::Path;

#[derive(Clone, Debug)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    /// Row-major, in [0, 1].
    pub data: Vec<f32>,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    #[error("{path}: cannot read the image: {message}")]
    Read { path: String, message: String },
    #[error("image is {width}x{height}; the tracker needs 32x32 to 4096x4096 pixels")]
    Size { width: usize, height: usize },
}

impl Gray {
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self, ImageError> {
        if !(32..=4096).contains(&width)
            || !(32..=4096).contains(&height)
            || data.len() != width * height
        {
            return Err(ImageError::Size { width, height });
        }
        Ok(Gray {
            width,
            height,
            data,
        })
    }

    pub fn from_u8(width: usize, height: usize, px: &[u8]) -> Result<Self, ImageError> {
        Self::new(
            width,
            height,
            px.iter().map(|&v| v as f32 / 255.0).collect(),
        )
    }

    /// Reads a PNG or JPEG (grey or colour, 8 or 16 bit) as grey.
    pub fn load(path: &Path) -> Result<Self, ImageError> {
        let img = image::open(path).map_err(|e| ImageError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let g = img.to_luma32f();
        Self::new(g.width() as usize, g.height() as usize, g.into_raw())
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample; clamps at the border.
    pub fn sample(&self, x: f64, y: f64) -> f32 {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let a = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let b = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        a * (1.0 - fy) + b * fy
    }

    /// Box-averaged downscale by an integer factor.
    pub fn downscale(&self, f: usize) -> Gray {
        let (w, h) = (self.width / f, self.height / f);
        let mut data = vec![0.0; w * h];
        let norm = 1.0 / (f * f) as f32;
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for dy in 0..f {
                    for dx in 0..f {
                        s += self.at(x * f + dx, y * f + dy);
                    }
                }
                data[y * w + x] = s * norm;
            }
        }
        Gray {
            width: w,
            height: h,
            data,
        }
    }

    /// Separable Gaussian blur.
    pub fn blur(&self, sigma: f64) -> Gray {
        let r = (3.0 * sigma).ceil().max(0.0) as usize;
        let k: Vec<f32> = (0..=2 * r)
            .map(|i| {
                let d = i as f64 - r as f64;
                (-(d * d) / (2.0 * sigma * sigma)).exp() as f32
            })
            .collect();
        let ks: f32 = k.iter().sum();
        let k: Vec<f32> = k.iter().map(|v| v / ks).collect();
        let (w, h) = (self.width, self.height);
        // Rows: each padded with its edge values, then a straight dot product per pixel.
        let mut tmp = vec![0.0f32; self.data.len()];
        let mut padded = vec![0.0f32; w + 2 * r];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            padded[..r].fill(row[0]);
            padded[r..r + w].copy_from_slice(row);
            padded[r + w..].fill(row[w - 1]);
            for (x, o) in tmp[y * w..(y + 1) * w].iter_mut().enumerate() {
                *o = k.iter().zip(&padded[x..]).map(|(a, b)| a * b).sum();
            }
        }
        // Columns: each output row accumulates whole input rows (edge rows repeated).
        let mut out = vec![0.0f32; self.data.len()];
        for y in 0..h {
            let o = &mut out[y * w..(y + 1) * w];
            for (j, &kv) in k.iter().enumerate() {
                let yy = (y + j).saturating_sub(r).min(h - 1);
                for (a, b) in o.iter_mut().zip(&tmp[yy * w..(yy + 1) * w]) {
                    *a += kv * b;
                }
            }
        }
        Gray {
            width: self.width,
            height: self.height,
            data: out,
        }
    }

    /// Sobel gradients (gx, gy), zero on the border.
    pub fn gradients(&self) -> (Vec<f32>, Vec<f32>) {
        let (w, h) = (self.width, self.height);
        let mut gx = vec![0.0; w * h];
        let mut gy = vec![0.0; w * h];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let p = |dx: isize, dy: isize| {
                    self.data[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
                };
                gx[y * w + x] =
                    (p(1, -1) + 2.0 * p(1, 0) + p(1, 1) - p(-1, -1) - 2.0 * p(-1, 0) - p(-1, 1))
                        * 0.125;
                gy[y * w + x] =
                    (p(-1, 1) + 2.0 * p(0, 1) + p(1, 1) - p(-1, -1) - 2.0 * p(0, -1) - p(1, -1))
                        * 0.125;
            }
        }
        (gx, gy)
    }
}
