//! The training curve (paper Figure 11): episode return and coverage per episode, each with its
//! moving average, as a PNG drawn here (no plotting or font dependency: a 5x7 pixel font).

use anyhow::{bail, Context, Result};
use std::path::Path;

/// One training episode: (return, coverage 0..1).
pub type TrainingEpisode = (f64, f64);

/// Reads `episodes.csv` as the learner writes it (columns `return` and `coverage` by header).
pub fn read_training_episodes(path: &Path) -> Result<Vec<TrainingEpisode>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty file")?.split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| h.trim() == name).with_context(|| format!("{}: no `{name}` column", path.display()))
    };
    let (ret, cov) = (col("return")?, col("coverage")?);
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let parse = |c: usize| -> Result<f64> {
            let v: f64 = fields
                .get(c)
                .with_context(|| format!("{}: line {}: too few fields", path.display(), i + 2))?
                .trim()
                .parse()
                .with_context(|| format!("{}: line {}: not a number", path.display(), i + 2))?;
            if !v.is_finite() {
                bail!("{}: line {}: non-finite value", path.display(), i + 2);
            }
            Ok(v)
        };
        out.push((parse(ret)?, parse(cov)?));
    }
    Ok(out)
}

/// Trailing moving average over `window` values (shorter at the start).
pub fn moving_average(values: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut out = Vec::with_capacity(values.len());
    let mut sum = 0.0;
    for (i, v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

const W: usize = 900;
const PANEL_H: usize = 300;
const MARGIN_L: usize = 70;
const MARGIN_R: usize = 20;
const MARGIN_T: usize = 24;
const MARGIN_B: usize = 30;

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = 3 * (y as usize * self.w + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, a: (f64, f64), b: (f64, f64), thick: i64, c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            for dy in 0..thick {
                for dx in 0..thick {
                    self.put(x as i64 + dx - thick / 2, y as i64 + dy - thick / 2, c);
                }
            }
        }
    }
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let glyph = glyph(ch);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.put(x + 12 * k as i64 + 2 * col + dx, y + 2 * row as i64 + dy, c);
                        }
                    }
                }
            }
        }
    }
}

/// 5x7 glyphs (rows top to bottom, 5 bits each) for the characters the figure uses.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_lowercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        'a' => [0, 0, 14, 1, 15, 17, 15],
        'c' => [0, 0, 14, 16, 16, 17, 14],
        'd' => [1, 1, 13, 19, 17, 17, 15],
        'e' => [0, 0, 14, 17, 31, 16, 14],
        'g' => [0, 15, 17, 17, 15, 1, 14],
        'i' => [4, 0, 12, 4, 4, 4, 14],
        'l' => [12, 4, 4, 4, 4, 4, 14],
        'm' => [0, 0, 26, 21, 21, 17, 17],
        'n' => [0, 0, 22, 25, 17, 17, 17],
        'o' => [0, 0, 14, 17, 17, 17, 14],
        'p' => [0, 0, 30, 17, 30, 16, 16],
        'r' => [0, 0, 22, 25, 16, 16, 16],
        's' => [0, 0, 14, 16, 14, 1, 30],
        't' => [8, 8, 28, 8, 8, 9, 6],
        'u' => [0, 0, 17, 17, 17, 19, 13],
        'v' => [0, 0, 17, 17, 17, 10, 4],
        'w' => [0, 0, 17, 17, 21, 21, 10],
        'x' => [0, 0, 17, 10, 4, 10, 17],
        _ => [0; 7],
    }
}

fn short(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// Two panels, return over coverage (%), each per-episode in a light colour and its moving
/// average over `window` episodes in a dark one, episode number along x.
pub fn training_curve_png(episodes: &[TrainingEpisode], window: usize) -> Result<Vec<u8>> {
    if episodes.is_empty() {
        bail!("no episodes to draw");
    }
    let h = 2 * PANEL_H;
    let mut canvas = Canvas { w: W, h, rgb: vec![255; W * h * 3] };
    let returns: Vec<f64> = episodes.iter().map(|e| e.0).collect();
    let coverage: Vec<f64> = episodes.iter().map(|e| 100.0 * e.1).collect();
    let panels = [
        ("episode return", returns, [150, 180, 230], [20, 60, 160]),
        ("coverage (%)", coverage, [240, 180, 140], [190, 70, 10]),
    ];
    let n = episodes.len();
    for (p, (title, values, light, dark)) in panels.iter().enumerate() {
        let top = (p * PANEL_H + MARGIN_T) as f64;
        let bottom = ((p + 1) * PANEL_H - MARGIN_B) as f64;
        let (left, right) = (MARGIN_L as f64, (W - MARGIN_R) as f64);
        let mut lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let mut hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo < 1e-9 {
            lo -= 1.0;
            hi += 1.0;
        }
        let x = |i: usize| left + (right - left) * i as f64 / (n.max(2) - 1) as f64;
        let y = |v: f64| bottom - (bottom - top) * (v - lo) / (hi - lo);
        let axis = [90, 90, 90];
        canvas.line((left, top), (left, bottom), 1, axis);
        canvas.line((left, bottom), (right, bottom), 1, axis);
        if lo < 0.0 && hi > 0.0 {
            canvas.line((left, y(0.0)), (right, y(0.0)), 1, [200, 200, 200]);
        }
        for (i, pair) in values.windows(2).enumerate() {
            canvas.line((x(i), y(pair[0])), (x(i + 1), y(pair[1])), 1, *light);
        }
        let avg = moving_average(values, window);
        for (i, pair) in avg.windows(2).enumerate() {
            canvas.line((x(i), y(pair[0])), (x(i + 1), y(pair[1])), 3, *dark);
        }
        canvas.text(left as i64 + 8, top as i64 - 18, &format!("{title}   moving average {window}"), [0, 0, 0]);
        canvas.text(4, top as i64 - 4, &short(hi), axis);
        canvas.text(4, bottom as i64 - 10, &short(lo), axis);
        canvas.text(left as i64, bottom as i64 + 8, "1", axis);
        let last = format!("episode {n}");
        canvas.text(right as i64 - 12 * last.len() as i64, bottom as i64 + 8, &last, axis);
    }
    Ok(sim::render::encode_png(W, h, &canvas.rgb))
}
