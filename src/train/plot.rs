//! Small line plots as PNG (axes, ticks with numeric labels, one colour per
//! series), drawn pixel by pixel with the `image` crate: no plotting dependency.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::error::{Error, Result};

pub struct Series {
    pub name: String,
    pub colour: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: &str, colour: [u8; 3], points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.to_string(),
            colour,
            points,
        }
    }
}

const W: u32 = 720;
const H: u32 = 420;
const LEFT: i64 = 70;
const RIGHT: i64 = 20;
const TOP: i64 = 20;
const BOTTOM: i64 = 40;

/// Plot `series` (x, y) to `path`; `log_y` plots log10(y) (non-positive y dropped).
/// The legend is the series' colours in order (see the caller for names).
pub fn line_plot(path: &Path, series: &[Series], _title: &str, log_y: bool) -> Result<()> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let tf = |y: f64| if log_y { y.log10() } else { y };
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|&(x, y)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0))
        .map(|(x, y)| (x, tf(y)))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (0.0, 1.0, 0.0, 1.0);
    if !all.is_empty() {
        x0 = all.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        x1 = all.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        y0 = all.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        y1 = all.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-12 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    let pad = 0.05 * (y1 - y0);
    (y0, y1) = (y0 - pad, y1 + pad);
    let (pw, ph) = (
        (W as i64 - LEFT - RIGHT) as f64,
        (H as i64 - TOP - BOTTOM) as f64,
    );
    let px = |x: f64| LEFT + ((x - x0) / (x1 - x0) * pw).round() as i64;
    let py = |y: f64| TOP + ((y1 - y) / (y1 - y0) * ph).round() as i64;
    let grey = Rgb([200, 200, 200]);
    let black = Rgb([0, 0, 0]);
    // Axes and ticks with labels.
    line(&mut img, LEFT, TOP, LEFT, H as i64 - BOTTOM, black);
    line(
        &mut img,
        LEFT,
        H as i64 - BOTTOM,
        W as i64 - RIGHT,
        H as i64 - BOTTOM,
        black,
    );
    for t in ticks(x0, x1) {
        let x = px(t);
        line(
            &mut img,
            x,
            H as i64 - BOTTOM,
            x,
            H as i64 - BOTTOM + 5,
            black,
        );
        let label = fmt_tick(t);
        text(
            &mut img,
            x - (label.len() as i64 * 8) / 2,
            H as i64 - BOTTOM + 10,
            &label,
            black,
        );
    }
    for t in ticks(y0, y1) {
        let y = py(t);
        line(&mut img, LEFT + 1, y, W as i64 - RIGHT, y, grey);
        line(&mut img, LEFT - 5, y, LEFT, y, black);
        let label = if log_y {
            fmt_tick(10f64.powf(t))
        } else {
            fmt_tick(t)
        };
        text(
            &mut img,
            LEFT - 8 - label.len() as i64 * 8,
            y - 5,
            &label,
            black,
        );
    }
    for s in series {
        let c = Rgb(s.colour);
        let pts: Vec<(i64, i64)> = s
            .points
            .iter()
            .filter(|&&(x, y)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0))
            .map(|&(x, y)| (px(x), py(tf(y))))
            .collect();
        for w in pts.windows(2) {
            for d in -1..=0 {
                line(&mut img, w[0].0, w[0].1 + d, w[1].0, w[1].1 + d, c);
            }
        }
        for &(x, y) in &pts {
            for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
                put(&mut img, x + dx, y + dy, c);
            }
        }
    }
    img.save(path)
        .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))
}

/// About five "nice" tick values (1, 2, 5 x 10^k steps) covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let k0 = (lo / step).ceil() as i64;
    (0..20)
        .map(|i| (k0 + i) as f64 * step)
        .take_while(|t| *t <= hi + 1e-9 * step)
        .collect()
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 10.0 || (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round())
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').to_string()
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Bresenham.
fn line(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        put(img, x, y, c);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// 3x5 glyphs (rows top to bottom, 3 bits each, MSB left), drawn at scale 2.
fn glyph(ch: char) -> Option<[u8; 5]> {
    Some(match ch {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        'e' => [7, 5, 7, 4, 7],
        _ => return None,
    })
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>) {
    for (i, ch) in s.chars().enumerate() {
        let Some(g) = glyph(ch) else { continue };
        let gx = x + i as i64 * 8;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        put(img, gx + col * 2 + dx, y + row as i64 * 2 + dy, c);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice() {
        let t = ticks(0.0, 1.0);
        assert_eq!(t.len(), 6);
        assert!(t
            .iter()
            .zip([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
            .all(|(a, b)| (a - b).abs() < 1e-12));
        assert_eq!(ticks(1.0, 100.0), vec![20.0, 40.0, 60.0, 80.0, 100.0]);
        assert_eq!(fmt_tick(0.25), "0.25");
        assert_eq!(fmt_tick(40.0), "40");
    }

    #[test]
    fn plot_draws_the_series_colour() {
        let dir = std::env::temp_dir().join(format!("graspd-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("p.png");
        let s = Series::new("a", [255, 0, 0], vec![(1.0, 0.5), (2.0, 0.25), (3.0, 0.1)]);
        line_plot(&p, &[s], "t", true).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (W, H));
        assert!(img.pixels().any(|px| px.0 == [255, 0, 0]));
        std::fs::remove_dir_all(&dir).ok();
    }
}
