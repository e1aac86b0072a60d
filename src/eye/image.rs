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
        self.blur_box(sigma, 0, 0, self.width, self.height)
    }

    /// The Gaussian blur inside the box `[x0, x1) x [y0, y1)` (clamped to the image), the
    /// same there as [`Gray::blur`] of the whole image, and zero outside it: the tracker
    /// needs it only around the pupil.
    pub fn blur_box(&self, sigma: f64, x0: usize, y0: usize, x1: usize, y1: usize) -> Gray {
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
        let (x1, y1) = (x1.min(w), y1.min(h));
        let mut out = vec![0.0f32; self.data.len()];
        if x0 >= x1 || y0 >= y1 {
            return Gray {
                width: w,
                height: h,
                data: out,
            };
        }
        let bw = x1 - x0;
        // Rows (those the columns will read too), each padded with its edge values, the
        // taps accumulated over the whole row so that the loop vectorises.
        let (ty0, ty1) = (y0.saturating_sub(r), (y1 + r).min(h));
        let mut tmp = vec![0.0f32; (ty1 - ty0) * bw];
        let mut padded = vec![0.0f32; bw + 2 * r];
        for y in ty0..ty1 {
            let row = &self.data[y * w..(y + 1) * w];
            // Source columns x0 - r .. x1 + r, edge values beyond the image.
            let (sx0, sx1) = (x0.saturating_sub(r), (x1 + r).min(w));
            let lead = r - (x0 - sx0);
            padded[..lead].fill(row[0]);
            padded[lead..lead + (sx1 - sx0)].copy_from_slice(&row[sx0..sx1]);
            padded[lead + (sx1 - sx0)..].fill(row[w - 1]);
            let o = &mut tmp[(y - ty0) * bw..(y - ty0 + 1) * bw];
            for (j, &kv) in k.iter().enumerate() {
                for (a, b) in o.iter_mut().zip(&padded[j..j + bw]) {
                    *a += kv * b;
                }
            }
        }
        // Columns: each output row accumulates whole rows (edge rows repeated).
        for y in y0..y1 {
            let o = &mut out[y * w + x0..y * w + x1];
            for (j, &kv) in k.iter().enumerate() {
                let yy = (y + j).saturating_sub(r).min(h - 1);
                for (a, b) in o.iter_mut().zip(&tmp[(yy - ty0) * bw..(yy - ty0 + 1) * bw]) {
                    *a += kv * b;
                }
            }
        }
        Gray {
            width: w,
            height: h,
            data: out,
        }
    }

    /// Sobel gradients inside the box `[x0, x1) x [y0, y1)`, kept one pixel off the border.
    pub fn gradients_box(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Gradients {
        let (w, h) = (self.width, self.height);
        let (x0, y0) = (x0.max(1), y0.max(1));
        let (x1, y1) = (x1.min(w - 1).max(x0), y1.min(h - 1).max(y0));
        let (bw, bh) = (x1 - x0, y1 - y0);
        let mut gx = vec![0.0; bw * bh];
        let mut gy = vec![0.0; bw * bh];
        for y in y0..y1 {
            for x in x0..x1 {
                let p = |dx: isize, dy: isize| {
                    self.data[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
                };
                let i = (y - y0) * bw + (x - x0);
                gx[i] =
                    (p(1, -1) + 2.0 * p(1, 0) + p(1, 1) - p(-1, -1) - 2.0 * p(-1, 0) - p(-1, 1))
                        * 0.125;
                gy[i] =
                    (p(-1, 1) + 2.0 * p(0, 1) + p(1, 1) - p(-1, -1) - 2.0 * p(0, -1) - p(1, -1))
                        * 0.125;
            }
        }
        Gradients {
            x0,
            y0,
            width: bw,
            height: bh,
            gx,
            gy,
        }
    }

    /// Sobel gradients (gx, gy) of the whole image, zero on the border.
    pub fn gradients(&self) -> (Vec<f32>, Vec<f32>) {
        let (w, h) = (self.width, self.height);
        let g = self.gradients_box(0, 0, w, h);
        let mut gx = vec![0.0; w * h];
        let mut gy = vec![0.0; w * h];
        for (row, y) in (g.y0..g.y0 + g.height).enumerate() {
            let (from, to) = (row * g.width, y * w + g.x0);
            gx[to..to + g.width].copy_from_slice(&g.gx[from..from + g.width]);
            gy[to..to + g.width].copy_from_slice(&g.gy[from..from + g.width]);
        }
        (gx, gy)
    }
}

/// Sobel gradients over a box of an image ([`Gray::gradients_box`]), in image coordinates.
#[derive(Clone, Debug)]
pub struct Gradients {
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub height: usize,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

impl Gradients {
    /// The gradient at pixel `(x, y)`; zero outside the box.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> (f32, f32) {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return (0.0, 0.0);
        }
        let i = (y - self.y0) * self.width + (x - self.x0);
        (self.gx[i], self.gy[i])
    }

    /// The gradient's magnitude at the pixel nearest `(x, y)`; zero outside the box.
    #[inline]
    pub fn mag_near(&self, x: f64, y: f64) -> f64 {
        if x < 0.0 || y < 0.0 {
            return 0.0;
        }
        let (gx, gy) = self.at(x.round() as usize, y.round() as usize);
        ((gx * gx + gy * gy) as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn noise(w: usize, h: usize, seed: u64) -> Gray {
        let mut rng = Rng::new(seed);
        Gray::new(w, h, (0..w * h).map(|_| rng.f64() as f32).collect()).expect("size")
    }

    #[test]
    fn blur_of_a_box_is_the_whole_blur_there() {
        let img = noise(61, 47, 3);
        for sigma in [0.6, 1.0, 3.5] {
            let all = img.blur(sigma);
            let part = img.blur_box(sigma, 5, 40, 30, 47);
            for y in 0..47 {
                for x in 0..61 {
                    let inside = (5..30).contains(&x) && y >= 40;
                    let want = if inside { all.at(x, y) } else { 0.0 };
                    assert!((part.at(x, y) - want).abs() < 1e-5, "{x},{y} sigma {sigma}");
                }
            }
            // A blurred constant stays constant, edges included.
            let flat = Gray::new(40, 40, vec![0.3; 1600])
                .expect("size")
                .blur(sigma);
            assert!(flat.data.iter().all(|v| (v - 0.3).abs() < 1e-5));
        }
    }

    #[test]
    fn gradients_of_a_box_are_the_whole_gradients_there() {
        let img = noise(50, 40, 4);
        let (gx, gy) = img.gradients();
        let g = img.gradients_box(0, 10, 20, 45);
        for y in 0..40 {
            for x in 0..50 {
                let inside = (1..20).contains(&x) && (10..39).contains(&y);
                let want = if inside {
                    (gx[y * 50 + x], gy[y * 50 + x])
                } else {
                    (0.0, 0.0)
                };
                assert_eq!(g.at(x, y), want, "{x},{y}");
            }
        }
        // The whole image's gradients are Sobel's inside and zero on the border.
        let p = |x: usize, y: usize| img.at(x, y);
        let (x, y) = (7, 5);
        let sx = (p(x + 1, y - 1) + 2.0 * p(x + 1, y) + p(x + 1, y + 1)
            - p(x - 1, y - 1)
            - 2.0 * p(x - 1, y)
            - p(x - 1, y + 1))
            * 0.125;
        assert!((gx[y * 50 + x] - sx).abs() < 1e-6);
        assert!((0..50).all(|x| gx[x] == 0.0 && gy[39 * 50 + x] == 0.0));
        assert!((0..40).all(|y| gx[y * 50] == 0.0 && gy[y * 50 + 49] == 0.0));
    }
}
