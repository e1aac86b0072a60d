//! File output that never leaves a half-written file: write to a temporary
//! file beside the target, then rename it into place; and checks of what is read.

use std::io::Write;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot write: {source}")]
pub struct WriteError {
    pub path: std::path::PathBuf,
    pub source: std::io::Error,
}

/// The folder `path` is in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Checks, before a long run, that [`write_atomic`] will be able to write `path`: it is no
/// directory, and a file can be made beside it (one is made and removed).
pub fn check_writable_file(path: &Path) -> Result<(), WriteError> {
    let err = |why: &str| WriteError {
        path: path.to_owned(),
        source: std::io::Error::other(why.to_owned()),
    };
    if path.is_dir() {
        return Err(err("is a directory"));
    }
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(err(&format!(
            "the directory {} does not exist",
            dir.display()
        )));
    }
    let name = path.file_name().ok_or_else(|| err("not a file name"))?;
    let probe = dir.join(format!(
        ".{}.{}.probe",
        name.to_string_lossy(),
        std::process::id()
    ));
    std::fs::File::create(&probe).map_err(|source| WriteError {
        path: path.to_owned(),
        source,
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let err = |source| WriteError {
        path: path.to_owned(),
        source,
    };
    let dir = parent_dir(path);
    let name = path.file_name().ok_or_else(|| {
        err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a file name",
        ))
    })?;
    let tmp = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), WriteError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| WriteError {
        path: path.to_owned(),
        source: std::io::Error::other(e),
    })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// The dotted path and value of the first NaN or infinite float in the TOML `text` (none
/// where it does not parse: the typed parse reports that).
pub fn non_finite_in_toml(text: &str) -> Option<(String, f64)> {
    let table = text.parse::<toml::Table>().ok()?;
    first_non_finite(&toml::Value::Table(table), String::new())
}

/// Whether JPEG `bytes` run to their end-of-image marker. A truncated JPEG decodes
/// without error (the image crate fills the missing rows with grey), which a cut-off
/// file or a USB camera's half-sent MJPG frame would give. The segments before the
/// first scan are walked by their lengths, so that an EXIF thumbnail's own markers are
/// passed over; after the scan header, the marker `FF D9` can be nothing else, since
/// entropy-coded data escapes every `FF` byte. Bytes that are not a JPEG count as
/// complete: their decoder judges them.
pub fn jpeg_complete(bytes: &[u8]) -> bool {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return true;
    }
    let mut at = 2;
    loop {
        // A marker, after any fill bytes.
        while bytes.get(at) == Some(&0xFF) && bytes.get(at + 1) == Some(&0xFF) {
            at += 1;
        }
        let (Some(&0xFF), Some(&marker)) = (bytes.get(at), bytes.get(at + 1)) else {
            return false;
        };
        at += 2;
        match marker {
            0xD9 => return true,
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let Some(len) = bytes
            .get(at..at + 2)
            .map(|l| u16::from_be_bytes([l[0], l[1]]))
        else {
            return false;
        };
        at += len as usize;
        if marker == 0xDA {
            return bytes
                .get(at..)
                .is_some_and(|rest| rest.windows(2).any(|w| w == [0xFF, 0xD9]));
        }
    }
}

fn first_non_finite(v: &toml::Value, at: String) -> Option<(String, f64)> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Some((at, *f)),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| first_non_finite(x, format!("{at}[{i}]"))),
        toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
            let field = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            first_non_finite(x, field)
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jpeg_cut_short_is_told_from_a_whole_one() {
        let img = image::GrayImage::from_fn(48, 40, |x, y| image::Luma([(x * 5 + y * 3) as u8]));
        let mut whole = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut whole, 90)
            .encode_image(&img)
            .expect("encode");
        assert!(jpeg_complete(&whole));
        // Padding after the end (as a camera's buffer may have) is fine.
        let mut padded = whole.clone();
        padded.extend([0u8; 64]);
        assert!(jpeg_complete(&padded));
        // Cut anywhere short of its last two bytes, it is not.
        for cut in [2, 3, 20, whole.len() / 2, whole.len() - 2, whole.len() - 1] {
            assert!(
                !jpeg_complete(&whole[..cut]),
                "cut at {cut} of {}",
                whole.len()
            );
        }
        // A whole JPEG inside an APP1 segment (an EXIF thumbnail) does not make a cut
        // main image whole.
        let mut with_thumb = vec![0xFF, 0xD8, 0xFF, 0xE1];
        with_thumb.extend(((whole.len() + 2) as u16).to_be_bytes());
        with_thumb.extend(&whole);
        with_thumb.extend(&whole[2..]);
        assert!(jpeg_complete(&with_thumb));
        assert!(!jpeg_complete(&with_thumb[..with_thumb.len() - 40]));
        // Not a JPEG: left to its decoder.
        assert!(jpeg_complete(b"\x89PNG"));
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp_files() {
        let dir = std::env::temp_dir().join(format!("gazegrasp-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("a.json");
        write_json(&p, &[1, 2]).expect("write");
        write_json(&p, &[3]).expect("overwrite");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read").trim(),
            "[\n  3\n]"
        );
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 1);
        let e = write_json(&dir.join("missing/b.json"), &1).expect_err("no such dir");
        assert!(e.to_string().contains("missing/b.json"));
        // The check before a run: a writable place passes and leaves nothing; a folder,
        // or a file in a folder that is not there, does not.
        check_writable_file(&dir.join("c.json")).expect("writable");
        assert_eq!(std::fs::read_dir(&dir).expect("list").count(), 1);
        let e = check_writable_file(&dir).expect_err("a directory");
        assert!(e.to_string().contains("is a directory"), "{e}");
        let e = check_writable_file(&dir.join("missing/c.json")).expect_err("no such dir");
        assert!(e.to_string().contains("missing") && e.to_string().contains("does not exist"));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
