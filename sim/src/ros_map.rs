//! ROS map_server files (a YAML description plus a PGM image): reading and writing.
//!
//! Parsing ([`parse_ros_map`]) is pure; [`load_ros_map`] and [`save_ros_map`] do the file I/O.
//! A pixel whose occupancy probability is above `occupied_thresh` is occupied, below
//! `free_thresh` free, and in between unknown, which the ground truth treats as occupied (the
//! robot may neither enter nor see through space the map does not know).

use crate::grid::{GridError, GroundTruth};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Everything that can be wrong with a ROS map file pair. Each message names the file.
#[derive(Debug, thiserror::Error)]
pub enum MapFileError {
    /// The YAML file could not be read.
    #[error("{file}: cannot read map file: {source}")]
    Read { file: PathBuf, source: std::io::Error },
    /// The YAML is malformed or a field has the wrong type.
    #[error("{file}: bad map YAML: {message}")]
    Yaml { file: PathBuf, message: String },
    /// A field has a value out of range.
    #[error("{file}: field `{field}`: {message}")]
    Field { file: PathBuf, field: &'static str, message: String },
    /// The image named by the YAML does not exist or cannot be read.
    #[error("{file}: image `{image}` cannot be read: {source}")]
    ImageMissing { file: PathBuf, image: PathBuf, source: std::io::Error },
    /// The image is not a PGM this reader understands.
    #[error("{image}: bad PGM header: {message}")]
    PgmHeader { image: PathBuf, message: String },
    /// The image's pixel data does not match the size in its header.
    #[error("{image}: wrong size: header says {width} x {height} = {expected} pixels of {bytes_per_pixel} byte(s), file holds {got} bytes of pixel data")]
    PgmSize { image: PathBuf, width: usize, height: usize, expected: usize, bytes_per_pixel: usize, got: usize },
    /// The grid is unusable (no free cell, too large, ...).
    #[error("{file}: {source}")]
    Grid { file: PathBuf, source: GridError },
    /// Writing failed.
    #[error("{file}: cannot write: {source}")]
    Write { file: PathBuf, source: std::io::Error },
}

/// The YAML fields of a ROS map (unknown keys are ignored, as map_server does).
#[derive(Debug, Deserialize)]
struct RosMapYaml {
    image: String,
    resolution: f64,
    origin: Vec<f64>,
    #[serde(default)]
    negate: i64,
    occupied_thresh: f64,
    free_thresh: f64,
    #[serde(default = "default_mode")]
    mode: String,
}

fn default_mode() -> String {
    "trinary".into()
}

/// A decoded PGM image: row 0 is the top row.
struct Pgm {
    width: usize,
    height: usize,
    max_value: u32,
    pixels: Vec<u32>,
}

/// Parses a ROS map from its YAML text and its image bytes. `yaml_file` and `image_file` only
/// name the sources in errors.
pub fn parse_ros_map(
    yaml_file: &Path,
    yaml_text: &str,
    image_file: &Path,
    image_bytes: &[u8],
) -> Result<GroundTruth, MapFileError> {
    let yaml = parse_yaml(yaml_file, yaml_text)?;
    let pgm = parse_pgm(image_file, image_bytes)?;
    build_grid(yaml_file, &yaml, &pgm)
}

fn parse_yaml(file: &Path, text: &str) -> Result<RosMapYaml, MapFileError> {
    let yaml: RosMapYaml =
        serde_yaml::from_str(text).map_err(|e| MapFileError::Yaml { file: file.into(), message: e.to_string() })?;
    let field = |field: &'static str, message: String| MapFileError::Field { file: file.into(), field, message };
    if !(yaml.resolution.is_finite() && yaml.resolution > 0.0 && yaml.resolution <= 10.0) {
        return Err(field("resolution", format!("must be in (0, 10] metres per cell, got {}", yaml.resolution)));
    }
    if yaml.origin.len() != 3 || !yaml.origin.iter().all(|v| v.is_finite()) {
        return Err(field("origin", format!("must be [x, y, yaw] of finite numbers, got {:?}", yaml.origin)));
    }
    if yaml.origin[2].abs() > 1e-9 {
        return Err(field("origin", format!("yaw must be 0 (rotated maps are not supported), got {}", yaml.origin[2])));
    }
    if yaml.negate != 0 && yaml.negate != 1 {
        return Err(field("negate", format!("must be 0 or 1, got {}", yaml.negate)));
    }
    if !(0.0..=1.0).contains(&yaml.occupied_thresh) {
        return Err(field("occupied_thresh", format!("must be in [0, 1], got {}", yaml.occupied_thresh)));
    }
    if !(0.0..=1.0).contains(&yaml.free_thresh) || yaml.free_thresh > yaml.occupied_thresh {
        return Err(field(
            "free_thresh",
            format!("must be in [0, occupied_thresh = {}], got {}", yaml.occupied_thresh, yaml.free_thresh),
        ));
    }
    if yaml.mode != "trinary" && yaml.mode != "scale" {
        return Err(field("mode", format!("must be \"trinary\" or \"scale\", got \"{}\"", yaml.mode)));
    }
    if yaml.image.trim().is_empty() {
        return Err(field("image", "must name the PGM image file".into()));
    }
    Ok(yaml)
}

/// Reads a binary (P5) or ASCII (P2) PGM.
fn parse_pgm(image: &Path, bytes: &[u8]) -> Result<Pgm, MapFileError> {
    let header = |message: String| MapFileError::PgmHeader { image: image.into(), message };
    let mut pos = 0usize;
    // Reads one whitespace-delimited header token, skipping `#` comments.
    let token = |pos: &mut usize| -> Option<String> {
        loop {
            while *pos < bytes.len() && bytes[*pos].is_ascii_whitespace() {
                *pos += 1;
            }
            if *pos < bytes.len() && bytes[*pos] == b'#' {
                while *pos < bytes.len() && bytes[*pos] != b'\n' {
                    *pos += 1;
                }
                continue;
            }
            break;
        }
        let start = *pos;
        while *pos < bytes.len() && !bytes[*pos].is_ascii_whitespace() && bytes[*pos] != b'#' {
            *pos += 1;
        }
        (start < *pos).then(|| String::from_utf8_lossy(&bytes[start..*pos]).into_owned())
    };
    let magic = token(&mut pos).ok_or_else(|| header("empty file".into()))?;
    let ascii = match magic.as_str() {
        "P5" => false,
        "P2" => true,
        other => {
            return Err(header(format!("magic must be P5 or P2, got {:?}", other.chars().take(8).collect::<String>())))
        }
    };
    let number = |pos: &mut usize, what: &str| -> Result<usize, MapFileError> {
        let t = token(pos).ok_or_else(|| header(format!("missing {what}")))?;
        t.parse::<usize>().map_err(|_| header(format!("{what} must be a positive integer, got {t:?}")))
    };
    let width = number(&mut pos, "width")?;
    let height = number(&mut pos, "height")?;
    let max_value = number(&mut pos, "maxval")?;
    if width == 0 || height == 0 {
        return Err(header(format!("size must be positive, got {width} x {height}")));
    }
    if width > crate::grid::GRID_SIDE_MAX || height > crate::grid::GRID_SIDE_MAX {
        return Err(header(format!("size {width} x {height} exceeds {} per side", crate::grid::GRID_SIDE_MAX)));
    }
    if max_value == 0 || max_value > 65535 {
        return Err(header(format!("maxval must be in [1, 65535], got {max_value}")));
    }
    let expected = width * height;
    let mut pixels = Vec::with_capacity(expected);
    if ascii {
        while let Some(t) = token(&mut pos) {
            let v: u32 = t.parse().map_err(|_| header(format!("pixel value must be an integer, got {t:?}")))?;
            if v > max_value as u32 {
                return Err(header(format!("pixel value {v} exceeds maxval {max_value}")));
            }
            pixels.push(v);
            if pixels.len() > expected {
                break;
            }
        }
        if pixels.len() != expected {
            return Err(MapFileError::PgmSize {
                image: image.into(),
                width,
                height,
                expected,
                bytes_per_pixel: 1,
                got: pixels.len(),
            });
        }
    } else {
        // Exactly one whitespace byte separates the header from the pixel data.
        if pos >= bytes.len() || !bytes[pos].is_ascii_whitespace() {
            return Err(MapFileError::PgmSize {
                image: image.into(),
                width,
                height,
                expected,
                bytes_per_pixel: 1,
                got: 0,
            });
        }
        let data = &bytes[pos + 1..];
        let bytes_per_pixel = if max_value > 255 { 2 } else { 1 };
        if data.len() != expected * bytes_per_pixel {
            return Err(MapFileError::PgmSize {
                image: image.into(),
                width,
                height,
                expected,
                bytes_per_pixel,
                got: data.len(),
            });
        }
        if bytes_per_pixel == 1 {
            pixels.extend(data.iter().map(|&b| b as u32));
        } else {
            pixels.extend(data.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]]) as u32));
        }
        if let Some(v) = pixels.iter().find(|&&v| v > max_value as u32) {
            return Err(header(format!("pixel value {v} exceeds maxval {max_value}")));
        }
    }
    Ok(Pgm { width, height, max_value: max_value as u32, pixels })
}

fn build_grid(file: &Path, yaml: &RosMapYaml, pgm: &Pgm) -> Result<GroundTruth, MapFileError> {
    let mut occupied = vec![false; pgm.width * pgm.height];
    for row in 0..pgm.height {
        let iy = pgm.height - 1 - row; // image row 0 is the top of the map
        for ix in 0..pgm.width {
            let value = pgm.pixels[row * pgm.width + ix] as f64 / pgm.max_value as f64;
            let p_occupied = if yaml.negate == 1 { value } else { 1.0 - value };
            let free = p_occupied < yaml.free_thresh;
            occupied[iy * pgm.width + ix] = !free;
        }
    }
    GroundTruth::new(
        file.display().to_string(),
        pgm.width,
        pgm.height,
        yaml.resolution,
        [yaml.origin[0], yaml.origin[1]],
        occupied,
    )
    .map_err(|source| MapFileError::Grid { file: file.into(), source })
}

/// Loads a ROS map from its YAML file; the image path is relative to the YAML's folder.
pub fn load_ros_map(yaml_file: &Path) -> Result<GroundTruth, MapFileError> {
    let text =
        std::fs::read_to_string(yaml_file).map_err(|source| MapFileError::Read { file: yaml_file.into(), source })?;
    let yaml = parse_yaml(yaml_file, &text)?;
    let image = yaml_file.parent().unwrap_or(Path::new(".")).join(&yaml.image);
    let bytes = std::fs::read(&image).map_err(|source| MapFileError::ImageMissing {
        file: yaml_file.into(),
        image: image.clone(),
        source,
    })?;
    let pgm = parse_pgm(&image, &bytes)?;
    build_grid(yaml_file, &yaml, &pgm)
}

/// The YAML text and P5 PGM bytes of a ground truth (free = 254, occupied = 0), `image_name`
/// being the file name the YAML refers to.
pub fn encode_ros_map(truth: &GroundTruth, image_name: &str) -> (String, Vec<u8>) {
    let origin = truth.origin_m();
    let yaml = format!(
        "image: {image_name}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n",
        truth.resolution_m(),
        origin.x,
        origin.y
    );
    let (w, h) = (truth.width(), truth.height());
    let mut pgm = format!("P5\n# {}\n{w} {h}\n255\n", truth.name()).into_bytes();
    pgm.reserve(w * h);
    for row in 0..h {
        let iy = h - 1 - row;
        for ix in 0..w {
            pgm.push(if truth.is_occupied(truth.index(ix, iy)) { 0 } else { 254 });
        }
    }
    (yaml, pgm)
}

/// Writes `<dir>/<stem>.yaml` and `<dir>/<stem>.pgm`; returns the YAML path.
pub fn save_ros_map(truth: &GroundTruth, dir: &Path, stem: &str) -> Result<PathBuf, MapFileError> {
    let (yaml, pgm) = encode_ros_map(truth, &format!("{stem}.pgm"));
    let yaml_file = dir.join(format!("{stem}.yaml"));
    let image_file = dir.join(format!("{stem}.pgm"));
    std::fs::write(&image_file, pgm).map_err(|source| MapFileError::Write { file: image_file, source })?;
    std::fs::write(&yaml_file, yaml).map_err(|source| MapFileError::Write { file: yaml_file.clone(), source })?;
    Ok(yaml_file)
}
