//! Grasp datasets on disk: the Cornell layout (`pcdXXXXr.png`, depth, `pcdXXXXcpos.txt`,
//! `pcdXXXXcneg.txt`) and Jacquard's (`*_RGB.png`, `*_perfect_depth.tiff`, `*_grasps.txt`),
//! read and written by the same code, so a user with the real datasets trains and evaluates
//! with the commands that make and use ours.
//!
//! Cornell depth: the real dataset ships it as an ASCII PCD (`pcdXXXX.txt`, fields `x y z
//! rgb index`, `index` = row * 640 + column); we read that and also a 16-bit PNG of
//! millimetres (`pcdXXXXd.png`), which the twin's writer produces (and the PCD on request).
//! Jacquard angles are degrees counter-clockwise as the image is displayed, opening and jaw
//! in pixels; its depth is a float TIFF in metres.
//!
//! Splits: `splits.json` in the dataset root lists the validation images of the image-wise
//! and the object-wise split; without it, every fifth image (image-wise) and every fifth
//! object (object-wise, objects being Jacquard's folders or Cornell's runs of ten images) is
//! held out. `splits.json` may also name each image's object (`targets`, written by the
//! twin), which then sets the entries' `object`, by which grasp-eval scores each object
//! (`by_object`); a build from before `targets` refuses such a file (unknown field).

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::rect::GraspRect;

/// One labelled RGB-D image.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub name: String,
    pub width: usize,
    pub height: usize,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Metres along the optical axis; 0 where the sensor has no value.
    pub depth_m: Vec<f32>,
    /// Graspable rectangles, grouped by object with the image's target object first.
    pub pos: Vec<GraspRect>,
    /// Rectangles labelled as failing grasps.
    pub neg: Vec<GraspRect>,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error("{path}:{line}: {reason}")]
    Line {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{path}: no Cornell (pcd*cpos.txt) or Jacquard (*_grasps.txt) images found")]
    Empty { path: PathBuf },
    #[error(transparent)]
    Write(#[from] crate::io::WriteError),
}

fn file_err(path: &Path, reason: impl ToString) -> DataError {
    DataError::File {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// The on-disk layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Cornell,
    Jacquard,
}

// ---------------------------------------------------------------- Cornell

/// Parses a Cornell rectangle file: four `x y` lines per rectangle; rectangles with a NaN
/// are skipped, as in the dataset's own tools.
pub fn read_cornell_rects(path: &Path) -> Result<Vec<GraspRect>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    let mut pts = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<&str> = line.split_whitespace().collect();
        let parse = |s: &str| -> Result<f64, DataError> {
            s.parse::<f64>().map_err(|_| DataError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!("`{s}` is not a number"),
            })
        };
        if v.len() != 2 {
            return Err(DataError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!("expected `x y`, found {} fields", v.len()),
            });
        }
        pts.push([parse(v[0])?, parse(v[1])?]);
    }
    if pts.len() % 4 != 0 {
        return Err(file_err(
            path,
            format!("{} points is not a multiple of four", pts.len()),
        ));
    }
    Ok(pts
        .chunks(4)
        .filter_map(|c| GraspRect::from_corners(&[c[0], c[1], c[2], c[3]]))
        .collect())
}

fn cornell_rects_text(rects: &[GraspRect]) -> String {
    let mut s = String::new();
    for r in rects {
        for p in r.corners() {
            s.push_str(&format!("{:.3} {:.3}\n", p[0], p[1]));
        }
    }
    s
}

/// Reads depth (metres) from a Cornell ASCII PCD. Values larger than 10 are taken to be
/// millimetres.
pub fn read_pcd_depth(path: &Path, width: usize, height: usize) -> Result<Vec<f32>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    let mut lines = text.lines().enumerate();
    let mut fields: Vec<String> = Vec::new();
    for (i, line) in lines.by_ref() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("FIELDS") => fields = it.map(str::to_string).collect(),
            Some("DATA") => {
                if it.next() != Some("ascii") {
                    return Err(DataError::Line {
                        path: path.to_path_buf(),
                        line: i + 1,
                        reason: "only ASCII PCD data is supported".into(),
                    });
                }
                break;
            }
            _ => {}
        }
    }
    let zi = fields.iter().position(|f| f == "z");
    let ii = fields.iter().position(|f| f == "index");
    let (Some(zi), Some(ii)) = (zi, ii) else {
        return Err(file_err(path, "the FIELDS line must name `z` and `index`"));
    };
    let mut depth = vec![0f32; width * height];
    let mut values = Vec::new();
    for (i, line) in lines {
        let v: Vec<&str> = line.split_whitespace().collect();
        if v.is_empty() {
            continue;
        }
        let bad = |reason: String| DataError::Line {
            path: path.to_path_buf(),
            line: i + 1,
            reason,
        };
        if v.len() != fields.len() {
            return Err(bad(format!(
                "{} values for {} fields",
                v.len(),
                fields.len()
            )));
        }
        let z: f32 = v[zi]
            .parse()
            .map_err(|_| bad(format!("z `{}` is not a number", v[zi])))?;
        let idx: f64 = v[ii]
            .parse()
            .map_err(|_| bad(format!("index `{}` is not a number", v[ii])))?;
        if !(idx >= 0.0 && (idx as usize) < width * height) {
            return Err(bad(format!(
                "index {idx} is outside a {width}x{height} image"
            )));
        }
        values.push((idx as usize, z));
    }
    let mut zs: Vec<f32> = values
        .iter()
        .map(|v| v.1)
        .filter(|z| z.is_finite())
        .collect();
    zs.sort_by(f32::total_cmp);
    let scale = if zs.get(zs.len() / 2).copied().unwrap_or(0.0) > 10.0 {
        1e-3
    } else {
        1.0
    };
    for (idx, z) in values {
        if z.is_finite() && z > 0.0 {
            depth[idx] = z * scale;
        }
    }
    Ok(depth)
}

fn pcd_text(s: &Sample) -> String {
    let valid = s.depth_m.iter().filter(|d| **d > 0.0).count();
    let mut out = format!(
        "# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH {valid}\nHEIGHT 1\nPOINTS {valid}\nDATA ascii\n"
    );
    for (i, &d) in s.depth_m.iter().enumerate() {
        if d > 0.0 {
            let (r, g, b) = (s.rgb[3 * i], s.rgb[3 * i + 1], s.rgb[3 * i + 2]);
            let rgb = f32::from_bits(((r as u32) << 16) | ((g as u32) << 8) | b as u32);
            // x and y are not used by the loaders; z in millimetres as in Cornell.
            out.push_str(&format!("0 0 {:.2} {:e} {i}\n", d * 1000.0, rgb));
        }
    }
    out
}

fn png_rgb(s: &Sample) -> Result<Vec<u8>, DataError> {
    let img = image::RgbImage::from_raw(s.width as u32, s.height as u32, s.rgb.clone())
        .ok_or_else(|| file_err(Path::new(&s.name), "rgb buffer does not match the size"))?;
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| file_err(Path::new(&s.name), e))?;
    Ok(buf.into_inner())
}

fn png_depth_mm(s: &Sample) -> Result<Vec<u8>, DataError> {
    let mm: Vec<u16> = s
        .depth_m
        .iter()
        .map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16)
        .collect();
    let img =
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(s.width as u32, s.height as u32, mm)
            .ok_or_else(|| file_err(Path::new(&s.name), "depth buffer does not match the size"))?;
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| file_err(Path::new(&s.name), e))?;
    Ok(buf.into_inner())
}

/// Writes `s` as Cornell image `index` in `dir`; `with_pcd` also writes the ASCII PCD.
pub fn write_cornell(
    dir: &Path,
    index: usize,
    s: &Sample,
    with_pcd: bool,
) -> Result<Vec<PathBuf>, DataError> {
    let stem = dir.join(format!("pcd{index:04}"));
    let p = |suffix: &str| PathBuf::from(format!("{}{suffix}", stem.display()));
    let mut written = vec![p("r.png"), p("d.png"), p("cpos.txt"), p("cneg.txt")];
    crate::io::write_atomic(&written[0], &png_rgb(s)?)?;
    crate::io::write_atomic(&written[1], &png_depth_mm(s)?)?;
    crate::io::write_atomic(&written[2], cornell_rects_text(&s.pos).as_bytes())?;
    crate::io::write_atomic(&written[3], cornell_rects_text(&s.neg).as_bytes())?;
    if with_pcd {
        written.push(p(".txt"));
        crate::io::write_atomic(&written[4], pcd_text(s).as_bytes())?;
    }
    Ok(written)
}

/// The smallest image side a grasp dataset may hold (the network's smallest crop).
const MIN_SIDE_PX: u32 = 16;

fn load_rgb(path: &Path) -> Result<(usize, usize, Vec<u8>), DataError> {
    let img = image::open(path).map_err(|e| file_err(path, e))?.to_rgb8();
    if img.width() < MIN_SIDE_PX || img.height() < MIN_SIDE_PX {
        return Err(file_err(
            path,
            format!(
                "the image is {}x{}: each side must be at least {MIN_SIDE_PX} pixels",
                img.width(),
                img.height()
            ),
        ));
    }
    Ok((img.width() as usize, img.height() as usize, img.into_raw()))
}

/// A 16-bit greyscale PNG of millimetres, the size of the colour image `colour` (w x h).
fn load_depth_png(path: &Path, colour: &Path, w: usize, h: usize) -> Result<Vec<f32>, DataError> {
    let img = image::open(path).map_err(|e| file_err(path, e))?;
    if img.color() != image::ColorType::L16 {
        return Err(file_err(
            path,
            format!(
                "depth must be a 16-bit greyscale PNG of millimetres, not {:?} (an 8-bit image would be read as wrong depths)",
                img.color()
            ),
        ));
    }
    if img.width() as usize != w || img.height() as usize != h {
        return Err(file_err(
            path,
            format!(
                "depth is {}x{}, but the colour image {} is {w}x{h}",
                img.width(),
                img.height(),
                colour.display()
            ),
        ));
    }
    Ok(img
        .to_luma16()
        .into_raw()
        .into_iter()
        .map(|v| v as f32 / 1000.0)
        .collect())
}

// ---------------------------------------------------------------- Jacquard

/// Parses `x;y;theta_deg;opening;jaw` lines.
pub fn read_jacquard_grasps(path: &Path) -> Result<Vec<GraspRect>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(';')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| DataError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!("expected `x;y;theta;opening;jaw`, found `{line}`"),
            })?;
        if v.len() != 5 {
            return Err(DataError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!("expected 5 fields, found {}", v.len()),
            });
        }
        if !v.iter().all(|x| x.is_finite()) || v[3] <= 0.0 || v[4] <= 0.0 {
            return Err(DataError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!(
                    "`{line}`: the numbers must be finite, the opening and the jaw positive"
                ),
            });
        }
        out.push(GraspRect::new(v[0], v[1], -v[2].to_radians(), v[3], v[4]));
    }
    Ok(out)
}

fn jacquard_text(rects: &[GraspRect]) -> String {
    rects
        .iter()
        .map(|r| {
            format!(
                "{:.3};{:.3};{:.3};{:.3};{:.3}\n",
                r.x,
                r.y,
                -r.angle_rad.to_degrees(),
                r.width_px,
                r.jaw_px
            )
        })
        .collect()
}

fn tiff_f32(w: usize, h: usize, data: &[f32], name: &Path) -> Result<Vec<u8>, DataError> {
    let mut buf = Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut buf).map_err(|e| file_err(name, e))?;
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(w as u32, h as u32, data)
        .map_err(|e| file_err(name, e))?;
    Ok(buf.into_inner())
}

/// Reads a single-channel float TIFF.
pub fn read_tiff_f32(path: &Path) -> Result<(usize, usize, Vec<f32>), DataError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e))?;
    let mut dec = tiff::decoder::Decoder::new(Cursor::new(bytes)).map_err(|e| file_err(path, e))?;
    let (w, h) = dec.dimensions().map_err(|e| file_err(path, e))?;
    match dec.read_image().map_err(|e| file_err(path, e))? {
        tiff::decoder::DecodingResult::F32(v) if v.len() == (w * h) as usize => {
            Ok((w as usize, h as usize, v))
        }
        _ => Err(file_err(path, "expected one 32-bit float channel")),
    }
}

/// Writes `s` in Jacquard's layout as `dir/<name>_*`.
pub fn write_jacquard(dir: &Path, s: &Sample) -> Result<Vec<PathBuf>, DataError> {
    let p = |suffix: &str| dir.join(format!("{}_{suffix}", s.name));
    let written = vec![p("RGB.png"), p("perfect_depth.tiff"), p("grasps.txt")];
    crate::io::write_atomic(&written[0], &png_rgb(s)?)?;
    crate::io::write_atomic(
        &written[1],
        &tiff_f32(s.width, s.height, &s.depth_m, &written[1])?,
    )?;
    crate::io::write_atomic(&written[2], jacquard_text(&s.pos).as_bytes())?;
    Ok(written)
}

// ---------------------------------------------------------------- datasets

/// One image of a dataset, not yet loaded.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub name: String,
    /// The image's object: its target where `splits.json` names it (the twin's writer
    /// does), else Jacquard's object or, for Cornell, a run of ten images. Without a
    /// `splits.json` the default object-wise split groups by it; grasp-eval's `by_object`
    /// always does.
    pub object: String,
    pub format: Format,
    /// Cornell: the `pcdXXXX` stem; Jacquard: the `<name>_` stem.
    pub stem: PathBuf,
}

impl Entry {
    pub fn load(&self) -> Result<Sample, DataError> {
        let s = self.stem.display().to_string();
        match self.format {
            Format::Cornell => {
                let rpng = PathBuf::from(format!("{s}r.png"));
                let (w, h, rgb) = load_rgb(&rpng)?;
                let dpng = PathBuf::from(format!("{s}d.png"));
                let pcd = PathBuf::from(format!("{s}.txt"));
                let depth_m = if dpng.exists() {
                    load_depth_png(&dpng, &rpng, w, h)?
                } else if pcd.exists() {
                    read_pcd_depth(&pcd, w, h)?
                } else {
                    return Err(file_err(
                        &dpng,
                        format!(
                            "no depth: neither it nor {} (Cornell's point cloud) is there",
                            pcd.display()
                        ),
                    ));
                };
                let pos = read_cornell_rects(Path::new(&format!("{s}cpos.txt")))?;
                let negp = PathBuf::from(format!("{s}cneg.txt"));
                let neg = if negp.exists() {
                    read_cornell_rects(&negp)?
                } else {
                    Vec::new()
                };
                Ok(Sample {
                    name: self.name.clone(),
                    width: w,
                    height: h,
                    rgb,
                    depth_m,
                    pos,
                    neg,
                })
            }
            Format::Jacquard => {
                let rgb_path = PathBuf::from(format!("{s}RGB.png"));
                let (w, h, rgb) = load_rgb(&rgb_path)?;
                let dp = PathBuf::from(format!("{s}perfect_depth.tiff"));
                let (dw, dh, depth_m) = read_tiff_f32(&dp)?;
                if (dw, dh) != (w, h) {
                    return Err(file_err(
                        &dp,
                        format!(
                            "depth is {dw}x{dh}, but the colour image {} is {w}x{h}",
                            rgb_path.display()
                        ),
                    ));
                }
                let pos = read_jacquard_grasps(Path::new(&format!("{s}grasps.txt")))?;
                Ok(Sample {
                    name: self.name.clone(),
                    width: w,
                    height: h,
                    rgb,
                    depth_m,
                    pos,
                    neg: Vec::new(),
                })
            }
        }
    }
}

/// Validation images of the two splits, as stored in `splits.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    pub image_val: Vec<String>,
    pub object_val: Vec<String>,
    /// Each image's target object, where the writer knows it (the twin's does): the
    /// entries' `object`, by which grasp-eval scores each object.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub targets: BTreeMap<String, String>,
}

/// Which split a command uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Image,
    Object,
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub entries: Vec<Entry>,
    pub splits: Splits,
}

fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| file_err(dir, e))?;
    let mut paths: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for p in paths {
        if p.is_dir() {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default();
            if name.ends_with("cpos.txt") || name.ends_with("_grasps.txt") {
                return Err(file_err(&p, "a folder where a rectangle file belongs"));
            }
            if depth > 0 {
                walk(&p, depth - 1, out)?;
            }
        } else {
            out.push(p);
        }
    }
    Ok(())
}

impl Dataset {
    /// Finds the images under `root` (three folder levels deep at most).
    pub fn open(root: &Path) -> Result<Self, DataError> {
        if !root.is_dir() {
            return Err(file_err(root, "not a directory"));
        }
        let mut files = Vec::new();
        walk(root, 3, &mut files)?;
        let mut entries = Vec::new();
        for f in &files {
            let fname = f
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            let parent = f.parent().unwrap_or(root);
            if let Some(stem) = fname
                .strip_suffix("cpos.txt")
                .filter(|s| s.starts_with("pcd"))
            {
                let num: usize = stem[3..].parse().unwrap_or(0);
                entries.push(Entry {
                    name: stem.to_string(),
                    object: format!("run{}", num / 10),
                    format: Format::Cornell,
                    stem: parent.join(stem),
                });
            } else if let Some(stem) = fname.strip_suffix("_grasps.txt") {
                let object = parent
                    .strip_prefix(root)
                    .ok()
                    .filter(|p| !p.as_os_str().is_empty())
                    .map(|p| p.display().to_string())
                    .unwrap_or_else(|| stem.rsplit('_').next().unwrap_or(stem).to_string());
                entries.push(Entry {
                    name: stem.to_string(),
                    object,
                    format: Format::Jacquard,
                    stem: parent.join(format!("{stem}_")),
                });
            }
        }
        if entries.is_empty() {
            return Err(DataError::Empty {
                path: root.to_path_buf(),
            });
        }
        let sp = root.join("splits.json");
        let splits = if sp.exists() {
            let text = std::fs::read_to_string(&sp).map_err(|e| file_err(&sp, e))?;
            serde_json::from_str(&text).map_err(|e| file_err(&sp, e))?
        } else {
            let image_val = entries.iter().step_by(5).map(|e| e.name.clone()).collect();
            let mut objects: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
            for e in &entries {
                objects.entry(&e.object).or_default().push(&e.name);
            }
            let object_val = objects
                .values()
                .step_by(5)
                .flatten()
                .map(|s| s.to_string())
                .collect();
            Splits {
                image_val,
                object_val,
                targets: BTreeMap::new(),
            }
        };
        for e in &mut entries {
            if let Some(t) = splits.targets.get(&e.name) {
                e.object = t.clone();
            }
        }
        // Names in splits.json that no image has: a typo, or images taken out since.
        let known: std::collections::HashSet<&str> =
            entries.iter().map(|e| e.name.as_str()).collect();
        let unknown: std::collections::BTreeSet<&str> = splits
            .image_val
            .iter()
            .chain(&splits.object_val)
            .chain(splits.targets.keys())
            .map(String::as_str)
            .filter(|n| !known.contains(n))
            .collect();
        if let Some(first) = unknown.first() {
            eprintln!(
                "warning: {}: {} name(s) no image of the dataset has, such as `{first}`; they are left out",
                sp.display(),
                unknown.len()
            );
        }
        Ok(Self {
            root: root.to_path_buf(),
            entries,
            splits,
        })
    }

    /// The training and the validation entries of a split.
    pub fn split(&self, split: Split) -> (Vec<&Entry>, Vec<&Entry>) {
        let val: std::collections::HashSet<&str> = match split {
            Split::Image => self.splits.image_val.iter().map(String::as_str).collect(),
            Split::Object => self.splits.object_val.iter().map(String::as_str).collect(),
        };
        self.entries
            .iter()
            .partition(|e| !val.contains(e.name.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(name: &str) -> Sample {
        let (w, h) = (32, 24);
        Sample {
            name: name.into(),
            width: w,
            height: h,
            rgb: (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect(),
            depth_m: (0..w * h)
                .map(|i| {
                    if i % 11 == 0 {
                        0.0
                    } else {
                        0.4 + (i % 17) as f32 * 0.001
                    }
                })
                .collect(),
            pos: vec![
                GraspRect::new(10.0, 12.0, 0.4, 14.0, 6.0),
                GraspRect::new(20.5, 8.25, -1.2, 9.0, 4.0),
            ],
            neg: vec![GraspRect::new(5.0, 5.0, 1.0, 8.0, 3.0)],
        }
    }

    fn same_rects(a: &[GraspRect], b: &[GraspRect]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x.x - y.x).abs() < 2e-3 && (x.y - y.y).abs() < 2e-3,
                "{x:?} {y:?}"
            );
            assert!(crate::grasp::rect::angle_between_lines(x.angle_rad, y.angle_rad) < 1e-3);
            assert!((x.width_px - y.width_px).abs() < 2e-3 && (x.jaw_px - y.jaw_px).abs() < 2e-3);
        }
    }

    #[test]
    fn cornell_round_trip_with_png_and_pcd_depth() {
        let dir = std::env::temp_dir().join(format!("gg-cornell-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s = sample("pcd0007");
        write_cornell(&dir, 7, &s, true).unwrap();
        let ds = Dataset::open(&dir).unwrap();
        assert_eq!(ds.entries.len(), 1);
        let back = ds.entries[0].load().unwrap();
        assert_eq!(back.rgb, s.rgb);
        for (a, b) in back.depth_m.iter().zip(&s.depth_m) {
            assert!((a - b).abs() <= 0.0005);
        }
        same_rects(&back.pos, &s.pos);
        same_rects(&back.neg, &s.neg);
        // Without the PNG the PCD gives the same depth.
        std::fs::remove_file(dir.join("pcd0007d.png")).unwrap();
        let from_pcd = ds.entries[0].load().unwrap();
        for (a, b) in from_pcd.depth_m.iter().zip(&s.depth_m) {
            assert!((a - b).abs() <= 0.0005);
        }
        // With neither, the error names both.
        std::fs::remove_file(dir.join("pcd0007.txt")).unwrap();
        let e = ds.entries[0].load().unwrap_err().to_string();
        assert!(
            e.contains("pcd0007d.png") && e.contains("pcd0007.txt"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn splits_name_the_images_objects_where_they_can() {
        let d = std::env::temp_dir().join(format!("gazegrasp-splits-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        write_cornell(&d, 0, &sample("pcd0000"), false).unwrap();
        write_cornell(&d, 12, &sample("pcd0012"), false).unwrap();
        // Without `targets` (files from before it, or from another writer): Cornell's runs.
        let plain = r#"{"image_val": ["pcd0000"], "object_val": []}"#;
        std::fs::write(d.join("splits.json"), plain).unwrap();
        let ds = Dataset::open(&d).unwrap();
        let objects: Vec<&str> = ds.entries.iter().map(|e| e.object.as_str()).collect();
        assert_eq!(objects, ["run0", "run1"]);
        let named = r#"{"image_val": ["pcd0000"], "object_val": [],
                        "targets": {"pcd0012": "mug"}}"#;
        std::fs::write(d.join("splits.json"), named).unwrap();
        let ds = Dataset::open(&d).unwrap();
        let objects: Vec<&str> = ds.entries.iter().map(|e| e.object.as_str()).collect();
        assert_eq!(objects, ["run0", "mug"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn tiny_images_8_bit_depth_and_folders_for_rectangles_are_refused() {
        let d = std::env::temp_dir().join(format!("gg-badimages-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        write_cornell(&d, 3, &sample("pcd0003"), false).unwrap();
        let ds = Dataset::open(&d).unwrap();
        // 8-bit depth would read as wrong depths.
        image::GrayImage::new(32, 24)
            .save(d.join("pcd0003d.png"))
            .unwrap();
        let e = ds.entries[0].load().unwrap_err().to_string();
        assert!(e.contains("pcd0003d.png") && e.contains("16-bit"), "{e}");
        // A depth of another size names the colour image too.
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(30, 24)
            .save(d.join("pcd0003d.png"))
            .unwrap();
        let e = ds.entries[0].load().unwrap_err().to_string();
        assert!(
            e.contains("pcd0003d.png") && e.contains("pcd0003r.png"),
            "{e}"
        );
        image::RgbImage::new(1, 1)
            .save(d.join("pcd0003r.png"))
            .unwrap();
        let e = ds.entries[0].load().unwrap_err().to_string();
        assert!(e.contains("pcd0003r.png") && e.contains("1x1"), "{e}");
        std::fs::create_dir_all(d.join("pcd0004cpos.txt")).unwrap();
        let e = Dataset::open(&d).unwrap_err().to_string();
        assert!(e.contains("pcd0004cpos.txt") && e.contains("folder"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn jacquard_round_trip() {
        let dir = std::env::temp_dir().join(format!("gg-jacquard-{}", std::process::id()));
        let obj = dir.join("mug7");
        std::fs::create_dir_all(&obj).unwrap();
        let s = sample("0_mug7");
        write_jacquard(&obj, &s).unwrap();
        let ds = Dataset::open(&dir).unwrap();
        assert_eq!(ds.entries[0].object, "mug7");
        let back = ds.entries[0].load().unwrap();
        assert_eq!(back.rgb, s.rgb);
        assert_eq!(back.depth_m, s.depth_m);
        same_rects(&back.pos, &s.pos);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_rectangle_files_name_the_line() {
        let dir = std::env::temp_dir().join(format!("gg-badrect-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("pcd0001cpos.txt");
        std::fs::write(&p, "1 2\n3 x\n").unwrap();
        let e = read_cornell_rects(&p).unwrap_err().to_string();
        assert!(e.contains("pcd0001cpos.txt:2") && e.contains("`x`"), "{e}");
        std::fs::write(&p, "1 2\n3 4\nNaN 5\n6 7\n").unwrap();
        assert!(read_cornell_rects(&p).unwrap().is_empty());
        std::fs::write(&p, "1 2\n3 4\n").unwrap();
        assert!(read_cornell_rects(&p)
            .unwrap_err()
            .to_string()
            .contains("multiple of four"));
        let j = dir.join("a_grasps.txt");
        std::fs::write(&j, "1;2;3;4\n").unwrap();
        assert!(read_jacquard_grasps(&j)
            .unwrap_err()
            .to_string()
            .contains("a_grasps.txt:1"));
        for bad in ["1;2;3;0;5", "1;2;3;4;-1", "NaN;2;3;4;5", "1;2;inf;4;5"] {
            std::fs::write(&j, format!("1;2;3;4;5\n{bad}\n")).unwrap();
            let e = read_jacquard_grasps(&j).unwrap_err().to_string();
            assert!(
                e.contains("a_grasps.txt:2") && e.contains("finite"),
                "{bad}: {e}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
