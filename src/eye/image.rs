//! Grey images in `f32` and the filters the tracker needs.

use std::path::Path;

#[derive(Clone, Debug)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    /// Row-major, finite (in [0, 1] from `from_u8` and `load`).
    pub data: Vec<f32>,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    #[error("{path}: cannot read the image: {message}")]
    Read { path: String, message: String },
    #[error("image is {width}x{height}; the tracker needs 32x32 to 4096x4096 pixels")]
    Size { width: usize, height: usize },
    #[error("pixel ({x}, {y}) is {value}; a grey image's pixels must be finite numbers")]
    NotFinite { x: usize, y: usize, value: f32 },
}

impl Gray {
    /// An image of `width` x `height` pixels (row-major): the size must suit the tracker
    /// and every pixel be finite (a NaN would pass every comparison the filters make).
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self, ImageError> {
        Self::check_size(width, height, data.len())?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(ImageError::NotFinite {
                x: i % width,
                y: i / width,
                value: data[i],
            });
        }
        Ok(Gray {
            width,
            height,
            data,
        })
    }

    fn check_size(width: usize, height: usize, len: usize) -> Result<(), ImageError> {
        if !(32..=4096).contains(&width) || !(32..=4096).contains(&height) || len != width * height
        {
            return Err(ImageError::Size { width, height });
        }
        Ok(())
    }

    /// A black image of any size (the filters' buffers; no size check).
    pub fn zeros(width: usize, height: usize) -> Self {
        Gray {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    pub fn from_u8(width: usize, height: usize, px: &[u8]) -> Result<Self, ImageError> {
        Self::check_size(width, height, px.len())?;
        Ok(Gray {
            width,
            height,
            data: px.iter().map(|&v| v as f32 / 255.0).collect(),
        })
    }

    /// The 8-bit grey levels (as a camera gives them), clamped to [0, 255].
    pub fn to_u8(&self) -> Vec<u8> {
        self.data
            .iter()
            .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            .collect()
    }

    /// Reads a PNG or JPEG (grey or colour, 8 or 16 bit) as grey. A JPEG cut short of
    /// its end is an error (the decoder would fill the rest with grey).
    pub fn load(path: &Path) -> Result<Self, ImageError> {
        let read_err = |message: String| ImageError::Read {
            path: path.display().to_string(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| read_err(e.to_string()))?;
        if !crate::io::jpeg_complete(&bytes) {
            return Err(read_err(
                "a JPEG cut short: no end-of-image marker (a truncated file?)".into(),
            ));
        }
        let img = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| read_err(e.to_string()))?
            .decode()
            .map_err(|e| read_err(e.to_string()))?;
        let g = img.to_luma32f();
        Self::new(g.width() as usize, g.height() as usize, g.into_raw())
            .map_err(|e| read_err(e.to_string()))
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample; clamps at the border.
    pub fn sample(&self, x: f64, y: f64) -> f32 {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        // Non-negative: truncation is the floor (`f64::floor` is a library call on the
        // baseline x86-64 target).
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let a = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let b = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        a * (1.0 - fy) + b * fy
    }

    /// Box-averaged downscale by an integer factor.
    pub fn downscale(&self, f: usize) -> Gray {
        self.downscale_with_moments(f).0
    }

    /// [`Gray::downscale`] and the whole image's [`Moments`], in one pass over it (the
    /// tracker needs both, and a 400x400 frame is read from memory once).
    pub fn downscale_with_moments(&self, f: usize) -> (Gray, Moments) {
        let (small, moments, _) = self.downscale_with_moments_rows(f);
        (small, moments)
    }

    /// [`Gray::downscale_with_moments`] and each row's largest value, from the same pass
    /// (the glint search then reads only the rows that reach its threshold).
    pub fn downscale_with_moments_rows(&self, f: usize) -> (Gray, Moments, Vec<f32>) {
        crate::wide::with_avx2(
            #[inline(always)]
            || self.downscale_with_moments_impl(f),
        )
    }

    /// The pixels of the box `[x0, x1) x [y0, y1)` (clamped to the image) as an image
    /// of their own.
    pub fn crop(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Gray {
        let (x1, y1) = (x1.min(self.width), y1.min(self.height));
        let (x0, y0) = (x0.min(x1), y0.min(y1));
        let mut data = Vec::with_capacity((x1 - x0) * (y1 - y0));
        for y in y0..y1 {
            data.extend_from_slice(&self.data[y * self.width + x0..y * self.width + x1]);
        }
        Gray {
            width: x1 - x0,
            height: y1 - y0,
            data,
        }
    }

    #[inline(always)]
    fn downscale_with_moments_impl(&self, f: usize) -> (Gray, Moments, Vec<f32>) {
        let f = f.max(1);
        let (w, h) = (self.width, self.height);
        let (sw, sh) = (w / f, h / f);
        let mut data = vec![0.0; sw * sh];
        let norm = 1.0 / (f * f) as f32;
        let mut acc = vec![0.0f32; w];
        let mut lanes = Lanes::default();
        let (mut s1, mut s2) = (0.0f64, 0.0f64);
        let mut row_max = Vec::with_capacity(h);
        for (y, row) in self.data.chunks_exact(w).enumerate() {
            let (a, b, top) = lanes.add_row(row);
            s1 += a;
            s2 += b;
            row_max.push(top);
            if y >= sh * f {
                continue;
            }
            if y % f == 0 {
                acc.copy_from_slice(row);
            } else {
                for (a, &v) in acc.iter_mut().zip(row) {
                    *a += v;
                }
            }
            if y % f == f - 1 {
                let out = &mut data[(y / f) * sw..(y / f + 1) * sw];
                // The tracker's factor (6) and those near it with a length known when
                // compiled: the blocks' sums are then independent of each other (the loop of
                // a length known only when it runs had waited on each addition). The same
                // order, so the same sums.
                match f {
                    4 => block_means::<4>(out, &acc, norm),
                    5 => block_means::<5>(out, &acc, norm),
                    6 => block_means::<6>(out, &acc, norm),
                    _ => {
                        for (d, c) in out.iter_mut().zip(acc.chunks_exact(f)) {
                            *d = c.iter().sum::<f32>() * norm;
                        }
                    }
                }
            }
        }
        let n = self.data.len().max(1) as f64;
        let mean = s1 / n;
        let moments = if s1.is_nan() || s2.is_nan() {
            Moments {
                mean: f64::NAN,
                std: f64::NAN,
                lo: f32::NAN,
                hi: f32::NAN,
            }
        } else {
            Moments {
                mean,
                std: (s2 / n - mean * mean).max(0.0).sqrt(),
                lo: lanes.lo.iter().copied().fold(f32::INFINITY, f32::min),
                hi: lanes.hi.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            }
        };
        let small = Gray {
            width: sw,
            height: sh,
            data,
        };
        (small, moments, row_max)
    }

    /// Separable Gaussian blur.
    pub fn blur(&self, sigma: f64) -> Gray {
        self.blur_box(sigma, 0, 0, self.width, self.height)
    }

    /// The Gaussian blur inside the box `[x0, x1) x [y0, y1)` (clamped to the image), the
    /// same there as [`Gray::blur`] of the whole image, and zero outside it: the tracker
    /// needs it only around the pupil.
    pub fn blur_box(&self, sigma: f64, x0: usize, y0: usize, x1: usize, y1: usize) -> Gray {
        let mut out = Gray::zeros(self.width, self.height);
        self.blur_box_into(sigma, [x0, y0, x1, y1], &mut out);
        out
    }

    /// [`Gray::blur_box`] of the box `[x0, y0, x1, y1]` written into `out` (an image of
    /// this one's size), whose other pixels are left as they are: the tracker widens
    /// the blurred box when the pupil needs it.
    pub fn blur_box_into(&self, sigma: f64, bx: [usize; 4], out: &mut Gray) {
        crate::wide::with_avx2(
            #[inline(always)]
            || self.blur_box_into_impl(sigma, bx, out),
        )
    }

    #[inline(always)]
    fn blur_box_into_impl(&self, sigma: f64, [x0, y0, x1, y1]: [usize; 4], out: &mut Gray) {
        assert!(
            out.width == self.width && out.height == self.height,
            "blur_box_into: a {}x{} output for a {}x{} image",
            out.width,
            out.height,
            self.width,
            self.height
        );
        // A sigma of zero (or below, or NaN) leaves the image as it is: one tap of 1, the
        // limit of the kernel, not 0 / 0.
        let r = (3.0 * sigma).ceil().max(0.0) as usize;
        let k: Vec<f32> = (0..=2 * r)
            .map(|i| {
                let d = i as f64 - r as f64;
                (-(d * d) / (2.0 * sigma * sigma)).exp() as f32
            })
            .collect();
        let ks: f32 = k.iter().sum();
        let k: Vec<f32> = if r == 0 {
            vec![1.0]
        } else {
            k.iter().map(|v| v / ks).collect()
        };
        let (w, h) = (self.width, self.height);
        let (x1, y1) = (x1.min(w), y1.min(h));
        if x0 >= x1 || y0 >= y1 {
            return;
        }
        let bw = x1 - x0;
        // Sixteen outputs at a time, their sums over the taps held in registers (the taps
        // in order, as a plain sum would take them); rows padded to a whole number of
        // such blocks.
        const L: usize = 16;
        let bwp = bw.div_ceil(L) * L;
        // Rows (those the columns will read too), each padded with its edge values.
        let (ty0, ty1) = (y0.saturating_sub(r), (y1 + r).min(h));
        let mut tmp = vec![0.0f32; (ty1 - ty0) * bwp];
        let mut padded = vec![0.0f32; bwp + 2 * r];
        for y in ty0..ty1 {
            let row = &self.data[y * w..(y + 1) * w];
            // Source columns x0 - r .. x0 + bwp + r, edge values beyond the image; the row
            // itself where it reaches that far.
            let src = if x0 >= r && x0 + bwp + r <= w {
                &row[x0 - r..x0 + bwp + r]
            } else {
                let (sx0, sx1) = (x0.saturating_sub(r), (x1 + r).min(w));
                let lead = r - (x0 - sx0);
                padded[..lead].fill(row[0]);
                padded[lead..lead + (sx1 - sx0)].copy_from_slice(&row[sx0..sx1]);
                padded[lead + (sx1 - sx0)..].fill(row[w - 1]);
                &padded[..]
            };
            let o = &mut tmp[(y - ty0) * bwp..(y - ty0 + 1) * bwp];
            for (c, block) in o.chunks_exact_mut(L).enumerate() {
                let mut acc = [0.0f32; L];
                for (j, &kv) in k.iter().enumerate() {
                    let src = &src[c * L + j..c * L + j + L];
                    for (a, &b) in acc.iter_mut().zip(src) {
                        *a += kv * b;
                    }
                }
                block.copy_from_slice(&acc);
            }
        }
        // Columns: each output row sums whole rows (edge rows repeated).
        let mut rows = vec![0usize; k.len()];
        for y in y0..y1 {
            for (j, row) in rows.iter_mut().enumerate() {
                *row = ((y + j).saturating_sub(r).min(h - 1) - ty0) * bwp;
            }
            // Whole blocks, then the last part of one (a copy of a known length is a
            // store, of another length a call).
            let o = &mut out.data[y * w + x0..y * w + x1];
            let mut blocks = o.chunks_exact_mut(L);
            for (c, block) in (&mut blocks).enumerate() {
                block.copy_from_slice(&column_sums::<L>(&k, &rows, &tmp, c * L));
            }
            let rest = blocks.into_remainder();
            if !rest.is_empty() {
                let n = rest.len();
                rest.copy_from_slice(&column_sums::<L>(&k, &rows, &tmp, bw / L * L)[..n]);
            }
        }
    }

    /// Sobel gradients inside the box `[x0, x1) x [y0, y1)`, kept one pixel off the border.
    pub fn gradients_box(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Gradients {
        crate::wide::with_avx2(
            #[inline(always)]
            || self.gradients_box_impl(x0, y0, x1, y1),
        )
    }

    #[inline(always)]
    fn gradients_box_impl(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Gradients {
        let (w, h) = (self.width, self.height);
        let (x0, y0) = (x0.max(1), y0.max(1));
        let (x1, y1) = (x1.min(w - 1).max(x0), y1.min(h - 1).max(y0));
        let (bw, bh) = (x1 - x0, y1 - y0);
        let (mut gx, mut gy, mut mag) =
            (vec![0.0; bw * bh], vec![0.0; bw * bh], vec![0.0; bw * bh]);
        if bw > 0 {
            let rows = gx
                .chunks_exact_mut(bw)
                .zip(gy.chunks_exact_mut(bw))
                .zip(mag.chunks_exact_mut(bw));
            for (y, ((ox, oy), om)) in (y0..y1).zip(rows) {
                // The rows above, at and below, each from a column before the box to one
                // after it, as slices of the box's width (so that the loop vectorises).
                let cols = |r: usize, d: usize| &self.data[r * w + x0 + d - 1..][..bw];
                let (al, am, ar) = (cols(y - 1, 0), cols(y - 1, 1), cols(y - 1, 2));
                let (bl, br) = (cols(y, 0), cols(y, 2));
                let (cl, cm, cr) = (cols(y + 1, 0), cols(y + 1, 1), cols(y + 1, 2));
                for i in 0..bw {
                    // The same sums in the same order as pixel by pixel.
                    let sx = (ar[i] + 2.0 * br[i] + cr[i] - al[i] - 2.0 * bl[i] - cl[i]) * 0.125;
                    let sy = (cl[i] + 2.0 * cm[i] + cr[i] - al[i] - 2.0 * am[i] - ar[i]) * 0.125;
                    (ox[i], oy[i], om[i]) = (sx, sy, (sx * sx + sy * sy).sqrt());
                }
            }
        }
        Gradients {
            x0,
            y0,
            width: bw,
            height: bh,
            gx,
            gy,
            mag,
        }
    }
}

/// Each block of `N` of `acc`'s values summed in order, times `norm`, into `out`.
#[inline(always)]
fn block_means<const N: usize>(out: &mut [f32], acc: &[f32], norm: f32) {
    for (d, c) in out.iter_mut().zip(acc.chunks_exact(N)) {
        let c: &[f32; N] = c.try_into().expect("a chunk of N");
        *d = c[1..].iter().fold(c[0], |s, &v| s + v) * norm;
    }
}

/// The sums over the taps `k` of `N` columns from `at` on of the rows starting at `rows`
/// in `tmp`, the taps in order. Inlined into its caller, so that it is compiled for AVX2
/// with it (see [`crate::wide`]): a closure called twice had been compiled apart.
#[inline(always)]
fn column_sums<const N: usize>(k: &[f32], rows: &[usize], tmp: &[f32], at: usize) -> [f32; N] {
    let mut acc = [0.0f32; N];
    for (&kv, &row) in k.iter().zip(rows) {
        let src = &tmp[row + at..row + at + N];
        for (a, &b) in acc.iter_mut().zip(src) {
            *a += kv * b;
        }
    }
    acc
}

/// The mean, standard deviation and range of an image's values (all NaN when any value
/// is).
#[derive(Clone, Copy, Debug)]
pub struct Moments {
    pub mean: f64,
    pub std: f64,
    pub lo: f32,
    pub hi: f32,
}

/// Running minima and maxima in eight `f32` lanes, which vectorise (each row's sums are
/// returned by [`Lanes::add_row`]).
struct Lanes {
    lo: [f32; 8],
    hi: [f32; 8],
}

impl Default for Lanes {
    fn default() -> Self {
        Lanes {
            lo: [f32::INFINITY; 8],
            hi: [f32::NEG_INFINITY; 8],
        }
    }
}

impl Lanes {
    /// Takes in a row's minimum and maximum and returns its sum and sum of squares (in
    /// `f64`, so that a whole image's sums keep their precision) and its maximum. Not
    /// inlined: inside a larger loop the compiler stopped vectorising it.
    #[inline(never)]
    fn add_row(&mut self, row: &[f32]) -> (f64, f64, f32) {
        crate::wide::with_avx2(
            #[inline(always)]
            || self.add_row_impl(row),
        )
    }

    #[inline(always)]
    fn add_row_impl(&mut self, row: &[f32]) -> (f64, f64, f32) {
        // Four sets of eight lanes, so that the additions do not wait on each other.
        const N: usize = 32;
        let (mut a, mut b) = ([0.0f32; N], [0.0f32; N]);
        let (mut low, mut top) = ([f32::INFINITY; N], [f32::NEG_INFINITY; N]);
        let mut chunks = row.chunks_exact(N);
        for c in &mut chunks {
            for k in 0..N {
                a[k] += c[k];
                b[k] += c[k] * c[k];
                low[k] = if c[k] < low[k] { c[k] } else { low[k] };
                top[k] = if c[k] > top[k] { c[k] } else { top[k] };
            }
        }
        for (k, &v) in chunks.remainder().iter().enumerate() {
            a[k] += v;
            b[k] += v * v;
            low[k] = low[k].min(v);
            top[k] = top[k].max(v);
        }
        // The four sets folded lane by lane, then the eight lanes.
        let (mut lo8, mut hi8, mut a8, mut b8) =
            ([0.0f32; 8], [0.0f32; 8], [0.0f32; 8], [0.0f32; 8]);
        for l in 0..8 {
            lo8[l] = low[l].min(low[l + 8]).min(low[l + 16].min(low[l + 24]));
            hi8[l] = top[l].max(top[l + 8]).max(top[l + 16].max(top[l + 24]));
            a8[l] = (a[l] + a[l + 8]) + (a[l + 16] + a[l + 24]);
            b8[l] = (b[l] + b[l + 8]) + (b[l + 16] + b[l + 24]);
        }
        let mut row_top = f32::NEG_INFINITY;
        for l in 0..8 {
            self.lo[l] = self.lo[l].min(lo8[l]);
            self.hi[l] = self.hi[l].max(hi8[l]);
            row_top = row_top.max(hi8[l]);
        }
        let sum = |v: [f32; 8]| v.iter().map(|&x| x as f64).sum::<f64>();
        (sum(a8), sum(b8), row_top)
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
    mag: Vec<f32>,
}

impl Gradients {
    /// The box's x and y gradients and their magnitudes, row-major.
    pub fn parts(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.gx, &self.gy, &self.mag)
    }

    /// The gradient at pixel `(x, y)`; zero outside the box.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> (f32, f32) {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return (0.0, 0.0);
        }
        let i = (y - self.y0) * self.width + (x - self.x0);
        (self.gx[i], self.gy[i])
    }

    /// The gradient's magnitude at pixel `(x, y)`; zero outside the box.
    #[inline]
    pub fn mag(&self, x: usize, y: usize) -> f32 {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return 0.0;
        }
        self.mag[(y - self.y0) * self.width + (x - self.x0)]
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
    fn eight_bit_levels_go_through_unchanged_and_out_of_range_values_clamp() {
        let px: Vec<u8> = (0..32 * 32).map(|i| (i % 256) as u8).collect();
        assert_eq!(Gray::from_u8(32, 32, &px).expect("size").to_u8(), px);
        let mut g = Gray::zeros(2, 1);
        g.data = vec![-0.2, 1.3];
        assert_eq!(g.to_u8(), [0, 255]);
    }

    #[test]
    fn an_image_of_a_wrong_size_or_with_a_pixel_not_a_number_is_refused() {
        for (w, h, len) in [(31, 40, 31 * 40), (40, 40, 40 * 39), (5000, 32, 5000 * 32)] {
            let e = Gray::new(w, h, vec![0.5; len]).unwrap_err();
            assert!(matches!(e, ImageError::Size { .. }), "{e}");
            assert!(Gray::from_u8(w, h, &vec![0; len]).is_err());
        }
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut px = vec![0.5; 40 * 36];
            px[3 * 40 + 7] = bad;
            let e = Gray::new(40, 36, px).unwrap_err();
            assert!(
                e.to_string().starts_with("pixel (7, 3) is") && e.to_string().contains("finite"),
                "{e}"
            );
        }
        let g = Gray::from_u8(40, 36, &vec![255; 40 * 36]).expect("a valid image");
        assert!(g.data.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn blur_of_a_box_is_the_whole_blur_there() {
        let img = noise(61, 47, 3);
        for sigma in [0.6, 1.0, 3.5] {
            let all = img.blur(sigma);
            // The whole blur against the convolution written out: normalised taps to
            // 3 sigma, edge pixels repeated.
            let r = (3.0 * sigma).ceil() as isize;
            let tap = |d: isize| (-((d * d) as f64) / (2.0 * sigma * sigma)).exp();
            let norm: f64 = (-r..=r).map(tap).sum();
            let px = |x: isize, y: isize| img.at(x.clamp(0, 60) as usize, y.clamp(0, 46) as usize);
            for (x, y) in [(0, 0), (3, 20), (30, 23), (59, 46), (60, 1)] {
                let v: f64 = (-r..=r)
                    .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
                    .map(|(dx, dy)| tap(dx) * tap(dy) * px(x + dx, y + dy) as f64)
                    .sum::<f64>()
                    / (norm * norm);
                let got = all.at(x as usize, y as usize) as f64;
                assert!(
                    (got - v).abs() < 1e-5,
                    "{x},{y} sigma {sigma}: {got} vs {v}"
                );
            }
            let part = img.blur_box(sigma, 5, 40, 30, 47);
            // Into an image: the box is written and the rest left as it was.
            let mut into = Gray::new(61, 47, vec![7.0; 61 * 47]).expect("size");
            img.blur_box_into(sigma, [5, 40, 30, 47], &mut into);
            for y in 0..47 {
                for x in 0..61 {
                    let inside = (5..30).contains(&x) && y >= 40;
                    let want = if inside { all.at(x, y) } else { 0.0 };
                    assert!((part.at(x, y) - want).abs() < 1e-5, "{x},{y} sigma {sigma}");
                    let kept = if inside { want } else { 7.0 };
                    assert!((into.at(x, y) - kept).abs() < 1e-5, "{x},{y} sigma {sigma}");
                }
            }
            // A box a whole number of blocks wide (32 px), read in place where the
            // kernel allows.
            let wide = img.blur_box(sigma, 12, 3, 44, 9);
            for y in 3..9 {
                for x in 12..44 {
                    assert!(
                        (wide.at(x, y) - all.at(x, y)).abs() < 1e-5,
                        "{x},{y} {sigma}"
                    );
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
    fn a_kernel_wider_than_the_image_and_a_zero_sigma_are_handled() {
        // Sigma 5 on a 3x3 image (as the coarse stage's widest kernel on the downscale of
        // a small image): edge pixels repeated, so a constant stays constant and a ramp
        // keeps its mean column in the middle.
        let three = |v: [f32; 9]| Gray {
            width: 3,
            height: 3,
            data: v.to_vec(),
        };
        let flat = three([0.4; 9]).blur(5.0);
        assert!(flat.data.iter().all(|v| (v - 0.4).abs() < 1e-6));
        let b = three([0.0, 0.5, 1.0, 0.0, 0.5, 1.0, 0.0, 0.5, 1.0]).blur(5.0);
        assert!((b.at(1, 1) - 0.5).abs() < 1e-6 && b.at(0, 1) < 0.5 && b.at(2, 1) > 0.5);
        // Sigma 0 (and NaN) leave the image as it is, not NaN.
        let img = noise(40, 33, 4);
        for sigma in [0.0, -1.0, f64::NAN] {
            assert_eq!(img.blur(sigma).data, img.data, "sigma {sigma}");
        }
    }

    #[test]
    fn the_downscale_and_the_moments_are_those_computed_directly() {
        let img = noise(61, 47, 8);
        // A factor with no loop of its own.
        let three = img.downscale(3);
        assert_eq!((three.width, three.height), (20, 15));
        for (x, y) in [(0, 0), (7, 4), (19, 14)] {
            let s: f32 = (0..9).map(|k| img.at(3 * x + k % 3, 3 * y + k / 3)).sum();
            assert!((three.at(x, y) - s / 9.0).abs() < 1e-6, "{x},{y}");
        }
        // And the factors with loops of their own (the tracker's 6 among them).
        for (f, w, h) in [(4, 15, 11), (5, 12, 9), (6, 10, 7)] {
            let small = img.downscale(f);
            assert_eq!((small.width, small.height), (w, h));
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0.0;
                    for dy in 0..f {
                        for dx in 0..f {
                            s += img.at(f * x + dx, f * y + dy);
                        }
                    }
                    let mean = s / (f * f) as f32;
                    assert!((small.at(x, y) - mean).abs() < 1e-6, "{f}: {x},{y}");
                }
            }
        }
        let (_, m, rows) = img.downscale_with_moments_rows(4);
        for (y, &top) in rows.iter().enumerate() {
            let row = &img.data[y * 61..(y + 1) * 61];
            assert_eq!(
                top,
                row.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                "row {y}"
            );
        }
        assert_eq!(rows.len(), 47);
        let n = img.data.len() as f64;
        let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = img
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        // Each row is summed in `f32` (within a few 1e-9 here), the rows in `f64`.
        assert!((m.mean - mean).abs() < 1e-8 && (m.std - var.sqrt()).abs() < 1e-6);
        let lo = img.data.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = img.data.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!((m.lo, m.hi), (lo, hi));
        // One NaN makes all of them NaN.
        let mut bad = img.clone();
        bad.data[100] = f32::NAN;
        let (_, m) = bad.downscale_with_moments(4);
        assert!(m.mean.is_nan() && m.std.is_nan() && m.lo.is_nan() && m.hi.is_nan());
    }

    #[test]
    fn a_crop_holds_the_boxs_pixels_and_stops_at_the_edge() {
        let img = noise(50, 40, 5);
        let c = img.crop(10, 30, 70, 35);
        assert_eq!((c.width, c.height), (40, 5));
        for y in 0..5 {
            for x in 0..40 {
                assert_eq!(c.at(x, y), img.at(x + 10, y + 30));
            }
        }
        let empty = img.crop(60, 10, 80, 20);
        assert_eq!((empty.width, empty.height, empty.data.len()), (0, 10, 0));
    }

    #[test]
    fn gradients_of_a_box_are_sobel_inside_it_and_zero_outside() {
        let img = noise(50, 40, 4);
        let p = |x: usize, y: usize| img.at(x, y);
        let sobel = |x: usize, y: usize| {
            let gx = (p(x + 1, y - 1) + 2.0 * p(x + 1, y) + p(x + 1, y + 1)
                - p(x - 1, y - 1)
                - 2.0 * p(x - 1, y)
                - p(x - 1, y + 1))
                * 0.125;
            let gy = (p(x - 1, y + 1) + 2.0 * p(x, y + 1) + p(x + 1, y + 1)
                - p(x - 1, y - 1)
                - 2.0 * p(x, y - 1)
                - p(x + 1, y - 1))
                * 0.125;
            (gx, gy)
        };
        // The box is kept one pixel off the border: x 1..20, y 10..39.
        let g = img.gradients_box(0, 10, 20, 45);
        for y in 0..40 {
            for x in 0..50 {
                let inside = (1..20).contains(&x) && (10..39).contains(&y);
                let (gx, gy) = g.at(x, y);
                let (wx, wy) = if inside { sobel(x, y) } else { (0.0, 0.0) };
                assert!((gx - wx).abs() < 1e-6 && (gy - wy).abs() < 1e-6, "{x},{y}");
                assert!((g.mag(x, y) - wx.hypot(wy)).abs() < 1e-6, "{x},{y}");
            }
        }
    }
}
